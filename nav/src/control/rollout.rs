//! The fast rollout: sampling the controls of a chunk of rollouts and propagating eq. (1) through
//! the map, in f32, [`LANES`] rollouts at a time with lanes innermost so the arithmetic vectorizes.
//!
//! The map lookups are gathers (scalar loads) between vectorized steps. The heading is carried as
//! a unit vector turned by a short polynomial of the step angle, so there is no `sin`/`cos` call
//! in the loop; `yaw` is kept alongside for the heading cost.

use super::critics::{LANES, Lanes};
use crate::map::{BevMap, OUT_OF_MAP};

/// The bilinear corners of one cell: μ at (i, j), (i+1, j), (i, j+1), (i+1, j+1), then ν.
pub(crate) type Quad = [f32; 8];

/// Fills `quads` with each cell's four bilinear corners (clamped at the edges), so that one
/// lookup is one 32-byte load.
pub(crate) fn build_quads(map: &BevMap, quads: &mut Vec<Quad>) {
    let g = map.grid();
    let (nx, ny) = (g.nx(), g.ny());
    let (mu, nu) = (map.mu(), map.nu());
    quads.clear();
    quads.reserve(nx * ny);
    for iy in 0..ny {
        let iy1 = (iy + 1).min(ny - 1);
        for ix in 0..nx {
            let ix1 = (ix + 1).min(nx - 1);
            let c = [iy * nx + ix, iy * nx + ix1, iy1 * nx + ix, iy1 * nx + ix1];
            quads.push([
                mu[c[0]], mu[c[1]], mu[c[2]], mu[c[3]], nu[c[0]], nu[c[1]], nu[c[2]], nu[c[3]],
            ]);
        }
    }
}

/// A bilinear view of a BEV map in f32, with the same semantics as [`BevMap::sample`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct MapView<'a> {
    quads: &'a [Quad],
    nx: usize,
    x_min: f32,
    x_max: f32,
    y_min: f32,
    y_max: f32,
    inv_cell_x: f32,
    inv_cell_y: f32,
    ux_max: f32,
    uy_max: f32,
}

impl<'a> MapView<'a> {
    /// A view of `map` through its quads (made by [`build_quads`] from the same map).
    pub(crate) fn new(map: &BevMap, quads: &'a [Quad]) -> Self {
        let g = map.grid();
        let (nx, ny) = (g.nx(), g.ny());
        Self {
            quads,
            nx,
            x_min: g.x.min_m as f32,
            x_max: g.x.max_m as f32,
            y_min: g.y.min_m as f32,
            y_max: g.y.max_m as f32,
            inv_cell_x: (1.0 / g.x.cell_m) as f32,
            inv_cell_y: (1.0 / g.y.cell_m) as f32,
            ux_max: (nx - 1) as f32,
            uy_max: (ny - 1) as f32,
        }
    }

    /// Bilinear (μ, ν) at an ego point; [`OUT_OF_MAP`] outside (and for NaN).
    #[inline(always)]
    pub(crate) fn sample(&self, x: f32, y: f32) -> (f32, f32) {
        let inside = x >= self.x_min && x <= self.x_max && y >= self.y_min && y <= self.y_max;
        let ux = clampf((x - self.x_min) * self.inv_cell_x - 0.5, 0.0, self.ux_max);
        let uy = clampf((y - self.y_min) * self.inv_cell_y - 0.5, 0.0, self.uy_max);
        let (ix0, iy0) = (ux as usize, uy as usize);
        let (fx, fy) = (ux - ix0 as f32, uy - iy0 as f32);
        let q = self
            .quads
            .get(iy0 * self.nx + ix0)
            .copied()
            .unwrap_or([0.0; 8]);
        let a = q[0] + (q[1] - q[0]) * fx;
        let b = q[2] + (q[3] - q[2]) * fx;
        let c = q[4] + (q[5] - q[4]) * fx;
        let d = q[6] + (q[7] - q[6]) * fx;
        let (mu, nu) = (a + (b - a) * fy, c + (d - c) * fy);
        if inside {
            (mu, nu)
        } else {
            (OUT_OF_MAP, OUT_OF_MAP)
        }
    }
}

/// Velocity and per-step change limits of the sampled controls.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Limits {
    pub v_min: f32,
    pub v_max: f32,
    pub omega_max: f32,
    /// The largest speed change in one step (`a_max · Δt`).
    pub dv_max: f32,
    /// The largest yaw-rate change in one step (`α_max · Δt`).
    pub domega_max: f32,
}

/// `v` clamped to `[lo, hi]` by two selects (which vectorize, unlike `f32::max`'s NaN
/// handling); never panics, unlike `f32::clamp`. A NaN `v` stays NaN, so it reaches the costs
/// and stops the robot.
#[inline(always)]
pub(crate) fn clampf(v: f32, lo: f32, hi: f32) -> f32 {
    let v = if v > hi { hi } else { v };
    if v < lo { lo } else { v }
}

