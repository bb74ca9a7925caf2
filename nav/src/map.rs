//! Bird's-eye-view traversability maps: the grid convention, bilinear sampling, ego/world frames
//! and the clearance kernel.
//!
//! One grid convention holds everywhere: a [`GridSpec`] axis covers `[min_m, max_m]` with
//! `n = (max_m − min_m) / cell_m` cells, and cell `i` has its centre at `min_m + (i + ½)·cell_m`.
//! Maps are stored row-major with x fastest: `index = iy · nx + ix`.

use crate::model::{Pose2, Traction, TractionField};

/// The value sampled outside the map: untraversable.
pub const OUT_OF_MAP: f32 = 0.0;

/// The largest ν a map may hold. μ is at most 1 (no ground makes the robot faster than
/// commanded), but a robot may turn better than the wheeled reference: the quadruped's ν is 2.5
/// times the wheeled robot's, and its controller's map carries that.
pub const NU_MAX: f32 = 4.0;

/// Why a grid or map was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MapError {
    #[error("grid axis: {what} is not finite ({value})")]
    NonFinite { what: &'static str, value: f64 },
    #[error("grid axis: min {min_m} m must be below max {max_m} m")]
    EmptyRange { min_m: f64, max_m: f64 },
    #[error("grid axis: cell size {cell_m} m must be positive")]
    BadCell { cell_m: f64 },
    #[error("grid axis: extent {extent_m} m is not a whole number of {cell_m} m cells")]
    NotWhole { extent_m: f64, cell_m: f64 },
    #[error("map channel {channel} has {got} cells, the grid has {want}")]
    WrongSize {
        channel: &'static str,
        got: usize,
        want: usize,
    },
    #[error("map channel {channel} cell {index} is {value}, outside [0, {max}]")]
    BadValue {
        channel: &'static str,
        index: usize,
        value: f32,
        max: f32,
    },
    #[error("clearance kernel {k} must be odd and at least 1")]
    KernelNotOdd { k: usize },
    #[error("clearance kernel {k} is larger than the {nx}×{ny} map")]
    KernelTooLarge { k: usize, nx: usize, ny: usize },
}

/// One axis of a regular grid, with cell centres.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GridSpec {
    pub min_m: f64,
    pub max_m: f64,
    pub cell_m: f64,
}

impl GridSpec {
    /// A checked axis: finite, non-empty, positive cells, and a whole number of them.
    pub fn new(min_m: f64, max_m: f64, cell_m: f64) -> Result<Self, MapError> {
        for (what, value) in [("min_m", min_m), ("max_m", max_m), ("cell_m", cell_m)] {
            if !value.is_finite() {
                return Err(MapError::NonFinite { what, value });
            }
        }
        if min_m >= max_m {
            return Err(MapError::EmptyRange { min_m, max_m });
        }
        if cell_m <= 0.0 {
            return Err(MapError::BadCell { cell_m });
        }
        let extent_m = max_m - min_m;
        let n = extent_m / cell_m;
        if (n - n.round()).abs() > 1e-6 || n.round() < 1.0 {
            return Err(MapError::NotWhole { extent_m, cell_m });
        }
        Ok(Self {
            min_m,
            max_m,
            cell_m,
        })
    }

    /// The number of cells.
    pub fn len(&self) -> usize {
        ((self.max_m - self.min_m) / self.cell_m).round() as usize
    }

    /// Always false for a checked axis; present for API symmetry with `len`.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The centre of cell `i`, in metres.
    pub fn centre_m(&self, i: usize) -> f64 {
        self.min_m + (i as f64 + 0.5) * self.cell_m
    }

    /// The cell that holds a coordinate, or `None` outside `[min_m, max_m)`.
    pub fn index_of(&self, m: f64) -> Option<usize> {
        let u = (m - self.min_m) / self.cell_m;
        (u >= 0.0 && u < self.len() as f64).then_some(u as usize)
    }

    /// The continuous cell coordinate of a point: 0.0 at the centre of cell 0.
    pub fn cell_coord(&self, m: f64) -> f64 {
        (m - self.min_m) / self.cell_m - 0.5
    }

