//! `wayfaster bench pipeline`: a mission on the simulator at real time with the renderer on
//! (the scenario's course, from its first waypoint), and the pipeline's own timing: per stage
//! its rate, its time per call (median, p99) and its share of the wall time, the learned
//! network's time per update on its own thread, and the age of the map each control tick acts
//! on. No viewer is connected (`bench stream` measures the viewers' side); with `--record` the
//! run is recorded to a temporary folder, as `wayfaster run` records by default.

use std::path::PathBuf;

use serde_json::json;

use super::navigation::{Drive, drive_course};
use super::print_summary;
use crate::pipeline::stages::SeriesFigures;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[arg(long, default_value = "belltower")]
    scenario: String,
    /// Robot profile: terrasentia or go1.
    #[arg(long, default_value = "terrasentia")]
    robot: String,
    /// Sim seconds to run.
    #[arg(long, default_value_t = 60.0)]
    duration_s: f64,
    /// Map source: learned, geometric or oracle.
    #[arg(long, default_value = "learned")]
    perception: String,
    /// The learned mode's model.
    #[arg(long, default_value_os_t = crate::perception::default_model())]
    model: PathBuf,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Sim seconds per wall second (1: real time, as on a robot).
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// Record the run (to a temporary folder, removed afterwards), as `wayfaster run` does.
    #[arg(long)]
    record: bool,
}

/// One row of the table: the name, the rate (calls per sim second), median and p99 (ms) and
/// the share of the wall time.
fn row(f: &SeriesFigures, sim_s: f64, wall_s: f64) -> String {
    format!(
        "| {} | {:.1} | {:.2} | {:.2} | {:.1} % |",
        f.name,
        f.count as f64 / sim_s,
        f.median_ms,
        f.p99_ms,
        100.0 * f.total_ms * 1e-3 / wall_s
    )
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.duration_s > 0.0 && args.duration_s.is_finite(),
        "--duration-s must be a positive number of seconds"
    );
    anyhow::ensure!(
        args.speed > 0.0 && args.speed.is_finite(),
        "--speed must be positive (the timing is of a paced run)"
    );
    let tmp = tempfile::tempdir().map_err(|e| anyhow::anyhow!("making a temporary folder: {e}"))?;
    let drive = Drive {
        scenario: &args.scenario,
        robot: &args.robot,
        model: &args.model,
        max_s: args.duration_s,
        speed: args.speed,
        threaded: true,
        record_in: args.record.then(|| tmp.path()),
    };
    let r = drive_course(&drive, &args.perception, args.seed)?;
    let stages = r
        .stages
        .as_ref()
        .ok_or_else(|| anyhow::anyhow!("the run reported no timing"))?;
    let sim_s = r.time_s.min(args.duration_s).max(1e-9);
    let wall_s = r.wall_s.max(1e-9);
    println!(
        "{} on {} ({}), {:.0} s of sim in {:.1} s of wall time (speed {}), {} waypoints reached; \
         steps more than a control period late: {}, {} of them the machine's (worst {:.0} ms)",
        args.perception,
        args.scenario,
        args.robot,
        sim_s,
        wall_s,
        args.speed,
        r.waypoints_reached,
        stages.late_steps,
        stages.late_by_the_machine,
        stages.worst_lag_ms
    );
    if !stages.late_after.is_empty() {
        let by: Vec<_> = (stages.late_after.iter())
            .map(|(stage, n)| format!("{stage} {n}"))
            .collect();
        println!(
            "late steps by what they are charged to (the machine, else the slowest stage since \
             the last on-time step): {}",
            by.join(", ")
        );
    }
    println!();
    println!("| stage | rate (Hz) | median (ms) | p99 (ms) | share of wall time |");
    println!("|---|---|---|---|---|");
    // The costliest first; the sinks' line is part of the lines above it, so it comes last.
    let mut rows: Vec<_> = stages.stages.iter().collect();
    rows.sort_by(|a, b| {
        let nested = |f: &SeriesFigures| f.name.starts_with(crate::pipeline::stages::NESTED);
        nested(a)
            .cmp(&nested(b))
            .then(b.total_ms.total_cmp(&a.total_ms))
    });
    for f in rows {
        println!("{}", row(f, sim_s, wall_s));
    }
    if let Some(n) = &stages.network {
        println!("{} (its own thread)", row(n, sim_s, wall_s));
    }
    let map_rate_hz = stages.maps_taken as f64 / sim_s;
    println!();
    match &stages.map_age {
        Some(a) => println!(
            "maps taken by the controller: {} ({map_rate_hz:.2} Hz); the map's age when the \
             controller acts on it: median {:.0} ms, p99 {:.0} ms",
            stages.maps_taken, a.median_ms, a.p99_ms
        ),
        None => println!("the controller never ran (no mission step): no map age"),
    }
    print_summary(&json!({
        "bench": "pipeline",
        "scenario": args.scenario,
        "robot": args.robot,
        "perception": args.perception,
        "speed": args.speed,
        "record": args.record,
        "sim_s": sim_s,
        "wall_s": wall_s,
        "map_rate_hz": map_rate_hz,
        "map_age_median_ms": stages.map_age.as_ref().map(|a| a.median_ms),
        "map_age_p99_ms": stages.map_age.as_ref().map(|a| a.p99_ms),
        "stages": stages,
    }));
    Ok(())
}
