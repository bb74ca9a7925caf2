//! The exact Euclidean distance from every cell of a grid to the nearest obstacle cell, by the
//! two-pass lower-envelope transform of Felzenszwalb and Huttenlocher (2012): one pass along x,
//! one along y, each linear in the number of cells.
//!
//! Distances are between cell centres, in metres (cells may be rectangular). The controller's
//! footprint check and the route planner's clearance cost both read this field.

/// A squared distance standing for "no obstacle on this line"; far beyond any map.
const FAR_SQ_M2: f64 = 1e20;

/// The scratch of [`DistanceField::compute`], kept between calls so a control loop does not
/// allocate.
#[derive(Debug, Clone, Default)]
pub struct DistanceField {
    /// The squared distance after the x pass, then the result's square.
    sq: Vec<f64>,
    /// One line's input, output and lower envelope (parabola apexes and their boundaries).
    line_in: Vec<f64>,
    line_out: Vec<f64>,
    apex: Vec<usize>,
    bound: Vec<f64>,
}

impl DistanceField {
    /// A field whose scratch already holds `cells` cells, in resident memory (so its first
    /// [`DistanceField::compute`] of that size neither allocates nor faults pages in).
    pub fn with_room_for(cells: usize) -> Self {
        let mut f = Self::default();
        f.sq.resize(cells, f64::INFINITY);
        f.sq.clear();
        f
    }

    /// Fills `out_m` (resized to `nx · ny`, row-major with x fastest) with each cell centre's
    /// distance to the nearest cell for which `is_obstacle(index)` holds; `f32::INFINITY` when
    /// there is none. An obstacle cell's own distance is 0.
    pub fn compute(
        &mut self,
        nx: usize,
        ny: usize,
        cell_x_m: f64,
        cell_y_m: f64,
        is_obstacle: impl Fn(usize) -> bool,
        out_m: &mut Vec<f32>,
    ) {
        let n = nx * ny;
        out_m.clear();
        out_m.resize(n, f32::INFINITY);
        if n == 0 {
            return;
        }
        self.sq.clear();
        self.sq.resize(n, 0.0);
        let longest = nx.max(ny);
        self.line_in.resize(longest, 0.0);
        self.line_out.resize(longest, 0.0);
        self.apex.resize(longest, 0);
        self.bound.resize(longest + 1, 0.0);
        // Along x: each row from the obstacle indicator.
        for iy in 0..ny {
            for ix in 0..nx {
                self.line_in[ix] = if is_obstacle(iy * nx + ix) {
                    0.0
                } else {
                    FAR_SQ_M2
                };
            }
            self.line_pass(nx, cell_x_m);
            self.sq[iy * nx..(iy + 1) * nx].copy_from_slice(&self.line_out[..nx]);
        }
        // Along y: each column from the rows' result.
        for ix in 0..nx {
            for iy in 0..ny {
                self.line_in[iy] = self.sq[iy * nx + ix];
            }
            self.line_pass(ny, cell_y_m);
            for iy in 0..ny {
                let d2 = self.line_out[iy];
                out_m[iy * nx + ix] = if d2 >= FAR_SQ_M2 * 0.5 {
                    f32::INFINITY
                } else {
                    d2.sqrt() as f32
                };
            }
        }
    }

    /// The 1-D squared distance transform of `line_in[..n]` into `line_out[..n]`, for samples
    /// `h` metres apart: `out[q] = min_p (h·(q − p))² + in[p]`.
    fn line_pass(&mut self, n: usize, h: f64) {
        let f = &self.line_in;
        let (v, z) = (&mut self.apex, &mut self.bound);
        let at = |q: usize| q as f64 * h;
        let mut k = 0usize;
        v[0] = 0;
        z[0] = f64::NEG_INFINITY;
        z[1] = f64::INFINITY;
        for q in 1..n {
            let fq = f[q] + at(q) * at(q);
            loop {
                let p = v[k];
                // Where the parabola from q overtakes the one from p.
                let s = (fq - (f[p] + at(p) * at(p))) / (2.0 * (at(q) - at(p)));
                // z[0] is −∞, so the first apex is never dropped.
                if k > 0 && s <= z[k] {
                    k -= 1;
                } else {
                    k += 1;
                    v[k] = q;
                    z[k] = s;
                    z[k + 1] = f64::INFINITY;
                    break;
                }
            }
        }
        let mut k = 0usize;
        for q in 0..n {
            while z[k + 1] < at(q) {
                k += 1;
            }
            let d = at(q) - at(v[k]);
            self.line_out[q] = d * d + f[v[k]];
        }
    }
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // An obstacle's own distance is exactly 0.
mod tests {
    use super::*;

    /// The brute-force distance, for comparison.
    fn brute(nx: usize, ny: usize, cx: f64, cy: f64, obstacles: &[bool]) -> Vec<f32> {
        (0..nx * ny)
            .map(|i| {
                let (x, y) = ((i % nx) as f64 * cx, (i / nx) as f64 * cy);
                obstacles
                    .iter()
                    .enumerate()
                    .filter(|(_, o)| **o)
                    .map(|(j, _)| {
                        let (ox, oy) = ((j % nx) as f64 * cx, (j / nx) as f64 * cy);
                        (x - ox).hypot(y - oy)
                    })
                    .fold(f64::INFINITY, f64::min) as f32
            })
            .collect()
    }

    #[test]
    fn matches_brute_force_on_random_grids() {
        let mut field = DistanceField::default();
        let mut out = Vec::new();
        for seed in 0..20u64 {
            let (nx, ny) = (7 + (seed as usize * 5) % 23, 5 + (seed as usize * 3) % 17);
            let (cx, cy) = if seed % 3 == 0 {
                (0.1, 0.25)
            } else {
                (0.2, 0.2)
            };
            let obstacles: Vec<bool> = (0..nx * ny)
                .map(|i| (i as u64 * 2_654_435_761 + seed * 97).is_multiple_of(13))
                .collect();
            field.compute(nx, ny, cx, cy, |i| obstacles[i], &mut out);
            let want = brute(nx, ny, cx, cy, &obstacles);
            for (i, (&got, &w)) in out.iter().zip(&want).enumerate() {
                let same = (got.is_infinite() && w.is_infinite()) || (got - w).abs() < 1e-4;
                assert!(same, "seed {seed} cell {i}: got {got}, want {w}");
            }
        }
    }

    #[test]
    fn no_obstacle_is_infinitely_far_and_an_obstacle_is_at_zero() {
        let mut field = DistanceField::default();
        let mut out = Vec::new();
        field.compute(4, 3, 0.1, 0.1, |_| false, &mut out);
        assert!(out.iter().all(|d| d.is_infinite()));
        field.compute(4, 3, 0.1, 0.1, |i| i == 5, &mut out);
        assert_eq!(out[5], 0.0);
        assert!((out[7] - 0.2).abs() < 1e-6);
        assert!((out[0] - 0.1414).abs() < 1e-3);
    }
}
