//! The pipeline: one synchronous loop over a closed [`Event`] enum (sensor data, ticks,
//! commands) that steps the source on its own clock, runs estimate → map → control → mission,
//! applies the command, and hands every encoded message to the sinks.
//!
//! It runs on its own thread; the network reaches it only through [`Handle`] (commands in,
//! replies out), so a slow client can never slow it. The control lease, the deadman and the
//! e-stop live here, in one place, so that every command path obeys them.

mod standin;

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use bytes::Bytes;
use nav::geo::{Datum, Enu, LatLonAlt};
use nav::map::{BevGrid, BevMap, Clearance, PlacedMap};
use nav::model::{Command, Pose2};
use serde_json::{Value, json};

use crate::schemas::{self, Channels, fg, images};
use crate::sinks::{Message, Note, Registry, Sink};
use crate::sources::{Frame, Sensor, Source};

pub use standin::Weights;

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

    /// Whether a stop was asked for.
    pub fn stopping(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }

    /// A handle with no pipeline behind it: the caller answers its requests (replay does).
    pub fn detached() -> (Self, mpsc::Receiver<Request>) {
        let (tx, rx) = mpsc::channel();
        let stop = Arc::new(AtomicBool::new(false));
        (Self { tx, stop }, rx)
    }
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
/// Waypoint reach radius.
const REACH_M: f64 = 1.0;

/// The tunable parameters (docs/protocol.md § Parameters).
#[derive(Debug, Clone)]
pub struct Params {
    /// Clearance kernel size (odd, 1–9).
    pub clearance_k: usize,
    /// Controller weights and speed limit.
    pub weights: Weights,
    /// JPEG quality ceiling (default for clients that set none).
    pub camera_quality: u8,
    /// Map source.
    pub perception: PerceptionMode,
    /// Which channel `/bev/image` shows.
    pub bev_channel: String,
}

impl Params {
    fn get(&self, name: &str) -> Option<Value> {
        let w = &self.weights;
        Some(match name {
            "clearance_k" => json!(self.clearance_k),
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

    /// Validates and sets one parameter; on error nothing changes.
    pub fn set(&mut self, name: &str, v: &Value, learned_available: bool) -> Result<(), String> {
        let num = || {
            v.as_f64()
                .filter(|x| x.is_finite())
                .ok_or_else(|| format!("parameter {name}: expected a finite number, got {v}"))
        };
        let nonneg = |x: f64| {
            if x >= 0.0 {
                Ok(x)
            } else {
                Err(format!("parameter {name}: must be ≥ 0, got {x}"))
            }
        };
        let w = &mut self.weights;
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
                self.clearance_k = k as usize;
            }
            "w_mu" => w.w_mu = nonneg(num()?)?,
            "w_nu" => w.w_nu = nonneg(num()?)?,
            "q_pos" => w.q_pos = nonneg(num()?)?,
            "q_yaw" => w.q_yaw = nonneg(num()?)?,
            "r_v" => w.r_v = nonneg(num()?)?,
            "r_omega" => w.r_omega = nonneg(num()?)?,
            "qn_pos" => w.qn_pos = nonneg(num()?)?,
            "lambda" => {
                let x = num()?;
                if x <= 0.0 {
                    return Err(format!("parameter lambda: must be > 0, got {x}"));
                }
                w.lambda = x;
            }
            "max_speed_mps" => {
                let x = num()?;
                if x <= 0.0 || x > 2.0 {
                    return Err(format!(
                        "parameter max_speed_mps: must be in (0, 2], got {x}"
                    ));
                }
                w.max_speed_mps = x;
            }
            "camera_quality" => {
                let q = v
                    .as_u64()
                    .filter(|q| (10..=95).contains(q))
                    .ok_or_else(|| {
                        format!("parameter camera_quality: expected an integer in 10–95, got {v}")
                    })?;
                self.camera_quality = q as u8;
            }
            "perception_mode" => {
                let m = v.as_str().and_then(PerceptionMode::parse).ok_or_else(|| {
                    format!(
                        "parameter perception_mode: expected geometric, oracle or learned, got {v}"
                    )
                })?;
                if m == PerceptionMode::Learned && !learned_available {
                    return Err(
                        "parameter perception_mode: the learned model is not available \
                                (models/ ships no ONNX model yet); keeping the current mode"
                            .into(),
                    );
                }
                self.perception = m;
            }
            "bev_channel" => {
                let c = v
                    .as_str()
                    .filter(|c| *c == "mu" || *c == "nu")
                    .ok_or_else(|| {
                        format!("parameter bev_channel: expected \"mu\" or \"nu\", got {v}")
                    })?;
                self.bev_channel = c.to_owned();
            }
            other => return Err(format!("unknown parameter {other:?}")),
        }
        Ok(())
    }
}

/// Mission states of docs/protocol.md.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MissionState {
    /// Nothing running.
    Idle,
    /// Driving to the active waypoint.
    Running,
    /// Stopped; resume continues.
    Paused,
    /// Every waypoint reached.
    Reached,
    /// Gave up.
    Failed,
    /// Stopped by the operator.
    Aborted,
}

