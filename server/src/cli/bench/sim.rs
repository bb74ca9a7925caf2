//! `wayfaster bench sim`: how much faster than real time the simulator runs, without rendering.

use nav::model::Command;
use sim::{RobotProfile, Scenario, Sim, SimOptions};
use std::time::Instant;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario to simulate.
    #[arg(long, default_value = "belltower")]
    scenario: String,
    /// Simulated seconds.
    #[arg(long, default_value_t = 600.0)]
    seconds: f64,
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    if !(args.seconds.is_finite() && args.seconds > 0.0 && args.seconds <= 86_400.0) {
        anyhow::bail!("--seconds {} must be within (0, 86400]", args.seconds);
    }
    let scenario = Scenario::by_name_or_path(&args.scenario)?;
    let options = SimOptions {
        render: false,
        ..SimOptions::default()
    };
    let mut sim = Sim::new(&scenario, RobotProfile::TERRASENTIA, 1, options)?;
    // Steps of 50 ms, as a 20 Hz controller would take them, weaving at cruise speed.
    let dt_ns = 50_000_000u64;
    let steps = (args.seconds * 1e9 / dt_ns as f64).ceil() as u64;
    let mut events = 0usize;
    let t0 = Instant::now();
    for k in 0..steps {
        let t_s = k as f64 * 0.05;
        sim.set_command(Command {
            v_mps: 0.7,
            omega_radps: 0.4 * (t_s * 0.3).sin(),
        });
        events += sim.step(dt_ns)?.len();
    }
    let wall_s = t0.elapsed().as_secs_f64();
    let sim_s = sim.time_ns() as f64 * 1e-9;
    let realtime_factor = sim_s / wall_s;
    println!(
        "sim {}: {sim_s:.0} simulated s in {wall_s:.3} s wall ({events} events, {} collisions): {realtime_factor:.0}× real time",
        scenario.name(),
        sim.collisions()
    );
    super::print_summary(&serde_json::json!({
        "bench": "sim", "realtime_factor": realtime_factor,
    }));
    Ok(())
}
