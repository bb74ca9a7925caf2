//! Scratch: the `bench mppi` loop on nav alone (not committed).
use nav::control::{ControlInput, ControlOutput, Mppi, MppiConfig};
use nav::map::{BevGrid, BevMap, PlacedMap};
use nav::model::{Command, Pose2};
use std::time::Instant;

fn bench_map() -> BevMap {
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
    map
}

fn main() {
    let threads: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse().unwrap())
        .unwrap_or(2);
    let iters: usize = std::env::args()
        .nth(2)
        .map(|s| s.parse().unwrap())
        .unwrap_or(1000);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let cfg = MppiConfig {
        samples: 2000,
        steps: 56,
        ..MppiConfig::default()
    };
    let dt_s = cfg.dt_s;
    let mut mppi = Mppi::new(cfg).unwrap();
    let placed = PlacedMap {
        map: bench_map(),
        world_from_ego: Pose2::new(0.0, 0.0, 0.0),
    };
    let reference: Vec<Pose2> = (1..=56)
        .map(|i| Pose2::new(0.7 * dt_s * i as f64, 0.0, 0.0))
        .collect();
    let mut out = ControlOutput::default();
    let mut ms = Vec::new();
    let mut now_ns = 0u64;
    pool.install(|| {
        for i in 0..20 + iters {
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
            if i >= 20 {
                ms.push(t0.elapsed().as_secs_f64() * 1e3);
            }
            now_ns += (dt_s * 1e9) as u64;
        }
    });
    ms.sort_by(|a, b| a.total_cmp(b));
    println!(
        "threads {threads}: median {:.3} ms, p10 {:.3}, p90 {:.3}; v={:.4} w={:.4} ess={:.1}",
        ms[ms.len() / 2],
        ms[ms.len() / 10],
        ms[ms.len() * 9 / 10],
        out.command.v_mps,
        out.command.omega_radps,
        out.effective_samples
    );
}
