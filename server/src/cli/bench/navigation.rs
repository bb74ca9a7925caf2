//! `wayfaster bench nav`: the paper's Table II on the simulator. Each perception mode drives the
//! scenario's whole course (every waypoint, once) for a number of trials, headless and faster
//! than real time, and the table reports per mode the successes, the mean time of the
//! successful runs, the distance, the interventions (a waypoint the mission gave up on, which an
//! operator would have had to rescue), the collisions and the time spent in tall grass. A run
//! succeeds when it reaches every waypoint with no intervention (and, in `oracle` mode, with no
//! collision: the true map shows every obstacle). Every run's track is drawn over the top-down
//! map to a PNG.
//!
//! `--models A,B` compares models on the course: the learned modes run once per model, each a
//! row `learned:A`, so that a model's evaluation card can carry its navigation figure too.
//!
//! `single-frame` is the WayFAST baseline: the learned network without temporal fusion or
//! occupancy (the newest frame repeated at zero motion), the closest to it we ship.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use nav::geo::Enu;
use serde_json::{Value, json};

use protocol::Op;

use crate::cli::sim_record::{Driver, HEADLESS_CLIENT, service};
use crate::inbox::Handle;
use crate::pipeline::stages::StageFigures;
use crate::pipeline::{Config, Pipeline};
use crate::sinks::{Message, Note, Registry, Sink};
use crate::sources::Source;
use crate::sources::sim::{Camera, SimSource};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[arg(long, default_value = "belltower")]
    scenario: String,
    /// Runs per mode (seeds `--seed`, `--seed` + 1, …).
    #[arg(long, default_value_t = 5)]
    trials: u64,
    /// Modes, comma-separated: learned, geometric, single-frame, oracle.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "learned,geometric,single-frame,oracle"
    )]
    modes: Vec<String>,
    /// Robot profile: terrasentia or go1.
    #[arg(long, default_value = "terrasentia")]
    robot: String,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// A run that has not finished after this much sim time fails.
    #[arg(long, default_value_t = 900.0)]
    max_s: f64,
    /// The learned modes' model.
    #[arg(long, default_value_os_t = crate::perception::default_model())]
    model: PathBuf,
    /// Compare models: the learned modes run once per model (files or names in the model
    /// store, comma-separated), each a row `learned:NAME` (overrides `--model`).
    #[arg(long, value_delimiter = ',')]
    models: Vec<String>,
    /// The picture of every run's track.
    #[arg(long, default_value = "nav-bench.png")]
    out: PathBuf,
}

/// One run's figures.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub(super) struct RunResult {
    mode: String,
    seed: u64,
    success: bool,
    finished: bool,
    pub(super) time_s: f64,
    distance_m: f64,
    interventions: u32,
    collisions: u32,
    tall_grass_s: f64,
    pub(super) waypoints_reached: usize,
    /// When each waypoint was reached (sim time), in the order they were reached.
    waypoint_times_s: Vec<f64>,
    pub(super) wall_s: f64,
    #[serde(skip)]
    track: Vec<[f64; 2]>,
    /// The pipeline's timing per stage.
    #[serde(skip)]
    pub(super) stages: Option<StageFigures>,
}

/// The sink that scores a run and ends it when the mission is over.
#[derive(Debug)]
struct Scorer {
    driver: Driver,
    handle: Handle,
    mission_channel: Option<u32>,
    truth_channel: Option<u32>,
    result: Arc<std::sync::Mutex<RunResult>>,
    last_truth: Option<(u64, [f64; 2])>,
    last_status: String,
    t_ns: Arc<AtomicU64>,
}

/// Tall grass's μ (sim/surface.rs), by which the truth says where the robot is: no other
/// class has it (ν differs by robot, so it is not compared).
const TALL_GRASS_MU: f64 = 0.75;

