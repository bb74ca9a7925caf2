//! `wayfaster bench mppi`: one MPPI optimize call (clearance, sampling, rollouts, critics,
//! weighting, top-K) on the paper's 100×100 map, timed per call.

use anyhow::Context;
use nav::control::{ControlInput, ControlOutput, Mppi, MppiConfig};
use nav::map::{BevGrid, BevMap, PlacedMap};
use nav::model::{Command, Pose2};
use std::time::Instant;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Rollouts per call (a multiple of 8).
    #[arg(long, default_value_t = 2000)]
    samples: usize,
    /// Horizon steps.
    #[arg(long, default_value_t = 56)]
    steps: usize,
    /// Rayon threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Number of timed calls (after 20 warm-up calls).
    #[arg(long, default_value_t = 300)]
    iterations: usize,
    /// Change one cell of the map before every call, so each call prepares the map again
    /// (kernel, footprint distances, cells), as a call that meets a new map does. Without it the
    /// map is the same every call, as for most calls in the pipeline (control at 20 Hz, maps
    /// at 5 Hz), and the controller keeps its preparation.
    #[arg(long)]
    new_map: bool,
}

/// A map with obstacles and slow patches, so rollouts take varied paths.
fn bench_map() -> anyhow::Result<BevMap> {
    let g = BevGrid::PAPER;
    let mut map = BevMap::filled(g, 1.0, 1.0);
    for iy in 0..g.ny() {
        for ix in 0..g.nx() {
            let [x, y] = g.centre_m(ix, iy);
            let mut mu = 0.75 + 0.25 * (0.9 * x).sin() * (0.6 * y).cos();
            if (x - 3.0).abs() < 0.3 && (y - 0.5).abs() < 1.0 {
                mu = 0.0;
            }
            if (x - 5.0).abs() < 0.8 && y < -1.0 {
                mu = 0.4;
            }
            map.set(ix, iy, mu as f32, (0.9 * mu) as f32);
        }
    }
    Ok(map)
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads)
        .build()
        .context("building the rayon thread pool")?;
    let cfg = MppiConfig {
        samples: args.samples,
        steps: args.steps,
        ..MppiConfig::default()
    };
    let dt_s = cfg.dt_s;
    let mut mppi = Mppi::new(cfg).context("MPPI config")?;
    let mut placed = PlacedMap {
        map: bench_map()?,
        world_from_ego: Pose2::new(0.0, 0.0, 0.0),
    };
    let reference: Vec<Pose2> = (1..=args.steps)
        .map(|i| Pose2::new(0.7 * dt_s * i as f64, 0.0, 0.0))
        .collect();
    let mut out = ControlOutput::default();
    let mut samples_ms = Vec::with_capacity(args.iterations);
    let mut ess_sum = 0.0;
    let mut now_ns = 0u64;
    pool.install(|| -> anyhow::Result<()> {
        for i in 0..20 + args.iterations {
            if args.new_map {
                // A far corner cell, away from every rollout, alternating between two values.
                let mu = if i % 2 == 0 { 0.9 } else { 0.95 };
                placed.map.set(0, 0, mu, mu);
            }
            let input = ControlInput {
                now_ns,
                pose_in_world: Pose2::default(),
                estimate_ok: true,
                map: &placed,
                map_t_ns: now_ns,
                reference: &reference,
                current_command: Command {
                    v_mps: 0.5,
                    omega_radps: 0.0,
                },
            };
            let t0 = Instant::now();
            mppi.optimize_into(std::hint::black_box(&input), &mut out);
            let ms = t0.elapsed().as_secs_f64() * 1e3;
            if let Some(reason) = &out.stop_reason {
                anyhow::bail!("the controller stopped: {reason}");
            }
            if i >= 20 {
                samples_ms.push(ms);
                ess_sum += out.effective_samples;
            }
            now_ns += (dt_s * 1e9) as u64;
        }
        Ok(())
    })?;
    let (median_ms, p99_ms) = super::median_p99(&mut samples_ms);
    let ns_per_sample_step = median_ms * 1e6 / (args.samples * args.steps) as f64;
    let effective_samples = ess_sum / args.iterations.max(1) as f64;
    println!(
        "mppi {}×{} on {} threads{}: median {median_ms:.3} ms, p99 {p99_ms:.3} ms, \
         {ns_per_sample_step:.2} ns per sample-step, {effective_samples:.0} effective samples \
         (command v={:.2} ω={:.2})",
        args.samples,
        args.steps,
        args.threads,
        if args.new_map {
            ", a new map each call"
        } else {
            ""
        },
        out.command.v_mps,
        out.command.omega_radps
    );
    super::print_summary(&serde_json::json!({
        "bench": "mppi", "samples": args.samples, "steps": args.steps, "threads": args.threads,
        "new_map": args.new_map,
        "median_ms": median_ms, "p99_ms": p99_ms, "ns_per_sample_step": ns_per_sample_step,
        "effective_samples": effective_samples,
    }));
    Ok(())
}