    /// Whether a coordinate lies within the axis, edges included.
    pub fn contains(&self, m: f64) -> bool {
        m >= self.min_m && m <= self.max_m
    }
}

/// The planar grid of a BEV map: x forward, y left, in the ego frame.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BevGrid {
    pub x: GridSpec,
    pub y: GridSpec,
}

impl BevGrid {
    /// The paper's extent: x ∈ [−2, 8] m, y ∈ [−5, 5] m, 0.1 m cells (100 × 100).
    pub const PAPER: Self = Self {
        x: GridSpec {
            min_m: -2.0,
            max_m: 8.0,
            cell_m: 0.1,
        },
        y: GridSpec {
            min_m: -5.0,
            max_m: 5.0,
            cell_m: 0.1,
        },
    };

    pub fn nx(&self) -> usize {
        self.x.len()
    }

    pub fn ny(&self) -> usize {
        self.y.len()
    }

    pub fn cells(&self) -> usize {
        self.nx() * self.ny()
    }

    /// The centre of cell `(ix, iy)` in the map's frame, in metres.
    pub fn centre_m(&self, ix: usize, iy: usize) -> [f64; 2] {
        [self.x.centre_m(ix), self.y.centre_m(iy)]
    }
}

/// A two-channel traversability map (μ ∈ [0, 1], ν ∈ [0, [`NU_MAX`]]) in the ego frame.
#[derive(Debug, Clone, PartialEq)]
pub struct BevMap {
    grid: BevGrid,
    mu: Vec<f32>,
    nu: Vec<f32>,
}

impl BevMap {
    /// A map with every cell set to the same traction.
    pub fn filled(grid: BevGrid, mu: f32, nu: f32) -> Self {
        let n = grid.cells();
        Self {
            grid,
            mu: vec![sanitize(mu, 1.0); n],
            nu: vec![sanitize(nu, NU_MAX); n],
        }
    }

    /// A map from its channels, checked for size and range (NaN is refused).
    pub fn from_channels(grid: BevGrid, mu: Vec<f32>, nu: Vec<f32>) -> Result<Self, MapError> {
        let want = grid.cells();
        for (channel, data, max) in [("mu", &mu, 1.0), ("nu", &nu, NU_MAX)] {
            if data.len() != want {
                return Err(MapError::WrongSize {
                    channel,
                    got: data.len(),
                    want,
                });
            }
            if let Some((index, &value)) = data
                .iter()
                .enumerate()
                .find(|(_, v)| !(0.0..=max).contains(*v))
            {
                return Err(MapError::BadValue {
                    channel,
                    index,
                    value,
                    max,
                });
            }
        }
        Ok(Self { grid, mu, nu })
    }

    pub fn grid(&self) -> &BevGrid {
        &self.grid
    }

    pub fn mu(&self) -> &[f32] {
        &self.mu
    }

    pub fn nu(&self) -> &[f32] {
        &self.nu
    }

    /// Sets one cell; μ is clamped to [0, 1], ν to [0, [`NU_MAX`]], and NaN becomes 0
    /// (untraversable).
    pub fn set(&mut self, ix: usize, iy: usize, mu: f32, nu: f32) {
        let i = iy * self.grid.nx() + ix;
        self.mu[i] = sanitize(mu, 1.0);
        self.nu[i] = sanitize(nu, NU_MAX);
    }

    /// The (μ, ν) of cell `(ix, iy)`.
    pub fn cell(&self, ix: usize, iy: usize) -> (f32, f32) {
        let i = iy * self.grid.nx() + ix;
        (self.mu[i], self.nu[i])
    }

