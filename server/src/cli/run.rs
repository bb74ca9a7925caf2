//! `wayfaster run`: the main job, the pipeline on the simulator (or, with `--robot ros2`, on a
//! live robot over ROS 2) with the console served over HTTP and WebSocket.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use serde_json::json;

use crate::http::{self, AppState};
use crate::inbox::Handle;
use crate::pipeline::{Config, Pipeline};
use crate::sinks::Sink;
use crate::sinks::ws::{Hub, WsSink};
use crate::sources::Source;
use crate::sources::ros2::Ros2Source;
use crate::sources::sim::{Camera, SimSource};
use crate::store::Store;

#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Address and port to serve the console on (plain HTTP: on a shared network bind to
    /// 127.0.0.1 behind a TLS reverse proxy, see the README).
    #[arg(long, default_value = "0.0.0.0:8080")]
    pub bind: SocketAddr,
    /// Scenario to simulate.
    #[arg(long, default_value = "belltower")]
    pub scenario: String,
    /// Robot profile of the simulator (terrasentia or go1), or `ros2` for a live robot over
    /// ROS 2 described by `--robot-config`.
    #[arg(long, default_value = "terrasentia")]
    pub robot: String,
    /// The robot file of `--robot ros2` (topics, frames, profile, extrinsics, command limits;
    /// see robots/).
    #[arg(long)]
    pub robot_config: Option<PathBuf>,
    /// Access token; else the environment's WAYFASTER_TOKEN; else a fresh random one.
    #[arg(long)]
    pub token: Option<String>,
    /// Map source: learned, geometric or oracle (switchable from the console). Default:
    /// learned when the model and ONNX Runtime load, else geometric with a warning.
    #[arg(long)]
    pub perception: Option<String>,
    /// The learned mode's model: a file with its `.image`, `.compress` and `.fusion` parts
    /// beside it, or a model's name in the store (default: `WAYFASTER_MODEL`, else the store's
    /// current model, the shipped `lite` put into an empty store first).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Sim seconds per wall second (0 = as fast as possible).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Seed of the world and the sensor noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Controller silence (seconds) that stops a running mission.
    #[arg(long, default_value_t = 1.0)]
    pub deadman_s: f64,
    /// Stop after this many sim seconds (default: run until Ctrl-C).
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Folder of the recordings (the run's own is written there); default: the environment's
    /// WAYFASTER_RECORDINGS, else `recordings`.
    #[arg(long)]
    pub recordings: Option<PathBuf>,
    /// Do not record this run.
    #[arg(long)]
    pub no_record: bool,
    /// Keep the control loop an ordinary thread (nice 0). By default a paced or live run raises
    /// it (the pipeline's thread and MPPI's workers) to real time (`SCHED_FIFO`) where the
    /// process may, which needs root, `CAP_SYS_NICE` or a real-time limit (`ulimit -r`;
    /// `docker run --ulimit rtprio=10`); `/diagnostics` says which it got.
    #[arg(long)]
    pub no_realtime: bool,
    /// MPPI's threads. 1, the default, runs it on the control loop's own thread, which then
    /// never waits for another thread to wake (measured in docs/reliability.md: on a busy
    /// 2-core virtual machine each such wake-up could take up to a timer tick, 4 ms); more
    /// spread it over a pool of that many, which shortens a control tick on an idle machine.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u16).range(1..=256))]
    pub control_threads: u16,
    /// Free space (MiB) on the recordings' file system below which the run's recording is
    /// finished cleanly and stops; the run goes on and `/diagnostics` says why.
    #[arg(long, default_value_t = crate::recording::writer::MIN_FREE_BYTES_DEFAULT / (1024 * 1024))]
    pub min_free_mib: u64,
    /// Inject a fault, KIND@START+DURATION on the sim clock from the run's start (repeatable):
    /// gnss-dropout, camera-freeze, imu-nan, model-fail, map-stale or link-drop, e.g.
    /// `--fault gnss-dropout@30s+10s`. What the robot does about each is in
    /// docs/reliability.md; `/diagnostics` names the fault while it is on.
    #[arg(long = "fault", value_name = "KIND@START+DURATION")]
    pub faults: Vec<crate::pipeline::faults::Fault>,
    /// Also send the run to Rerun: `save:FILE.rrd` writes an `.rrd` as the run goes; `serve`
    /// serves Rerun's gRPC on 127.0.0.1:9876 and its web viewer on :9877 (`serve:HOST:PORT`
    /// for another address; the viewer takes PORT + 1). A slow viewer or disk never slows the
    /// run: the sink drops (counted in `/diagnostics`).
    #[arg(long, value_name = "save:FILE.rrd | serve[:HOST:PORT]")]
    pub rerun: Option<crate::export::rerun::live::Target>,
}

