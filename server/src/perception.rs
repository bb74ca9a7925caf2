//! The learned perception mode in the server: loads the model files (and ONNX Runtime) with a
//! reason when it cannot, and runs `nav::perceive::learned` on camera frames, inline or on a
//! worker thread where the newest frame wins.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex, mpsc};
use std::time::Instant;

use nav::map::{BevGrid, BevMap};
use nav::model::Pose2;
use nav::perceive::BodyPose;
use nav::perceive::learned::{Learned, LearnedModels, RgbdFrame};
use wayfaster_onnx::OrtRuntime;

use protocol::PerceptionMode;

/// The shipped model, relative to the repository root.
pub const SHIPPED_MODEL: &str = "models/lite.onnx";

/// The model the server loads unless `--model` says otherwise: the environment's
/// `WAYFASTER_MODEL`, else `models/lite.onnx` under the working directory when it is there,
/// else the repository's shipped model (so that a server started from another folder, as the
/// end-to-end tests do, still finds it).
pub fn default_model() -> PathBuf {
    if let Some(p) = std::env::var_os("WAYFASTER_MODEL") {
        return PathBuf::from(p);
    }
    let local = PathBuf::from(SHIPPED_MODEL);
    if local.is_file() {
        return local;
    }
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(SHIPPED_MODEL)
}

/// `--model`'s file: the path when there is a file there, else the model of that name in the
/// model store (`--model field-1`), else the path as given (whose load then says it is
/// missing).
pub fn resolve_model(model: &Path) -> PathBuf {
    if model.is_file() || model.components().count() != 1 {
        return model.to_path_buf();
    }
    let name = model.to_string_lossy();
    crate::store::Store::at(crate::store::Store::default_root())
        .model_path(&name)
        .unwrap_or_else(|_| model.to_path_buf())
}

/// The time between the frames the fusion model takes: the training samples' spacing
/// (`frame_dt_s` in models/wayfaster_train/dataset.py).
pub const FRAME_SPACING_NS: u64 = 500_000_000;

/// ONNX Runtime intra-op threads of the live mode: one, so that the network never holds both
/// cores of a 2-core machine while the pipeline (sim, RHE, MPPI) needs one.
pub const LIVE_THREADS: usize = 1;

/// The three files the learned mode runs, beside `<name>.onnx` as the exporter writes them.
pub fn part_paths(model: &Path) -> [PathBuf; 3] {
    crate::store::REQUIRED_PARTS.map(|p| crate::store::part_path(model, p))
}

/// ONNX Runtime, loaded once per process (it allows one environment per process).
fn runtime() -> Result<&'static OrtRuntime, String> {
    static RT: std::sync::OnceLock<Result<OrtRuntime, String>> = std::sync::OnceLock::new();
    RT.get_or_init(|| OrtRuntime::from_env().map_err(|e| e.to_string()))
        .as_ref()
        .map_err(Clone::clone)
}

/// Loads ONNX Runtime (from `ORT_DYLIB_PATH`) and the model's parts; the error is one line
/// for the operator that says what is missing and how to fix it.
pub fn load(model: &Path, threads: usize) -> Result<Learned, String> {
    let paths = part_paths(model);
    let missing: Vec<String> = std::iter::once(model.to_path_buf())
        .chain(paths.iter().cloned())
        .filter(|p| !p.is_file())
        .map(|p| p.display().to_string())
        .collect();
    if !missing.is_empty() {
        return Err(format!(
            "model file missing: {} (train one with models/scripts/train_lite.sh, or export \
             random weights with `python -m wayfaster_train.export --config lite --out models`)",
            missing.join(", ")
        ));
    }
    let rt = runtime()?;
    let read = |p: &PathBuf| std::fs::read(p).map_err(|e| format!("reading {}: {e}", p.display()));
    let (image, compress, fusion) = (read(&paths[0])?, read(&paths[1])?, read(&paths[2])?);
    let models = LearnedModels {
        image: &image,
        compress: &compress,
        fusion: &fusion,
    };
    let mut learned =
        Learned::new(rt, models, threads).map_err(|e| format!("{}: {e}", model.display()))?;
    learned.set_frame_spacing_ns(FRAME_SPACING_NS);
    Ok(learned)
}