    /// Bilinear (μ, ν) at a metric point in the map's frame.
    ///
    /// Exact at cell centres and linear between them; between the outermost centres and the
    /// map's edge the edge cells hold; outside the map both channels are [`OUT_OF_MAP`].
    #[inline]
    pub fn sample(&self, x_m: f64, y_m: f64) -> (f32, f32) {
        let g = &self.grid;
        if !(g.x.contains(x_m) && g.y.contains(y_m)) {
            return (OUT_OF_MAP, OUT_OF_MAP);
        }
        let (nx, ny) = (g.nx(), g.ny());
        let (ix0, ix1, fx) = lerp_index(g.x.cell_coord(x_m), nx);
        let (iy0, iy1, fy) = lerp_index(g.y.cell_coord(y_m), ny);
        let at = |c: &[f32]| {
            let a = c[iy0 * nx + ix0] * (1.0 - fx) + c[iy0 * nx + ix1] * fx;
            let b = c[iy1 * nx + ix0] * (1.0 - fx) + c[iy1 * nx + ix1] * fx;
            a * (1.0 - fy) + b * fy
        };
        (at(&self.mu), at(&self.nu))
    }

    /// The clearance kernel: a k×k min-filter over μ and ν that keeps the map's size.
    ///
    /// This allocates; a control loop should keep a [`Clearance`] and call [`Clearance::apply`].
    pub fn clearance(&self, k: usize) -> Result<BevMap, MapError> {
        let mut out = self.clone();
        Clearance::default().apply(self, k, &mut out)?;
        Ok(out)
    }
}

/// A BEV map placed in the world: `world_from_ego` carries ego coordinates into the world.
#[derive(Debug, Clone, PartialEq)]
pub struct PlacedMap {
    pub map: BevMap,
    pub world_from_ego: Pose2,
}

impl PlacedMap {
    /// Maps a world point into the ego frame of the map.
    pub fn ego_from_world(&self, world: [f64; 2]) -> [f64; 2] {
        self.world_from_ego.inverse().transform_point(world)
    }

    /// Maps an ego point into the world.
    pub fn world_from_ego(&self, ego: [f64; 2]) -> [f64; 2] {
        self.world_from_ego.transform_point(ego)
    }
}

impl TractionField for PlacedMap {
    fn traction_at(&self, x_m: f64, y_m: f64) -> Traction {
        let [ex, ey] = self.ego_from_world([x_m, y_m]);
        let (mu, nu) = self.map.sample(ex, ey);
        Traction {
            mu: f64::from(mu),
            nu: f64::from(nu),
        }
    }
}

impl TractionField for BevMap {
    fn traction_at(&self, x_m: f64, y_m: f64) -> Traction {
        let (mu, nu) = self.sample(x_m, y_m);
        Traction {
            mu: f64::from(mu),
            nu: f64::from(nu),
        }
    }
}

/// Reusable buffers for the clearance kernel, so a control loop does not allocate per map.
#[derive(Debug, Default)]
pub struct Clearance {
    padded: Vec<f32>,
    prefix: Vec<f32>,
    suffix: Vec<f32>,
    filtered: Vec<f32>,
}

impl Clearance {
    /// Checks a kernel size against a grid.
    pub fn validate(k: usize, grid: &BevGrid) -> Result<(), MapError> {
        if k == 0 || k.is_multiple_of(2) {
            return Err(MapError::KernelNotOdd { k });
        }
        let (nx, ny) = (grid.nx(), grid.ny());
        if k > nx || k > ny {
            return Err(MapError::KernelTooLarge { k, nx, ny });
        }
        Ok(())
    }

    /// Writes the k×k min-filtered `src` into `out` (which takes `src`'s grid).
    ///
    /// The filter is separable. The vertical pass is van Herk/Gil-Werman over whole rows, so
    /// its inner loops run over contiguous slices and vectorize, at three minima per cell
    /// whatever k is. The horizontal pass takes the minimum of the row shifted by each offset
    /// in the window (2·⌊k/2⌋ vectorized slice minima per row), which beats a transpose at
    /// the kernel sizes in use. Cells outside the map do not take part (the padding is +∞), so
    /// the border is the minimum over the part of the window that lies inside.
    pub fn apply(&mut self, src: &BevMap, k: usize, out: &mut BevMap) -> Result<(), MapError> {
        Self::validate(k, &src.grid)?;
        out.grid = src.grid;
        out.mu.resize(src.mu.len(), 0.0);
        out.nu.resize(src.nu.len(), 0.0);
        if k == 1 {
            out.mu.copy_from_slice(&src.mu);
            out.nu.copy_from_slice(&src.nu);
            return Ok(());
        }
        let (nx, ny) = (src.grid.nx(), src.grid.ny());
        for (s, o) in [(&src.mu, &mut out.mu), (&src.nu, &mut out.nu)] {
            self.filter_rows(s, ny, nx, k);
            filter_within_rows(&self.filtered, nx, k / 2, o);
        }
        Ok(())
    }