/// A running live session: the pipeline thread and the server's address and token.
#[derive(Debug)]
pub struct Session {
    /// Where the server listens.
    pub addr: SocketAddr,
    /// The access token.
    pub token: String,
    /// The pipeline.
    pub handle: Handle,
    /// The WebSocket hub.
    pub hub: Arc<Hub>,
    /// The pipeline thread.
    pub pipeline: std::thread::JoinHandle<anyhow::Result<()>>,
    /// The map source it started with.
    pub perception: protocol::PerceptionMode,
}

/// The token to use: the flag, else `WAYFASTER_TOKEN`, else 128 random bits in hex.
pub fn choose_token(flag: Option<&str>) -> String {
    flag.map(str::to_owned)
        .or_else(|| std::env::var("WAYFASTER_TOKEN").ok())
        .filter(|t| !t.is_empty())
        .unwrap_or_else(|| format!("{:032x}", rand::random::<u128>()))
}

/// Starts the pipeline thread and the HTTP/WebSocket server on the current tokio runtime.
/// `extra_sinks` join the WebSocket sink (e.g. the recorder).
pub async fn start(args: &Args, extra_sinks: Vec<Box<dyn Sink>>) -> anyhow::Result<Session> {
    if !(args.speed >= 0.0 && args.speed.is_finite()) {
        anyhow::bail!("--speed {}: must be a finite number ≥ 0", args.speed);
    }
    // In real time the network runs on its own thread so that it never stalls the control
    // loop; as fast as possible it runs inline, which keeps a run deterministic.
    let store = Store::at(Store::default_root());
    let env_model = std::env::var_os("WAYFASTER_MODEL").map(PathBuf::from);
    let (model, model_name) = choose_model(args.model.as_deref(), env_model, &store);
    let (perception, mut learned) =
        crate::perception::start_up(args.perception.as_deref(), &model, args.speed > 0.0, true)?;
    if let Ok(l) = learned.as_mut() {
        l.set_name(&model_name);
    }
    let running = learned.as_ref().ok().map(|_| model_name.clone());
    let source = make_source(args)?;
    let (scenario, robot) = (source.scenario().to_owned(), source.robot().to_owned());
    // A live source's clock is the wall clock, so its duration counts from now.
    let start_ns = if source.live() { source.now_ns() } else { 0 };
    let cfg = Config {
        speed: if source.live() { 1.0 } else { args.speed },
        perception,
        deadman: Duration::from_secs_f64(args.deadman_s.clamp(0.1, 60.0)),
        seed: args.seed,
        duration_ns: args.duration_s.map(|s| start_ns + (s * 1e9) as u64),
    };
    let (mut pipeline, registry, handle) = Pipeline::new(source, cfg)?;
    pipeline.set_learned(learned);
    for f in &args.faults {
        eprintln!("fault to inject: {f}");
    }
    pipeline.set_faults(crate::pipeline::faults::FaultPlan::new(args.faults.clone()));
    pipeline.set_realtime(!args.no_realtime);
    pipeline.set_control_threads(usize::from(args.control_threads));
    let token = choose_token(args.token.as_deref());
    let metadata = json!({"mode": "live", "scenario": scenario, "robot": robot,
        "perception": perception.as_str(), "speed": args.speed.to_string(),
        "seed": args.seed.to_string()});
    let hub = Hub::new(registry.clone(), handle.clone(), metadata);
    pipeline.add_sink(Box::new(WsSink::new(hub.clone())));
    for s in extra_sinks {
        pipeline.add_sink(s);
    }
    let listener = tokio::net::TcpListener::bind(args.bind)
        .await
        .with_context(|| format!("binding {}", args.bind))?;
    let addr = listener.local_addr()?;
    let recordings = crate::recording::recordings_dir(args.recordings.as_deref());
    let switcher = http::switch::Switcher::new(hub.clone(), handle.clone(), recordings.clone());
    let state = AppState {
        hub: hub.clone(),
        token: token.as_str().into(),
        web_dir: http::web_dir(),
        recordings,
        mode: "live",
        started: Instant::now(),
    };
    let desk = http::models::Desk::new(store, handle.clone(), running);
    let router = http::app_with(state, Some(switcher), Some(desk));
    let stop = handle.clone();
    tokio::spawn(async move {
        let shutdown = async move {
            while !stop.stopping() {
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        };
        if let Err(e) = http::serve(listener, router, shutdown).await {
            eprintln!("error: HTTP server: {e:#}");
        }
    });
    let pipeline = std::thread::Builder::new()
        .name("pipeline".into())
        .spawn(move || pipeline.run(&registry).map(|_timing| ()))
        .context("starting the pipeline thread")?;
    Ok(Session {
        addr,
        token,
        handle,
        hub,
        pipeline,
        perception,
    })
}

/// The model a run loads and its name: `--model` (a file, or a model of the store by name),
/// else `env_model` (`WAYFASTER_MODEL`), else the store's current model (the shipped model is put into an
/// empty store first, as `wayfaster models` does); a store that cannot be read or written
/// leaves the shipped file, with a warning.
pub fn choose_model(
    flag: Option<&Path>,
    env_model: Option<PathBuf>,
    store: &Store,
) -> (PathBuf, String) {
    let stem = |p: &Path| {
        p.file_stem()
            .map_or_else(|| "model".to_owned(), |s| s.to_string_lossy().into_owned())
    };
    if let Some(given) = flag {
        let path = crate::perception::resolve_model(given);
        let in_store = !given.is_file() && path != given;
        let name = if in_store {
            given.to_string_lossy().into_owned()
        } else {
            stem(&path)
        };
        return (path, name);
    }
    if let Some(path) = env_model {
        let name = stem(&path);
        return (path, name);
    }
    let shipped = crate::perception::default_model();
    match store.install_shipped(&shipped) {
        Ok(Some(p)) => eprintln!(
            "installed the shipped model into the store: {}",
            p.display()
        ),
        Ok(None) => {}
        Err(e) => eprintln!("warning: the model store {}: {e}", store.root().display()),
    }
    match store.current().map(|n| (store.model_path(&n), n)) {
        Some((Ok(path), name)) => (path, name),
        _ => {
            eprintln!(
                "warning: the model store {} has no current model; using {}",
                store.root().display(),
                shipped.display()
            );
            let name = stem(&shipped);
            (shipped, name)
        }
    }
}

/// The source `--robot` names: a live ROS 2 robot from its robot file, else the simulator.
fn make_source(args: &Args) -> anyhow::Result<Box<dyn Source>> {
    if args.robot == "ros2" {
        let path = args
            .robot_config
            .as_deref()
            .context("--robot ros2 needs --robot-config robot.toml (examples in robots/)")?;
        let source = Ros2Source::from_path(path)
            .with_context(|| format!("starting the ROS 2 link of {}", path.display()))?;
        eprintln!("{}", source.describe());
        return Ok(Box::new(source));
    }
    if args.robot_config.is_some() {
        anyhow::bail!(
            "--robot-config is for --robot ros2 (the simulator takes --robot terrasentia or go1)"
        );
    }
    let source = SimSource::new(
        &args.scenario,
        &args.robot,
        args.seed,
        Camera::for_speed(args.speed),
    )
    .with_context(|| format!("starting the simulator on scenario {}", args.scenario))?;
    Ok(Box::new(source))
}

/// The scenario and robot names of the session `--robot` starts (the robot file's name and
/// profile for a live robot).
pub fn session_names(args: &Args) -> anyhow::Result<(String, String)> {
    match (&args.robot_config, args.robot.as_str()) {
        (Some(path), "ros2") => {
            let cfg = crate::sources::ros2::RobotConfig::from_path(path)?;
            Ok((cfg.robot.name, cfg.robot.profile))
        }
        _ => Ok((args.scenario.clone(), args.robot.clone())),
    }
}

/// What `wayfaster run` adds for recording: it repairs the folder's unfinished recordings and
/// starts this run's recorder (when `record`).
pub fn recorder_sinks(
    dir: &Path,
    scenario: &str,
    robot: &str,
    seed: u64,
    record: bool,
    min_free_mib: u64,
) -> anyhow::Result<Vec<Box<dyn Sink>>> {
    for r in crate::recording::recover_unfinished(dir) {
        match r {
            Ok(report) => eprintln!("recovered: {report}"),
            Err(e) => eprintln!("warning: could not recover a recording: {e}"),
        }
    }
    let mut sinks: Vec<Box<dyn Sink>> = Vec::new();
    if record {
        let session = crate::recording::SessionInfo {
            scenario: scenario.to_owned(),
            robot: robot.to_owned(),
            seed: Some(seed),
            mode: "live".into(),
        };
        let config = crate::recording::RecorderConfig {
            min_free_bytes: min_free_mib.saturating_mul(1024 * 1024),
            ..crate::recording::RecorderConfig::default()
        };
        let rec = crate::recording::RecorderSink::in_dir_with(dir, &session, config)?;
        println!("recording: {}", rec.path().display());
        sinks.push(Box::new(rec));
    }
    Ok(sinks)
}

/// `wayfaster run`.
pub fn main(args: &Args) -> anyhow::Result<()> {
    // The network's threads run below the control loop (`priority`); the pipeline's thread is
    // started from this one, which keeps its priority.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .on_thread_start(|| crate::priority::lower_this_thread(crate::priority::NETWORK_NICE))
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    rt.block_on(async {
        let (scenario, robot) = session_names(args)?;
        let mut sinks = recorder_sinks(
            &crate::recording::recordings_dir(args.recordings.as_deref()),
            &scenario,
            &robot,
            args.seed,
            !args.no_record,
            args.min_free_mib,
        )?;
        let rerun_line = match &args.rerun {
            Some(target) => {
                let (sink, line) = crate::export::rerun::live::RerunSink::start(target, &scenario)?;
                sinks.push(Box::new(sink));
                Some(line)
            }
            None => None,
        };
        let session = start(args, sinks).await?;
        let host = if session.addr.ip().is_unspecified() {
            "localhost".to_owned()
        } else {
            session.addr.ip().to_string()
        };
        println!(
            "wayfaster {}: scenario {}, robot {}, perception {}, speed {}",
            crate::VERSION,
            scenario,
            robot,
            session.perception.as_str(),
            args.speed
        );
        println!("listening on {}", session.addr);
        println!(
            "console:   http://{host}:{}/?token={}",
            session.addr.port(),
            session.token
        );
        println!(
            "websocket: ws://{host}:{}/ws?token={}",
            session.addr.port(),
            session.token
        );
        if let Some(line) = &rerun_line {
            println!("{line}");
        }
        println!(
            "takeover code: {} (give it as \"confirm\" to take control from an active \
             controller; only someone who sees this terminal can)",
            session.handle.takeover_code()
        );
        let stop = session.handle.clone();
        tokio::spawn(async move {
            let which = crate::cli::stop_signal().await;
            eprintln!("stopping ({which})");
            stop.stop();
        });
        let pipeline = session.pipeline;
        let result = tokio::task::spawn_blocking(move || pipeline.join())
            .await
            .context("waiting for the pipeline")?;
        session.handle.stop();
        match result {
            Ok(r) => r,
            Err(_) => anyhow::bail!("the pipeline thread panicked"),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_takes_the_stores_current_model_unless_one_is_given() {
        let dir = tempfile::tempdir().expect("tempdir");
        let store = Store::at(dir.path().join("store"));
        // An empty store gets the shipped model, which becomes current and runs.
        let (path, name) = choose_model(None, None, &store);
        assert_eq!(name, "lite");
        assert_eq!(path, dir.path().join("store/lite/lite.onnx"));
        assert!(path.is_file());
        // Another current model is the one a run takes.
        let lineage = crate::store::Lineage::default();
        store.import(&path, "field-1", &lineage).expect("import");
        store.set_current("field-1").expect("use");
        let (path, name) = choose_model(None, None, &store);
        assert_eq!(
            (path, name.as_str()),
            (dir.path().join("store/field-1/field-1.onnx"), "field-1")
        );
        // WAYFASTER_MODEL and --model win, in that order.
        let shipped = crate::perception::default_model();
        let env = Some(PathBuf::from("/elsewhere/other.onnx"));
        let (path, name) = choose_model(None, env.clone(), &store);
        assert_eq!(
            (path.to_str(), name.as_str()),
            (Some("/elsewhere/other.onnx"), "other")
        );
        let (path, name) = choose_model(Some(&shipped), env, &store);
        assert_eq!((path, name.as_str()), (shipped.clone(), "lite"));
    }
}