/// The start-up mode and the learned mode (or why it is unavailable). With no flag the mode is
/// `learned` when the model loads, else `geometric`; a fallback is said on stderr. The model
/// is loaded when the mode is learned or `switchable` (a console may switch to it later).
pub fn start_up(
    flag: Option<&str>,
    model: &Path,
    threaded: bool,
    switchable: bool,
) -> anyhow::Result<(PerceptionMode, Result<LearnedPerception, String>)> {
    let resolved = resolve_model(model);
    let model = resolved.as_path();
    let asked = flag
        .map(|s| {
            PerceptionMode::parse(s).ok_or_else(|| {
                anyhow::anyhow!("--perception {s:?}: expected learned, geometric or oracle")
            })
        })
        .transpose()?;
    let wanted = switchable || asked.is_none_or(|m| m == PerceptionMode::Learned);
    let learned = if wanted {
        load(model, LIVE_THREADS).map(|l| LearnedPerception::new(l, threaded))
    } else {
        Err(format!(
            "not loaded: this run started with --perception {}",
            flag.unwrap_or_default()
        ))
    };
    let mode = match (asked, &learned) {
        (Some(m), _) if m != PerceptionMode::Learned => m,
        (_, Ok(_)) => PerceptionMode::Learned,
        (_, Err(why)) => {
            eprintln!("warning: learned perception unavailable: {why}; using geometric");
            PerceptionMode::Geometric
        }
    };
    Ok((mode, learned))
}

/// One map from the network, in the ego frame of the frame it was made for.
#[derive(Debug, Clone)]
pub struct LearnedMap {
    /// The newest frame's stamp (sim time).
    pub stamp_ns: u64,
    /// The robot's pose at that frame: where the map lies in the world.
    pub world_from_ego: Pose2,
    /// The map on the pipeline's grid, or why there is none.
    pub map: Result<BevMap, String>,
    /// Wall time of the update (frame encoding + fusion).
    pub compute_ms: f64,
}

#[derive(Debug)]
struct Job {
    frame: RgbdFrame,
    pose: BodyPose,
}

#[derive(Debug, Default)]
struct Slot {
    pending: Option<Job>,
    reset: bool,
    closed: bool,
}

#[derive(Debug)]
enum Runner {
    /// Runs in the caller's thread (as-fast-as-possible runs: deterministic).
    Inline(Box<Learned>),
    /// Runs on its own thread; a frame that arrives while one is pending replaces it.
    Worker {
        slot: Arc<(Mutex<Slot>, Condvar)>,
        results: mpsc::Receiver<LearnedMap>,
        thread: Option<std::thread::JoinHandle<()>>,
    },
}

/// The learned mode as the pipeline drives it: submit frames, take the newest map.
#[derive(Debug)]
pub struct LearnedPerception {
    runner: Runner,
    /// The model's name: in the store, else its file's stem.
    name: String,
    describe: String,
    grid: BevGrid,
    latest: Option<LearnedMap>,
    fresh: bool,
    dropped: u64,
    submitted: u64,
}

/// One update: encode the frame, fuse, and bring the map onto `grid`.
fn update(learned: &mut Learned, job: &Job, grid: &BevGrid) -> LearnedMap {
    let started = Instant::now();
    let map = learned
        .update(&job.frame, &job.pose)
        .map_err(|e| e.to_string())
        .map(|m| on_grid(&m, grid));
    LearnedMap {
        stamp_ns: job.frame.stamp_ns,
        world_from_ego: job.pose.world_from_body,
        map,
        compute_ms: started.elapsed().as_secs_f64() * 1e3,
    }
}

