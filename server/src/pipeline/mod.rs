//! The pipeline: one synchronous loop over a closed [`Event`] enum (sensor data, ticks,
//! requests) that steps the source on its own clock, runs estimate (RHE) → map (perception and
//! clearance) → control (MPPI) → mission, applies the command, and hands every encoded message
//! to the sinks.
//!
//! It runs on its own thread; the network reaches it only through the [`Handle`] of
//! [`crate::inbox`], so a slow client can never slow it. The parts, one file each:
//! - `safety`: the control lease, the deadman and the e-stop (every command path obeys them);
//! - `requests` and `services`: what clients ask; `params`: the tunable parameters;
//! - `perceive`: the map from the chosen perception mode; `control`: MPPI and the mission;
//! - `publish/`: one publisher per topic family (sensors, map, plan, state);
//! - `waypoints`: the waypoint formats of `/mission/set_waypoints`.

mod control;
pub mod estimator;
pub mod faults;
mod health;
mod params;
mod perceive;
mod publish;

pub use publish::raw_messages;
mod requests;
mod routing;
mod safety;
mod services;
pub mod stages;
pub mod waypoints;
mod world;

use std::sync::mpsc;
use std::time::{Duration, Instant};

use nav::control::{ControlOutput, Mppi, MppiConfig};
use nav::geo::{Datum, Enu, LatLonAlt};
use nav::map::{Clearance, PlacedMap};
use nav::mission::{Mission, MissionConfig, MissionStatus};
use nav::model::{Command, Pose2};
use nav::perceive::{Geometric, GeometricConfig};
use protocol::{ClientId, PerceptionMode, PlaybackCommand};

pub use params::Params;

use crate::inbox::{Handle, Request};
use crate::perception::LearnedPerception;
use crate::schemas::Channels;
use crate::sinks::{Message, Note, Registry, Sink};
use crate::sources::{Frame, Sensor, Source};
use safety::Safety;

/// How the pipeline runs.
#[derive(Debug, Clone)]
pub struct Config {
    /// Sim seconds per wall second; 0 runs as fast as possible.
    pub speed: f64,
    /// Map source at start.
    pub perception: PerceptionMode,
    /// Controller silence that stops a running mission.
    pub deadman: Duration,
    /// Seed (recorded in the session note).
    pub seed: u64,
    /// Stop after this much sim time (headless runs and tests); `None` runs until stopped.
    pub duration_ns: Option<u64>,
}

/// The closed set of things the loop reacts to.
#[derive(Debug)]
enum Event {
    Sensor(Sensor),
    Tick(Tick),
    Command(Request),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Tick {
    Estimate,
    Map,
    Control,
    Pose,
    State,
    Mission,
    Diagnostics,
    Route,
    World,
}

impl Tick {
    /// The stage's name in the timing table.
    fn stage_name(self) -> &'static str {
        match self {
            Tick::Estimate => "estimate (RHE)",
            Tick::Map => "map",
            Tick::Control => "control (map, MPPI)",
            Tick::Pose => "pose",
            Tick::State => "state",
            Tick::Mission => "mission",
            Tick::Diagnostics => "diagnostics",
            Tick::Route => "route (planner)",
            Tick::World => "world memory",
        }
    }
}

/// The loop's step on the source clock.
const STEP_NS: u64 = 10_000_000;
/// Tick periods on the source clock.
const TICKS: [(Tick, u64); 9] = [
    (Tick::Estimate, 100_000_000),
    (Tick::Map, 200_000_000),
    (Tick::Control, 50_000_000),
    (Tick::Pose, 50_000_000),
    (Tick::State, 100_000_000),
    (Tick::Mission, 500_000_000),
    (Tick::Diagnostics, 1_000_000_000),
    (Tick::Route, 1_000_000_000),
    (Tick::World, 5_000_000_000),
];

/// MPPI samples per call: fewer than nav's default so that 20 Hz control fits a 2-core
/// machine next to the sim (measured in the report).
const MPPI_SAMPLES: usize = 1024;

/// The sinks' stage, timed inside every tick that emits (so it starts with
/// [`stages::NESTED`]).
const SINKS_STAGE: &str = "of which: the sinks (viewers, recorder)";

