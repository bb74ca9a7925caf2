//! The pipeline: one synchronous loop over a closed [`Event`] enum (sensor data, ticks,
//! commands) that steps the source on its own clock, runs estimate (RHE) → map (perception and
//! clearance) → control (MPPI) → mission, applies the command, and hands every encoded message
//! to the sinks.
//!
//! It runs on its own thread; the network reaches it only through [`Handle`] (commands in,
//! replies out), so a slow client can never slow it. The control lease, the deadman and the
//! e-stop live here, in one place, so that every command path obeys them.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use bytes::Bytes;
use nav::control::{ControlInput, ControlOutput, Mppi, MppiConfig, MppiParams};
use nav::estimate::{Rhe, RheConfig, RheEstimate};
use nav::geo::{Datum, Enu, LatLonAlt};
use nav::map::{BevGrid, BevMap, Clearance, PlacedMap};
use nav::mission::{Mission, MissionConfig, MissionStatus};
use nav::model::{Command, Pose2};
use nav::perceive::learned::RgbdFrame;
use nav::perceive::{BodyPose, DepthImage, Geometric, GeometricConfig, Intrinsics, Rigid3};
use serde_json::{Value, json};

use crate::perception::LearnedPerception;
use crate::schemas::{self, Channels, fg, images};
use crate::sinks::{Message, Note, Registry, Sink};
use crate::sources::{Frame, Sensor, Source};

/// Where the map comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PerceptionMode {
    /// Occupancy from depth (the paper's LiDAR-style baseline): occupied cells μ = ν = 0.
    Geometric,
    /// The sim's ground-truth μ/ν map.
    Oracle,
    /// The learned network (needs the ONNX model).
    Learned,
}

impl PerceptionMode {
    /// The wire name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Geometric => "geometric",
            Self::Oracle => "oracle",
            Self::Learned => "learned",
        }
    }

    /// Parses a wire name.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "geometric" => Some(Self::Geometric),
            "oracle" => Some(Self::Oracle),
            "learned" => Some(Self::Learned),
            _ => None,
        }
    }
}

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

/// A connected client, as the pipeline knows it.
pub type ClientId = u64;

/// What a client asks of the pipeline.
#[derive(Debug)]
pub enum Op {
    /// A client connected under this display name.
    Connected(String),
    /// The client's connection closed.
    Disconnected,
    /// The client sent something (any frame counts for the deadman).
    Activity,
    /// Current values of these parameters (all when empty).
    GetParameters(Vec<String>),
    /// New parameter values, all or none.
    SetParameters(Vec<(String, Value)>),
    /// A service call by service name, with its JSON request.
    Service(String, Value),
    /// Freeze the live source and pass playbackControl to this player (`POST /api/replay`);
    /// refused while a mission runs. Sent again, it replaces the player.
    Replay(mpsc::Sender<crate::sources::replay::PlaybackCommand>),
    /// Back to the live source (`POST /api/live`).
    Live,
}

/// The pipeline's answer.
#[derive(Debug, Clone)]
pub enum Reply {
    /// Parameter values.
    Parameters(Vec<(String, Value)>),
    /// A service response (JSON) or a failure message.
    Service(Result<Value, String>),
    /// The request was refused; nothing changed.
    Error(String),
    /// Nothing to say.
    Done,
}

/// One request with where to answer.
#[derive(Debug)]
pub struct Request {
    /// Who asks.
    pub client: ClientId,
    /// What.
    pub op: Op,
    /// Where the answer goes (none for fire-and-forget ops).
    pub reply: Option<tokio::sync::oneshot::Sender<Reply>>,
}

/// The network's side of the pipeline: send requests, stop it.
#[derive(Debug, Clone)]
pub struct Handle {
    tx: mpsc::Sender<Request>,
    stop: Arc<AtomicBool>,
    epoch: Arc<std::sync::OnceLock<std::time::SystemTime>>,
    lease: Arc<std::sync::Mutex<Option<Lease>>>,
}

/// Who holds the control lease, as the HTTP side sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Lease {
    /// The controller's display name.
    pub name: String,
    /// The secret `/control/acquire` gave that client (`lease_token`).
    pub token: String,
}

impl Handle {
    /// Sends a request that needs no answer.
    pub fn tell(&self, client: ClientId, op: Op) {
        let _ = self.tx.send(Request {
            client,
            op,
            reply: None,
        });
    }

    /// Sends a request and waits (asynchronously) for the answer.
    pub async fn ask(&self, client: ClientId, op: Op) -> Reply {
        let (tx, rx) = tokio::sync::oneshot::channel();
        if self
            .tx
            .send(Request {
                client,
                op,
                reply: Some(tx),
            })
            .is_err()
        {
            return Reply::Error("the pipeline has stopped".into());
        }
        rx.await
            .unwrap_or_else(|_| Reply::Error("the pipeline has stopped".into()))
    }

    /// Asks the loop to stop at its next iteration.
    pub fn stop(&self) {
        self.stop.store(true, Ordering::SeqCst);
    }

    /// The wall-clock time of sim time 0, once the loop runs (at `speed` 1, data stamped `t`
    /// exists from `epoch + t` on).
    pub fn epoch(&self) -> Option<std::time::SystemTime> {
        self.epoch.get().copied()
    }

    /// Whether a stop was asked for.
    pub fn stopping(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }

    /// Whether `token` is the lease token of the client that holds control now; the error
    /// says why not.
    pub fn check_lease(&self, token: Option<&str>) -> Result<(), String> {
        let lease = self.lease.lock().map(|l| l.clone()).unwrap_or(None);
        match (lease, token) {
            (None, _) => Err("not the controller: nobody holds control".into()),
            (Some(l), None) => Err(format!(
                "not the controller: {} holds control; send its lease_token (from \
                 /control/acquire) as X-Lease-Token or ?lease=",
                l.name
            )),
            (Some(l), Some(t)) if constant_time_eq(&l.token, t) => Ok(()),
            (Some(l), Some(_)) => Err(format!(
                "not the controller: {} holds control and the lease token is not theirs",
                l.name
            )),
        }
    }

    /// A handle with no pipeline behind it: the caller answers its requests (replay does).
    pub fn detached() -> (Self, mpsc::Receiver<Request>) {
        let (tx, rx) = mpsc::channel();
        (Self::over(tx), rx)
    }

    fn over(tx: mpsc::Sender<Request>) -> Self {
        Self {
            tx,
            stop: Arc::new(AtomicBool::new(false)),
            epoch: Arc::new(std::sync::OnceLock::new()),
            lease: Arc::new(std::sync::Mutex::new(None)),
        }
    }
}

/// Compares two secrets without an early exit.
pub fn constant_time_eq(a: &str, b: &str) -> bool {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    a.len() == b.len() && a.iter().zip(b).fold(0_u8, |acc, (x, y)| acc | (x ^ y)) == 0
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
}

/// Tick periods on the sim clock.
const STEP_NS: u64 = 10_000_000;
const TICKS: [(Tick, u64); 7] = [
    (Tick::Estimate, 100_000_000),
    (Tick::Map, 200_000_000),
    (Tick::Control, 50_000_000),
    (Tick::Pose, 50_000_000),
    (Tick::State, 100_000_000),
    (Tick::Mission, 500_000_000),
    (Tick::Diagnostics, 1_000_000_000),
];

/// MPPI samples per call: fewer than nav's default so that 20 Hz control fits a 2-core
/// machine next to the sim (measured in the report).
const MPPI_SAMPLES: usize = 1024;

/// The tunable parameters (docs/protocol.md § Parameters).
#[derive(Debug, Clone)]
pub struct Params {
    /// Controller parameters, the clearance kernel among them.
    pub mppi: MppiParams,
    /// JPEG quality ceiling (default for clients that set none).
    pub camera_quality: u8,
    /// Map source.
    pub perception: PerceptionMode,
    /// Which channel `/bev/image` shows.
    pub bev_channel: String,
}

