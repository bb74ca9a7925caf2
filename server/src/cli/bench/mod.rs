//! `wayfaster bench …`: speed benchmarks of the hot paths, one file per benchmark.
//!
//! Each benchmark prints what it measured and, as its last line, one JSON object that starts
//! with `"bench"`, so scripts can read the figures.

mod clearance;
mod export_rerun;
pub(crate) mod import;
mod link;
mod mppi;
mod navigation;
mod perceive;
mod pipeline;
mod plan_route;
mod render;
mod rhe;
mod sim;
mod stream;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    which: Which,
}

#[derive(Debug, clap::Subcommand)]
enum Which {
    /// The clearance kernel on a 100×100 two-channel map.
    Clearance(clearance::Args),
    /// `wayfaster export rerun` of a recording: seconds, peak memory, the machine's load.
    ExportRerun(export_rerun::Args),
    /// `wayfaster import` of a generated 2 GB ROS 2 bag, MCAP and .db3: MB/s and peak memory.
    Import(import::Args),
    /// The live ROS 2 link over loopback DDS: RGB-D, GNSS and IMU into the map stage.
    Link(link::Args),
    /// One receding-horizon estimator update on a synthetic drive.
    Rhe(rhe::Args),
    /// The live stream to N WebSocket clients: latency, bandwidth, one throttled client.
    Stream(stream::Args),
    /// One learned map update (ONNX Runtime) against PyTorch eager inference.
    Perceive(perceive::Args),
    /// Simulator camera: colour + depth frames per second at 320×180.
    Render(render::Args),
    /// Simulator stepping without rendering: the real-time factor.
    Sim(sim::Args),
    /// One MPPI optimize call (2000 samples × 56 steps by default).
    Mppi(mppi::Args),
    /// The paper's Table II: every perception mode on the whole course, N trials each.
    Nav(navigation::Args),
    /// A mission at real time with the renderer on: each pipeline stage's rate and time per
    /// call, and the age of the map the controller acts on.
    Pipeline(pipeline::Args),
    /// The global route planner on a 1000×1000 grid: from scratch and a replan after a change.
    PlanRoute(plan_route::Args),
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    match &args.which {
        Which::Clearance(a) => clearance::main(a),
        Which::ExportRerun(a) => export_rerun::main(a),
        Which::Import(a) => import::main(a),
        Which::Link(a) => link::main(a),
        Which::Rhe(a) => rhe::main(a),
        Which::Stream(a) => stream::main(a),
        Which::Perceive(a) => perceive::main(a),
        Which::Render(a) => render::main(a),
        Which::Sim(a) => sim::main(a),
        Which::Mppi(a) => mppi::main(a),
        Which::Nav(a) => navigation::main(a),
        Which::Pipeline(a) => pipeline::main(a),
        Which::PlanRoute(a) => plan_route::main(a),
    }
}

pub use crate::pipeline::stages::median_p99;

/// Prints the benchmark's JSON summary as the last line of output.
pub fn print_summary(value: &serde_json::Value) {
    println!("{value}");
}
