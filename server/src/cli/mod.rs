//! Command-line entry: one subcommand per file.

use clap::{Parser, Subcommand};

pub mod bench;
pub mod export;
pub mod import;
pub mod label;
pub mod learn;
pub mod models;
pub mod plan;
pub mod python;
pub mod recover;
pub mod replay;
pub mod report;
pub mod rhe;
pub mod run;
pub mod sim;
pub mod sim_record;
pub mod sim_serve;

/// WayFASTER: traversability-based navigation with a browser operator console.
#[derive(Debug, Parser)]
#[command(name = "wayfaster", version, about)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Run the navigation stack on the simulator (or a ROS 2 robot, `--robot ros2`) and serve
    /// the operator console.
    Run(run::Args),
    /// Speed benchmarks; each prints a JSON summary as its last line.
    Bench(bench::Args),
    /// Repair a recording left unfinished by a crash, keeping every complete chunk.
    Recover(recover::Args),
    /// Serve a recording through the console protocol, with play, pause, seek and speed.
    Replay(replay::Args),
    /// The older spelling of `wayfaster sim record`, kept so existing scripts keep working.
    #[command(name = "sim-record", hide = true)]
    SimRecord(sim_record::Args),
    /// Label a plain CSV log with the receding-horizon estimator (columns: see the README).
    Rhe(rhe::Args),
    /// Label a recording: run the estimator and write a copy with a /labels/traction channel.
    Label(label::Args),
    /// Import a drive: a ROS 2 bag (MCAP or .db3) or the WayFASTER layout into a recording.
    Import(import::Args),
    /// Simulator tools: `sim snapshot` renders the world to a PNG.
    Sim(sim::Args),
    /// Plan once with MPPI on a map PNG and draw the rollouts and the chosen path.
    Plan(plan::Args),
    /// A recording in another tool's format: `export rerun` writes a Rerun `.rrd`.
    Export(export::Args),
    /// A recording's mission report (HTML or JSON), or two recordings side by side.
    Report(report::Args),
    /// The model store: list, show, use, import and export trained models.
    Models(models::Args),
    /// Learn from drives: label them, fine-tune a model, evaluate it against the current one
    /// on held-out drives, and store it with its evaluation card.
    Learn(learn::Args),
}

/// Waits for SIGINT (Ctrl-C) or SIGTERM (`docker stop`, systemd, `kill`) and names the one that
/// came; a server stops the same way for both, so its recording is finished, not left for
/// recovery.
pub async fn stop_signal() -> &'static str {
    use tokio::signal::unix::{SignalKind, signal};
    let Ok(mut term) = signal(SignalKind::terminate()) else {
        // Without a SIGTERM handler, Ctrl-C still stops the server cleanly.
        let _ = tokio::signal::ctrl_c().await;
        return "SIGINT";
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => "SIGINT",
        _ = term.recv() => "SIGTERM",
    }
}

pub fn main() -> anyhow::Result<()> {
    match Cli::parse().cmd {
        Cmd::Run(args) => run::main(&args),
        Cmd::Bench(args) => bench::main(&args),
        Cmd::Recover(args) => recover::main(&args),
        Cmd::Replay(args) => replay::main(&args),
        Cmd::SimRecord(args) => sim_record::main(&args),
        Cmd::Rhe(args) => rhe::main(&args),
        Cmd::Label(args) => label::main(&args),
        Cmd::Import(args) => import::main(&args),
        Cmd::Sim(args) => sim::main(&args),
        Cmd::Plan(args) => plan::main(&args),
        Cmd::Report(args) => report::main(&args),
        Cmd::Models(args) => models::main(&args),
        Cmd::Learn(args) => learn::main(&args),
        Cmd::Export(args) => export::main(&args),
    }
}
