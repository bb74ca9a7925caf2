//! `wayfaster bench clearance`: the clearance kernel on the paper's 100×100 two-channel map.

use nav::map::{BevGrid, BevMap, Clearance};
use std::time::Instant;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Kernel size (odd).
    #[arg(long, default_value_t = 7)]
    k: usize,
    /// Number of timed runs.
    #[arg(long, default_value_t = 20_000)]
    iterations: usize,
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    let grid = BevGrid::PAPER;
    let n = grid.cells();
    let mu = (0..n).map(|i| ((i * 7919) % 101) as f32 / 100.0).collect();
    let nu = (0..n).map(|i| ((i * 104_729) % 97) as f32 / 96.0).collect();
    let map = BevMap::from_channels(grid, mu, nu)?;
    let mut out = map.clone();
    let mut clearance = Clearance::default();
    clearance.apply(&map, args.k, &mut out)?;
    let mut samples_us = Vec::with_capacity(args.iterations);
    for _ in 0..args.iterations {
        let t0 = Instant::now();
        clearance.apply(std::hint::black_box(&map), args.k, &mut out)?;
        samples_us.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    let (median_us, p99_us) = super::median_p99(&mut samples_us);
    println!(
        "clearance k={} on 100×100×2: median {median_us:.1} µs, p99 {p99_us:.1} µs",
        args.k
    );
    super::print_summary(&serde_json::json!({
        "bench": "clearance", "k": args.k, "median_us": median_us, "p99_us": p99_us,
    }));
    Ok(())
}
