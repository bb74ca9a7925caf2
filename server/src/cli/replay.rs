//! `wayfaster replay FILE`: serves a recording through the same console protocol as a live
//! run, with playbackControl (play, pause, seek, speed). Parameters and services are refused.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use anyhow::Context as _;

use crate::http::{self, AppState};
use crate::inbox::Handle;
use crate::sinks::ws::Hub;
use crate::sources::replay::{Player, answer_requests};

#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// The recording to replay.
    pub file: PathBuf,
    /// Address and port to serve the console on.
    #[arg(long, default_value = "0.0.0.0:8080")]
    pub bind: SocketAddr,
    /// Access token; else the environment's WAYFASTER_TOKEN; else a fresh random one.
    #[arg(long)]
    pub token: Option<String>,
    /// Playback speed at start (recording seconds per wall second).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    if !(args.speed.is_finite() && args.speed > 0.0 && args.speed <= 100.0) {
        anyhow::bail!("--speed {}: must be in (0, 100]", args.speed);
    }
    let player = Player::open(&args.file)?;
    let (start_ns, end_ns) = player.span_ns();
    let token = crate::cli::run::choose_token(args.token.as_deref());
    let (handle, requests) = Handle::new();
    let name = args
        .file
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let metadata = http::switch::replay_metadata(&player, &name);
    let hub = Hub::new(player.registry().clone(), handle.clone(), metadata);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let dir = args
        .file
        .parent()
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("."));
    // A replay session has no controller, so nothing may be deleted from it.
    let state = AppState {
        hub: hub.clone(),
        token: token.as_str().into(),
        web_dir: http::web_dir(),
        recordings: dir,
        mode: "replay",
        started: Instant::now(),
    };
    let router = http::app(state, None);
    let listener = rt
        .block_on(tokio::net::TcpListener::bind(args.bind))
        .with_context(|| format!("binding {}", args.bind))?;
    let addr = listener.local_addr()?;
    let stop_serving = handle.clone();
    rt.spawn(async move {
        let shutdown = async move {
            while !stop_serving.stopping() {
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        };
        if let Err(e) = http::serve(listener, router, shutdown).await {
            eprintln!("error: HTTP server: {e:#}");
        }
    });
    let host = if addr.ip().is_unspecified() {
        "localhost".to_owned()
    } else {
        addr.ip().to_string()
    };
    println!(
        "wayfaster {}: replaying {} ({:.1} s, scenario {})",
        crate::VERSION,
        args.file.display(),
        end_ns.saturating_sub(start_ns) as f64 * 1e-9,
        player.scenario()
    );
    println!("listening on {addr}");
    println!("console:   http://{host}:{}/?token={token}", addr.port());
    println!("websocket: ws://{host}:{}/ws?token={token}", addr.port());
    let (cmd_tx, cmd_rx) = std::sync::mpsc::channel();
    std::thread::Builder::new()
        .name("replay-requests".into())
        .spawn(move || answer_requests(&requests, &cmd_tx))
        .context("starting the request thread")?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let (stop, handle) = (Arc::clone(&stop), handle.clone());
        rt.spawn(async move {
            let which = crate::cli::stop_signal().await;
            eprintln!("stopping ({which})");
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
            handle.stop();
        });
    }
    let result = http::switch::play(&player, &hub, &cmd_rx, &stop, args.speed, true);
    handle.stop();
    result
}