impl MissionState {
    fn as_str(self) -> &'static str {
        match self {
            Self::Idle => "idle",
            Self::Running => "running",
            Self::Paused => "paused",
            Self::Reached => "reached",
            Self::Failed => "failed",
            Self::Aborted => "aborted",
        }
    }
}

#[derive(Debug, Clone)]
struct Waypoint {
    lla: LatLonAlt,
    enu: [f64; 2],
    reached: bool,
}

#[derive(Debug)]
struct Controller {
    id: ClientId,
    name: String,
    last_seen: Instant,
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
    estimator: standin::Estimator,
    estimate: Result<standin::Estimate, String>,
    truth_pose: Option<Pose2>,
    last_frame: Option<Box<Frame>>,
    map: Option<(u64, PlacedMap)>,
    clearance: Clearance,
    plan: Option<standin::Plan>,
    command: Command,
    stop_reason: Option<String>,
    waypoints: Vec<Waypoint>,
    state: MissionState,
    mission_reason: Option<String>,
    active: usize,
    track: Vec<[f64; 2]>,
    controller: Option<Controller>,
    clients: BTreeMap<ClientId, String>,
    estop: bool,
    collisions: u32,
    speed_mps: f64,
    next_tick: [u64; 7],
    started: Instant,
    mission_dirty: bool,
}

impl Pipeline {
    /// Builds a pipeline over a source; returns it with the channel registry (for the sinks)
    /// and the handle (for the network).
    pub fn new(source: Box<dyn Source>, cfg: Config) -> (Self, Registry, Handle) {
        let mut registry = Registry::default();
        let ch = Channels::register(&mut registry);
        let (tx, rx) = mpsc::channel();
        let handle = Handle {
            tx,
            stop: Arc::new(AtomicBool::new(false)),
        };
        let datum = source.datum();
        let params = Params {
            clearance_k: 3,
            weights: Weights::default(),
            camera_quality: 70,
            perception: cfg.perception,
            bev_channel: "mu".into(),
        };
        let p = Self {
            source,
            sinks: Vec::new(),
            ch,
            datum,
            rx,
            handle: handle.clone(),
            params,
            estimator: standin::Estimator::default(),
            estimate: Err("starting".into()),
            truth_pose: None,
            last_frame: None,
            map: None,
            clearance: Clearance::default(),
            plan: None,
            command: Command::STOP,
            stop_reason: None,
            waypoints: Vec::new(),
            state: MissionState::Idle,
            mission_reason: None,
            active: 0,
            track: Vec::new(),
            controller: None,
            clients: BTreeMap::new(),
            estop: false,
            collisions: 0,
            speed_mps: 0.0,
            next_tick: [0; 7],
            started: Instant::now(),
            mission_dirty: true,
            cfg,
        };
        (p, registry, handle)
    }

    /// Adds a sink (before [`Pipeline::run`]).
    pub fn add_sink(&mut self, sink: Box<dyn Sink>) {
        self.sinks.push(sink);
    }

