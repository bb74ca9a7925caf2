//! Command-line entry: one subcommand per file.

use clap::{Parser, Subcommand};

mod bench;
mod run;
mod sim;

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
    /// Simulator tools: `sim snapshot` renders the world to a PNG.
    Sim(sim::Args),
}

pub fn main() -> anyhow::Result<()> {
    match Cli::parse().cmd {
        Cmd::Run(args) => run::main(&args),
        Cmd::Bench(args) => bench::main(&args),
        Cmd::Sim(args) => sim::main(&args),
    }
}