impl Sink for Scorer {
    fn name(&self) -> &str {
        "bench-nav"
    }
    fn open(&mut self, registry: &Registry) -> anyhow::Result<()> {
        self.mission_channel = registry.by_topic("/mission/state").map(|c| c.id);
        self.truth_channel = registry.by_topic("/truth/state").map(|c| c.id);
        Ok(())
    }
    fn push(&mut self, msg: &Message) {
        self.t_ns.fetch_max(msg.log_time_ns, Ordering::Relaxed);
        let Ok(v) = serde_json::from_slice::<Value>(&msg.data) else {
            return;
        };
        let mut r = match self.result.lock() {
            Ok(r) => r,
            Err(p) => p.into_inner(),
        };
        if Some(msg.channel) == self.truth_channel {
            let (Some(x), Some(y)) = (v["pose"]["x_m"].as_f64(), v["pose"]["y_m"].as_f64()) else {
                return;
            };
            let t = v["t_ns"].as_u64().unwrap_or(msg.log_time_ns);
            if let Some((t0, p0)) = self.last_truth {
                r.distance_m += (x - p0[0]).hypot(y - p0[1]);
                let grass = v["mu"]
                    .as_f64()
                    .is_some_and(|mu| (mu - TALL_GRASS_MU).abs() < 0.02);
                if grass {
                    r.tall_grass_s += t.saturating_sub(t0) as f64 * 1e-9;
                }
            }
            r.collisions = v["collisions"].as_u64().unwrap_or(0) as u32;
            if r.track
                .last()
                .is_none_or(|q| (q[0] - x).hypot(q[1] - y) > 0.2)
            {
                r.track.push([x, y]);
            }
            self.last_truth = Some((t, [x, y]));
        }
        // A mission state that comes after the run ended (the stop takes a step) counts nothing.
        if Some(msg.channel) == self.mission_channel && !r.finished {
            let status = v["state"].as_str().unwrap_or_default().to_owned();
            let reached_now = v["waypoints"]
                .as_array()
                .map_or(0, |w| w.iter().filter(|w| w["reached"] == true).count());
            let t_s = msg.log_time_ns as f64 * 1e-9;
            while r.waypoint_times_s.len() < r.waypoints_reached + reached_now {
                r.waypoint_times_s.push(t_s);
            }
            if status == "failed" && self.last_status != "failed" {
                r.interventions += 1;
            }
            if status == "reached" && !r.finished {
                r.finished = true;
                r.time_s = msg.log_time_ns as f64 * 1e-9;
                r.waypoints_reached += reached_now;
                self.handle.stop();
            }
            if status == "failed" {
                // The driver goes on from the next waypoint; count what this mission reached.
                r.waypoints_reached += reached_now;
                if self.driver.remaining.len() <= 1 {
                    r.finished = true;
                    r.time_s = msg.log_time_ns as f64 * 1e-9;
                    self.handle.stop();
                }
            }
            drop(r);
            let pose = self.last_truth.map(|(_, p)| [p[0], p[1], 0.0]);
            self.driver.on_state(&v, pose);
            self.last_status = status;
        }
    }
    fn note(&mut self, _note: &Note) {}
    fn dropped(&self) -> u64 {
        0
    }
    fn close(&mut self) -> anyhow::Result<()> {
        Ok(())
    }
}

/// Runs one trial.
/// How one run drives: the course, the robot, the model, and the pace.
#[derive(Debug, Clone, Copy)]
pub(super) struct Drive<'a> {
    pub scenario: &'a str,
    pub robot: &'a str,
    pub model: &'a Path,
    /// A run that has not finished after this much sim time ends.
    pub max_s: f64,
    /// Sim seconds per wall second (0: as fast as possible).
    pub speed: f64,
    /// Whether the learned network runs on its own thread (as in a live run) or inline (a
    /// deterministic run).
    pub threaded: bool,
    /// Record the run into this folder, as `wayfaster run` does by default.
    pub record_in: Option<&'a Path>,
}

fn run_one(args: &Args, row: &Row, seed: u64) -> anyhow::Result<RunResult> {
    let drive = Drive {
        scenario: &args.scenario,
        robot: &args.robot,
        model: &row.model,
        max_s: args.max_s,
        speed: 0.0,
        threaded: false,
        record_in: None,
    };
    let mut r = drive_course(&drive, &row.mode, seed)?;
    r.mode.clone_from(&row.label);
    Ok(r)
}

/// One row of the table: a mode, with the model its learned network runs.
#[derive(Debug)]
struct Row {
    /// The table's name of the row: the mode, or `mode:model` when models are compared.
    label: String,
    mode: String,
    model: PathBuf,
}

