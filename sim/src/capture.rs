//! Taking a camera frame: the renderer at the true pose, then the depth sensor's dropouts,
//! noise and holes. Inline (in the sim's step, deterministic) or on a render thread (paced
//! runs: the sim keeps stepping while a frame renders, and the frame arrives when it is done,
//! stamped with its exposure time, as a real camera's does).

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError, TryLockError, mpsc};
use std::thread::JoinHandle;

use nav::perceive::Rigid3;
use rand::Rng;
use rand_pcg::Pcg64Mcg;

use crate::SimError;
use crate::render::{Lighting, RenderError, Renderer};
use crate::sensors::{CameraFrame, CameraOptions};
use crate::world::World;

/// The nice value of the render thread and of the rasterizer threads its device starts (Linux
/// gives a thread's nice to the threads it creates). A simulated camera is other hardware on a
/// real robot, so it yields the CPU to the control loop rather than delaying its steps.
pub const RENDER_THREAD_NICE: i32 = 19;

/// What the camera needs to know of the robot at an exposure.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Exposure {
    /// Sim time of the exposure.
    pub t_ns: u64,
    /// The camera's optical frame in the world at that time.
    pub world_from_camera: Rigid3,
    /// The base's true roll then.
    pub roll_rad: f64,
    /// The base's true pitch then.
    pub pitch_rad: f64,
}

/// The renderer with the depth sensor's noise model and random stream.
#[derive(Debug)]
pub(crate) struct Camera {
    renderer: Renderer,
    options: CameraOptions,
    rng: Pcg64Mcg,
}

impl Camera {
    pub fn new(renderer: Renderer, options: CameraOptions, rng: Pcg64Mcg) -> Self {
        Self {
            renderer,
            options,
            rng,
        }
    }

    pub fn renderer(&self) -> &Renderer {
        &self.renderer
    }

    pub fn set_lighting(&mut self, lighting: Lighting) {
        self.renderer.set_lighting(lighting);
    }

    pub fn into_renderer(self) -> Renderer {
        self.renderer
    }

    /// One exposure: `None` when the camera drops the frame.
    pub fn capture(&mut self, at: &Exposure) -> Result<Option<CameraFrame>, RenderError> {
        let o = self.options;
        if self.rng.random::<f64>() < o.dropout_prob {
            return Ok(None);
        }
        let raw = self.renderer.render(&at.world_from_camera)?;
        let mut depth_m = raw.depth_m;
        for d in &mut depth_m {
            let z = f64::from(*d);
            let hole = o.hole_prob > 0.0 && self.rng.random::<f64>() < o.hole_prob;
            let sigma = o.depth_sigma_m + o.depth_sigma_per_m2 * z * z;
            let zn = if sigma > 0.0 {
                z + sigma * crate::sim::normal(&mut self.rng)
            } else {
                z
            };
            *d = if hole || z <= 0.0 || zn < o.min_range_m || zn > o.max_range_m {
                0.0
            } else {
                zn as f32
            };
        }
        let rig = self.renderer.rig();
        Ok(Some(CameraFrame {
            t_ns: at.t_ns,
            width: rig.width,
            height: rig.height,
            rgb: raw.rgb,
            depth_m,
            intrinsics: rig.intrinsics,
            base_from_camera: rig.base_from_camera,
            roll_rad: at.roll_rad,
            pitch_rad: at.pitch_rad,
        }))
    }
}

/// A request to the render thread, served in order.
#[derive(Debug)]
enum Job {
    Expose(Exposure),
    Light(Lighting),
}

type Rendered = Result<Option<CameraFrame>, RenderError>;

/// What the stepping thread and the render thread share. The stepping thread (the control loop,
/// real-time on a robot's computer) only ever tries a lock and moves on when it is held, so it
/// never waits for the render thread, which runs at nice 19 and may be set aside by the
/// scheduler for tens of milliseconds at any point, a held lock included. (A channel would not
/// do: its receiver spins until a sender that has claimed a slot writes it, and a kernel trace
/// showed the control loop spinning for 32 ms behind a render thread set aside mid-send.)
#[derive(Debug, Default)]
struct Shared {
    /// Jobs not yet taken by the render thread, in order.
    jobs: Mutex<VecDeque<Job>>,
    /// The frame rendered and not yet taken.
    frame: Mutex<Option<Rendered>>,
    /// Set when the render thread should end once its jobs are done.
    stop: AtomicBool,
}

/// Locks `m` even when a thread panicked while holding it (the data is a queue or a slot, left
/// whole by every operation on it).
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Tries `m` without waiting: `None` when another thread holds it now.
fn try_lock<T>(m: &Mutex<T>) -> Option<MutexGuard<'_, T>> {
    match m.try_lock() {
        Ok(g) => Some(g),
        Err(TryLockError::Poisoned(p)) => Some(p.into_inner()),
        Err(TryLockError::WouldBlock) => None,
    }
}