/// The map itself when its grid is `grid`, else sampled at `grid`'s cell centres.
fn on_grid(m: &BevMap, grid: &BevGrid) -> BevMap {
    if m.grid() == grid {
        return m.clone();
    }
    let mut out = BevMap::filled(*grid, 0.0, 0.0);
    for iy in 0..grid.ny() {
        for ix in 0..grid.nx() {
            let [x, y] = grid.centre_m(ix, iy);
            let (mu, nu) = m.sample(x, y);
            out.set(ix, iy, mu, nu);
        }
    }
    out
}

impl LearnedPerception {
    /// Wraps a loaded model; `threaded` runs it on a worker thread.
    pub fn new(learned: Learned, threaded: bool) -> Self {
        let c = learned.config();
        let describe = format!(
            "learned: `{}` {}×{}, T = {} frames {:.1} s apart, weights: {}",
            c.name,
            c.image_width_px,
            c.image_height_px,
            c.frames,
            FRAME_SPACING_NS as f64 * 1e-9,
            learned.weights()
        );
        let name = c.name.clone();
        let grid = BevGrid::PAPER;
        let runner = if threaded {
            let slot = Arc::new((Mutex::new(Slot::default()), Condvar::new()));
            let (tx, results) = mpsc::channel();
            let worker_slot = Arc::clone(&slot);
            let thread = std::thread::Builder::new()
                .name("perception".into())
                .spawn(move || work(learned, &worker_slot, &tx, &grid))
                .ok();
            Runner::Worker {
                slot,
                results,
                thread,
            }
        } else {
            Runner::Inline(Box::new(learned))
        };
        Self {
            runner,
            name,
            describe,
            grid,
            latest: None,
            fresh: false,
            dropped: 0,
            submitted: 0,
        }
    }

    /// Hands a frame to the network with the pose it was taken at.
    pub fn submit(&mut self, frame: RgbdFrame, pose: BodyPose) {
        self.submitted += 1;
        let job = Job { frame, pose };
        match &mut self.runner {
            Runner::Inline(l) => {
                self.latest = Some(update(l, &job, &self.grid));
                self.fresh = true;
            }
            Runner::Worker { slot, .. } => {
                let (lock, ready) = &**slot;
                let mut s = lock
                    .lock()
                    .unwrap_or_else(std::sync::PoisonError::into_inner);
                if s.pending.replace(job).is_some() {
                    self.dropped += 1;
                }
                ready.notify_one();
            }
        }
    }

    /// Runs the network as the vision-only ablation (the WayFAST baseline): each map from the
    /// newest frame alone. Only an inline runner can switch; a worker keeps the full model.
    pub fn set_single_frame(&mut self, on: bool) {
        if let Runner::Inline(l) = &mut self.runner {
            l.set_single_frame(on);
            self.describe = format!("{} (single frame)", self.describe);
        }
    }

    /// The newest map, and whether it arrived since the last call.
    pub fn latest(&mut self) -> Option<(&LearnedMap, bool)> {
        if let Runner::Worker { results, .. } = &self.runner {
            for r in results.try_iter() {
                self.latest = Some(r);
                self.fresh = true;
            }
        }
        let fresh = std::mem::take(&mut self.fresh);
        self.latest.as_ref().map(|m| (m, fresh))
    }

    /// Forgets the cached frames and the last map (the mode was switched on again).
    pub fn reset(&mut self) {
        self.latest = None;
        self.fresh = false;
        match &mut self.runner {
            Runner::Inline(l) => l.reset(),
            Runner::Worker { slot, results, .. } => {
                let (lock, ready) = &**slot;
                let mut s = lock
                    .lock()
                    .unwrap_or_else(std::sync::PoisonError::into_inner);
                s.pending = None;
                s.reset = true;
                ready.notify_one();
                // A map that was on its way belongs to the old cache.
                for _ in results.try_iter() {}
                drop(s);
            }
        }
    }

    /// The model: its name, config, input size, frames and weights (what a recording names).
    pub fn model(&self) -> &str {
        &self.describe
    }

