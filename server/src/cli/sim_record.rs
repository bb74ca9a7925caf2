//! `wayfaster sim record`: a headless recording of the pipeline on the simulator, faster than
//! real time, along the scenario's scripted route (repeated) or a random exploration route.
//! This is how datasets are built. It prints a progress bar on stderr and a one-line summary.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant, SystemTime};

use anyhow::Context as _;
use nav::geo::{Enu, LatLonAlt};
use rand::{Rng, SeedableRng};
use serde_json::{Value, json};

use protocol::Op;

use crate::inbox::Handle;
use crate::pipeline::{Config, Pipeline};
use crate::recording::{RecorderConfig, RecorderSink, SessionInfo, recording_file_name};
use crate::sinks::{Message, Note, Registry, Sink};
use crate::sources::Source;
use crate::sources::sim::{Camera, SimSource};

/// The sun of the camera frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LightingArg {
    /// The renderer's default afternoon sun.
    Fixed,
    /// A sun drawn from `--seed`: any azimuth, elevation 15°–75°, intensity 0.7–1.25.
    Random,
}

/// The route the robot follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Route {
    /// The scenario's own waypoints, lap after lap.
    Scripted,
    /// Random waypoints around the start (from `--seed`).
    Random,
}

#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Scenario to simulate.
    #[arg(long, default_value = "belltower")]
    pub scenario: String,
    /// Robot profile (terrasentia or go1).
    #[arg(long, default_value = "terrasentia")]
    pub robot: String,
    /// Sim seconds to record.
    #[arg(long, default_value_t = 600.0)]
    pub duration_s: f64,
    /// Seed of the world, the sensor noise and the random route.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output file (default: recordings/<UTC time>-<scenario>.mcap).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Route: scripted (the scenario's waypoints, repeated) or random exploration.
    #[arg(long, value_enum, default_value_t = Route::Scripted)]
    pub route: Route,
    /// Map source: geometric, oracle or learned (with `--model`).
    #[arg(long, default_value = "geometric")]
    pub perception: String,
    /// The learned mode's model, with its `.image`, `.compress` and `.fusion` parts beside it
    /// (default: `WAYFASTER_MODEL`, else `models/lite.onnx` here or in the repository).
    #[arg(long, default_value_os_t = crate::perception::default_model())]
    pub model: PathBuf,
    /// Sim seconds per wall second (0 = as fast as possible).
    #[arg(long, default_value_t = 0.0)]
    pub speed: f64,
    /// The sun: fixed, or random per recording (from `--seed`).
    #[arg(long, value_enum, default_value_t = LightingArg::Random)]
    pub lighting: LightingArg,
    /// Drive like an operator collecting data rather than a careful controller: no reward for
    /// traversable ground, no clearance margin, and (with `--perception oracle`) a map without
    /// the trunks and walls, so the robot crosses mud and grass and now and then pushes
    /// against an obstacle: experience that the labeller turns into low μ and ν. In any mode a
    /// waypoint the mission fails on (a stall) is skipped and the route goes on; exploring, the
    /// robot first backs off to a point 3 m behind it, and the oracle map then shows the
    /// obstacles near where it hit something.
    #[arg(long)]
    pub explore: bool,
    /// Seconds without progress after which a waypoint fails and the route goes on (an
    /// exploring drive that hits a wall pushes this long: its μ ≈ 0 experience).
    #[arg(long, default_value_t = nav::mission::MissionConfig::WHEELED.stall_timeout_s)]
    pub stall_timeout_s: f64,
    /// Print progress as plain lines (`progress t_s=… messages=…`) instead of a bar.
    #[arg(long)]
    pub plain_progress: bool,
}

/// Client id the headless run controls the pipeline under (the WebSocket hub counts from 1).
pub(crate) const HEADLESS_CLIENT: u64 = u64::MAX - 1;

/// Random waypoints within `radius_m` of `centre` (ENU), as lat/lon.
fn random_route(
    source: &SimSource,
    centre: (f64, f64),
    radius_m: f64,
    n: usize,
    seed: u64,
) -> Vec<LatLonAlt> {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed ^ 0x0077_a9e0);
    let datum = source.datum();
    (0..n)
        .filter_map(|_| {
            let r = radius_m * rng.random::<f64>().sqrt();
            let a = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            datum
                .to_geodetic(Enu {
                    east_m: centre.0 + r * a.cos(),
                    north_m: centre.1 + r * a.sin(),
                    up_m: 0.0,
                })
                .ok()
        })
        .collect()
}