    /// Sets the mission to the scenario's own waypoints (headless runs).
    pub fn use_default_waypoints(&mut self) {
        let wps = self.source.default_waypoints();
        let _ = self.set_waypoints_lla(&wps);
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
        let mut events = Vec::new();
        while !self.handle.stopping() {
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
        if self.estop || self.state != MissionState::Running {
            Command::STOP
        } else {
            self.command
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
                if let Ok(e) = self.datum.to_enu(fix) {
                    self.estimator.gnss(t_ns, e.east_m, e.north_m);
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
                self.estimator.imu(t_ns, yaw_rad);
                let raw = json!({"t_ns": t_ns, "roll_rad": roll_rad, "pitch_rad": pitch_rad,
                    "yaw_rad": yaw_rad});
                self.emit(self.ch.raw_imu, t_ns, schemas::encode_json(&raw));
            }
            Sensor::Applied { t_ns, command } => {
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
            Tick::Control => self.tick_control(now),
            Tick::Pose => self.tick_pose(now),
            Tick::State => self.tick_state(now),
            Tick::Mission => self.publish_mission(now),
            Tick::Diagnostics => self.tick_diagnostics(now),
        }
    }

    fn tick_estimate(&mut self, now: u64) {
        self.estimate = self.estimator.estimate(now);
        let v = match &self.estimate {
            Ok(e) => {
                let lla = self.lla(e.pose.x_m, e.pose.y_m);
                json!({"t_ns": now, "pose": pose_json(e.pose), "lat_deg": lla.map(|l| l.lat_deg),
                    "lon_deg": lla.map(|l| l.lon_deg), "mu": e.traction.mu, "nu": e.traction.nu,
                    "dtheta_rad": e.dtheta_rad, "input_t_ns": e.t_ns, "quality": 1.0, "solve_ms": 0.0, "iterations": 0,
                    "ok": true,
                    "reason": "stand-in estimate (GNSS position + IMU yaw, μ = ν = 1) until \
                               nav::estimate lands"})
            }
            Err(r) => json!({"t_ns": now, "pose": null, "mu": null, "nu": null,
                "dtheta_rad": null, "ok": false, "reason": r}),
        };
        self.emit(self.ch.rhe_estimate, now, schemas::encode_json(&v));
    }

    fn tick_map(&mut self, now: u64) {
        let Ok(est) = &self.estimate else {
            return;
        };
        let pose = est.pose;
        let grid = BevGrid::PAPER;
        // Perception: until nav::perceive lands, both modes come from the sim's truth map;
        // `geometric` keeps only occupancy (μ = ν = 0 where blocked, 1 elsewhere), as the
        // paper's geometric baseline does.
        let Some(mut raw) = self.source.truth_map(pose, &grid) else {
            return;
        };
        if self.params.perception == PerceptionMode::Geometric {
            let (mu, nu): (Vec<f32>, Vec<f32>) = raw
                .mu()
                .iter()
                .map(|&m| if m < 0.05 { (0.0, 0.0) } else { (1.0, 1.0) })
                .unzip();
            if let Ok(m) = BevMap::from_channels(grid, mu, nu) {
                raw = m;
            }
        }
        let mut cleared = BevMap::filled(grid, 0.0, 0.0);
        if let Err(e) = self
            .clearance
            .apply(&raw, self.params.clearance_k, &mut cleared)
        {
            self.stop_reason = Some(format!("clearance failed: {e}"));
            return;
        }
        let corner = pose.compose(&Pose2::new(grid.x.min_m, grid.y.min_m, 0.0));
        let g = schemas::float_grid(
            now,
            "world",
            schemas::pose(corner.x_m, corner.y_m, corner.yaw_rad),
            &grid,
            &[("mu", cleared.mu()), ("nu", cleared.nu())],
        );
        self.emit(self.ch.bev_grid, now, schemas::encode_proto(&g));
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
            let corner = truth.compose(&Pose2::new(grid.x.min_m, grid.y.min_m, 0.0));
            let g = schemas::float_grid(
                now,
                "world",
                schemas::pose(corner.x_m, corner.y_m, corner.yaw_rad),
                &grid,
                &[("mu", tm.mu()), ("nu", tm.nu())],
            );
            self.emit(self.ch.truth_bev, now, schemas::encode_proto(&g));
        }
        self.map = Some((
            now,
            PlacedMap {
                map: cleared,
                world_from_ego: pose,
            },
        ));
    }

    fn tick_control(&mut self, now: u64) {
        let started = Instant::now();
        let reason = self.control_step(now);
        self.stop_reason = reason.clone();
        if reason.is_some() {
            self.command = Command::STOP;
        }
        let timing_ms = started.elapsed().as_secs_f64() * 1e3;
        let applied = self.applied_command();
        let stop = reason.or_else(|| {
            if self.estop {
                Some("e-stop engaged".into())
            } else if self.state != MissionState::Running {
                Some(format!("mission {}", self.state.as_str()))
            } else {
                None
            }
        });
        if let Some(p) = self.plan.take() {
            let v = json!({"t_ns": now,
                "command": {"v_mps": applied.v_mps, "omega_radps": applied.omega_radps},
                "best": p.best, "timing_ms": timing_ms, "stop_reason": stop,
                "rollouts": p.rollouts.iter().map(|r| json!({"w": r.weight, "xy": r.xy}))
                    .collect::<Vec<_>>()});
            self.emit(self.ch.mppi_plan, now, schemas::encode_json(&v));
            let total: f64 = p.critics.iter().map(|c| c.2).sum();
            let v = json!({"t_ns": now, "total": total, "critics": p.critics.iter()
                .map(|(n, w, c)| json!({"name": n, "enabled": true, "weight": w, "cost": c}))
                .collect::<Vec<_>>()});
            self.emit(self.ch.mppi_critics, now, schemas::encode_json(&v));
            let scene = rollouts_scene(now, &p);
            self.emit(self.ch.mppi_rollouts, now, schemas::encode_proto(&scene));
            self.plan = Some(p);
        }
    }

    /// Runs the controller when a mission runs; returns why the command must be zero.
    fn control_step(&mut self, now: u64) -> Option<String> {
        if self.state != MissionState::Running {
            return None;
        }
        let est = match &self.estimate {
            Ok(e) => *e,
            Err(r) => return Some(format!("no estimate: {r}")),
        };
        let Some((map_t, map)) = &self.map else {
            return Some("no map yet".into());
        };
        if now.saturating_sub(*map_t) > 1_000_000_000 {
            return Some(format!(
                "stale map: {:.1} s old",
                now.saturating_sub(*map_t) as f64 * 1e-9
            ));
        }
        // Mission progress: advance past reached waypoints.
        while let Some(wp) = self.waypoints.get(self.active) {
            let d = (wp.enu[0] - est.pose.x_m).hypot(wp.enu[1] - est.pose.y_m);
            if d > REACH_M {
                break;
            }
            if let Some(w) = self.waypoints.get_mut(self.active) {
                w.reached = true;
            }
            self.active += 1;
            self.mission_dirty = true;
        }
        let Some(target) = self.waypoints.get(self.active).map(|w| w.enu) else {
            self.state = MissionState::Reached;
            self.mission_reason = Some("every waypoint reached".into());
            self.mission_dirty = true;
            self.command = Command::STOP;
            return None;
        };
        match standin::control(est.pose, target, map, &self.params.weights) {
            Ok(plan) => {
                self.command = plan.command;
                let reason = plan.stop_reason.clone();
                self.plan = Some(plan);
                reason
            }
            Err(e) => Some(format!("controller: {e}")),
        }
    }

    fn tick_pose(&mut self, now: u64) {
        let Ok(est) = &self.estimate else {
            return;
        };
        let p = est.pose;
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
        let pose = self.estimate.as_ref().ok().map(|e| e.pose);
        let lla = pose.and_then(|p| self.lla(p.x_m, p.y_m));
        let c = self.applied_command();
        let o = self.datum.origin();
        let v = json!({"t_ns": now, "pose": pose.map(pose_json), "lat_deg": lla.map(|l| l.lat_deg),
            "lon_deg": lla.map(|l| l.lon_deg), "speed_mps": self.speed_mps,
            "command": {"v_mps": c.v_mps, "omega_radps": c.omega_radps},
            "collisions": self.collisions, "perception_mode": self.params.perception.as_str(),
            "datum": {"lat_deg": o.lat_deg, "lon_deg": o.lon_deg, "alt_m": o.alt_m}});
        self.emit(self.ch.robot_state, now, schemas::encode_json(&v));
        if self.mission_dirty {
            self.publish_mission(now);
        }
    }

    fn publish_mission(&mut self, now: u64) {
        self.mission_dirty = false;
        let pose = self.estimate.as_ref().ok().map(|e| e.pose);
        let dist = pose.and_then(|p| {
            self.waypoints
                .get(self.active)
                .map(|w| (w.enu[0] - p.x_m).hypot(w.enu[1] - p.y_m))
        });
        let v = json!({"state": self.state.as_str(), "reason": self.mission_reason,
            "waypoints": self.waypoints.iter().map(|w| json!({"lat_deg": w.lla.lat_deg,
                "lon_deg": w.lla.lon_deg, "x_m": w.enu[0], "y_m": w.enu[1],
                "reached": w.reached})).collect::<Vec<_>>(),
            "active_index": self.active, "distance_to_next_m": dist,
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
            .waypoints
            .iter()
            .enumerate()
            .map(|(i, w)| {
                json!({"type": "Feature", "geometry": {"type": "Point",
                    "coordinates": [w.lla.lon_deg, w.lla.lat_deg]},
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
        let dropped: Vec<Value> = self
            .sinks
            .iter()
            .map(|s| {
                json!({"name": format!("sink {}", s.name()), "level": 0,
                "message": format!("{} dropped", s.dropped())})
            })
            .collect();
        let mut items = vec![
            json!({"name": "source", "level": 0, "message": self.source.describe()}),
            json!({"name": "perception", "level": 1, "message": format!(
                "{} map from the sim's truth (stand-in until nav::perceive lands)",
                self.params.perception.as_str())}),
        ];
        items.extend(dropped);
        if let Err(r) = &self.estimate {
            items.push(json!({"name": "estimate", "level": 2, "message": r}));
        }
        let v = json!({"t_ns": now, "items": items, "stop_reason": self.stop_reason,
            "map_age_ms": map_age_ms, "estimate_ok": self.estimate.is_ok(),
            "wall_s": self.started.elapsed().as_secs_f64()});
        self.emit(self.ch.diagnostics, now, schemas::encode_json(&v));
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

    fn check_deadman(&mut self) {
        if self.state != MissionState::Running {
            return;
        }
        let silent = self.controller.as_ref().map(|c| c.last_seen.elapsed());
        let why = match silent {
            None => Some("no controller holds the lease".to_owned()),
            Some(s) if s > self.cfg.deadman => Some(format!(
                "deadman: the controller's link was silent for {:.1} s (limit {:.1} s)",
                s.as_secs_f64(),
                self.cfg.deadman.as_secs_f64()
            )),
            Some(_) => None,
        };
        if let Some(why) = why {
            self.pause(&why);
        }
    }

    fn pause(&mut self, why: &str) {
        self.command = Command::STOP;
        if self.state == MissionState::Running {
            self.state = MissionState::Paused;
        }
        self.mission_reason = Some(why.to_owned());
        self.stop_reason = Some(why.to_owned());
        self.mission_dirty = true;
        let now = self.source.now_ns();
        self.publish_mission(now);
    }

    fn on_request(&mut self, client: ClientId, op: Op) -> Reply {
        if let Some(c) = self.controller.as_mut()
            && c.id == client
        {
            c.last_seen = Instant::now();
        }
        match op {
            Op::Connected(name) => {
                self.clients.insert(client, name);
                Reply::Done
            }
            Op::Disconnected => {
                self.clients.remove(&client);
                if self.controller.as_ref().is_some_and(|c| c.id == client) {
                    let name = self.controller.take().map(|c| c.name).unwrap_or_default();
                    if self.state == MissionState::Running {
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
        for (n, v) in &list {
            if let Err(e) = next.set(n, v, false) {
                return Reply::Error(e);
            }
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
                self.controller = Some(Controller {
                    id: client,
                    name: who.clone(),
                    last_seen: Instant::now(),
                });
                self.mission_dirty = true;
                json!({"ok": true, "controller": who})
            }
            "/control/release" => {
                self.need_lease(client)?;
                self.controller = None;
                if self.state == MissionState::Running {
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
            "/mission/set_waypoints" => {
                self.need_lease(client)?;
                if self.state == MissionState::Running {
                    return Err(
                        "/mission/set_waypoints: the mission is running; pause or abort \
                                it first"
                            .into(),
                    );
                }
                let wps = parse_waypoints(req)?;
                let n = self.set_waypoints_lla(&wps)?;
                json!({"ok": true, "count": n})
            }
            "/mission/start" => {
                self.need_lease(client)?;
                if self.estop {
                    return Err("/mission/start: the e-stop is engaged; release it first".into());
                }
                if self.waypoints.is_empty() {
                    return Err("/mission/start: no waypoints; call /mission/set_waypoints".into());
                }
                if self.state == MissionState::Running {
                    return Err("/mission/start: already running".into());
                }
                for w in &mut self.waypoints {
                    w.reached = false;
                }
                self.active = 0;
                self.track.clear();
                self.state = MissionState::Running;
                self.mission_reason = None;
                self.mission_dirty = true;
                json!({"ok": true, "state": "running"})
            }
            "/mission/pause" => {
                self.need_lease(client)?;
                if self.state != MissionState::Running {
                    return Err(format!(
                        "/mission/pause: mission is {}",
                        self.state.as_str()
                    ));
                }
                self.pause("paused by the operator");
                json!({"ok": true, "state": "paused"})
            }
            "/mission/resume" => {
                self.need_lease(client)?;
                if self.state != MissionState::Paused {
                    return Err(format!(
                        "/mission/resume: mission is {}, not paused",
                        self.state.as_str()
                    ));
                }
                if self.estop {
                    return Err("/mission/resume: the e-stop is engaged; release it first".into());
                }
                self.state = MissionState::Running;
                self.mission_reason = None;
                self.mission_dirty = true;
                json!({"ok": true, "state": "running"})
            }
            "/mission/use_scenario_waypoints" => {
                self.need_lease(client)?;
                if self.state == MissionState::Running {
                    return Err(
                        "/mission/use_scenario_waypoints: the mission is running; pause \
                                or abort it first"
                            .into(),
                    );
                }
                let wps = self.source.default_waypoints();
                let n = self.set_waypoints_lla(&wps)?;
                json!({"ok": true, "count": n})
            }
            "/mission/abort" => {
                self.need_lease(client)?;
                self.state = MissionState::Aborted;
                self.command = Command::STOP;
                self.mission_reason = Some("aborted by the operator".into());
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
        let mut out = Vec::with_capacity(wps.len());
        for (i, w) in wps.iter().enumerate() {
            let e = self
                .datum
                .to_enu(*w)
                .map_err(|e| format!("waypoint {i}: {e}"))?;
            let d = e.east_m.hypot(e.north_m);
            if !d.is_finite() || d > 5_000.0 {
                return Err(format!(
                    "waypoint {i}: {:.1} km from the datum (limit 5 km)",
                    d / 1000.0
                ));
            }
            out.push(Waypoint {
                lla: *w,
                enu: [e.east_m, e.north_m],
                reached: false,
            });
        }
        let n = out.len();
        self.waypoints = out;
        self.active = 0;
        self.state = MissionState::Idle;
        self.mission_reason = None;
        self.mission_dirty = true;
        let now = self.source.now_ns();
        let geojson = self.geojson().to_string();
        self.note(&Note::MissionPlan { t_ns: now, geojson });
        Ok(n)
    }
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

fn rollouts_scene(t_ns: u64, p: &standin::Plan) -> fg::SceneUpdate {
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
    let wmax = p
        .rollouts
        .iter()
        .map(|r| r.weight)
        .fold(1e-12_f64, f64::max);
    let mut lines: Vec<fg::LinePrimitive> = p
        .rollouts
        .iter()
        .map(|r| {
            let s = r.weight / wmax;
            line(&r.xy, [1.0 - s, s, 0.2, 0.3 + 0.5 * s], 0.02)
        })
        .collect();
    lines.push(line(&p.best, [0.1, 0.4, 1.0, 1.0], 0.06));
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
            clearance_k: 3,
            weights: Weights::default(),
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
            assert!(p.set(n, &v, false).is_err(), "{n} = {v}");
        }
        assert_eq!(p.clearance_k, 3);
        assert!(p.set("clearance_k", &json!(5), false).is_ok());
        assert_eq!(p.get("clearance_k"), Some(json!(5)));
    }
}
