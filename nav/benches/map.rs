//! Benchmarks for the BEV map's hot paths: bilinear sampling and the clearance kernel.

use criterion::{Criterion, criterion_group, criterion_main};
use nav::map::{BevGrid, BevMap, Clearance};
use std::hint::black_box;

fn striped_map() -> BevMap {
    let g = BevGrid::PAPER;
    let n = g.cells();
    let mu = (0..n).map(|i| ((i * 7919) % 101) as f32 / 100.0).collect();
    let nu = (0..n).map(|i| ((i * 104_729) % 97) as f32 / 96.0).collect();
    BevMap::from_channels(g, mu, nu).expect("valid map")
}

fn bench_sample(c: &mut Criterion) {
    let map = striped_map();
    // 1000 points on a spiral through the map, some of them outside it.
    let pts: Vec<(f64, f64)> = (0..1000)
        .map(|i| {
            let t = f64::from(i) * 0.01;
            (3.0 + t * (t * 3.0).cos(), t * (t * 3.0).sin())
        })
        .collect();
    c.bench_function("bilinear_sample_1000", |b| {
        b.iter(|| {
            let mut acc = 0.0f32;
            for &(x, y) in &pts {
                let (m, n) = map.sample(black_box(x), black_box(y));
                acc += m + n;
            }
            acc
        });
    });
}

fn bench_clearance(c: &mut Criterion) {
    let map = striped_map();
    let mut out = map.clone();
    let mut clearance = Clearance::default();
    for k in [3, 5, 7] {
        c.bench_function(&format!("clearance_k{k}_100x100x2"), |b| {
            b.iter(|| {
                clearance
                    .apply(black_box(&map), k, &mut out)
                    .expect("valid kernel");
            });
        });
    }
}

criterion_group!(benches, bench_sample, bench_clearance);
criterion_main!(benches);