/// The route's waypoints: the scripted ones repeated up to 200, or 200 random ones.
fn route(args: &Args, source: &SimSource) -> anyhow::Result<Vec<LatLonAlt>> {
    let scripted = source.default_waypoints();
    match args.route {
        Route::Scripted if !scripted.is_empty() => Ok(scripted
            .iter()
            .cycle()
            .take((200 / scripted.len()).max(1) * scripted.len())
            .copied()
            .collect()),
        _ => {
            let datum = source.datum();
            let enu: Vec<Enu> = scripted
                .iter()
                .filter_map(|w| datum.to_enu(*w).ok())
                .collect();
            let (cx, cy, radius) = if enu.is_empty() {
                (0.0, 0.0, 20.0)
            } else {
                let n = enu.len() as f64;
                let cx = enu.iter().map(|e| e.east_m).sum::<f64>() / n;
                let cy = enu.iter().map(|e| e.north_m).sum::<f64>() / n;
                let r = enu
                    .iter()
                    .map(|e| (e.east_m - cx).hypot(e.north_m - cy))
                    .fold(10.0, f64::max);
                (cx, cy, r)
            };
            let wps = random_route(source, (cx, cy), radius, 200, args.seed);
            anyhow::ensure!(!wps.is_empty(), "could not place a random route");
            Ok(wps)
        }
    }
}

/// How far behind the robot the exploring driver backs off to after a stall.
const DETOUR_M: f64 = 3.0;

/// The waypoint an exploring driver turns away to after failing on a stall (pinned against a
/// trunk it could not see, say): `DETOUR_M` straight behind it. The robot cannot reverse, so
/// it turns in place and drives off. A stall means it was pushing head-on (a glancing contact
/// slides), so what it hit lies ahead and straight behind is away from it. Without the detour
/// it would push on towards the next waypoint, which often lies beyond the same trunk.
fn detour(datum: &nav::geo::Datum, pose: [f64; 3]) -> Option<Value> {
    let [x_m, y_m, yaw_rad] = pose;
    let w = datum
        .to_geodetic(Enu {
            east_m: x_m - DETOUR_M * yaw_rad.cos(),
            north_m: y_m - DETOUR_M * yaw_rad.sin(),
            up_m: 0.0,
        })
        .ok()?;
    Some(json!({"lat_deg": w.lat_deg, "lon_deg": w.lon_deg}))
}

/// A service request from the headless client.
pub(crate) fn service(name: &str, req: Value) -> Op {
    Op::Service(name.to_owned(), req)
}

/// The headless driver's route: what is left of it, and what a failed waypoint leads to. It
/// runs inside the recorder's sink, on the pipeline's thread, so a restart is queued at the sim
/// time the failure is logged and lands on the next step, whatever the machine's speed: a
/// recording is repeatable.
#[derive(Debug)]
pub(crate) struct Driver {
    pub(crate) handle: Handle,
    pub(crate) datum: nav::geo::Datum,
    /// The waypoints not yet reached or given up on, the active one first.
    pub(crate) remaining: Vec<Value>,
    /// Whether a stall first backs off (exploring drives).
    pub(crate) explore: bool,
    /// Whether the first remaining waypoint is a detour.
    pub(crate) first_is_detour: bool,
    /// A restart is queued: failed states until the mission runs again are the old mission's.
    pub(crate) restarting: bool,
    /// Detours taken, for the summary line.
    pub(crate) detours: Arc<AtomicU64>,
}

impl Driver {
    /// Sends the remaining route and starts it.
    pub(crate) fn start(&self) {
        let wps = json!({"waypoints": self.remaining});
        self.handle
            .tell(HEADLESS_CLIENT, service("/mission/set_waypoints", wps));
        self.handle
            .tell(HEADLESS_CLIENT, service("/mission/start", json!({})));
    }

    /// A mission-state message: a failed mission (a stall) goes on from the waypoint after the
    /// one it failed on; an exploring one first backs off from what stopped it, unless it
    /// stalled on the detour itself.
    pub(crate) fn on_state(&mut self, state: &Value, pose: Option<[f64; 3]>) {
        if state["state"] != "failed" {
            self.restarting = false;
            return;
        }
        let failed = state["active_index"].as_u64().unwrap_or(0) as usize + 1;
        if self.restarting || failed >= self.remaining.len() {
            return;
        }
        let was_detour = std::mem::take(&mut self.first_is_detour) && failed == 1;
        self.remaining.drain(..failed);
        if self.explore
            && !was_detour
            && let Some(p) = pose
            && let Some(d) = detour(&self.datum, p)
        {
            self.detours.fetch_add(1, Ordering::Relaxed);
            self.first_is_detour = true;
            self.remaining.insert(0, d);
        }
        self.start();
        self.restarting = true;
    }
}