/// Everything a chunk needs besides its own lanes: the map, start, limits and noise.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Problem<'a> {
    pub map: MapView<'a>,
    /// Start pose in the map's ego frame: x, y, yaw.
    pub start: [f32; 3],
    /// The command being applied now (the acceleration limits start from it).
    pub start_cmd: [f32; 2],
    pub dt_s: f32,
    pub steps: usize,
    pub limits: Limits,
    pub sigma_v: f32,
    pub sigma_omega: f32,
    /// Coloured noise pools (unit variance), eight interleaved lane sequences (`row · 8 + lane`).
    pub pool_v: &'a [f32],
    pub pool_omega: &'a [f32],
}

/// The time-major buffers of one chunk (`t · LANES + lane`).
#[derive(Debug, Clone, Default)]
pub(crate) struct ChunkBuf {
    pub x: Vec<f32>,
    pub y: Vec<f32>,
    pub yaw: Vec<f32>,
    pub v: Vec<f32>,
    pub omega: Vec<f32>,
    pub mu: Vec<f32>,
    pub nu: Vec<f32>,
}

impl ChunkBuf {
    pub(crate) fn new(steps: usize) -> Self {
        let n = steps * LANES;
        Self {
            x: vec![0.0; n],
            y: vec![0.0; n],
            yaw: vec![0.0; n],
            v: vec![0.0; n],
            omega: vec![0.0; n],
            mu: vec![0.0; n],
            nu: vec![0.0; n],
        }
    }

    pub(crate) fn lanes(&self, steps: usize) -> Lanes<'_> {
        Lanes {
            steps,
            x: &self.x,
            y: &self.y,
            yaw: &self.yaw,
            v: &self.v,
            omega: &self.omega,
            mu: &self.mu,
            nu: &self.nu,
        }
    }
}

/// Fills the chunk's controls: `nominal + σ·scale·noise`, within the velocity limits and the
/// per-step change limits (which start from the current command). `noise(t)` gives the row of
/// eight noise values (v, ω) at step `t`.
#[inline(always)]
fn sample_with(
    p: &Problem<'_>,
    nominal_v: &[f32],
    nominal_omega: &[f32],
    scales: &[f32; LANES],
    buf: &mut ChunkBuf,
    noise: impl Fn(usize) -> ([f32; LANES], [f32; LANES]),
) {
    let l = p.limits;
    let mut prev_v = [clampf(p.start_cmd[0], l.v_min, l.v_max); LANES];
    let mut prev_w = [clampf(p.start_cmd[1], -l.omega_max, l.omega_max); LANES];
    let (mut sv, mut sw) = ([0.0f32; LANES], [0.0f32; LANES]);
    for lane in 0..LANES {
        sv[lane] = p.sigma_v * scales[lane];
        sw[lane] = p.sigma_omega * scales[lane];
    }
    let rows = buf
        .v
        .chunks_exact_mut(LANES)
        .zip(buf.omega.chunks_exact_mut(LANES));
    for (t, ((vr, wr), (&nv, &nw))) in rows
        .zip(nominal_v.iter().zip(nominal_omega))
        .enumerate()
        .take(p.steps)
    {
        let (ev, ew) = noise(t);
        // One channel at a time, each a plain loop over the lanes, so each vectorizes.
        for lane in 0..LANES {
            let raw = nv + sv[lane] * ev[lane];
            let p = prev_v[lane];
            prev_v[lane] = clampf(clampf(raw, p - l.dv_max, p + l.dv_max), l.v_min, l.v_max);
        }
        for lane in 0..LANES {
            let raw = nw + sw[lane] * ew[lane];
            let p = prev_w[lane];
            let w = clampf(raw, p - l.domega_max, p + l.domega_max);
            prev_w[lane] = clampf(w, -l.omega_max, l.omega_max);
        }
        vr.copy_from_slice(&prev_v);
        wr.copy_from_slice(&prev_w);
    }
}

/// The controls of a whole chunk, whose eight lanes read the pool's eight lane sequences from
/// row `offset` on (contiguous loads).
pub(crate) fn sample_chunk(
    p: &Problem<'_>,
    nominal_v: &[f32],
    nominal_omega: &[f32],
    offset: u32,
    scales: &[f32; LANES],
    buf: &mut ChunkBuf,
) {
    let base = offset as usize * LANES;
    let (pv, pw) = (p.pool_v, p.pool_omega);
    sample_with(p, nominal_v, nominal_omega, scales, buf, |t| {
        let i = base + t * LANES;
        let (mut ev, mut ew) = ([0.0; LANES], [0.0; LANES]);
        ev.copy_from_slice(&pv[i..i + LANES]);
        ew.copy_from_slice(&pw[i..i + LANES]);
        (ev, ew)
    });
}