    /// Vertical window minimum over `rows` rows of `cols` values into `self.filtered`.
    fn filter_rows(&mut self, src: &[f32], rows: usize, cols: usize, k: usize) {
        let r = k / 2;
        // Pad with r rows of +∞ on each side, and round up to whole blocks of k rows.
        let padded_rows = (rows + 2 * r).div_ceil(k) * k;
        self.padded.clear();
        self.padded.resize(padded_rows * cols, f32::INFINITY);
        self.padded[r * cols..(r + rows) * cols].copy_from_slice(src);
        self.prefix.resize(padded_rows * cols, 0.0);
        self.suffix.resize(padded_rows * cols, 0.0);
        let (p, g, h) = (&self.padded, &mut self.prefix, &mut self.suffix);
        for block in 0..padded_rows / k {
            let first = block * k;
            g[first * cols..(first + 1) * cols]
                .copy_from_slice(&p[first * cols..(first + 1) * cols]);
            for j in first + 1..first + k {
                let (done, rest) = g.split_at_mut(j * cols);
                min_into(&mut rest[..cols], &done[(j - 1) * cols..], &p[j * cols..]);
            }
            let last = first + k - 1;
            h[last * cols..(last + 1) * cols].copy_from_slice(&p[last * cols..(last + 1) * cols]);
            for j in (first..last).rev() {
                let (head, done) = h.split_at_mut((j + 1) * cols);
                min_into(&mut head[j * cols..], &done[..cols], &p[j * cols..]);
            }
        }
        // The window of output row i is padded rows i..i+k: min(suffix[i], prefix[i + k − 1]).
        self.filtered.resize(rows * cols, 0.0);
        for i in 0..rows {
            min_into(
                &mut self.filtered[i * cols..(i + 1) * cols],
                &h[i * cols..],
                &g[(i + k - 1) * cols..],
            );
        }
    }
}

/// `out[j] = min(a[j], b[j])` over `out.len()` values.
#[inline]
fn min_into(out: &mut [f32], a: &[f32], b: &[f32]) {
    let n = out.len();
    for ((o, &x), &y) in out.iter_mut().zip(&a[..n]).zip(&b[..n]) {
        *o = if x < y { x } else { y };
    }
}

/// Horizontal window minimum of radius `r` within each row of `cols` values.
fn filter_within_rows(src: &[f32], cols: usize, r: usize, out: &mut [f32]) {
    out.copy_from_slice(src);
    for (o, s) in out.chunks_exact_mut(cols).zip(src.chunks_exact(cols)) {
        for d in 1..=r.min(cols - 1) {
            let (left, right) = (&s[..cols - d], &s[d..]);
            let o_head = &mut o[..cols - d];
            for (v, &x) in o_head.iter_mut().zip(right) {
                *v = if *v < x { *v } else { x };
            }
            for (v, &x) in o[d..].iter_mut().zip(left) {
                *v = if *v < x { *v } else { x };
            }
        }
    }
}

/// The two cells around a continuous cell coordinate and the weight of the second.
#[inline]
fn lerp_index(u: f64, n: usize) -> (usize, usize, f32) {
    let max = (n - 1) as f64;
    let u = u.clamp(0.0, max);
    let i0 = u.floor() as usize;
    let i1 = (i0 + 1).min(n - 1);
    (i0, i1, (u - i0 as f64) as f32)
}