impl Params {
    fn get(&self, name: &str) -> Option<Value> {
        let w = &self.mppi;
        Some(match name {
            "clearance_k" => json!(w.clearance_k),
            "w_mu" => json!(w.w_mu),
            "w_nu" => json!(w.w_nu),
            "q_pos" => json!(w.q_pos),
            "q_yaw" => json!(w.q_yaw),
            "r_v" => json!(w.r_v),
            "r_omega" => json!(w.r_omega),
            "qn_pos" => json!(w.qn_pos),
            "lambda" => json!(w.lambda),
            "max_speed_mps" => json!(w.max_speed_mps),
            "camera_quality" => json!(self.camera_quality),
            "perception_mode" => json!(self.perception.as_str()),
            "bev_channel" => json!(self.bev_channel),
            _ => return None,
        })
    }

    /// Every parameter name, in docs/protocol.md order.
    pub const NAMES: [&'static str; 13] = [
        "clearance_k",
        "w_mu",
        "w_nu",
        "q_pos",
        "q_yaw",
        "r_v",
        "r_omega",
        "qn_pos",
        "lambda",
        "max_speed_mps",
        "camera_quality",
        "perception_mode",
        "bev_channel",
    ];

    /// Validates and sets one parameter; on error nothing changes. `learned` says why the
    /// learned mode is unavailable, if it is.
    pub fn set(&mut self, name: &str, v: &Value, learned: Result<(), &str>) -> Result<(), String> {
        let num = || {
            v.as_f64()
                .filter(|x| x.is_finite())
                .ok_or_else(|| format!("parameter {name}: expected a finite number, got {v}"))
        };
        let mut w = self.mppi;
        match name {
            "clearance_k" => {
                let k = v.as_u64().ok_or_else(|| {
                    format!("parameter clearance_k: expected an integer, got {v}")
                })?;
                if k % 2 == 0 || !(1..=9).contains(&k) {
                    return Err(format!(
                        "parameter clearance_k: must be odd and in 1–9, got {k}"
                    ));
                }
                Clearance::validate(k as usize, &BevGrid::PAPER).map_err(|e| e.to_string())?;
                w.clearance_k = k as usize;
            }
            "w_mu" => w.w_mu = num()?,
            "w_nu" => w.w_nu = num()?,
            "q_pos" => w.q_pos = num()?,
            "q_yaw" => w.q_yaw = num()?,
            "r_v" => w.r_v = num()?,
            "r_omega" => w.r_omega = num()?,
            "qn_pos" => w.qn_pos = num()?,
            "lambda" => w.lambda = num()?,
            "max_speed_mps" => w.max_speed_mps = num()?,
            "camera_quality" => {
                let q = v
                    .as_u64()
                    .filter(|q| (10..=95).contains(q))
                    .ok_or_else(|| {
                        format!("parameter camera_quality: expected an integer in 10–95, got {v}")
                    })?;
                self.camera_quality = q as u8;
                return Ok(());
            }
            "perception_mode" => {
                let m = v.as_str().and_then(PerceptionMode::parse).ok_or_else(|| {
                    format!(
                        "parameter perception_mode: expected geometric, oracle or learned, got {v}"
                    )
                })?;
                if m == PerceptionMode::Learned
                    && let Err(why) = learned
                {
                    return Err(format!(
                        "parameter perception_mode: learned perception is unavailable: {why}; \
                         keeping the current mode"
                    ));
                }
                self.perception = m;
                return Ok(());
            }
            "bev_channel" => {
                let c = v
                    .as_str()
                    .filter(|c| *c == "mu" || *c == "nu")
                    .ok_or_else(|| {
                        format!("parameter bev_channel: expected \"mu\" or \"nu\", got {v}")
                    })?;
                self.bev_channel = c.to_owned();
                return Ok(());
            }
            other => return Err(format!("unknown parameter {other:?}")),
        }
        w.validate(MppiConfig::default().speed_ceiling_mps)
            .map_err(|e| format!("parameter {name}: {e}"))?;
        self.mppi = w;
        Ok(())
    }
}

fn status_str(s: MissionStatus) -> &'static str {
    match s {
        MissionStatus::Idle => "idle",
        MissionStatus::Running => "running",
        MissionStatus::Paused => "paused",
        MissionStatus::Reached => "reached",
        MissionStatus::Failed => "failed",
        MissionStatus::Aborted => "aborted",
    }
}

#[derive(Debug)]
struct Controller {
    id: ClientId,
    name: String,
    last_seen: Instant,
    /// Source time of the last frame heard from it.
    last_seen_ns: u64,
    /// The secret that lets its HTTP requests act with the lease (deleting recordings).
    lease_token: String,
}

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
    rhe: Rhe,
    estimate: Result<RheEstimate, String>,
    solve_ms: f64,
    attitude: (f64, f64),
    truth_pose: Option<Pose2>,
    last_frame: Option<Box<Frame>>,
    geometric: Geometric,
    /// The learned mode, or why it is unavailable.
    learned: Result<LearnedPerception, String>,
    /// Why the latest map update failed, if it did.
    perception_error: Option<String>,
    /// The latest map before clearance (what MPPI takes) and after (what is shown).
    map: Option<(u64, PlacedMap)>,
    clearance: Clearance,
    map_count: u64,
    mppi: Mppi,
    plan: Option<ControlOutput>,
    control_ms: f64,
    command: Command,
    last_pushed_command: Option<(u64, Command)>,
    stop_reason: Option<String>,
    mission: Option<Mission>,
    mission_cfg: MissionConfig,
    /// Our own reason for the latest stop (deadman, e-stop, disconnect), shown with the state.
    pause_reason: Option<String>,
    track: Vec<[f64; 2]>,
    controller: Option<Controller>,
    clients: BTreeMap<ClientId, String>,
    estop: bool,
    collisions: u32,
    speed_mps: f64,
    next_tick: [u64; 7],
    started: Instant,
    mission_dirty: bool,
    /// While a recording is replayed (`POST /api/replay`): where playbackControl goes, and
    /// since when the live source is frozen.
    replay: Option<(
        mpsc::Sender<crate::sources::replay::PlaybackCommand>,
        Instant,
    )>,
}

