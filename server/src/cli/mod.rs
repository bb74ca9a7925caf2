//! Command-line entry: one subcommand per file.

use clap::{Parser, Subcommand};

mod bench;
mod plan;
mod run;

/// WayFASTER: traversability-based navigation with a browser operator console.
#[derive(Debug, Parser)]
#[command(name = "wayfaster", version, about)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Run the navigation stack on the simulator and serve the operator console.
    Run(run::Args),
    /// Speed benchmarks; each prints a JSON summary as its last line.
    Bench(bench::Args),
    /// Plan once with MPPI on a map PNG and draw the rollouts and the chosen path.
    Plan(plan::Args),
}

pub fn main() -> anyhow::Result<()> {
    match Cli::parse().cmd {
        Cmd::Run(args) => run::main(&args),
        Cmd::Bench(args) => bench::main(&args),
        Cmd::Plan(args) => plan::main(&args),
    }
}
