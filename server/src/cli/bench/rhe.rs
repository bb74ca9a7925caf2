//! `wayfaster bench rhe`: the time of one RHE update (N = 20 by default) on a synthetic drive
//! with turns, a traction step and a GNSS dropout.

use std::time::Instant;

use nav::estimate::synth::{SynthSpec, synthesize, weave};
use nav::estimate::{Rhe, RheConfig};
use nav::model::Traction;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Horizon length N in steps of 0.1 s.
    #[arg(long, default_value_t = 20)]
    horizon: usize,
    /// Length of the synthetic drive in seconds (one update per 0.1 s).
    #[arg(long, default_value_t = 600.0)]
    duration_s: f64,
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    let spec = SynthSpec {
        duration_s: args.duration_s,
        compass_offset_rad: 0.2,
        dropouts_s: vec![(100.0, 105.0)],
        ..SynthSpec::default()
    };
    let log = synthesize(&spec, weave(1.0, 0.5, 12.0), |t| Traction {
        mu: if (t % 60.0) < 30.0 { 0.9 } else { 0.4 },
        nu: 0.7,
    })?;
    let config = RheConfig {
        horizon_steps: args.horizon,
        ..RheConfig::default()
    };
    let mut rhe = Rhe::new(config, log.datum)?;
    let mut samples_ms = Vec::with_capacity(log.rows.len());
    let mut iterations = 0usize;
    let mut not_ok = 0usize;
    for row in &log.rows {
        let t_ns = (row.t_s * 1e9).round() as u64;
        rhe.push_command(t_ns, row.command)?;
        if let Some(y) = row.yaw_rad {
            rhe.push_yaw(t_ns, y)?;
        }
        if let Some(g) = row.gnss {
            rhe.push_gnss(t_ns, g.lat_deg, g.lon_deg, g.accuracy_m, None)?;
        }
        let t0 = Instant::now();
        let estimate = rhe.update(std::hint::black_box(t_ns))?;
        let elapsed_ms = t0.elapsed().as_secs_f64() * 1e3;
        // The first horizon is still filling; time only full ones.
        if row.t_s >= 2.0 {
            samples_ms.push(elapsed_ms);
            iterations += estimate.iterations;
            not_ok += usize::from(!estimate.ok);
        }
    }
    let n = samples_ms.len();
    let mean_iterations = iterations as f64 / n.max(1) as f64;
    let (median_ms, p99_ms) = super::median_p99(&mut samples_ms);
    println!(
        "rhe N={} over {n} updates: median {median_ms:.4} ms, p99 {p99_ms:.4} ms, mean {mean_iterations:.2} \
         iterations, {not_ok} not ok",
        args.horizon
    );
    super::print_summary(&serde_json::json!({
        "bench": "rhe", "horizon": args.horizon, "median_ms": median_ms, "p99_ms": p99_ms,
        "mean_iterations": mean_iterations,
    }));
    Ok(())
}