/// The table's rows: each mode, and each learned mode once per `--models` entry.
fn rows(args: &Args) -> Vec<Row> {
    let mut out = Vec::new();
    for mode in &args.modes {
        let learned = mode == "learned" || mode == "single-frame";
        if learned && !args.models.is_empty() {
            for m in &args.models {
                out.push(Row {
                    label: format!("{mode}:{m}"),
                    mode: mode.clone(),
                    model: crate::perception::resolve_model(Path::new(m)),
                });
            }
        } else {
            out.push(Row {
                label: mode.clone(),
                mode: mode.clone(),
                model: args.model.clone(),
            });
        }
    }
    out
}

/// Drives the scenario's course once in `mode`; returns the run's figures.
pub(super) fn drive_course(args: &Drive<'_>, mode: &str, seed: u64) -> anyhow::Result<RunResult> {
    let perception = if mode == "single-frame" {
        "learned"
    } else {
        mode
    };
    let (perception, mut learned) =
        crate::perception::start_up(Some(perception), args.model, args.threaded, false)?;
    if mode == "single-frame"
        && let Ok(l) = learned.as_mut()
    {
        l.set_single_frame(true);
    }
    if perception.as_str() != perception_name(mode) {
        anyhow::bail!("mode {mode}: perception {perception:?} is not available here");
    }
    let camera = if mode == "oracle" {
        Camera::Off
    } else {
        Camera::for_speed(args.speed)
    };
    let source = SimSource::new(args.scenario, args.robot, seed, camera)
        .with_context(|| format!("starting the simulator on scenario {}", args.scenario))?;
    let datum = source.datum();
    let waypoints: Vec<Value> = source
        .default_waypoints()
        .iter()
        .map(|w| json!({"lat_deg": w.lat_deg, "lon_deg": w.lon_deg}))
        .collect();
    let n_waypoints = waypoints.len();
    let cfg = Config {
        speed: args.speed,
        perception,
        deadman: Duration::from_secs(30),
        seed,
        duration_ns: Some((args.max_s * 1e9) as u64),
    };
    let (mut pipeline, registry, handle) = Pipeline::new(Box::new(source), cfg)?;
    pipeline.set_learned(learned);
    // A batch run wants throughput, not a control loop that never waits: MPPI on every core.
    pipeline.set_control_threads(std::thread::available_parallelism().map_or(1, |n| n.get()));
    if let Some(dir) = args.record_in {
        let session = crate::recording::SessionInfo {
            scenario: args.scenario.to_owned(),
            robot: args.robot.to_owned(),
            seed: Some(seed),
            mode: "live".into(),
        };
        let rec = crate::recording::RecorderSink::in_dir_with(
            dir,
            &session,
            crate::recording::RecorderConfig::default(),
        )?;
        pipeline.add_sink(Box::new(rec));
    }
    let driver = Driver {
        handle: handle.clone(),
        datum,
        remaining: waypoints,
        explore: false,
        first_is_detour: false,
        restarting: false,
        detours: Arc::new(AtomicU64::new(0)),
    };
    handle.tell(HEADLESS_CLIENT, Op::Connected("bench-nav".into()));
    handle.tell(
        HEADLESS_CLIENT,
        service("/control/acquire", json!({"name": "bench-nav"})),
    );
    driver.start();
    let result = Arc::new(std::sync::Mutex::new(RunResult {
        mode: mode.to_owned(),
        seed,
        ..RunResult::default()
    }));
    let t_ns = Arc::new(AtomicU64::new(0));
    pipeline.add_sink(Box::new(Scorer {
        driver,
        handle: handle.clone(),
        mission_channel: None,
        truth_channel: None,
        result: Arc::clone(&result),
        last_truth: None,
        last_status: String::new(),
        t_ns: Arc::clone(&t_ns),
    }));
    let done = Arc::new(AtomicBool::new(false));
    let started = Instant::now();
    let beat = {
        let (handle, done, t_ns) = (handle.clone(), Arc::clone(&done), Arc::clone(&t_ns));
        let max_s = args.max_s;
        let label = format!("{mode} seed {seed}");
        std::thread::spawn(move || {
            let mut last = Instant::now();
            while !done.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(100));
                handle.tell(HEADLESS_CLIENT, Op::Activity);
                if last.elapsed() >= Duration::from_secs(2) {
                    last = Instant::now();
                    let t = t_ns.load(Ordering::Relaxed) as f64 * 1e-9;
                    let n = ((t / max_s).clamp(0.0, 1.0) * 30.0).round() as usize;
                    eprint!(
                        "\r  {label}: [{}{}] {t:.0} s",
                        "#".repeat(n),
                        "-".repeat(30 - n)
                    );
                }
            }
        })
    };
    let outcome = pipeline.run(&registry);
    done.store(true, Ordering::Relaxed);
    let _ = beat.join();
    eprintln!();
    let stages = outcome?;
    let mut r = match result.lock() {
        Ok(r) => r.clone(),
        Err(p) => p.into_inner().clone(),
    };
    r.wall_s = started.elapsed().as_secs_f64();
    r.stages = Some(stages);
    r.waypoints_reached = r.waypoints_reached.min(n_waypoints);
    r.success = r.finished
        && r.interventions == 0
        && r.waypoints_reached == n_waypoints
        && !(mode == "oracle" && r.collisions > 0);
    if !r.finished {
        r.time_s = args.max_s;
    }
    Ok(r)
}