    /// The model's name (in the store, else its file's stem; the config's name until set).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Names the model (its name in the store); the description ends with it.
    pub fn set_name(&mut self, name: &str) {
        self.name = name.to_owned();
        self.describe = format!("{}, model {name}", self.describe);
    }

    /// One line for the diagnostics: the model and how the updates go.
    pub fn describe(&self) -> String {
        let timing = self
            .latest
            .as_ref()
            .map(|m| format!(", last update {:.1} ms", m.compute_ms))
            .unwrap_or_default();
        let mode = match self.runner {
            Runner::Inline(_) => "inline",
            Runner::Worker { .. } => "worker thread",
        };
        format!(
            "{}{timing} ({mode}; {} frames, {} replaced before they ran)",
            self.describe, self.submitted, self.dropped
        )
    }
}

fn work(
    mut learned: Learned,
    slot: &(Mutex<Slot>, Condvar),
    tx: &mpsc::Sender<LearnedMap>,
    grid: &BevGrid,
) {
    let (lock, ready) = slot;
    loop {
        let job = {
            let mut s = lock
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner);
            loop {
                if s.closed {
                    return;
                }
                if std::mem::take(&mut s.reset) {
                    learned.reset();
                }
                if let Some(job) = s.pending.take() {
                    break job;
                }
                s = ready
                    .wait(s)
                    .unwrap_or_else(std::sync::PoisonError::into_inner);
            }
        };
        let map = update(&mut learned, &job, grid);
        // A reset that came while this ran makes this map the old cache's: drop it. The lock
        // is held while sending, so a reset drains every map sent before it.
        let s = lock
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if !s.reset && tx.send(map).is_err() {
            return;
        }
    }
}