/// The pipeline's whole state; see the module comment.
#[allow(missing_debug_implementations)] // It holds trait objects (source, sinks).
pub struct Pipeline {
    cfg: Config,
    source: Box<dyn Source>,
    sinks: Vec<Box<dyn Sink>>,
    ch: Channels,
    datum: Datum,
    rx: mpsc::Receiver<Request>,
    handle: Handle,
    params: Params,
    safety: Safety,
    /// The RHE and its latest estimate.
    est: estimator::Estimator,
    attitude: (f64, f64),
    truth_pose: Option<Pose2>,
    last_frame: Option<Box<Frame>>,
    geometric: Geometric,
    /// The learned mode, or why it is unavailable.
    learned: Result<LearnedPerception, String>,
    /// Why the latest map update failed, if it did.
    perception_error: Option<String>,
    /// The latest map before clearance (what MPPI takes), with its stamp.
    map: Option<(u64, PlacedMap)>,
    clearance: Clearance,
    map_count: u64,
    mppi: Mppi,
    plan: Option<ControlOutput>,
    control_ms: f64,
    command: Command,
    stop_reason: Option<String>,
    mission: Option<Mission>,
    mission_cfg: MissionConfig,
    /// Our own reason for the latest stop (deadman, e-stop, disconnect), shown with the state.
    pause_reason: Option<String>,
    track: Vec<[f64; 2]>,
    clients: std::collections::BTreeMap<ClientId, String>,
    collisions: u32,
    speed_mps: f64,
    next_tick: [u64; 9],
    /// The world memory and the route planner; `None` until the first estimate places it.
    world: Option<world::World>,
    /// Why the route planner could not run, when it could not (the straight line is driven).
    route_note: Option<String>,
    /// The robot's ν relative to the maps' (2.5 for the quadruped).
    nu_scale: f64,
    started: Instant,
    mission_dirty: bool,
    /// While a recording is replayed (`POST /api/replay`): where playbackControl goes, and
    /// since when the live source is frozen.
    replay: Option<(mpsc::Sender<PlaybackCommand>, Instant)>,
    /// The faults to inject (`--fault`).
    faults: faults::FaultPlan,
    /// Whether a paced or live run raises the control loop to real time (`wayfaster run`; see
    /// `priority`), and what it got.
    realtime: bool,
    control_priority: crate::priority::ControlPriority,
    /// MPPI's threads: 1 runs it on the control loop's thread alone (see
    /// `nav::control::Threads`), more spread it over a pool of that many.
    control_threads: usize,
    /// When each kind of the robot's data was last accepted.
    health: health::Health,
    /// The command's factor from the data's age (dead reckoning drives slower).
    health_scale: f64,
    /// Why the robot drives slower, when it does.
    degraded: Option<String>,
    /// The fingerprint of the last camera frame, and how many frames repeated it (a frozen
    /// camera).
    frame_digest: Option<u64>,
    frozen_frames: u64,
    /// Wall time per stage, the map's age at each control tick, and the steps that started
    /// more than one control period (wall) after they were due: a paced pipeline that misses
    /// ticks.
    stages: stages::Stages,
}

/// The controller's configuration with the robot profile's limits and footprint, so the
/// rollouts turn and accelerate as the robot can (a recording of an unknown robot gets the
/// wheeled profile's).
fn controller_limits(profile: &::sim::RobotProfile) -> MppiConfig {
    let d = MppiConfig::default();
    MppiConfig {
        // The rollout's heading step is accurate up to 0.5 rad (MppiConfig's own rule).
        max_omega_radps: profile.max_yaw_rate_radps.min(0.5 / d.dt_s),
        max_accel_mps2: profile.max_accel_mps2,
        max_angular_accel_radps2: profile.max_yaw_accel_radps2,
        footprint_radius_m: profile.footprint_radius_m,
        ..d
    }
}