/// A value clamped into `[0, max]`, NaN as 0 (untraversable).
fn sanitize(v: f32, max: f32) -> f32 {
    if v.is_nan() { 0.0 } else { v.clamp(0.0, max) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random_map(seed: u64, grid: BevGrid) -> BevMap {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
        let n = grid.cells();
        let mu = (0..n).map(|_| rng.random::<f32>()).collect();
        let nu = (0..n).map(|_| rng.random::<f32>()).collect();
        BevMap::from_channels(grid, mu, nu).unwrap()
    }

    fn naive_clearance(src: &BevMap, k: usize) -> BevMap {
        let g = *src.grid();
        let (nx, ny, r) = (g.nx() as isize, g.ny() as isize, (k / 2) as isize);
        let mut out = src.clone();
        for iy in 0..ny {
            for ix in 0..nx {
                let (mut m, mut n) = (f32::INFINITY, f32::INFINITY);
                for dy in -r..=r {
                    for dx in -r..=r {
                        let (x, y) = (ix + dx, iy + dy);
                        if x >= 0 && y >= 0 && x < nx && y < ny {
                            let (a, b) = src.cell(x as usize, y as usize);
                            m = m.min(a);
                            n = n.min(b);
                        }
                    }
                }
                out.set(ix as usize, iy as usize, m, n);
            }
        }
        out
    }

    /// Checks the fast clearance against the naive reference on one map and kernel.
    fn check(map: &BevMap, k: usize) {
        let fast = map.clearance(k).unwrap();
        assert_eq!(fast.grid(), map.grid());
        assert_eq!(fast, naive_clearance(map, k), "k = {k}");
    }

    #[test]
    fn grid_spec_has_cell_centres() {
        let g = BevGrid::PAPER;
        assert_eq!((g.nx(), g.ny()), (100, 100));
        assert!((g.x.centre_m(0) + 1.95).abs() < 1e-12);
        assert!((g.x.centre_m(99) - 7.95).abs() < 1e-12);
        assert_eq!(g.x.index_of(-2.0), Some(0));
        assert_eq!(g.x.index_of(7.999), Some(99));
        assert_eq!(g.x.index_of(8.0), None);
        assert_eq!(g.y.index_of(-5.01), None);
        assert!(g.x.cell_coord(g.x.centre_m(37)).abs() - 37.0 < 1e-9);
    }

    #[test]
    fn bad_grids_are_typed_errors() {
        assert!(matches!(
            GridSpec::new(1.0, 1.0, 0.1),
            Err(MapError::EmptyRange { .. })
        ));
        assert!(matches!(
            GridSpec::new(2.0, 1.0, 0.1),
            Err(MapError::EmptyRange { .. })
        ));
        assert!(matches!(
            GridSpec::new(0.0, 1.0, 0.0),
            Err(MapError::BadCell { .. })
        ));
        assert!(matches!(
            GridSpec::new(0.0, 1.0, -0.1),
            Err(MapError::BadCell { .. })
        ));
        assert!(matches!(
            GridSpec::new(f64::NAN, 1.0, 0.1),
            Err(MapError::NonFinite { .. })
        ));
        assert!(matches!(
            GridSpec::new(0.0, f64::INFINITY, 0.1),
            Err(MapError::NonFinite { .. })
        ));
        assert!(matches!(
            GridSpec::new(0.0, 1.0, 0.3),
            Err(MapError::NotWhole { .. })
        ));
        assert_eq!(GridSpec::new(-2.0, 8.0, 0.1).unwrap().len(), 100);
        let g = BevGrid::PAPER;
        assert!(matches!(
            BevMap::from_channels(g, vec![0.5; 3], vec![0.5; 3]),
            Err(MapError::WrongSize { .. })
        ));
        let mut mu = vec![0.5; g.cells()];
        mu[7] = f32::NAN;
        assert!(matches!(
            BevMap::from_channels(g, mu, vec![0.5; g.cells()]),
            Err(MapError::BadValue { index: 7, .. })
        ));
    }

    #[test]
    fn bilinear_is_exact_at_centres_and_linear_between() {
        let g = BevGrid::PAPER;
        let map = random_map(1, g);
        for &(ix, iy) in &[(0, 0), (10, 20), (99, 99), (50, 3)] {
            let [x, y] = g.centre_m(ix, iy);
            let (m, n) = map.sample(x, y);
            assert_eq!((m, n), map.cell(ix, iy));
        }
        // Halfway and a quarter of the way between two neighbours along x and along y.
        let (ix, iy) = (40, 60);
        let [x, y] = g.centre_m(ix, iy);
        let (a, _) = map.cell(ix, iy);
        let (b, _) = map.cell(ix + 1, iy);
        let (c, _) = map.cell(ix, iy + 1);
        for f in [0.25, 0.5, 0.75] {
            let (m, _) = map.sample(x + f * 0.1, y);
            assert!((m - (a + (b - a) * f as f32)).abs() < 1e-5);
            let (m, _) = map.sample(x, y + f * 0.1);
            assert!((m - (a + (c - a) * f as f32)).abs() < 1e-5);
        }
    }

    #[test]
    fn outside_the_map_is_untraversable() {
        let map = BevMap::filled(BevGrid::PAPER, 1.0, 1.0);
        for &(x, y) in &[
            (-2.01, 0.0),
            (8.01, 0.0),
            (0.0, 5.5),
            (0.0, -5.01),
            (f64::NAN, 0.0),
        ] {
            assert_eq!(map.sample(x, y), (OUT_OF_MAP, OUT_OF_MAP), "({x}, {y})");
        }
        // The edge itself is inside and holds the edge cell's value.
        assert_eq!(map.sample(-2.0, -5.0), (1.0, 1.0));
    }

    #[test]
    fn ego_world_transforms_round_trip() {
        let placed = PlacedMap {
            map: BevMap::filled(BevGrid::PAPER, 1.0, 1.0),
            world_from_ego: Pose2::new(10.0, -3.0, std::f64::consts::FRAC_PI_2),
        };
        // One metre ahead of a robot facing +y is one metre north of it.
        let w = placed.world_from_ego([1.0, 0.0]);
        assert!((w[0] - 10.0).abs() < 1e-12 && (w[1] + 2.0).abs() < 1e-12);
        let e = placed.ego_from_world(w);
        assert!((e[0] - 1.0).abs() < 1e-12 && e[1].abs() < 1e-12);
        let t = placed.traction_at(10.0, 100.0);
        assert_eq!(t, Traction::NONE);
    }

    #[test]
    fn clearance_grows_a_zero_into_a_k_square() {
        let g = BevGrid::PAPER;
        for k in [1, 3, 5, 7, 9] {
            let mut map = BevMap::filled(g, 1.0, 1.0);
            map.set(50, 40, 0.0, 0.0);
            let out = map.clearance(k).unwrap();
            assert_eq!(out.mu().len(), 100 * 100);
            let zeros = out.mu().iter().filter(|&&v| v == 0.0).count();
            assert_eq!(zeros, k * k, "k = {k}");
            let r = k / 2;
            for iy in 40 - r..=40 + r {
                for ix in 50 - r..=50 + r {
                    assert_eq!(out.cell(ix, iy), (0.0, 0.0));
                }
            }
        }
    }

    #[test]
    fn clearance_equals_the_naive_reference() {
        let odd = BevGrid {
            x: GridSpec::new(0.0, 3.7, 0.1).unwrap(),
            y: GridSpec::new(-1.0, 1.3, 0.1).unwrap(),
        };
        for seed in 0..4 {
            let map = random_map(seed, BevGrid::PAPER);
            for k in [1, 3, 5, 7, 9, 15] {
                check(&map, k);
            }
            let map = random_map(seed + 100, odd);
            for k in [1, 3, 11, 23] {
                check(&map, k);
            }
        }
    }

    #[test]
    fn clearance_refuses_bad_kernels() {
        let map = BevMap::filled(BevGrid::PAPER, 1.0, 1.0);
        assert_eq!(map.clearance(0), Err(MapError::KernelNotOdd { k: 0 }));
        assert_eq!(map.clearance(4), Err(MapError::KernelNotOdd { k: 4 }));
        assert!(matches!(
            map.clearance(101),
            Err(MapError::KernelTooLarge { .. })
        ));
        assert!(map.clearance(99).is_ok());
    }
}