impl Pipeline {
    /// Builds a pipeline over a source; returns it with the channel registry (for the sinks)
    /// and the handle (for the network).
    pub fn new(source: Box<dyn Source>, cfg: Config) -> anyhow::Result<(Self, Registry, Handle)> {
        let mut registry = Registry::default();
        let ch = Channels::register(&mut registry);
        let (tx, rx) = mpsc::channel();
        let handle = Handle::over(tx);
        let datum = source.datum();
        let mission_cfg = if source.robot() == "go1" {
            MissionConfig::QUADRUPED
        } else {
            MissionConfig::WHEELED
        };
        let mppi_cfg = MppiConfig {
            samples: MPPI_SAMPLES,
            seed: cfg.seed,
            params: MppiParams {
                max_speed_mps: 0.7,
                ..MppiParams::default()
            },
            ..MppiConfig::default()
        };
        let params = Params {
            mppi: mppi_cfg.params,
            camera_quality: 70,
            perception: cfg.perception,
            bev_channel: "mu".into(),
        };
        let p = Self {
            rhe: Rhe::new(RheConfig::default(), datum)?,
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
            estimate: Err("starting".into()),
            solve_ms: 0.0,
            attitude: (0.0, 0.0),
            truth_pose: None,
            last_frame: None,
            map: None,
            clearance: Clearance::default(),
            map_count: 0,
            plan: None,
            control_ms: 0.0,
            command: Command::STOP,
            last_pushed_command: None,
            stop_reason: None,
            mission: None,
            mission_cfg,
            pause_reason: None,
            track: Vec::new(),
            controller: None,
            clients: BTreeMap::new(),
            estop: false,
            collisions: 0,
            speed_mps: 0.0,
            next_tick: [0; 7],
            started: Instant::now(),
            mission_dirty: true,
            replay: None,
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
        self.cfg.deadman = Duration::MAX;
        self.controller = Some(Controller {
            id: 0,
            name: "headless".into(),
            last_seen: Instant::now(),
            last_seen_ns: self.source.now_ns(),
            lease_token: String::new(),
        });
        Ok(())
    }

    /// Runs until stopped (or the configured duration); closes the sinks.
    pub fn run(mut self, registry: &Registry) -> anyhow::Result<()> {
        for s in &mut self.sinks {
            s.open(registry)?;
        }
        let note = Note::Session {
            mode: "live".into(),
            scenario: self.source.scenario().to_owned(),
            robot: self.source.robot().to_owned(),
            seed: self.cfg.seed,
            perception: self.params.perception.as_str().into(),
        };
        self.note(&note);
        self.started = Instant::now();
        let _ = self.handle.epoch.set(std::time::SystemTime::now());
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
            // Commands first, then the sim step, then the ticks that fall due.
            events.extend(self.rx.try_iter().map(Event::Command));
            let cmd = self.applied_command();
            events.extend(
                self.source
                    .step(cmd, STEP_NS)
                    .into_iter()
                    .map(Event::Sensor),
            );
            let now_ns = self.source.now_ns();
            for (i, (tick, period)) in TICKS.iter().enumerate() {
                if now_ns >= self.next_tick[i] {
                    self.next_tick[i] = now_ns + period;
                    events.push(Event::Tick(*tick));
                }
            }
            for ev in events.drain(..) {
                self.handle_event(ev);
            }
            self.check_deadman();
        }
        for s in &mut self.sinks {
            s.close()?;
        }
        Ok(())
    }

    fn status(&self) -> MissionStatus {
        self.mission
            .as_ref()
            .map_or(MissionStatus::Idle, |m| m.state().status)
    }

    fn pace(&self, sim_ns: u64) {
        if self.cfg.speed <= 0.0 {
            return;
        }
        let due = Duration::from_secs_f64(sim_ns as f64 * 1e-9 / self.cfg.speed);
        let elapsed = self.started.elapsed();
        if due > elapsed {
            std::thread::sleep(due - elapsed);
        }
    }

    fn applied_command(&self) -> Command {
        if self.estop || self.status() != MissionStatus::Running {
            return Command::STOP;
        }
        // A controller link that has been quiet for over half the deadman slows the robot
        // down, linearly to a stop at the deadman: the robot brakes within its acceleration
        // limit meanwhile, so it is (nearly) still when the deadman fires instead of starting
        // to brake only then.
        let scale = self.controller_silence().map_or(1.0, |s| {
            let d = self.cfg.deadman.as_secs_f64();
            (2.0 * (1.0 - s.as_secs_f64() / d)).clamp(0.0, 1.0)
        });
        Command {
            v_mps: self.command.v_mps * scale,
            omega_radps: self.command.omega_radps * scale,
        }
    }

    fn handle_event(&mut self, ev: Event) {
        match ev {
            Event::Sensor(s) => self.on_sensor(s),
            Event::Tick(t) => self.on_tick(t),
            Event::Command(r) => {
                let reply = self.on_request(r.client, r.op);
                if let Some(tx) = r.reply {
                    let _ = tx.send(reply);
                }
            }
        }
    }

    fn emit(&mut self, channel: u32, t_ns: u64, data: Bytes) {
        self.emit_msg(&Message {
            channel,
            log_time_ns: t_ns,
            data,
            variants: None,
        });
    }

    fn emit_msg(&mut self, msg: &Message) {
        for s in &mut self.sinks {
            s.push(msg);
        }
    }

    fn note(&mut self, note: &Note) {
        for s in &mut self.sinks {
            s.note(note);
        }
    }

    fn on_sensor(&mut self, s: Sensor) {
        match s {
            Sensor::Gnss {
                t_ns,
                fix,
                covariance_m2,
            } => {
                let accuracy_m = covariance_m2[0].max(covariance_m2[4]).max(1e-6).sqrt();
                let cov = [
                    [covariance_m2[0], covariance_m2[1]],
                    [covariance_m2[3], covariance_m2[4]],
                ];
                if let Err(e) =
                    self.rhe
                        .push_gnss(t_ns, fix.lat_deg, fix.lon_deg, accuracy_m, Some(cov))
                {
                    self.stop_reason = Some(format!("GNSS fix refused: {e}"));
                }
                let msg = fg::LocationFix {
                    timestamp: Some(schemas::stamp(t_ns)),
                    frame_id: "gnss".into(),
                    latitude: fix.lat_deg,
                    longitude: fix.lon_deg,
                    altitude: fix.alt_m,
                    position_covariance: covariance_m2.to_vec(),
                    position_covariance_type:
                        fg::location_fix::PositionCovarianceType::DiagonalKnown as i32,
                    ..Default::default()
                };
                self.emit(self.ch.gnss_fix, t_ns, schemas::encode_proto(&msg));
                let raw = json!({"t_ns": t_ns, "lat_deg": fix.lat_deg, "lon_deg": fix.lon_deg,
                    "alt_m": fix.alt_m, "covariance_enu_m2": covariance_m2});
                self.emit(self.ch.raw_gnss, t_ns, schemas::encode_json(&raw));
            }
            Sensor::Imu {
                t_ns,
                roll_rad,
                pitch_rad,
                yaw_rad,
            } => {
                self.attitude = (roll_rad, pitch_rad);
                if let Err(e) = self.rhe.push_yaw(t_ns, yaw_rad) {
                    self.stop_reason = Some(format!("IMU yaw refused: {e}"));
                }
                let raw = json!({"t_ns": t_ns, "roll_rad": roll_rad, "pitch_rad": pitch_rad,
                    "yaw_rad": yaw_rad});
                self.emit(self.ch.raw_imu, t_ns, schemas::encode_json(&raw));
            }
            Sensor::Applied { t_ns, command } => {
                // The RHE takes the command signal zero-order held: push it when it changes
                // (and at 10 Hz, so its buffer always spans the horizon).
                let changed = self
                    .last_pushed_command
                    .is_none_or(|(t, c)| c != command || t_ns.saturating_sub(t) >= 100_000_000);
                if changed {
                    self.last_pushed_command = Some((t_ns, command));
                    if let Err(e) = self.rhe.push_command(t_ns, command) {
                        self.stop_reason = Some(format!("command refused by the RHE: {e}"));
                    }
                }
                // Recorded at the control rate's resolution is enough for labelling; the
                // applied command changes only when the controller runs.
                if t_ns % 50_000_000 < STEP_NS {
                    let raw = json!({"t_ns": t_ns, "v_mps": command.v_mps,
                        "omega_radps": command.omega_radps});
                    self.emit(self.ch.raw_command, t_ns, schemas::encode_json(&raw));
                }
            }
            Sensor::Camera(frame) => {
                self.on_frame(&frame);
                if self.params.perception == PerceptionMode::Learned {
                    self.submit_learned(&frame);
                }
                self.last_frame = Some(frame);
            }
            Sensor::Truth(t) => {
                self.truth_pose = Some(t.pose);
                self.collisions = t.collisions;
                self.speed_mps = t.speed_mps;
                let v = json!({"t_ns": t.t_ns, "pose": pose_json(t.pose), "mu": t.mu, "nu": t.nu,
                    "collisions": t.collisions, "dtheta_rad": t.dtheta_rad,
                    "speed_mps": t.speed_mps});
                self.emit(self.ch.truth_state, t.t_ns, schemas::encode_json(&v));
            }
        }
    }