impl Pipeline {
    /// Builds a pipeline over a source; returns it with the channel registry (for the sinks)
    /// and the handle (for the network).
    pub fn new(source: Box<dyn Source>, cfg: Config) -> anyhow::Result<(Self, Registry, Handle)> {
        let mut registry = Registry::default();
        let ch = Channels::register(&mut registry);
        let (handle, rx) = Handle::new();
        let datum = source.datum();
        let profile = source.profile();
        let mission_cfg = MissionConfig {
            goal_radius_m: profile.goal_radius_m,
            ..MissionConfig::WHEELED
        };
        let params = Params::initial(cfg.perception);
        let mppi_cfg = MppiConfig {
            samples: MPPI_SAMPLES,
            seed: cfg.seed,
            params: params.mppi,
            ..controller_limits(&profile)
        };
        let p = Self {
            est: estimator::Estimator::new(datum)?,
            mppi: Mppi::new(mppi_cfg)?,
            geometric: Geometric::new(GeometricConfig::PAPER)?,
            learned: Err("no model was loaded into this pipeline".into()),
            perception_error: None,
            source,
            sinks: Vec::new(),
            ch,
            datum,
            rx,
            handle: handle.clone(),
            params,
            safety: Safety::new(cfg.deadman, cfg.speed, handle.takeover_code()),
            attitude: (0.0, 0.0),
            truth_pose: None,
            last_frame: None,
            map: None,
            clearance: Clearance::default(),
            map_count: 0,
            plan: None,
            control_ms: 0.0,
            command: Command::STOP,
            stop_reason: None,
            mission: None,
            mission_cfg,
            pause_reason: None,
            track: Vec::new(),
            clients: std::collections::BTreeMap::new(),
            collisions: 0,
            speed_mps: 0.0,
            next_tick: [0; 9],
            world: None,
            route_note: None,
            nu_scale: profile.nu_scale,
            started: Instant::now(),
            mission_dirty: true,
            replay: None,
            faults: faults::FaultPlan::default(),
            realtime: false,
            control_priority: crate::priority::ControlPriority::Normal("not asked".into()),
            control_threads: 1,
            health: health::Health::default(),
            health_scale: 1.0,
            degraded: None,
            frame_digest: None,
            frozen_frames: 0,
            stages: stages::Stages::default(),
            cfg,
        };
        Ok((p, registry, handle))
    }

    /// Adds a sink (before [`Pipeline::run`]).
    pub fn add_sink(&mut self, sink: Box<dyn Sink>) {
        self.sinks.push(sink);
    }

    /// Sets the learned mode (before [`Pipeline::run`]), or why it is unavailable.
    pub fn set_learned(&mut self, learned: Result<LearnedPerception, String>) {
        self.learned = learned;
    }

    /// Sets the faults to inject (before [`Pipeline::run`]); their times count from the run's
    /// start.
    pub fn set_faults(&mut self, plan: faults::FaultPlan) {
        self.faults = plan;
    }

    /// Asks a paced or live run to raise the control loop (this thread and MPPI's workers) to
    /// real time where the process may (before [`Pipeline::run`]; a headless run never is).
    pub fn set_realtime(&mut self, realtime: bool) {
        self.realtime = realtime;
    }

    /// Sets MPPI's threads (before [`Pipeline::run`]): 1, the default, keeps the optimisation
    /// on the control loop's thread, which then never waits for another thread to be woken;
    /// more spread it over rayon's global pool of that many, its workers at the control
    /// loop's priority (the pool a run builds first is kept for the process).
    pub fn set_control_threads(&mut self, threads: usize) {
        self.control_threads = threads.max(1);
    }

    /// Sets how long a mission may make no progress before its waypoint fails (missions set
    /// from now on).
    pub fn set_stall_timeout_s(&mut self, stall_timeout_s: f64) {
        self.mission_cfg.stall_timeout_s = stall_timeout_s;
    }

    /// Sets the mission to the scenario's own waypoints (headless runs).
    pub fn use_default_waypoints(&mut self) -> Result<usize, String> {
        let wps = self.source.default_waypoints();
        self.set_waypoints_lla(&wps)
    }

    /// Starts the mission without a controlling client (headless runs: no deadman).
    pub fn start_headless(&mut self) -> Result<(), String> {
        let m = self.mission.as_mut().ok_or("no waypoints")?;
        m.start().map_err(|e| e.to_string())?;
        self.safety.headless(Instant::now(), self.source.now_ns());
        Ok(())
    }