/// A table cell of whole seconds, or a dash when there is no figure.
fn seconds(s: f64) -> String {
    if s.is_finite() {
        format!("{s:.0}")
    } else {
        "–".into()
    }
}

/// The pipeline's perception mode behind a bench mode.
fn perception_name(mode: &str) -> &str {
    if mode == "single-frame" {
        "learned"
    } else {
        mode
    }
}

/// A mode's colour in the picture.
fn colour(row: &str) -> [u8; 3] {
    match row.split(':').next().unwrap_or(row) {
        "learned" => [31, 111, 224],
        "geometric" => [224, 66, 31],
        "single-frame" => [240, 160, 20],
        "oracle" => [150, 50, 230],
        _ => [0, 0, 0],
    }
}

/// Every run's track over the scenario's top-down map.
fn draw(args: &Args, results: &[RunResult]) -> anyhow::Result<()> {
    let scn = sim::Scenario::by_name_or_path(&args.scenario)?;
    let profile = sim::RobotProfile::from_name(&args.robot)?;
    let options = sim::SimOptions {
        render: false,
        ..sim::SimOptions::default()
    };
    let s = sim::Sim::new(&scn, profile, args.seed, options)?;
    let source = SimSource::new(&args.scenario, &args.robot, args.seed, Camera::Off)?;
    let datum = source.datum();
    let wps: Vec<[f64; 2]> = source
        .default_waypoints()
        .iter()
        .filter_map(|w| datum.to_enu(*w).ok())
        .map(|e: Enu| [e.east_m, e.north_m])
        .collect();
    let world = s.world();
    let height_px = 900;
    let mut img = sim::picture::top_down(world, nav::model::Pose2::default(), &wps, height_px);
    let (min_m, max_m) = world.bounds();
    let m_per_px = (max_m[1] - min_m[1]) / f64::from(height_px);
    let to_px = |p: [f64; 2]| [(p[0] - min_m[0]) / m_per_px, (max_m[1] - p[1]) / m_per_px];
    for r in results {
        for w in r.track.windows(2) {
            img.line(to_px(w[0]), to_px(w[1]), 0.9, colour(&r.mode));
        }
    }
    let png = crate::schemas::images::png_rgb(&img.rgb, img.width, img.height);
    std::fs::write(&args.out, png).with_context(|| format!("writing {}", args.out.display()))?;
    Ok(())
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.max_s.is_finite() && args.max_s > 0.0,
        "--max-s {}: must be a positive number",
        args.max_s
    );
    anyhow::ensure!(args.trials >= 1, "--trials must be at least 1");
    for m in &args.modes {
        anyhow::ensure!(
            ["learned", "geometric", "single-frame", "oracle"].contains(&m.as_str()),
            "--modes: {m:?} is not one of learned, geometric, single-frame, oracle"
        );
    }
    let rows = rows(args);
    for row in &rows {
        anyhow::ensure!(
            row.mode == "oracle" || row.mode == "geometric" || row.model.is_file(),
            "{}: no model file {} (a file, or a name in the model store)",
            row.label,
            row.model.display()
        );
    }
    let mut results = Vec::new();
    for row in &rows {
        for k in 0..args.trials {
            let seed = args.seed + k;
            let r = run_one(args, row, seed)?;
            let mode = &row.label;
            eprintln!(
                "  {mode} seed {seed}: {} in {:.0} s, {:.0} m, {} interventions, {} collisions, \
                 {:.0} s in tall grass ({:.0} s wall)",
                if r.success { "success" } else { "failure" },
                r.time_s,
                r.distance_m,
                r.interventions,
                r.collisions,
                r.tall_grass_s,
                r.wall_s
            );
            results.push(r);
        }
    }
    draw(args, &results)?;
    println!(
        "| mode | success | mean time of successes (s) | to waypoint 1 (s) | distance (m) | \
         interventions | collisions | tall grass (s) |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    let mut summary = Vec::new();
    for row in &rows {
        let mode = &row.label;
        let runs: Vec<&RunResult> = results.iter().filter(|r| &r.mode == mode).collect();
        let ok: Vec<&&RunResult> = runs.iter().filter(|r| r.success).collect();
        let mean = |f: &dyn Fn(&RunResult) -> f64, set: &[&RunResult]| {
            if set.is_empty() {
                f64::NAN
            } else {
                set.iter().map(|r| f(r)).sum::<f64>() / set.len() as f64
            }
        };
        let ok_runs: Vec<&RunResult> = ok.iter().map(|r| **r).collect();
        let time = mean(&|r| r.time_s, &ok_runs);
        // The first leg is the one through (or round) the tall grass on belltower.
        let first_leg = mean(
            &|r| r.waypoint_times_s.first().copied().unwrap_or(f64::NAN),
            &ok_runs,
        );
        let dist = mean(&|r| r.distance_m, &runs);
        let interventions: u32 = runs.iter().map(|r| r.interventions).sum();
        let collisions: u32 = runs.iter().map(|r| r.collisions).sum();
        let grass = mean(&|r| r.tall_grass_s, &runs);
        println!(
            "| {mode} | {}/{} | {} | {} | {dist:.0} | {interventions} | {collisions} | \
             {grass:.0} |",
            ok.len(),
            runs.len(),
            seconds(time),
            seconds(first_leg),
        );
        summary.push(json!({
            "mode": mode, "model": (row.mode != "oracle" && row.mode != "geometric").then_some(&row.model), "success": ok.len(), "trials": runs.len(),
            "mean_time_s": time.is_finite().then_some(time),
            "mean_first_leg_s": first_leg.is_finite().then_some(first_leg),
            "mean_distance_m": dist,
            "interventions": interventions, "collisions": collisions,
            "mean_tall_grass_s": grass,
            "collisions_per_run": runs.iter().map(|r| r.collisions).collect::<Vec<_>>(),
        }));
    }
    eprintln!("tracks drawn to {}", args.out.display());
    super::print_summary(&json!({
        "bench": "nav", "scenario": args.scenario, "robot": args.robot,
        "modes": summary, "runs": results,
    }));
    Ok(())
}

#[cfg(test)]
mod tests {
    use clap::Parser as _;

    use super::*;

    #[derive(Debug, clap::Parser)]
    struct Cli {
        #[command(flatten)]
        args: Args,
    }

    #[test]
    fn models_make_one_learned_row_each_and_leave_the_other_modes_alone() {
        let cli = Cli::parse_from([
            "bench",
            "--modes",
            "learned,geometric,single-frame",
            "--models",
            "a/x.onnx,y",
        ]);
        let labels: Vec<String> = rows(&cli.args).into_iter().map(|r| r.label).collect();
        assert_eq!(
            labels,
            [
                "learned:a/x.onnx",
                "learned:y",
                "geometric",
                "single-frame:a/x.onnx",
                "single-frame:y"
            ]
        );
        let plain = Cli::parse_from(["bench", "--modes", "learned,oracle"]);
        let rows = rows(&plain.args);
        assert_eq!(rows[0].label, "learned");
        assert_eq!(rows[0].model, plain.args.model);
        assert_eq!(colour("learned:a/x.onnx"), colour("learned"));
    }
}