/// The controls of eight arbitrary samples; lane `l` reads the pool from flat index `bases[l]`
/// (its chunk's row times eight plus its lane) in steps of eight.
pub(crate) fn sample_lanes(
    p: &Problem<'_>,
    nominal_v: &[f32],
    nominal_omega: &[f32],
    bases: &[usize; LANES],
    scales: &[f32; LANES],
    buf: &mut ChunkBuf,
) {
    let (pv, pw) = (p.pool_v, p.pool_omega);
    sample_with(p, nominal_v, nominal_omega, scales, buf, |t| {
        let (mut ev, mut ew) = ([0.0; LANES], [0.0; LANES]);
        for lane in 0..LANES {
            let i = bases[lane] + t * LANES;
            ev[lane] = pv[i];
            ew[lane] = pw[i];
        }
        (ev, ew)
    });
}

/// Turns a unit vector `(c, s)` by a small angle `d` (|d| ≤ 0.5): Taylor terms to d⁷.
#[inline]
fn rotate(c: f32, s: f32, d: f32) -> (f32, f32) {
    let d2 = d * d;
    let cd = 1.0 - d2 * (0.5 - d2 * (1.0 / 24.0 - d2 * (1.0 / 720.0)));
    let sd = d * (1.0 - d2 * (1.0 / 6.0 - d2 * (1.0 / 120.0 - d2 * (1.0 / 5040.0))));
    (c * cd - s * sd, s * cd + c * sd)
}

/// Propagates eq. (1) through the map for the chunk's controls, filling states and traction.
///
/// The traction that scales the command `u_t` is the map's at state `x_t`; `mu[t]` is the
/// traction at `x_{t+1}`, which also feeds the next step.
pub(crate) fn propagate(p: &Problem<'_>, buf: &mut ChunkBuf) {
    let [x0, y0, yaw0] = p.start;
    let (s0, c0) = f64::from(yaw0).sin_cos();
    let (mu0, nu0) = p.map.sample(x0, y0);
    let (mut x, mut y, mut yaw) = ([x0; LANES], [y0; LANES], [yaw0; LANES]);
    let (mut c, mut s) = ([c0 as f32; LANES], [s0 as f32; LANES]);
    let (mut mu, mut nu) = ([mu0; LANES], [nu0; LANES]);
    let dt = p.dt_s;
    let ChunkBuf {
        x: bx,
        y: by,
        yaw: byaw,
        v: bv,
        omega: bw,
        mu: bmu,
        nu: bnu,
    } = buf;
    let state_rows = bx
        .chunks_exact_mut(LANES)
        .zip(by.chunks_exact_mut(LANES))
        .zip(byaw.chunks_exact_mut(LANES));
    let control_rows = bv.chunks_exact(LANES).zip(bw.chunks_exact(LANES));
    let traction_rows = bmu.chunks_exact_mut(LANES).zip(bnu.chunks_exact_mut(LANES));
    for (((rx, ry), ryaw), ((rv, rw), (rmu, rnu))) in state_rows
        .zip(control_rows.zip(traction_rows))
        .take(p.steps)
    {
        let mut d = [0.0f32; LANES];
        for lane in 0..LANES {
            let ds = mu[lane] * rv[lane] * dt;
            x[lane] += ds * c[lane];
            y[lane] += ds * s[lane];
        }
        for lane in 0..LANES {
            d[lane] = nu[lane] * rw[lane] * dt;
            yaw[lane] += d[lane];
        }
        for lane in 0..LANES {
            let (cn, sn) = rotate(c[lane], s[lane], d[lane]);
            c[lane] = cn;
            s[lane] = sn;
        }
        for lane in 0..LANES {
            (mu[lane], nu[lane]) = p.map.sample(x[lane], y[lane]);
        }
        rx.copy_from_slice(&x);
        ry.copy_from_slice(&y);
        ryaw.copy_from_slice(&yaw);
        rmu.copy_from_slice(&mu);
        rnu.copy_from_slice(&nu);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::{BevGrid, BevMap};

    /// Compares the f32 view with `BevMap::sample` at a point.
    fn check(map: &BevMap, x: f64, y: f64) {
        let (m, n) = map.sample(x, y);
        let mut quads = Vec::new();
        build_quads(map, &mut quads);
        let (fm, fnu) = MapView::new(map, &quads).sample(x as f32, y as f32);
        assert!(
            (m - fm).abs() < 1e-4 && (n - fnu).abs() < 1e-4,
            "({x}, {y}): {m},{n} vs {fm},{fnu}"
        );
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
        for &(x, y) in &[
            (0.0, 0.0),
            (-1.99, 4.99),
            (7.96, -4.97),
            (3.333, 1.234),
            (8.0, 5.0),
            (8.01, 0.0),
            (-2.5, 0.0),
            (0.0, -5.2),
        ] {
            check(&map, x, y);
        }
        let mut quads = Vec::new();
        build_quads(&map, &mut quads);
        assert_eq!(MapView::new(&map, &quads).sample(f32::NAN, 0.0), (0.0, 0.0));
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
}