    /// Runs until stopped (or the configured duration); closes the sinks; returns the run's
    /// timing per stage.
    pub fn run(mut self, registry: &Registry) -> anyhow::Result<stages::StageFigures> {
        // MPPI's workers, where it has any, carry their name and run at the control loop's
        // priority (see `priority`); a pool another run built first is kept, and so are its
        // threads' priorities.
        let raise = self.realtime && self.cfg.speed > 0.0;
        if raise {
            self.control_priority = crate::priority::raise_control_thread();
        }
        if self.control_threads > 1 {
            let workers_raise = matches!(
                self.control_priority,
                crate::priority::ControlPriority::RealTime(_)
            );
            let _ = rayon::ThreadPoolBuilder::new()
                .num_threads(self.control_threads)
                .thread_name(|i| format!("mppi {i}"))
                .start_handler(move |_| {
                    if workers_raise {
                        let _ = crate::priority::raise_control_thread();
                    }
                })
                .build_global();
            self.mppi.set_threads(nav::control::Threads::Pool);
        } else {
            self.mppi.set_threads(nav::control::Threads::Caller);
        }
        for s in &mut self.sinks {
            s.open(registry)?;
        }
        let note = Note::Session {
            mode: "live".into(),
            scenario: self.source.scenario().to_owned(),
            robot: self.source.robot().to_owned(),
            seed: self.cfg.seed,
            perception: self.params.perception.as_str().into(),
            model: match &self.learned {
                Ok(l) => l.model().to_owned(),
                Err(why) => format!("none ({why})"),
            },
        };
        self.note(&note);
        self.stages.clock_this_thread();
        self.started = Instant::now();
        self.handle.set_epoch(std::time::SystemTime::now());
        self.faults.start_at(self.source.now_ns());
        let mut events = Vec::new();
        while !self.handle.stopping() {
            if self.replay.is_some() {
                // Replaying: the live source stands still and only requests are answered.
                if let Ok(r) = self.rx.recv_timeout(Duration::from_millis(50)) {
                    self.handle_event(Event::Command(r));
                }
                continue;
            }
            let now_ns = self.source.now_ns();
            if self.cfg.duration_ns.is_some_and(|d| now_ns >= d) {
                break;
            }
            // Data stamped t leaves no earlier than wall time t (at the configured speed).
            self.pace(now_ns + STEP_NS);
            // Requests first, then the source's step, then the ticks that fall due.
            events.extend(self.rx.try_iter().map(Event::Command));
            let cmd = self.applied_command();
            let step_started = Instant::now();
            let data = self.source.step(cmd, STEP_NS);
            let with_frame = data.iter().any(|d| matches!(d, Sensor::Camera(_)));
            self.stages.record(
                if with_frame {
                    "source step with a camera frame"
                } else {
                    "source step"
                },
                step_started.elapsed(),
            );
            let now_ns = self.source.now_ns();
            // Injected faults act where the source's data enters the pipeline.
            let data = self.faults.apply(now_ns, data);
            events.extend(data.into_iter().map(Event::Sensor));
            for (i, (tick, period)) in TICKS.iter().enumerate() {
                if now_ns >= self.next_tick[i] {
                    self.next_tick[i] = now_ns + period;
                    events.push(Event::Tick(*tick));
                }
            }
            for ev in events.drain(..) {
                self.handle_event(ev);
            }
            self.poll_replan();
            self.check_deadman();
            self.check_source_ready();
        }
        for s in &mut self.sinks {
            s.close()?;
        }
        Ok(self.stage_figures())
    }

    /// Pauses a running mission when the source says a required sensor is missing (a live
    /// robot's GNSS, heading or camera went silent or bad), saying which.
    fn check_source_ready(&mut self) {
        if self.status() != MissionStatus::Running {
            return;
        }
        if let Err(why) = self.source.ready() {
            self.pause(&format!("robot stopped, mission paused: {why}"));
        }
    }

    /// The live robot's link figures (`/robot/link`), when the source has a link.
    fn publish_robot_link(&mut self, now: u64) {
        if let Some(link) = self.source.link(now) {
            let data = crate::schemas::encode_json(&link);
            self.emit(self.ch.robot_link, now, data);
        }
    }

    fn status(&self) -> MissionStatus {
        self.mission
            .as_ref()
            .map_or(MissionStatus::Idle, |m| m.state().status)
    }