/// The camera on its own thread. At most one exposure is in flight: one that falls due while
/// the last still renders is skipped, as a camera that cannot keep its rate drops frames.
#[derive(Debug)]
pub(crate) struct RenderThread {
    shared: Arc<Shared>,
    /// Jobs not yet handed over (the render thread held the queue when they were asked for).
    unsent: VecDeque<Job>,
    thread: Option<JoinHandle<Option<Camera>>>,
    in_flight: bool,
    skipped: u64,
    adapter_name: String,
    adapter_backend: String,
}

impl RenderThread {
    /// Starts the thread, which opens its own device (so the rasterizer's threads share its
    /// lower priority) and loads `world`; returns once the camera is ready, or its error.
    pub fn start(options: CameraOptions, world: World, rng: Pcg64Mcg) -> Result<Self, SimError> {
        let (ready_tx, ready_rx) = mpsc::channel::<Result<(String, String), SimError>>();
        let shared = Arc::new(Shared::default());
        let theirs = shared.clone();
        let thread = std::thread::Builder::new()
            .name("sim camera".into())
            .spawn(move || {
                lower_priority();
                let opened = Renderer::new(&options.rig).and_then(|mut r| {
                    r.load_world(&world)?;
                    Ok(r)
                });
                drop(world);
                let renderer = match opened {
                    Ok(r) => r,
                    Err(e) => {
                        let _ = ready_tx.send(Err(e.into()));
                        return None;
                    }
                };
                let names = (
                    renderer.adapter_name().to_owned(),
                    renderer.adapter_backend().to_owned(),
                );
                let mut camera = Camera::new(renderer, options, rng);
                if ready_tx.send(Ok(names)).is_err() {
                    return Some(camera);
                }
                serve(&theirs, &mut camera);
                Some(camera)
            })
            .map_err(|e| {
                SimError::Render(RenderError::Thread {
                    message: format!("cannot start it: {e}"),
                })
            })?;
        let ready = ready_rx.recv().unwrap_or_else(|_| {
            Err(SimError::Render(RenderError::Thread {
                message: "it ended before its device was ready".into(),
            }))
        });
        let (adapter_name, adapter_backend) = match ready {
            Ok(names) => names,
            Err(e) => {
                let _ = thread.join();
                return Err(e);
            }
        };
        Ok(Self {
            shared,
            unsent: VecDeque::new(),
            thread: Some(thread),
            in_flight: false,
            skipped: 0,
            adapter_name,
            adapter_backend,
        })
    }

    /// Asks for an exposure, unless one is still rendering (then this one is skipped).
    pub fn expose(&mut self, at: Exposure) {
        if self.in_flight {
            self.skipped += 1;
            return;
        }
        self.send(Job::Expose(at));
        self.in_flight = true;
    }

    pub fn set_lighting(&mut self, lighting: Lighting) {
        self.send(Job::Light(lighting));
    }

    /// The frame rendered since the last call, if one is done (never waits).
    pub fn take(&mut self) -> Result<Option<CameraFrame>, RenderError> {
        self.hand_over();
        if let Some(rendered) = try_lock(&self.shared.frame).and_then(|mut f| f.take()) {
            self.in_flight = false;
            return rendered;
        }
        if self.thread.as_ref().is_none_or(JoinHandle::is_finished) {
            return Err(RenderError::Thread {
                message: "it has stopped".into(),
            });
        }
        Ok(None)
    }

    /// Whether an exposure is still rendering (or rendered and not yet taken).
    pub fn in_flight(&self) -> bool {
        self.in_flight
    }

    /// Exposures skipped because the last frame was still rendering.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }

    pub fn adapter_name(&self) -> &str {
        &self.adapter_name
    }

    pub fn adapter_backend(&self) -> &str {
        &self.adapter_backend
    }

    fn send(&mut self, job: Job) {
        self.unsent.push_back(job);
        self.hand_over();
    }

    /// Hands the unsent jobs over if the queue is free now (else at the next call), and wakes
    /// the render thread. Neither waits.
    fn hand_over(&mut self) {
        if self.unsent.is_empty() {
            return;
        }
        if let Some(mut jobs) = try_lock(&self.shared.jobs) {
            jobs.extend(self.unsent.drain(..));
        }
        if let Some(t) = &self.thread {
            t.thread().unpark();
        }
    }

    /// Stops the thread after the frame it is rendering, and gives its camera back.
    pub fn stop(mut self) -> Option<Camera> {
        self.finish()
    }

