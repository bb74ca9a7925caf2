//! Tests of the fast rollout's map view and rotation against the exact forms.

use super::*;
use crate::map::{BevGrid, BevMap};

/// Compares the f32 view with `BevMap::sample` at eight points at once.
fn check(map: &BevMap, pts: [(f64, f64); LANES]) {
    let mut cells = Vec::new();
    build_cells(map, &mut cells);
    let view = MapView::new(map, &cells, &[], Rule::default());
    let (mut x, mut y) = ([0.0f32; LANES], [0.0f32; LANES]);
    for (l, &(px, py)) in pts.iter().enumerate() {
        (x[l], y[l]) = (px as f32, py as f32);
    }
    let (mut fm, mut fnu) = ([0.0; LANES], [0.0; LANES]);
    view.sample_lanes(&x, &y, &mut fm, &mut fnu);
    for (l, &(px, py)) in pts.iter().enumerate() {
        let (m, n) = map.sample(px, py);
        assert!(
            (m - fm[l]).abs() < 1e-4 && (n - fnu[l]).abs() < 1e-4,
            "({px}, {py}): {m},{n} vs {},{}",
            fm[l],
            fnu[l]
        );
        assert_eq!(view.sample(x[l], y[l]), (fm[l], fnu[l]));
    }
}

#[test]
fn the_f32_view_samples_like_the_map() {
    let g = BevGrid::PAPER;
    let mu = (0..g.cells())
        .map(|i| ((i * 37) % 101) as f32 / 100.0)
        .collect();
    let nu = (0..g.cells())
        .map(|i| ((i * 53) % 89) as f32 / 88.0)
        .collect();
    let map = BevMap::from_channels(g, mu, nu).unwrap();
    check(
        &map,
        [
            (0.0, 0.0),
            (-1.99, 4.99),
            (7.96, -4.97),
            (3.333, 1.234),
            (8.0, 5.0),
            (8.01, 0.0),
            (-2.5, 0.0),
            (0.0, -5.2),
        ],
    );
    check(
        &map,
        [
            (-2.0, -5.0),
            (-1.95, -4.95),
            (7.95, 4.95),
            (0.05, 0.05),
            (1.0, -1.0),
            (2.049, 3.951),
            (-2.001, 1.0),
            (5.0, 5.001),
        ],
    );
    let mut cells = Vec::new();
    build_cells(&map, &mut cells);
    assert_eq!(
        MapView::new(&map, &cells, &[], Rule::default()).sample(f32::NAN, 0.0),
        (0.0, 0.0)
    );
}

#[test]
fn rotation_polynomial_matches_sin_cos() {
    for i in -50..=50 {
        let d = i as f32 * 0.01;
        let (c, s) = rotate(1.0, 0.0, d);
        assert!(
            (c - d.cos()).abs() < 1e-6 && (s - d.sin()).abs() < 1e-6,
            "{d}"
        );
    }
}
