//! Command-line entry: one subcommand per file.

use clap::{Parser, Subcommand};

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
}

pub fn main() -> anyhow::Result<()> {
    match Cli::parse().cmd {
        Cmd::Run(args) => run::main(&args),
    }
}