    fn finish(&mut self) -> Option<Camera> {
        let thread = self.thread.take()?;
        lock(&self.shared.jobs).extend(self.unsent.drain(..));
        self.shared.stop.store(true, Ordering::Release);
        thread.thread().unpark();
        thread.join().ok().flatten()
    }
}

/// The render thread's loop: serves the jobs in order, parks when there are none, and ends
/// when asked to once they are done.
fn serve(shared: &Shared, camera: &mut Camera) {
    loop {
        let job = lock(&shared.jobs).pop_front();
        match job {
            Some(Job::Light(l)) => camera.set_lighting(l),
            Some(Job::Expose(at)) => {
                let rendered = camera.capture(&at);
                *lock(&shared.frame) = Some(rendered);
            }
            // A wake-up between the look at the queue and the park makes the park return at once.
            None if shared.stop.load(Ordering::Acquire) => return,
            None => std::thread::park(),
        }
    }
}

impl Drop for RenderThread {
    /// Waits for the frame in flight, so that the device is not torn down while it renders
    /// (nor while the process unloads the driver).
    fn drop(&mut self) {
        self.finish();
    }
}

/// Lowers the calling thread's priority to [`RENDER_THREAD_NICE`]; a refusal leaves it as it
/// was (the camera then competes with the control loop on equal terms, which is only slower).
fn lower_priority() {
    #[cfg(target_os = "linux")]
    {
        let tid = rustix::thread::gettid();
        let _ = rustix::process::setpriority_process(Some(tid), RENDER_THREAD_NICE);
    }
}

/// Where camera frames come from.
#[derive(Debug)]
pub(crate) enum Capture {
    Inline(Box<Camera>),
    Thread(RenderThread),
}

#[cfg(test)]
mod tests {
    use crate::sensors::{SensorEvent, SimOptions};
    use crate::{RobotProfile, Scenario, Sim};
    use nav::model::Command;

    fn sim(on_thread: bool) -> Sim {
        let scn = Scenario::builtin("open-field").unwrap_or_else(|e| panic!("{e}"));
        let options = SimOptions {
            render_on_thread: on_thread,
            ..SimOptions::default()
        };
        let mut s =
            Sim::new(&scn, RobotProfile::TERRASENTIA, 4, options).unwrap_or_else(|e| panic!("{e}"));
        s.set_command(Command {
            v_mps: 0.6,
            omega_radps: 0.2,
        });
        s
    }

    fn frames(events: Vec<SensorEvent>) -> impl Iterator<Item = crate::CameraFrame> {
        events.into_iter().filter_map(|e| match e {
            SensorEvent::Camera(f) => Some(f),
            _ => None,
        })
    }

    #[test]
    fn a_frame_from_the_render_thread_is_the_frame_rendered_in_the_step() {
        let mut inline = sim(false);
        let mut threaded = sim(true);
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for _ in 0..120 {
            a.extend(frames(
                inline.step(10_000_000).unwrap_or_else(|e| panic!("{e}")),
            ));
            b.extend(frames(
                threaded.step(10_000_000).unwrap_or_else(|e| panic!("{e}")),
            ));
            // Waits for the frame in flight, so that none is skipped.
            while threaded.camera_frame_pending() {
                std::thread::sleep(std::time::Duration::from_millis(1));
                b.extend(frames(threaded.step(0).unwrap_or_else(|e| panic!("{e}"))));
            }
        }
        assert_eq!(threaded.camera_frames_skipped(), 0);
        let stamps: Vec<u64> = b.iter().map(|f| f.t_ns).collect();
        let want: Vec<u64> = a.iter().map(|f| f.t_ns).collect();
        assert_eq!(stamps, want);
        assert!(stamps.len() >= 6 && stamps[1] == 200_000_000, "{stamps:?}");
        assert!(a == b, "the frames differ");
        assert!(threaded.adapter().is_some() && threaded.renderer().is_none());
        assert!(
            threaded.into_renderer().is_some(),
            "the thread gives its renderer back"
        );
    }

    #[test]
    fn an_exposure_due_while_a_frame_renders_is_skipped_and_the_step_never_waits() {
        let mut s = sim(true);
        // One step of 1 s: five exposures fall due while the first is still rendering.
        let first = frames(s.step(1_000_000_000).unwrap_or_else(|e| panic!("{e}"))).count();
        let mut late = Vec::new();
        while s.camera_frame_pending() {
            std::thread::sleep(std::time::Duration::from_millis(1));
            late.extend(frames(s.step(0).unwrap_or_else(|e| panic!("{e}"))));
        }
        assert!(first <= 1, "{first}");
        assert_eq!(s.camera_frames_skipped(), 5);
        let all = first + late.len();
        assert_eq!(all, 1, "one frame, of the first exposure");
        assert!(late.iter().all(|f| f.t_ns == 0));
    }
}