impl Drop for LearnedPerception {
    fn drop(&mut self) {
        if let Runner::Worker { slot, thread, .. } = &mut self.runner {
            let (lock, ready) = &**slot;
            lock.lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .closed = true;
            ready.notify_one();
            if let Some(t) = thread.take() {
                let _ = t.join();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::{Config, Pipeline};
    use crate::sinks::{Message, Note, Registry, Sink};
    use crate::sources::sim::{Camera, SimSource};
    use std::time::Duration;

    /// The committed tiny model (64 × 36, T = 3, a 20 × 20 map at 0.4 m).
    fn tiny() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/fixtures/tiny/tiny.onnx")
    }

    /// Keeps the `/bev/grid` stamps and the diagnostics' perception items of a run.
    #[derive(Default)]
    struct Capture {
        bev: Option<u32>,
        diagnostics: Option<u32>,
        seen: Arc<Mutex<(Vec<u64>, Vec<serde_json::Value>)>>,
    }

    impl Sink for Capture {
        fn name(&self) -> &str {
            "capture"
        }
        fn open(&mut self, registry: &Registry) -> anyhow::Result<()> {
            self.bev = registry.by_topic("/bev/grid").map(|c| c.id);
            self.diagnostics = registry.by_topic("/diagnostics").map(|c| c.id);
            Ok(())
        }
        fn push(&mut self, msg: &Message) {
            let mut seen = self.seen.lock().unwrap_or_else(|e| e.into_inner());
            if Some(msg.channel) == self.bev {
                seen.0.push(msg.log_time_ns);
            } else if Some(msg.channel) == self.diagnostics
                && let Ok(v) = serde_json::from_slice::<serde_json::Value>(&msg.data)
                && let Some(items) = v["items"].as_array()
            {
                seen.1
                    .extend(items.iter().filter(|i| i["name"] == "perception").cloned());
            }
        }
        fn note(&mut self, _: &Note) {}
        fn dropped(&self) -> u64 {
            0
        }
        fn close(&mut self) -> anyhow::Result<()> {
            Ok(())
        }
    }

    /// Runs the pipeline on the sim (camera on) for `secs` in a mode; returns what it captured.
    fn check(
        mode: PerceptionMode,
        learned: Result<LearnedPerception, String>,
        secs: u64,
    ) -> (Vec<u64>, Vec<serde_json::Value>) {
        let source = SimSource::new("open-field", "terrasentia", 1, Camera::InStep).unwrap();
        let cfg = Config {
            speed: 0.0,
            perception: mode,
            deadman: Duration::from_secs(30),
            seed: 1,
            duration_ns: Some(secs * 1_000_000_000),
        };
        let (mut p, registry, _handle) = Pipeline::new(Box::new(source), cfg).unwrap();
        p.set_learned(learned);
        let capture = Capture::default();
        let seen = Arc::clone(&capture.seen);
        p.add_sink(Box::new(capture));
        p.run(&registry).unwrap();
        let seen = seen.lock().unwrap_or_else(|e| e.into_inner());
        seen.clone()
    }

    #[test]
    fn the_pipeline_maps_in_learned_mode() {
        let learned = load(&tiny(), 1).map(|l| LearnedPerception::new(l, false));
        let (maps, items) = check(PerceptionMode::Learned, learned, 3);
        assert!(maps.len() >= 3, "{} learned maps in 3 s", maps.len());
        let last = items.last().unwrap();
        assert_eq!(last["level"], 0, "{last}");
        let msg = last["message"].as_str().unwrap_or_default();
        assert!(msg.starts_with("learned: `tiny`"), "{msg}");

        // Without a model the mode says why, and no map comes.
        let (maps, items) = check(PerceptionMode::Learned, Err("model file missing".into()), 2);
        assert!(maps.is_empty());
        let msg = items.last().unwrap()["message"].to_string();
        assert!(msg.contains("model file missing"), "{msg}");
    }

    #[test]
    fn the_worker_thread_maps_the_newest_frame() {
        let mut l = LearnedPerception::new(load(&tiny(), 1).unwrap(), true);
        let frame = |stamp_ns: u64| RgbdFrame {
            stamp_ns,
            rgb: vec![90; 128 * 72 * 3],
            depth: nav::perceive::DepthImage::new(128, 72, vec![2.0; 128 * 72]).unwrap(),
            intrinsics: nav::perceive::Intrinsics {
                fx: 64.0,
                fy: 64.0,
                cx: 63.5,
                cy: 35.5,
            },
            base_from_camera: nav::perceive::camera::forward_camera([0.1, 0.0, 0.5]),
        };
        for k in 1..=5 {
            l.submit(frame(k * 200_000_000), BodyPose::default());
        }
        let deadline = Instant::now() + Duration::from_secs(60);
        let stamp = loop {
            if let Some((m, _)) = l.latest()
                && m.stamp_ns == 1_000_000_000
            {
                let map = m.map.as_ref().unwrap();
                assert_eq!(map.grid(), &BevGrid::PAPER);
                break m.stamp_ns;
            }
            assert!(Instant::now() < deadline, "no map from the worker");
            std::thread::sleep(Duration::from_millis(5));
        };
        assert_eq!(stamp, 1_000_000_000);
        l.reset();
        assert!(l.latest().is_none());
        assert!(l.describe().contains("worker thread"), "{}", l.describe());
    }

    #[test]
    fn missing_and_mismatched_models_say_why() {
        let dir = tempfile::tempdir().unwrap();
        let e = load(&dir.path().join("lite.onnx"), 1).unwrap_err();
        assert!(
            e.contains("model file missing") && e.contains("lite.fusion.onnx"),
            "{e}"
        );
        // The image and fusion parts swapped: the contract check refuses them.
        let src = tiny();
        let [image, compress, fusion] = part_paths(&src);
        let model = dir.path().join("bad.onnx");
        let [bi, bc, bf] = part_paths(&model);
        for (from, to) in [
            (&src, &model),
            (&fusion, &bi),
            (&compress, &bc),
            (&image, &bf),
        ] {
            std::fs::copy(from, to).unwrap();
        }
        let e = load(&model, 1).unwrap_err();
        assert!(e.contains("models/CONTRACT.md"), "{e}");
    }
}