/// Forwards to the recorder, remembers the latest log time for the progress bar, and drives
/// the route.
#[derive(Debug)]
struct Progress {
    inner: RecorderSink,
    t_ns: Arc<AtomicU64>,
    messages: Arc<AtomicU64>,
    /// The mission-state channel, once the registry is known.
    mission_channel: Option<u32>,
    driver: Driver,
    /// The sim's true-state channel, once the registry is known (exploring drives only).
    truth_channel: Option<u32>,
    /// The newest true pose (world x, y in metres, yaw in radians), for the detours.
    pose: Option<[f64; 3]>,
}

impl Sink for Progress {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn open(&mut self, registry: &Registry) -> anyhow::Result<()> {
        self.mission_channel = registry.by_topic("/mission/state").map(|c| c.id);
        // Only the exploring driver's detours need the pose.
        if self.driver.explore {
            self.truth_channel = registry.by_topic("/truth/state").map(|c| c.id);
        }
        self.inner.open(registry)
    }
    fn push(&mut self, msg: &Message) {
        self.t_ns.fetch_max(msg.log_time_ns, Ordering::Relaxed);
        self.messages.fetch_add(1, Ordering::Relaxed);
        // The message is recorded before the route reacts to it.
        self.inner.push(msg);
        if Some(msg.channel) == self.mission_channel
            && let Ok(v) = serde_json::from_slice::<Value>(&msg.data)
        {
            self.driver.on_state(&v, self.pose);
        }
        if Some(msg.channel) == self.truth_channel
            && let Ok(v) = serde_json::from_slice::<Value>(&msg.data)
            && let (Some(x), Some(y), Some(yaw)) = (
                v["pose"]["x_m"].as_f64(),
                v["pose"]["y_m"].as_f64(),
                v["pose"]["yaw_rad"].as_f64(),
            )
        {
            self.pose = Some([x, y, yaw]);
        }
    }
    fn note(&mut self, note: &Note) {
        self.inner.note(note);
    }
    fn dropped(&self) -> u64 {
        self.inner.dropped()
    }
    fn problem(&self) -> Option<String> {
        self.inner.problem()
    }
    fn close(&mut self) -> anyhow::Result<()> {
        self.inner.close()?;
        if let Some(s) = self.inner.stats() {
            let mb = s.file_bytes as f64 / 1e6;
            let minutes = (s.duration_s() / 60.0).max(1e-9);
            eprintln!(
                "recorder: {} chunks, largest {} kB uncompressed, longest flush wait {} ms, \
                 {:.2} MB/min, {} dropped",
                s.chunks,
                s.max_chunk_bytes / 1000,
                s.max_flush_wait.as_millis(),
                mb / minutes,
                self.inner.dropped()
            );
        }
        Ok(())
    }
}

/// The sun for this recording.
fn lighting(arg: LightingArg, seed: u64) -> sim::Lighting {
    match arg {
        LightingArg::Fixed => sim::Lighting::default(),
        LightingArg::Random => {
            let mut rng = rand_pcg::Pcg64::seed_from_u64(seed ^ 0x5a11_c0de);
            sim::Lighting::from_unit([rng.random(), rng.random(), rng.random()])
        }
    }
}