    fn pace(&mut self, sim_ns: u64) {
        if self.source.live() {
            // A live source's time is the wall clock: one step's worth of it passes.
            std::thread::sleep(Duration::from_nanos(STEP_NS));
            return;
        }
        if self.cfg.speed <= 0.0 {
            return;
        }
        let due = Duration::from_secs_f64(sim_ns as f64 * 1e-9 / self.cfg.speed);
        let elapsed = self.started.elapsed();
        let late_after = self.control_period_wall();
        let start = if due > elapsed {
            std::thread::sleep(due - elapsed);
            // A step that waited is as late as its wake-up.
            let woke_late = self.started.elapsed().saturating_sub(due);
            self.stages.step_start(woke_late, true)
        } else {
            self.stages.step_start(elapsed - due, false)
        };
        self.stages.step_began(start, late_after);
    }

    /// One control period on the wall clock at the configured speed (a paced run).
    fn control_period_wall(&self) -> Duration {
        let period_ns = TICKS
            .iter()
            .find(|(t, _)| *t == Tick::Control)
            .map_or(50_000_000, |(_, p)| *p);
        Duration::from_secs_f64(period_ns as f64 * 1e-9 / self.cfg.speed.max(1e-9))
    }

    fn handle_event(&mut self, ev: Event) {
        let started = Instant::now();
        let stage = match ev {
            Event::Sensor(s) => {
                let stage = if matches!(s, Sensor::Camera(_)) {
                    "camera frame in"
                } else {
                    "other sensors in"
                };
                self.on_sensor(s);
                stage
            }
            Event::Tick(t) => {
                self.on_tick(t);
                t.stage_name()
            }
            Event::Command(r) => {
                let reply = self.on_request(r.client, r.op);
                if let Some(tx) = r.reply {
                    let _ = tx.send(reply);
                }
                "requests"
            }
        };
        self.stages.record(stage, started.elapsed());
    }

    /// The timing of each stage so far (`wayfaster bench pipeline`).
    pub fn stage_figures(&self) -> stages::StageFigures {
        self.stages.figures()
    }

    fn on_tick(&mut self, tick: Tick) {
        let now = self.source.now_ns();
        match tick {
            Tick::Estimate => self.tick_estimate(now),
            Tick::Map => self.tick_map(now),
            Tick::Control => {
                // A learned map is taken as soon as the network delivers it.
                if self.params.perception == PerceptionMode::Learned {
                    self.tick_map(now);
                }
                self.tick_control(now);
            }
            Tick::Pose => self.tick_pose(now),
            Tick::State => self.tick_state(now),
            Tick::Mission => self.publish_mission(now),
            Tick::Diagnostics => {
                self.tick_diagnostics(now);
                self.publish_robot_link(now);
            }
            Tick::Route => self.tick_route(now),
            Tick::World => self.tick_world(now),
        }
    }

    fn emit(&mut self, channel: u32, t_ns: u64, data: bytes::Bytes) {
        self.emit_msg(&Message {
            channel,
            log_time_ns: t_ns,
            data,
            variants: None,
        });
    }

    /// Emits a grid with its light forms, which a client's `map_detail` may ask for; `low_factor`
    /// is the cell factor of the `low` form.
    fn emit_grid(&mut self, channel: u32, t_ns: u64, data: bytes::Bytes, low_factor: u32) {
        let variants = crate::schemas::compact::GridVariants::new(data.clone(), low_factor);
        self.emit_msg(&Message {
            channel,
            log_time_ns: t_ns,
            data,
            variants: Some(std::sync::Arc::new(variants)),
        });
    }

    fn emit_msg(&mut self, msg: &Message) {
        let started = Instant::now();
        for s in &mut self.sinks {
            s.push(msg);
        }
        self.stages.record(SINKS_STAGE, started.elapsed());
    }

    fn note(&mut self, note: &Note) {
        for s in &mut self.sinks {
            s.note(note);
        }
    }

    /// The pose to act on: the RHE's when it has one, else none.
    fn pose(&self) -> Option<Pose2> {
        self.est.pose()
    }

    fn lla(&self, x_m: f64, y_m: f64) -> Option<LatLonAlt> {
        self.datum
            .to_geodetic(Enu {
                east_m: x_m,
                north_m: y_m,
                up_m: 0.0,
            })
            .ok()
    }
}