    fn on_frame(&mut self, f: &Frame) {
        let t = f.t_ns;
        let rgb = Arc::new(f.rgb.clone());
        let variants = Arc::new(images::JpegVariants::new(
            t,
            "camera",
            rgb.clone(),
            f.width,
            f.height,
        ));
        let data = crate::sinks::Reencode::at_quality(&*variants, self.params.camera_quality);
        self.emit_msg(&Message {
            channel: self.ch.camera_color,
            log_time_ns: t,
            data,
            variants: Some(variants),
        });
        let depth_rgb = images::depth_colours(&f.depth_m, 20.0);
        let png = images::png_rgb(&depth_rgb, f.width, f.height);
        self.emit(
            self.ch.camera_depth,
            t,
            images::compressed(t, "camera", "png", png),
        );
        // Raw data for re-labelling and training: RGB8 and depth as 16-bit millimetres.
        let raw = fg::RawImage {
            timestamp: Some(schemas::stamp(t)),
            frame_id: "camera".into(),
            width: f.width,
            height: f.height,
            encoding: "rgb8".into(),
            step: 3 * f.width,
            data: Bytes::from(f.rgb.clone()),
        };
        self.emit(self.ch.raw_color, t, schemas::encode_proto(&raw));
        let mm: Vec<u8> = f
            .depth_m
            .iter()
            .flat_map(|d| ((d * 1000.0).round().clamp(0.0, 65535.0) as u16).to_le_bytes())
            .collect();
        let raw = fg::RawImage {
            timestamp: Some(schemas::stamp(t)),
            frame_id: "camera".into(),
            width: f.width,
            height: f.height,
            encoding: "16UC1".into(),
            step: 2 * f.width,
            data: Bytes::from(mm),
        };
        self.emit(self.ch.raw_depth, t, schemas::encode_proto(&raw));
        let [fx, fy, cx, cy] = f.intrinsics;
        let cal = fg::CameraCalibration {
            timestamp: Some(schemas::stamp(t)),
            frame_id: "camera".into(),
            width: f.width,
            height: f.height,
            distortion_model: "plumb_bob".into(),
            d: vec![0.0; 5],
            k: vec![fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
            r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: vec![fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        };
        self.emit(self.ch.raw_calibration, t, schemas::encode_proto(&cal));
        let (tr, q) = f.base_from_camera;
        let ext = fg::FrameTransform {
            timestamp: Some(schemas::stamp(t)),
            parent_frame_id: "base_link".into(),
            child_frame_id: "camera".into(),
            translation: Some(fg::Vector3 {
                x: tr[0],
                y: tr[1],
                z: tr[2],
            }),
            rotation: Some(fg::Quaternion {
                x: q[0],
                y: q[1],
                z: q[2],
                w: q[3],
            }),
        };
        self.emit(self.ch.raw_extrinsic, t, schemas::encode_proto(&ext));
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
            Tick::Diagnostics => self.tick_diagnostics(now),
        }
    }

    fn tick_estimate(&mut self, now: u64) {
        let t0 = Instant::now();
        self.estimate = self.rhe.update(now).map_err(|e| e.to_string());
        self.solve_ms = t0.elapsed().as_secs_f64() * 1e3;
        let v = match &self.estimate {
            Ok(e) => {
                let q = &e.quality;
                let quality = 1.0 / (1.0 + q.std_east_m.hypot(q.std_north_m));
                json!({"t_ns": now, "pose": pose_json(e.pose), "lat_deg": e.lat_deg,
                    "lon_deg": e.lon_deg, "mu": e.traction.mu, "nu": e.traction.nu,
                    "dtheta_rad": e.compass_offset_rad, "quality": quality, "std": q,
                    "solve_ms": self.solve_ms, "iterations": e.iterations, "cost": e.cost,
                    "ok": e.ok, "reason": e.reason})
            }
            Err(r) => json!({"t_ns": now, "pose": null, "mu": null, "nu": null,
                "dtheta_rad": null, "ok": false, "reason": r, "solve_ms": self.solve_ms}),
        };
        self.emit(self.ch.rhe_estimate, now, schemas::encode_json(&v));
    }

    /// The pose to act on: the RHE's when it has one, else none.
    fn pose(&self) -> Option<Pose2> {
        self.estimate
            .as_ref()
            .ok()
            .map(|e| e.pose)
            .filter(Pose2::is_finite)
    }

    /// Hands a camera frame to the learned mode with the pose and attitude it was taken at.
    fn submit_learned(&mut self, f: &Frame) {
        let Some(pose) = self.pose() else {
            return;
        };
        let Ok(learned) = self.learned.as_mut() else {
            return;
        };
        let depth = match DepthImage::new(f.width as usize, f.height as usize, f.depth_m.clone()) {
            Ok(d) => d,
            Err(e) => {
                self.perception_error = Some(format!("camera frame refused: {e}"));
                return;
            }
        };
        let [fx, fy, cx, cy] = f.intrinsics;
        let frame = RgbdFrame {
            stamp_ns: f.t_ns,
            rgb: f.rgb.clone(),
            depth,
            intrinsics: Intrinsics { fx, fy, cx, cy },
            base_from_camera: rigid_from(f.base_from_camera),
        };
        let (roll_rad, pitch_rad) = self.attitude;
        let pose = BodyPose {
            world_from_body: pose,
            roll_rad,
            pitch_rad,
        };
        learned.submit(frame, pose);
    }

    /// The learned mode's newest map with its pose and stamp; `None` when no new one came since
    /// the last call and the last one is still fresh.
    fn perceive_learned(&mut self, now: u64) -> Result<Option<(BevMap, Pose2, u64)>, String> {
        let limit_ns = self.mppi.config().map_stale_after_ns;
        let learned = self
            .learned
            .as_mut()
            .map_err(|why| format!("learned perception is unavailable: {why}"))?;
        let Some((m, fresh)) = learned.latest() else {
            return Err("learned: waiting for the network's first map".into());
        };
        if fresh {
            let map = m.map.as_ref().map_err(|e| format!("learned: {e}"))?;
            return Ok(Some((map.clone(), m.world_from_ego, m.stamp_ns)));
        }
        let age_ns = now.saturating_sub(m.stamp_ns);
        if age_ns > limit_ns {
            return Err(format!(
                "learned: the newest map is {:.0} ms old (limit {:.0} ms): the network is slower \
                 than the camera, or frames stopped",
                age_ns as f64 * 1e-6,
                limit_ns as f64 * 1e-6
            ));
        }
        Ok(None)
    }

    fn perceive(&mut self, pose: Pose2, grid: &BevGrid) -> Result<BevMap, String> {
        match self.params.perception {
            PerceptionMode::Oracle => self
                .source
                .oracle_map(pose, grid)
                .ok_or_else(|| "this source has no ground-truth map".to_owned()),
            PerceptionMode::Learned => Err("learned maps come from perceive_learned".into()),
            PerceptionMode::Geometric => {
                let f = self
                    .last_frame
                    .as_ref()
                    .ok_or_else(|| "no camera frame yet".to_owned())?;
                let depth = DepthImage::new(f.width as usize, f.height as usize, f.depth_m.clone())
                    .map_err(|e| e.to_string())?;
                let [fx, fy, cx, cy] = f.intrinsics;
                let k = Intrinsics { fx, fy, cx, cy };
                let base_from_camera = rigid_from(f.base_from_camera);
                let (roll, pitch) = self.attitude;
                self.geometric
                    .map(&depth, &k, &base_from_camera, roll, pitch)
                    .map_err(|e| e.to_string())
            }
        }
    }

    fn tick_map(&mut self, now: u64) {
        let Some(pose) = self.pose() else {
            return;
        };
        let grid = BevGrid::PAPER;
        let got = if self.params.perception == PerceptionMode::Learned {
            self.perceive_learned(now)
        } else {
            self.perceive(pose, &grid).map(|m| Some((m, pose, now)))
        };
        let (raw, pose, map_t) = match got {
            Ok(Some(m)) => m,
            Ok(None) => return,
            Err(e) => {
                self.stop_reason = Some(format!("perception: {e}"));
                self.perception_error = Some(e);
                return;
            }
        };
        self.perception_error = None;
        let mut cleared = BevMap::filled(grid, 0.0, 0.0);
        if let Err(e) = self
            .clearance
            .apply(&raw, self.params.mppi.clearance_k, &mut cleared)
        {
            self.stop_reason = Some(format!("clearance failed: {e}"));
            return;
        }
        // The float32 grid is 80 kB a message: it goes out at every other map update (2.5 Hz),
        // which keeps a console under 3 Mbit/s; the PNG view below goes at the map rate.
        self.map_count += 1;
        if self.map_count % 2 == 1 {
            self.emit(self.ch.bev_grid, now, placed_grid(now, pose, &cleared));
        }
        let chan = if self.params.bev_channel == "nu" {
            cleared.nu()
        } else {
            cleared.mu()
        };
        // Image rows go top = far (x max) to bottom = near, columns left = +y to right = −y,
        // as the robot sees the map from behind.
        let (nx, ny) = (grid.nx(), grid.ny());
        let mut rgb = Vec::with_capacity(nx * ny * 3);
        for row in 0..nx {
            let ix = nx - 1 - row;
            for col in 0..ny {
                let iy = ny - 1 - col;
                rgb.extend_from_slice(&images::ramp(chan[iy * nx + ix]));
            }
        }
        let png = images::png_rgb(&rgb, ny as u32, nx as u32);
        self.emit(
            self.ch.bev_image,
            now,
            images::compressed(now, "ego", "png", png),
        );
        if let Some(truth) = self.truth_pose
            && let Some(tm) = self.source.truth_map(truth, &grid)
        {
            self.emit(self.ch.truth_bev, now, placed_grid(now, truth, &tm));
        }
        // MPPI applies the clearance kernel itself, so it takes the map before clearance.
        self.map = Some((
            map_t,
            PlacedMap {
                map: raw,
                world_from_ego: pose,
            },
        ));
    }

    fn tick_control(&mut self, now: u64) {
        let started = Instant::now();
        let reason = self.control_step(now);
        self.control_ms = started.elapsed().as_secs_f64() * 1e3;
        if reason.is_some() {
            self.command = Command::STOP;
        }
        self.stop_reason = reason.clone();
        let applied = self.applied_command();
        let stop = reason.or_else(|| {
            if self.estop {
                Some("e-stop engaged".into())
            } else if self.status() != MissionStatus::Running {
                Some(format!("mission {}", status_str(self.status())))
            } else {
                None
            }
        });
        if let Some(p) = self.plan.take() {
            let best: Vec<[f64; 2]> = p.best_path_world.iter().map(|q| [q.x_m, q.y_m]).collect();
            let v = json!({"t_ns": now,
                "command": {"v_mps": applied.v_mps, "omega_radps": applied.omega_radps},
                "best": best, "timing_ms": self.control_ms, "stop_reason": stop,
                "effective_samples": p.effective_samples, "temperature": p.temperature,
                "clearance_k_used": p.clearance_k_used,
                "rollouts": p.rollouts_world.iter().take(20)
                    .map(|r| json!({"w": r.weight, "xy": r.path_world})).collect::<Vec<_>>()});
            self.emit(self.ch.mppi_plan, now, schemas::encode_json(&v));
            let v = json!({"t_ns": now, "total": p.total_cost, "critics": p.critics});
            self.emit(self.ch.mppi_critics, now, schemas::encode_json(&v));
            let scene = rollouts_scene(now, &p, &best);
            self.emit(self.ch.mppi_rollouts, now, schemas::encode_proto(&scene));
            self.plan = Some(p);
        }
    }

    /// Runs mission progress and MPPI when a mission runs; returns why the command must be
    /// zero.
    fn control_step(&mut self, now: u64) -> Option<String> {
        if self.status() != MissionStatus::Running {
            return None;
        }
        let est = match &self.estimate {
            Ok(e) => e.clone(),
            Err(r) => return Some(format!("no estimate: {r}")),
        };
        let Some((map_t, map)) = &self.map else {
            return Some("no map yet".into());
        };
        let cruise = self.params.mppi.max_speed_mps;
        let mppi_cfg = self.mppi.config().clone();
        let mission = self.mission.as_mut()?;
        let before = mission.state().clone();
        let state = mission.update(est.pose, now).clone();
        if state != before {
            self.mission_dirty = true;
        }
        if state.status != MissionStatus::Running {
            self.command = Command::STOP;
            return None;
        }
        let reference = mission.reference(est.pose, mppi_cfg.steps, mppi_cfg.dt_s, cruise);
        let input = ControlInput {
            now_ns: now,
            pose_in_world: est.pose,
            estimate_ok: est.ok,
            map,
            map_t_ns: *map_t,
            reference: &reference,
            current_command: self.command,
        };
        let out = self.mppi.optimize(&input);
        self.command = out.command;
        let reason = out.stop_reason.as_ref().map(|r| format!("controller: {r}"));
        self.plan = Some(out);
        reason
    }

    fn tick_pose(&mut self, now: u64) {
        let Some(p) = self.pose() else {
            return;
        };
        let pif = fg::PoseInFrame {
            timestamp: Some(schemas::stamp(now)),
            frame_id: "world".into(),
            pose: Some(schemas::pose(p.x_m, p.y_m, p.yaw_rad)),
        };
        self.emit(self.ch.robot_pose, now, schemas::encode_proto(&pif));
        let tf = fg::FrameTransform {
            timestamp: Some(schemas::stamp(now)),
            parent_frame_id: "world".into(),
            child_frame_id: "base_link".into(),
            translation: Some(fg::Vector3 {
                x: p.x_m,
                y: p.y_m,
                z: 0.0,
            }),
            rotation: Some(schemas::yaw_quaternion(p.yaw_rad)),
        };
        self.emit(self.ch.tf, now, schemas::encode_proto(&tf));
        if self
            .track
            .last()
            .is_none_or(|l| (l[0] - p.x_m).hypot(l[1] - p.y_m) > 0.5)
        {
            self.track.push([p.x_m, p.y_m]);
        }
    }

    fn tick_state(&mut self, now: u64) {
        let pose = self.pose();
        let lla = pose.and_then(|p| self.lla(p.x_m, p.y_m));
        let c = self.applied_command();
        let o = self.datum.origin();
        let v = json!({"t_ns": now, "pose": pose.map(pose_json), "lat_deg": lla.map(|l| l.lat_deg),
            "lon_deg": lla.map(|l| l.lon_deg), "speed_mps": self.speed_mps,
            "command": {"v_mps": c.v_mps, "omega_radps": c.omega_radps},
            "collisions": self.collisions, "perception_mode": self.params.perception.as_str(),
            "perception_note": self.perception_note(),
            "datum": {"lat_deg": o.lat_deg, "lon_deg": o.lon_deg, "alt_m": o.alt_m}});
        self.emit(self.ch.robot_state, now, schemas::encode_json(&v));
        if self.mission_dirty {
            self.publish_mission(now);
        }
    }

    fn publish_mission(&mut self, now: u64) {
        self.mission_dirty = false;
        let state = self.mission.as_ref().map(|m| m.state().clone());
        let waypoints: Vec<Value> = state
            .as_ref()
            .map(|s| {
                s.waypoints
                    .iter()
                    .map(|w| {
                        json!({"lat_deg": w.lat_deg, "lon_deg": w.lon_deg, "x_m": w.x_m,
                            "y_m": w.y_m, "reached": w.reached})
                    })
                    .collect()
            })
            .unwrap_or_default();
        let reason = self
            .pause_reason
            .clone()
            .or_else(|| state.as_ref().and_then(|s| s.reason.clone()));
        let v = json!({"state": status_str(self.status()), "reason": reason,
            "waypoints": waypoints,
            "active_index": state.as_ref().map_or(0, |s| s.active_index),
            "distance_to_next_m": state.as_ref().and_then(|s| s.distance_to_next_m),
            "controller": self.controller.as_ref().map(|c| c.name.clone()),
            "estop": self.estop, "t_ns": now});
        self.emit(self.ch.mission_state, now, schemas::encode_json(&v));
        let gj = fg::GeoJson {
            geojson: self.geojson().to_string(),
        };
        self.emit(self.ch.mission_geojson, now, schemas::encode_proto(&gj));
    }

    fn geojson(&self) -> Value {
        let mut features: Vec<Value> = self
            .mission
            .iter()
            .flat_map(|m| m.state().waypoints.iter())
            .enumerate()
            .map(|(i, w)| {
                json!({"type": "Feature", "geometry": {"type": "Point",
                    "coordinates": [w.lon_deg, w.lat_deg]},
                    "properties": {"index": i, "reached": w.reached}})
            })
            .collect();
        let track: Vec<Value> = self
            .track
            .iter()
            .filter_map(|p| self.lla(p[0], p[1]))
            .map(|l| json!([l.lon_deg, l.lat_deg]))
            .collect();
        if track.len() >= 2 {
            features.push(json!({"type": "Feature", "geometry": {"type": "LineString",
                "coordinates": track}, "properties": {"name": "track"}}));
        }
        json!({"type": "FeatureCollection", "features": features})
    }

    fn tick_diagnostics(&mut self, now: u64) {
        let map_age_ms = self
            .map
            .as_ref()
            .map(|(t, _)| now.saturating_sub(*t) as f64 * 1e-6);
        let mut items = vec![
            json!({"name": "source", "level": 0, "message": self.source.describe()}),
            self.perception_item(),
            json!({"name": "timing", "level": 0, "message": format!(
                "RHE {:.1} ms, MPPI {:.1} ms ({} samples)", self.solve_ms, self.control_ms,
                MPPI_SAMPLES)}),
        ];
        for s in &self.sinks {
            items.push(json!({"name": format!("sink {}", s.name()), "level": 0,
                "message": format!("{} dropped", s.dropped())}));
        }
        match &self.estimate {
            Err(r) => items.push(json!({"name": "estimate", "level": 2, "message": r})),
            Ok(e) if !e.ok => items.push(json!({"name": "estimate", "level": 1,
                "message": e.reason.clone().unwrap_or_default()})),
            Ok(_) => {}
        }
        let v = json!({"t_ns": now, "items": items, "stop_reason": self.stop_reason,
            "map_age_ms": map_age_ms,
            "estimate_ok": self.estimate.as_ref().is_ok_and(|e| e.ok),
            "wall_s": self.started.elapsed().as_secs_f64()});
        self.emit(self.ch.diagnostics, now, schemas::encode_json(&v));
    }

    /// The diagnostics item of the map source: what runs, and what went wrong.
    fn perception_item(&self) -> Value {
        let what = match (self.params.perception, &self.learned) {
            (PerceptionMode::Geometric, _) => {
                "geometric: occupancy from depth (nav::perceive)".to_owned()
            }
            (PerceptionMode::Oracle, _) => "oracle: the sim's ground-truth μ/ν map".to_owned(),
            (PerceptionMode::Learned, Ok(l)) => l.describe(),
            (PerceptionMode::Learned, Err(why)) => format!("learned unavailable: {why}"),
        };
        match (&self.perception_error, self.perception_note()) {
            (Some(e), _) => json!({"name": "perception", "level": 2,
                "message": format!("{what}; map update failed: {e}")}),
            (None, Some(note)) => json!({"name": "perception", "level": 1,
                "message": format!("{what}; {note}")}),
            (None, None) => json!({"name": "perception", "level": 0, "message": what}),
        }
    }

    /// Why the learned mode cannot be chosen, for the console (`/robot/state`).
    fn perception_note(&self) -> Option<String> {
        self.learned
            .as_ref()
            .err()
            .map(|why| format!("learned unavailable: {why}"))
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

    /// How long the controller has been silent (`None` without a controller). Silence counts
    /// on both clocks, whichever is longer: wall time for a stalled link, and sim time over
    /// `--speed`, so that a sim catching up on the wall clock after a slow step (a camera
    /// render, a loaded machine) still stops the robot in time.
    fn controller_silence(&self) -> Option<Duration> {
        let now_ns = self.source.now_ns();
        let speed = self.cfg.speed;
        self.controller.as_ref().map(|c| {
            let wall = c.last_seen.elapsed();
            if speed > 0.0 {
                let sim_s = now_ns.saturating_sub(c.last_seen_ns) as f64 * 1e-9;
                wall.max(Duration::from_secs_f64(sim_s / speed))
            } else {
                wall
            }
        })
    }

    fn check_deadman(&mut self) {
        if self.status() != MissionStatus::Running {
            return;
        }
        let why = match self.controller_silence() {
            None => Some("no controller holds the lease".to_owned()),
            Some(s) if s > self.cfg.deadman => Some(format!(
                "deadman: the controller's link was silent for {:.1} s (limit {:.1} s): robot \
                 stopped, mission paused",
                s.as_secs_f64(),
                self.cfg.deadman.as_secs_f64()
            )),
            Some(_) => None,
        };
        if let Some(why) = why {
            self.pause(&why);
        }
    }

    /// Stops the robot and pauses a running mission, saying why.
    fn pause(&mut self, why: &str) {
        self.command = Command::STOP;
        if let Some(m) = self.mission.as_mut()
            && m.state().status == MissionStatus::Running
        {
            let _ = m.pause();
        }
        self.pause_reason = Some(why.to_owned());
        self.stop_reason = Some(why.to_owned());
        self.mission_dirty = true;
        let now = self.source.now_ns();
        self.publish_mission(now);
    }

    fn on_request(&mut self, client: ClientId, op: Op) -> Reply {
        let reply = self.answer(client, op);
        let lease = self.controller.as_ref().map(|c| Lease {
            name: c.name.clone(),
            token: c.lease_token.clone(),
        });
        if let Ok(mut l) = self.handle.lease.lock()
            && *l != lease
        {
            *l = lease;
        }
        reply
    }

    /// Whether a request still reaches the live pipeline while a recording is replayed: the
    /// session's own ops, the lease, and the e-stop (always honoured).
    fn live_during_replay(op: &Op) -> bool {
        match op {
            Op::Service(name, _) => {
                matches!(
                    name.as_str(),
                    "/estop" | "/control/acquire" | "/control/release"
                )
            }
            Op::Connected(_)
            | Op::Disconnected
            | Op::Activity
            | Op::GetParameters(_)
            | Op::Replay(_)
            | Op::Live => true,
            Op::SetParameters(_) => false,
        }
    }

    fn answer(&mut self, client: ClientId, op: Op) -> Reply {
        if let Some(c) = self.controller.as_mut()
            && c.id == client
        {
            c.last_seen = Instant::now();
            c.last_seen_ns = self.source.now_ns();
        }
        if let Some((player, _)) = &self.replay
            && !Self::live_during_replay(&op)
        {
            return crate::sources::replay::answer(op, player);
        }
        match op {
            Op::Replay(player) => {
                if self.status() == MissionStatus::Running {
                    return Reply::Error(
                        "a mission is running: stop it first (pause or abort) before opening a \
                         recording"
                            .into(),
                    );
                }
                let since = self.replay.take().map_or_else(Instant::now, |(_, t)| t);
                self.command = Command::STOP;
                self.replay = Some((player, since));
                Reply::Done
            }
            Op::Live => {
                if let Some((_, since)) = self.replay.take() {
                    // The sim stood still meanwhile: shift the pacing anchor so that it does
                    // not race to catch up with the wall clock.
                    self.started += since.elapsed();
                    self.mission_dirty = true;
                }
                Reply::Done
            }
            Op::Connected(name) => {
                self.clients.insert(client, name);
                Reply::Done
            }
            Op::Disconnected => {
                self.clients.remove(&client);
                if self.controller.as_ref().is_some_and(|c| c.id == client) {
                    let name = self.controller.take().map(|c| c.name).unwrap_or_default();
                    if self.status() == MissionStatus::Running {
                        self.pause(&format!(
                            "the controller ({name}) disconnected: robot stopped, mission paused"
                        ));
                    }
                    self.mission_dirty = true;
                }
                Reply::Done
            }
            Op::Activity => Reply::Done,
            Op::GetParameters(names) => {
                let names: Vec<String> = if names.is_empty() {
                    Params::NAMES.iter().map(|s| (*s).to_owned()).collect()
                } else {
                    names
                };
                Reply::Parameters(
                    names
                        .into_iter()
                        .filter_map(|n| self.params.get(&n).map(|v| (n, v)))
                        .collect(),
                )
            }
            Op::SetParameters(list) => self.set_parameters(client, list),
            Op::Service(name, req) => Reply::Service(self.service(client, &name, &req)),
        }
    }

    fn set_parameters(&mut self, client: ClientId, list: Vec<(String, Value)>) -> Reply {
        let view_only = |n: &str| n == "camera_quality" || n == "bev_channel";
        if !list.iter().all(|(n, _)| view_only(n))
            && let Err(e) = self.need_lease(client)
        {
            return Reply::Error(e);
        }
        let mut next = self.params.clone();
        let learned = self.learned.as_ref().map(|_| ()).map_err(String::as_str);
        for (n, v) in &list {
            if let Err(e) = next.set(n, v, learned) {
                return Reply::Error(e);
            }
        }
        if next.perception == PerceptionMode::Learned
            && self.params.perception != PerceptionMode::Learned
            && let Ok(l) = self.learned.as_mut()
        {
            // Frames cached before the switch are old; start the history afresh.
            l.reset();
        }
        if let Err(e) = self.mppi.set_params(next.mppi) {
            return Reply::Error(format!("controller refused the parameters: {e}"));
        }
        self.params = next;
        let now = self.source.now_ns();
        let mut out = Vec::new();
        for (n, _) in list {
            if let Some(v) = self.params.get(&n) {
                self.note(&Note::Parameter {
                    t_ns: now,
                    name: n.clone(),
                    value: v.clone(),
                });
                out.push((n, v));
            }
        }
        Reply::Parameters(out)
    }

    fn need_lease(&self, client: ClientId) -> Result<(), String> {
        match &self.controller {
            Some(c) if c.id == client => Ok(()),
            Some(c) => Err(format!(
                "not the controller: {} holds control; call /control/acquire (with force) first",
                c.name
            )),
            None => {
                Err("not the controller: nobody holds control; call /control/acquire first".into())
            }
        }
    }

    fn mission_mut(&mut self, service: &str) -> Result<&mut Mission, String> {
        self.mission
            .as_mut()
            .ok_or_else(|| format!("{service}: no waypoints; call /mission/set_waypoints"))
    }

    fn service(&mut self, client: ClientId, name: &str, req: &Value) -> Result<Value, String> {
        let now = self.source.now_ns();
        let r = match name {
            "/control/acquire" => {
                let who = req
                    .get("name")
                    .and_then(Value::as_str)
                    .map(str::to_owned)
                    .or_else(|| self.clients.get(&client).cloned())
                    .unwrap_or_else(|| format!("client-{client}"));
                let force = req.get("force").and_then(Value::as_bool).unwrap_or(false);
                match &self.controller {
                    Some(c) if c.id != client && !force => {
                        return Err(format!(
                            "control is held by {}; pass force: true to take it over",
                            c.name
                        ));
                    }
                    _ => {}
                }
                let lease_token = format!("{:032x}", rand::random::<u128>());
                self.controller = Some(Controller {
                    id: client,
                    name: who.clone(),
                    last_seen: Instant::now(),
                    last_seen_ns: self.source.now_ns(),
                    lease_token: lease_token.clone(),
                });
                self.mission_dirty = true;
                json!({"ok": true, "controller": who, "lease_token": lease_token})
            }
            "/control/release" => {
                self.need_lease(client)?;
                self.controller = None;
                if self.status() == MissionStatus::Running {
                    self.pause("control released: robot stopped, mission paused");
                }
                self.mission_dirty = true;
                json!({"ok": true})
            }
            "/estop" => {
                let engaged = req
                    .get("engaged")
                    .and_then(Value::as_bool)
                    .ok_or("/estop: expected {\"engaged\": true|false}")?;
                if engaged {
                    self.estop = true;
                    self.command = Command::STOP;
                    let who = self.clients.get(&client).cloned().unwrap_or_default();
                    self.pause(&format!("e-stop engaged by {who}"));
                } else {
                    self.need_lease(client)?;
                    self.estop = false;
                    self.mission_dirty = true;
                }
                json!({"ok": true, "estop": self.estop})
            }
            "/mission/set_waypoints" | "/mission/use_scenario_waypoints" => {
                self.need_lease(client)?;
                if self.status() == MissionStatus::Running {
                    return Err(format!(
                        "{name}: the mission is running; pause or abort it first"
                    ));
                }
                let wps = if name == "/mission/set_waypoints" {
                    parse_waypoints(req)?
                } else {
                    self.source.default_waypoints()
                };
                let n = self.set_waypoints_lla(&wps)?;
                json!({"ok": true, "count": n})
            }
            "/mission/start" => {
                self.need_lease(client)?;
                if self.estop {
                    return Err("/mission/start: the e-stop is engaged; release it first".into());
                }
                self.mission_mut(name)?
                    .start()
                    .map_err(|e| format!("{name}: {e}"))?;
                self.track.clear();
                self.pause_reason = None;
                self.mission_dirty = true;
                json!({"ok": true, "state": "running"})
            }
            "/mission/pause" => {
                self.need_lease(client)?;
                if self.status() != MissionStatus::Running {
                    return Err(format!("{name}: mission is {}", status_str(self.status())));
                }
                self.pause("paused by the operator");
                json!({"ok": true, "state": "paused"})
            }
            "/mission/resume" => {
                self.need_lease(client)?;
                if self.estop {
                    return Err("/mission/resume: the e-stop is engaged; release it first".into());
                }
                self.mission_mut(name)?
                    .resume()
                    .map_err(|e| format!("{name}: {e}"))?;
                self.pause_reason = None;
                self.mission_dirty = true;
                json!({"ok": true, "state": "running"})
            }
            "/mission/abort" => {
                self.need_lease(client)?;
                self.mission_mut(name)?
                    .abort("aborted by the operator")
                    .map_err(|e| format!("{name}: {e}"))?;
                self.command = Command::STOP;
                self.pause_reason = None;
                self.mission_dirty = true;
                json!({"ok": true, "state": "aborted"})
            }
            other => return Err(format!("unknown service {other:?}")),
        };
        if self.mission_dirty {
            self.publish_mission(now);
        }
        Ok(r)
    }

    fn set_waypoints_lla(&mut self, wps: &[LatLonAlt]) -> Result<usize, String> {
        let m = Mission::new(wps, self.datum, self.mission_cfg)
            .map_err(|e| format!("/mission/set_waypoints: {e}"))?;
        let n = m.state().waypoints.len();
        self.mission = Some(m);
        self.pause_reason = None;
        self.mission_dirty = true;
        let now = self.source.now_ns();
        let geojson = self.geojson().to_string();
        self.note(&Note::MissionPlan { t_ns: now, geojson });
        Ok(n)
    }
}

/// A `foxglove.Grid` payload of a map in the ego frame at `world_from_ego`, placed in `world`
/// by its lower corner.
fn placed_grid(t_ns: u64, world_from_ego: Pose2, map: &BevMap) -> Bytes {
    let grid = *map.grid();
    let corner = world_from_ego.compose(&Pose2::new(grid.x.min_m, grid.y.min_m, 0.0));
    let g = schemas::float_grid(
        t_ns,
        "world",
        schemas::pose(corner.x_m, corner.y_m, corner.yaw_rad),
        &grid,
        &[("mu", map.mu()), ("nu", map.nu())],
    );
    schemas::encode_proto(&g)
}

pub(crate) fn rigid_from((t, q): ([f64; 3], [f64; 4])) -> Rigid3 {
    nav::perceive::camera::rigid_from_xyzw(t, q)
}

fn pose_json(p: Pose2) -> Value {
    json!({"x_m": p.x_m, "y_m": p.y_m, "yaw_rad": p.yaw_rad})
}

/// Parses the waypoints of `/mission/set_waypoints`: `{waypoints: [{lat_deg, lon_deg}]}`, or a
/// GeoJSON FeatureCollection of Points, a Feature or a bare LineString/Point geometry.
pub fn parse_waypoints(req: &Value) -> Result<Vec<LatLonAlt>, String> {
    let mut out = Vec::new();
    let bad = |i: usize, what: &str| format!("/mission/set_waypoints: waypoint {i}: {what}");
    if let Some(list) = req.get("waypoints") {
        let list = list
            .as_array()
            .ok_or("/mission/set_waypoints: `waypoints` must be a list")?;
        for (i, w) in list.iter().enumerate() {
            let lat = w.get("lat_deg").and_then(Value::as_f64);
            let lon = w.get("lon_deg").and_then(Value::as_f64);
            let (Some(lat), Some(lon)) = (lat, lon) else {
                return Err(bad(i, "needs numbers lat_deg and lon_deg"));
            };
            out.push(LatLonAlt::new(lat, lon, 0.0).map_err(|e| bad(i, &e.to_string()))?);
        }
    } else {
        let mut coords: Vec<Value> = Vec::new();
        collect_coords(req, &mut coords)?;
        for (i, c) in coords.iter().enumerate() {
            let lon = c.get(0).and_then(Value::as_f64);
            let lat = c.get(1).and_then(Value::as_f64);
            let (Some(lat), Some(lon)) = (lat, lon) else {
                return Err(bad(i, "a GeoJSON position must be [lon, lat]"));
            };
            out.push(LatLonAlt::new(lat, lon, 0.0).map_err(|e| bad(i, &e.to_string()))?);
        }
    }
    if out.is_empty() || out.len() > 200 {
        return Err(format!(
            "/mission/set_waypoints: expected 1–200 waypoints, got {}",
            out.len()
        ));
    }
    Ok(out)
}

fn collect_coords(v: &Value, out: &mut Vec<Value>) -> Result<(), String> {
    let ty = v.get("type").and_then(Value::as_str).unwrap_or("");
    match ty {
        "FeatureCollection" => {
            let fs = v
                .get("features")
                .and_then(Value::as_array)
                .ok_or("/mission/set_waypoints: FeatureCollection without features")?;
            for f in fs {
                collect_coords(f, out)?;
            }
        }
        "Feature" => collect_coords(
            v.get("geometry")
                .ok_or("/mission/set_waypoints: Feature without geometry")?,
            out,
        )?,
        "Point" => out.push(v.get("coordinates").cloned().unwrap_or(Value::Null)),
        "LineString" | "MultiPoint" => {
            let cs = v
                .get("coordinates")
                .and_then(Value::as_array)
                .ok_or("/mission/set_waypoints: LineString without coordinates")?;
            out.extend(cs.iter().cloned());
        }
        other => {
            return Err(format!(
                "/mission/set_waypoints: expected {{waypoints: [...]}} or GeoJSON \
                 (FeatureCollection, Feature, Point, LineString), got type {other:?}"
            ));
        }
    }
    Ok(())
}

fn rollouts_scene(t_ns: u64, p: &ControlOutput, best: &[[f64; 2]]) -> fg::SceneUpdate {
    let line = |xy: &[[f64; 2]], rgba: [f64; 4], thickness: f64| fg::LinePrimitive {
        r#type: fg::line_primitive::Type::LineStrip as i32,
        pose: Some(schemas::pose(0.0, 0.0, 0.0)),
        thickness,
        scale_invariant: false,
        points: xy
            .iter()
            .map(|q| fg::Point3 {
                x: q[0],
                y: q[1],
                z: 0.05,
            })
            .collect(),
        color: Some(fg::Color {
            r: rgba[0],
            g: rgba[1],
            b: rgba[2],
            a: rgba[3],
        }),
        colors: Vec::new(),
        indices: Vec::new(),
    };
    let top = &p.rollouts_world[..p.rollouts_world.len().min(20)];
    let wmax = top.iter().map(|r| r.weight).fold(1e-12_f64, f64::max);
    let mut lines: Vec<fg::LinePrimitive> = top
        .iter()
        .map(|r| {
            let s = r.weight / wmax;
            line(&r.path_world, [1.0 - s, s, 0.2, 0.3 + 0.5 * s], 0.02)
        })
        .collect();
    lines.push(line(best, [0.1, 0.4, 1.0, 1.0], 0.06));
    fg::SceneUpdate {
        deletions: Vec::new(),
        entities: vec![fg::SceneEntity {
            timestamp: Some(schemas::stamp(t_ns)),
            frame_id: "world".into(),
            id: "mppi".into(),
            lifetime: None,
            frame_locked: false,
            lines,
            ..Default::default()
        }],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(req: &Value) -> Result<usize, String> {
        parse_waypoints(req).map(|v| v.len())
    }

    #[test]
    fn waypoints_in_every_form() {
        assert_eq!(
            check(&json!({"waypoints": [{"lat_deg": 40.1, "lon_deg": -88.2}]})),
            Ok(1)
        );
        let fc = json!({"type": "FeatureCollection", "features": [
            {"type": "Feature", "geometry": {"type": "Point", "coordinates": [-88.2, 40.1]}},
            {"type": "Feature", "geometry": {"type": "LineString",
             "coordinates": [[-88.2, 40.1], [-88.21, 40.11]]}}]});
        assert_eq!(check(&fc), Ok(3));
        assert!(check(&json!({"waypoints": [{"lat_deg": 95.0, "lon_deg": 0.0}]})).is_err());
        assert!(check(&json!({"waypoints": []})).is_err());
        assert!(check(&json!({"type": "Polygon"})).is_err());
        assert!(check(&json!({"waypoints": [{"lat_deg": "x"}]})).is_err());
    }

    #[test]
    fn bad_parameters_change_nothing() {
        let mut p = Params {
            mppi: MppiParams::default(),
            camera_quality: 70,
            perception: PerceptionMode::Oracle,
            bev_channel: "mu".into(),
        };
        for (n, v) in [
            ("clearance_k", json!(4)),
            ("clearance_k", json!(11)),
            ("w_mu", json!(f64::NAN)),
            ("w_mu", json!("x")),
            ("lambda", json!(0.0)),
            ("max_speed_mps", json!(3.0)),
            ("perception_mode", json!("learned")),
            ("nope", json!(1)),
        ] {
            assert!(p.set(n, &v, Err("no model")).is_err(), "{n} = {v}");
        }
        assert_eq!(p.mppi.clearance_k, 3);
        assert!(p.set("clearance_k", &json!(5), Err("no model")).is_ok());
        let e = p.set("perception_mode", &json!("learned"), Err("no model"));
        assert!(e.is_err_and(|e| e.contains("no model")));
        assert!(p.set("perception_mode", &json!("learned"), Ok(())).is_ok());
        assert_eq!(p.get("clearance_k"), Some(json!(5)));
    }
}