fn bar(done: f64, width: usize) -> String {
    let n = ((done.clamp(0.0, 1.0)) * width as f64).round() as usize;
    format!("{}{}", "#".repeat(n), "-".repeat(width - n))
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    if !(args.duration_s.is_finite() && args.duration_s > 0.0 && args.duration_s <= 86_400.0) {
        anyhow::bail!("--duration-s {}: must be in (0, 86400]", args.duration_s);
    }
    if !(args.speed.is_finite() && args.speed >= 0.0) {
        anyhow::bail!("--speed {}: must be a finite number ≥ 0", args.speed);
    }
    if !(args.stall_timeout_s.is_finite() && args.stall_timeout_s > 0.0) {
        anyhow::bail!(
            "--stall-timeout-s {}: must be a finite number > 0",
            args.stall_timeout_s
        );
    }
    let (perception, learned) =
        crate::perception::start_up(Some(&args.perception), &args.model, args.speed > 0.0, false)?;
    let mut source = SimSource::new(
        &args.scenario,
        &args.robot,
        args.seed,
        Camera::for_speed(args.speed),
    )
    .with_context(|| format!("starting the simulator on scenario {}", args.scenario))?;
    let lighting = lighting(args.lighting, args.seed);
    source.set_lighting(lighting);
    source.hide_obstacles_from_oracle(args.explore);
    let waypoints = route(args, &source)?;
    let datum = source.datum();
    let out = args.out.clone().unwrap_or_else(|| {
        Path::new("recordings").join(recording_file_name(SystemTime::now(), &args.scenario))
    });
    let session = SessionInfo {
        scenario: args.scenario.clone(),
        robot: args.robot.clone(),
        seed: Some(args.seed),
        mode: "sim-record".into(),
    };
    let recorder = RecorderSink::create(&out, &session, RecorderConfig::default())?;
    let t_ns = Arc::new(AtomicU64::new(0));
    let messages = Arc::new(AtomicU64::new(0));
    let cfg = Config {
        speed: args.speed,
        perception,
        // The headless controller beats every 100 ms; the deadman only guards a stall.
        deadman: Duration::from_secs(30),
        seed: args.seed,
        duration_ns: Some((args.duration_s * 1e9) as u64),
    };
    let (mut pipeline, registry, handle) = Pipeline::new(Box::new(source), cfg)?;
    pipeline.set_learned(learned);
    // A batch run wants throughput, not a control loop that never waits: MPPI on every core.
    pipeline.set_control_threads(std::thread::available_parallelism().map_or(1, |n| n.get()));
    pipeline.set_stall_timeout_s(args.stall_timeout_s);
    let wps: Vec<Value> = waypoints
        .iter()
        .map(|w| json!({"lat_deg": w.lat_deg, "lon_deg": w.lon_deg}))
        .collect();
    let detours = Arc::new(AtomicU64::new(0));
    let driver = Driver {
        handle: handle.clone(),
        datum,
        remaining: wps,
        explore: args.explore,
        first_is_detour: false,
        restarting: false,
        detours: Arc::clone(&detours),
    };
    handle.tell(HEADLESS_CLIENT, Op::Connected("sim-record".into()));
    handle.tell(
        HEADLESS_CLIENT,
        service("/control/acquire", json!({"name": "sim-record"})),
    );
    if args.explore {
        handle.tell(
            HEADLESS_CLIENT,
            Op::SetParameters(vec![
                ("w_mu".into(), json!(0.0)),
                ("w_nu".into(), json!(0.0)),
                ("clearance_k".into(), json!(1)),
            ]),
        );
    }
    driver.start();
    pipeline.add_sink(Box::new(Progress {
        inner: recorder,
        t_ns: Arc::clone(&t_ns),
        messages: Arc::clone(&messages),
        mission_channel: None,
        driver,
        truth_channel: None,
        pose: None,
    }));

    let done = Arc::new(AtomicBool::new(false));
    let started = Instant::now();
    let beat = {
        let (handle, done, t_ns, messages) = (
            handle.clone(),
            Arc::clone(&done),
            Arc::clone(&t_ns),
            Arc::clone(&messages),
        );
        let total_s = args.duration_s;
        let plain = args.plain_progress;
        std::thread::spawn(move || {
            let mut last_print = Instant::now();
            while !done.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(100));
                handle.tell(HEADLESS_CLIENT, Op::Activity);
                if last_print.elapsed() >= Duration::from_millis(500) {
                    last_print = Instant::now();
                    let t_s = t_ns.load(Ordering::Relaxed) as f64 * 1e-9;
                    let wall = started.elapsed().as_secs_f64().max(1e-9);
                    let n = messages.load(Ordering::Relaxed);
                    let mut err = std::io::stderr().lock();
                    let _ = if plain {
                        writeln!(err, "progress t_s={t_s:.3} messages={n}")
                    } else {
                        write!(
                            err,
                            "\r[{}] {t_s:6.1}/{total_s:.0} s sim  {:5.1}× real time",
                            bar(t_s / total_s, 30),
                            t_s / wall
                        )
                    };
                    let _ = err.flush();
                }
            }
        })
    };
    let result = pipeline.run(&registry);
    done.store(true, Ordering::Relaxed);
    let _ = beat.join();
    let detours = detours.load(Ordering::Relaxed);
    if !args.plain_progress {
        eprintln!();
    }
    result?;
    let info = crate::recording::reader::read_info(&out)?;
    let wall = started.elapsed().as_secs_f64();
    println!(
        "recorded {}: {:.1} s sim in {:.1} s ({:.1}× real time), {:.1} m, {} messages, {:.1} MB, \
         sun az {:.0}° el {:.0}° ×{:.2}{}",
        out.display(),
        info.duration_s,
        wall,
        info.duration_s / wall.max(1e-9),
        info.distance_m,
        messages.load(Ordering::Relaxed),
        info.size_bytes as f64 / 1e6,
        lighting.sun_azimuth_rad.to_degrees(),
        lighting.sun_elevation_rad.to_degrees(),
        lighting.intensity,
        if args.explore {
            format!(", {detours} stalls backed off")
        } else {
            String::new()
        }
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use clap::Parser;
    use protocol::Op;

    use crate::inbox::Handle;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: super::Args,
    }

    /// The error `sim record` gives for these arguments.
    fn check(extra: &[&str]) -> String {
        let cli = Cli::try_parse_from(std::iter::once("record").chain(extra.iter().copied()))
            .expect("the arguments parse");
        super::main(&cli.args).expect_err("refused").to_string()
    }

    #[test]
    fn the_detour_lies_straight_behind_the_robot() {
        let origin = nav::geo::LatLonAlt::new(40.0, -88.0, 200.0).unwrap();
        let datum = nav::geo::Datum::new(origin).unwrap();
        let yaw_rad = 0.3_f64;
        let w = super::detour(&datum, [10.0, -2.0, yaw_rad]).expect("a detour");
        let at = nav::geo::LatLonAlt::new(
            w["lat_deg"].as_f64().unwrap(),
            w["lon_deg"].as_f64().unwrap(),
            200.0,
        )
        .unwrap();
        let e = datum.to_enu(at).unwrap();
        let (dx, dy) = (e.east_m - 10.0, e.north_m + 2.0);
        assert!((dx.hypot(dy) - super::DETOUR_M).abs() < 1e-3, "{dx} {dy}");
        let back = dy.atan2(dx) - (yaw_rad + std::f64::consts::PI);
        assert!(back.sin().abs() < 1e-3 && back.cos() > 0.0, "{dx} {dy}");
    }

    /// The routes a driver has sent so far: the waypoint count of each `set_waypoints`.
    fn sent_routes(rx: &std::sync::mpsc::Receiver<crate::inbox::Request>) -> Vec<usize> {
        rx.try_iter()
            .filter_map(|r| match r.op {
                Op::Service(name, req) if name == "/mission/set_waypoints" => {
                    req["waypoints"].as_array().map(Vec::len)
                }
                _ => None,
            })
            .collect()
    }

    #[test]
    fn a_stall_restarts_the_route_once_and_backs_off_first_when_exploring() {
        let origin = nav::geo::LatLonAlt::new(40.0, -88.0, 200.0).unwrap();
        let (handle, rx) = Handle::new();
        let detours = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
        let wp = |i: f64| serde_json::json!({"lat_deg": 40.0 + 1e-4 * i, "lon_deg": -88.0});
        let mut driver = super::Driver {
            handle,
            datum: nav::geo::Datum::new(origin).unwrap(),
            remaining: vec![wp(1.0), wp(2.0), wp(3.0)],
            explore: true,
            first_is_detour: false,
            restarting: false,
            detours: std::sync::Arc::clone(&detours),
        };
        let failed_on = |i: u64| serde_json::json!({"state": "failed", "active_index": i});
        let pose = Some([0.0, 0.0, 0.0]);
        driver.on_state(&failed_on(0), pose);
        // The old mission's failed states before the restart lands change nothing.
        driver.on_state(&failed_on(0), pose);
        assert_eq!(sent_routes(&rx), [3], "the detour, then waypoints 2 and 3");
        assert_eq!(driver.remaining[1], wp(2.0));
        driver.on_state(
            &serde_json::json!({"state": "running", "active_index": 0}),
            pose,
        );
        // A stall on the detour itself goes straight on with the route.
        driver.on_state(&failed_on(0), pose);
        assert_eq!(sent_routes(&rx), [2]);
        assert_eq!(driver.remaining, [wp(2.0), wp(3.0)]);
        assert_eq!(detours.load(std::sync::atomic::Ordering::Relaxed), 1);
        // A failure on the last waypoint ends the drive.
        driver.on_state(
            &serde_json::json!({"state": "running", "active_index": 0}),
            pose,
        );
        driver.on_state(&failed_on(1), pose);
        assert!(sent_routes(&rx).is_empty());
    }

    #[test]
    fn a_bad_stall_timeout_is_refused_by_name() {
        for v in ["0", "-1", "NaN", "inf"] {
            let err = check(&[&format!("--stall-timeout-s={v}")]);
            assert!(err.contains("--stall-timeout-s"), "{v}: {err}");
        }
    }
}
