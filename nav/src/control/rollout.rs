//! The fast rollout: sampling the controls of a chunk of rollouts and propagating eq. (1) through
//! the map, in f32, [`LANES`] rollouts at a time with lanes innermost so the arithmetic vectorizes.
//!
//! A map lookup is done for all eight lanes at once in three stages: the grid coordinates, cell
//! indices and fractions of every lane (vectorized), one 32-byte load of each lane's cell
//! coefficients, and the bilinear polynomials. The loads are per lane, and a profile of the
//! AVX-512 build shows the compiler keeping the polynomials per lane too (the transposition of
//! the loaded cells is what it does not vectorize). The heading is
//! carried as a unit vector turned by a short polynomial of the step angle, so there is no
//! `sin`/`cos` call in the loop; `yaw` is kept alongside for the heading cost.

use super::critics::{LANES, Lanes};
use super::footprint::Rule;
use crate::map::{BevMap, OUT_OF_MAP};

/// One cell's bilinear polynomial for μ then ν: `f(fx, fy) = a + b·fx + c·fy + d·fx·fy`, stored
/// as `[a_μ, b_μ, c_μ, d_μ, a_ν, b_ν, c_ν, d_ν]` (fx, fy ∈ [0, 1] from the cell's centre on).
pub(crate) type Cell = [f32; 8];

/// Fills `cells` with each cell's bilinear coefficients (neighbours clamped at the edges), so one
/// lookup is one 32-byte load, a multiply-add and no branch.
pub(crate) fn build_cells(map: &BevMap, cells: &mut Vec<Cell>) {
    let g = map.grid();
    let (nx, ny) = (g.nx(), g.ny());
    let (mu, nu) = (map.mu(), map.nu());
    cells.clear();
    cells.reserve(nx * ny);
    let coeffs = |c: &[f32], i: [usize; 4]| {
        let (q00, q10, q01, q11) = (c[i[0]], c[i[1]], c[i[2]], c[i[3]]);
        [q00, q10 - q00, q01 - q00, (q11 - q01) - (q10 - q00)]
    };
    for iy in 0..ny {
        let iy1 = (iy + 1).min(ny - 1);
        for ix in 0..nx {
            let ix1 = (ix + 1).min(nx - 1);
            let i = [iy * nx + ix, iy * nx + ix1, iy1 * nx + ix, iy1 * nx + ix1];
            let (m, n) = (coeffs(mu, i), coeffs(nu, i));
            cells.push([m[0], m[1], m[2], m[3], n[0], n[1], n[2], n[3]]);
        }
    }
}

/// A bilinear view of a BEV map in f32, with the same semantics as [`BevMap::sample`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct MapView<'a> {
    cells: &'a [Cell],
    /// Each cell's distance to the nearest obstacle cell (the footprint check); empty for none.
    dist: &'a [f32],
    /// The footprint rule over those distances.
    pub rule: Rule,
    nx: usize,
    x_min: f32,
    x_max: f32,
    y_min: f32,
    y_max: f32,
    /// Grid coordinate `u = x·scale + offset` (cell centres at whole numbers).
    scale_x: f32,
    offset_x: f32,
    scale_y: f32,
    offset_y: f32,
    ux_max: f32,
    uy_max: f32,
}

impl<'a> MapView<'a> {
    /// A view of `map` through its cells (made by [`build_cells`] from the same map) and the
    /// footprint check: `dist` (one distance per cell, or empty for no check) under `rule`.
    pub(crate) fn new(map: &BevMap, cells: &'a [Cell], dist: &'a [f32], rule: Rule) -> Self {
        let g = map.grid();
        let (nx, ny) = (g.nx(), g.ny());
        let dist = if dist.len() == cells.len() { dist } else { &[] };
        Self {
            cells,
            dist,
            rule,
            nx,
            x_min: g.x.min_m as f32,
            x_max: g.x.max_m as f32,
            y_min: g.y.min_m as f32,
            y_max: g.y.max_m as f32,
            scale_x: (1.0 / g.x.cell_m) as f32,
            offset_x: (-g.x.min_m / g.x.cell_m - 0.5) as f32,
            scale_y: (1.0 / g.y.cell_m) as f32,
            offset_y: (-g.y.min_m / g.y.cell_m - 0.5) as f32,
            ux_max: (nx - 1) as f32,
            uy_max: (ny - 1) as f32,
        }
    }

    /// Bilinear (μ, ν) at an ego point; [`OUT_OF_MAP`] outside (and for NaN).
    pub(crate) fn sample(&self, x: f32, y: f32) -> (f32, f32) {
        let (mut mu, mut nu) = ([0.0; LANES], [0.0; LANES]);
        self.sample_lanes(&[x; LANES], &[y; LANES], &mut mu, &mut nu);
        (mu[0], nu[0])
    }

    /// Whether the ego point (x, y) lies on the map (false for NaN), and its grid coordinates
    /// plus `shift`, clamped to the grid: `shift` 0 gives the bilinear cell's corner, 0.5 lets
    /// a floor find the nearest centre.
    #[inline(always)]
    fn grid_uv(&self, x: f32, y: f32, shift: f32) -> (bool, f32, f32) {
        let on_map = x >= self.x_min && x <= self.x_max && y >= self.y_min && y <= self.y_max;
        let ux = clampf(x * self.scale_x + self.offset_x + shift, 0.0, self.ux_max);
        let uy = clampf(y * self.scale_y + self.offset_y + shift, 0.0, self.uy_max);
        (on_map, ux, uy)
    }

    /// Bilinear (μ, ν) at eight ego points at once; [`OUT_OF_MAP`] outside (and for NaN).
    #[inline(always)]
    pub(crate) fn sample_lanes(
        &self,
        x: &[f32; LANES],
        y: &[f32; LANES],
        mu: &mut [f32; LANES],
        nu: &mut [f32; LANES],
    ) {
        let cells = self.cells;
        if cells.is_empty() {
            *mu = [OUT_OF_MAP; LANES];
            *nu = [OUT_OF_MAP; LANES];
            return;
        }
        let mut inside = [false; LANES];
        let mut index = [0u32; LANES];
        let (mut fx, mut fy) = ([0.0f32; LANES], [0.0f32; LANES]);
        let nx = self.nx as f32;
        for l in 0..LANES {
            let (on_map, ux, uy) = self.grid_uv(x[l], y[l], 0.0);
            inside[l] = on_map;
            let (cx, cy) = (floor_small(ux), floor_small(uy));
            fx[l] = ux - cx;
            fy[l] = uy - cy;
            index[l] = small_to_u32(cy * nx + cx);
        }
        let mut q = [[0.0f32; LANES]; 8];
        let last = cells.len() - 1;
        for l in 0..LANES {
            // The index is in the map for any finite point (NaN lanes are clamped here and
            // masked below).
            let c = cells[(index[l] as usize).min(last)];
            for (k, v) in c.iter().enumerate() {
                q[k][l] = *v;
            }
        }
        for l in 0..LANES {
            let (a, b, c, d) = (q[0][l], q[1][l], q[2][l], q[3][l]);
            let m = (a + c * fy[l]) + fx[l] * (b + d * fy[l]);
            let (a, b, c, d) = (q[4][l], q[5][l], q[6][l], q[7][l]);
            let n = (a + c * fy[l]) + fx[l] * (b + d * fy[l]);
            mu[l] = if inside[l] { m } else { OUT_OF_MAP };
            nu[l] = if inside[l] { n } else { OUT_OF_MAP };
        }
    }

    /// The footprint check's distance to the nearest obstacle at eight ego points at once (at
    /// each point's nearest cell). Off the map (and for NaN) it is infinite: the map shows
    /// nothing there, and μ is 0 there so nothing moves anyway.
    #[inline(always)]
    pub(crate) fn distance_lanes(&self, x: &[f32; LANES], y: &[f32; LANES]) -> [f32; LANES] {
        let dist = self.dist;
        if dist.is_empty() {
            return [f32::INFINITY; LANES];
        }
        let mut inside = [false; LANES];
        let mut index = [0u32; LANES];
        let nx = self.nx as f32;
        for l in 0..LANES {
            // The nearest centre: the grid coordinate rounded (centres are whole numbers).
            let (on_map, ux, uy) = self.grid_uv(x[l], y[l], 0.5);
            inside[l] = on_map;
            index[l] = small_to_u32(floor_small(uy) * nx + floor_small(ux));
        }
        let last = dist.len() - 1;
        let mut out = [f32::INFINITY; LANES];
        for l in 0..LANES {
            let d = dist[(index[l] as usize).min(last)];
            out[l] = if inside[l] { d } else { f32::INFINITY };
        }
        out
    }
}

/// 2²³: adding it to a float in [0, 2²³) rounds that float to an integer held in the mantissa.
const MAGIC: f32 = 8_388_608.0;

/// The largest map, in cells, whose cell indices [`small_to_u32`] gives exactly.
pub(crate) const MAX_CELLS: usize = 1 << 22;

/// `floor(u)` for `u` in [0, 2²²], with float operations only (so it vectorizes on the baseline
/// target, where a float-to-int conversion per lane does not).
#[inline(always)]
fn floor_small(u: f32) -> f32 {
    let r = (u + MAGIC) - MAGIC;
    if r > u { r - 1.0 } else { r }
}

/// A whole float in [0, 2²²] as an integer, read from the mantissa of `k + 2²³`.
#[inline(always)]
fn small_to_u32(k: f32) -> u32 {
    (k + MAGIC).to_bits().wrapping_sub(MAGIC.to_bits())
}

/// Runs `op` compiled for the widest instruction set this processor offers (AVX2 with FMA, or
/// AVX-512), chosen at run time by `pulp`, or for the baseline target where it has neither.
/// Everything `op` calls must be `#[inline(always)]` (and not recursive), or it is compiled for
/// the baseline; a closure would not do, since it is compiled on its own when large. The results
/// do not depend on the choice: Rust never fuses a multiply and an add on its own, so every
/// operation rounds as it does on the baseline.
#[inline(always)]
pub(crate) fn with_best_simd<Op: pulp::WithSimd>(op: Op) -> Op::Output {
    pulp::Arch::new().dispatch(op)
}

/// [`rollout_group`] as an operation for [`with_best_simd`].
#[derive(Debug)]
pub(crate) struct RolloutGroup<'a, 'p> {
    pub p: &'a Problem<'p>,
    pub nominal_v: &'a [f32],
    pub nominal_omega: &'a [f32],
    pub noise: &'a [ChunkNoise],
    pub bufs: &'a mut [ChunkBuf],
}

impl pulp::WithSimd for RolloutGroup<'_, '_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        rollout_group(
            self.p,
            self.nominal_v,
            self.nominal_omega,
            self.noise,
            self.bufs,
        );
    }
}

/// [`propagate_group`] as an operation for [`with_best_simd`].
struct PropagateGroup<'a, 'p> {
    p: &'a Problem<'p>,
    bufs: &'a mut [ChunkBuf],
}

impl pulp::WithSimd for PropagateGroup<'_, '_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        propagate_group(self.p, self.bufs);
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

/// The time-major states and traction of one chunk (`t · LANES + lane`).
#[derive(Debug, Clone, Default)]
pub(crate) struct States {
    pub x: Vec<f32>,
    pub y: Vec<f32>,
    pub yaw: Vec<f32>,
    pub mu: Vec<f32>,
    pub nu: Vec<f32>,
    /// 1 from the step on which the rollout's footprint check refused a move (it ends there),
    /// 0 before.
    pub hit: Vec<f32>,
}

impl States {
    pub(crate) fn new(steps: usize) -> Self {
        let n = steps * LANES;
        Self {
            x: vec![0.0; n],
            y: vec![0.0; n],
            yaw: vec![0.0; n],
            mu: vec![0.0; n],
            nu: vec![0.0; n],
            hit: vec![0.0; n],
        }
    }

    /// The critics' view of these states and the controls `v`, `omega` that led to them.
    pub(crate) fn lanes<'a>(&'a self, steps: usize, v: &'a [f32], omega: &'a [f32]) -> Lanes<'a> {
        Lanes {
            steps,
            x: &self.x,
            y: &self.y,
            yaw: &self.yaw,
            v,
            omega,
            mu: &self.mu,
            nu: &self.nu,
            hit: &self.hit,
        }
    }
}

/// The controls and states of one chunk, for the rollouts re-made after the optimization.
#[derive(Debug, Clone, Default)]
pub(crate) struct ChunkBuf {
    pub v: Vec<f32>,
    pub omega: Vec<f32>,
    pub states: States,
}

impl ChunkBuf {
    pub(crate) fn new(steps: usize) -> Self {
        Self {
            v: vec![0.0; steps * LANES],
            omega: vec![0.0; steps * LANES],
            states: States::new(steps),
        }
    }

    pub(crate) fn lanes(&self, steps: usize) -> Lanes<'_> {
        self.states.lanes(steps, &self.v, &self.omega)
    }

    /// Propagates this chunk's own controls.
    pub(crate) fn propagate(&mut self, p: &Problem<'_>) {
        with_best_simd(PropagateGroup {
            p,
            bufs: std::slice::from_mut(self),
        });
    }
}

/// Makes a chunk's controls, step by step: `nominal + σ·scale·noise`, within the velocity limits
/// and the per-step change limits (which start from the current command). `noise(t)` gives the
/// row of eight noise values (v, ω) at step `t`; `emit(t, v, ω)` takes the row of controls.
#[inline(always)]
fn sample_with(
    p: &Problem<'_>,
    nominal_v: &[f32],
    nominal_omega: &[f32],
    scales: &[f32; LANES],
    noise: impl Fn(usize) -> ([f32; LANES], [f32; LANES]),
    mut emit: impl FnMut(usize, &[f32; LANES], &[f32; LANES]),
) {
    let l = p.limits;
    let mut prev_v = [clampf(p.start_cmd[0], l.v_min, l.v_max); LANES];
    let mut prev_w = [clampf(p.start_cmd[1], -l.omega_max, l.omega_max); LANES];
    let (mut sv, mut sw) = ([0.0f32; LANES], [0.0f32; LANES]);
    for lane in 0..LANES {
        sv[lane] = p.sigma_v * scales[lane];
        sw[lane] = p.sigma_omega * scales[lane];
    }
    let nominal = nominal_v.iter().zip(nominal_omega).take(p.steps);
    for (t, (&nv, &nw)) in nominal.enumerate() {
        let (ev, ew) = noise(t);
        step_controls(&l, nv, nw, &sv, &sw, &ev, &ew, &mut prev_v, &mut prev_w);
        emit(t, &prev_v, &prev_w);
    }
}

/// One step of the sampled controls of eight lanes: `nominal + σ·noise`, clamped into the
/// change limits around the previous control and into the velocity limits.
///
/// The previous control is within the velocity limits, so clamping once into the intersection
/// of the two ranges equals clamping into one and then the other (bit for bit: only selections
/// and the same `p ± Δ`), with a shorter chain of dependent operations from step to step.
#[inline(always)]
#[allow(clippy::too_many_arguments)] // Two channels of nominal, scale, noise and state.
fn step_controls(
    l: &Limits,
    nv: f32,
    nw: f32,
    sv: &[f32; LANES],
    sw: &[f32; LANES],
    ev: &[f32; LANES],
    ew: &[f32; LANES],
    prev_v: &mut [f32; LANES],
    prev_w: &mut [f32; LANES],
) {
    // One channel at a time, each a plain loop over the lanes, so each vectorizes.
    for lane in 0..LANES {
        let raw = nv + sv[lane] * ev[lane];
        let p = prev_v[lane];
        let lo = if p - l.dv_max > l.v_min {
            p - l.dv_max
        } else {
            l.v_min
        };
        let hi = if p + l.dv_max < l.v_max {
            p + l.dv_max
        } else {
            l.v_max
        };
        prev_v[lane] = clampf(raw, lo, hi);
    }
    for lane in 0..LANES {
        let raw = nw + sw[lane] * ew[lane];
        let p = prev_w[lane];
        let lo = if p - l.domega_max > -l.omega_max {
            p - l.domega_max
        } else {
            -l.omega_max
        };
        let hi = if p + l.domega_max < l.omega_max {
            p + l.domega_max
        } else {
            l.omega_max
        };
        prev_w[lane] = clampf(raw, lo, hi);
    }
}

/// The noise rows of a chunk whose eight lanes read the pool's eight lane sequences from row
/// `offset` on (contiguous loads).
#[inline(always)]
fn chunk_noise<'a>(
    p: &Problem<'a>,
    offset: u32,
) -> impl Fn(usize) -> ([f32; LANES], [f32; LANES]) + 'a {
    let base = offset as usize * LANES;
    let (pv, pw) = (p.pool_v, p.pool_omega);
    move |t| {
        let i = base + t * LANES;
        let (mut ev, mut ew) = ([0.0; LANES], [0.0; LANES]);
        ev.copy_from_slice(&pv[i..i + LANES]);
        ew.copy_from_slice(&pw[i..i + LANES]);
        (ev, ew)
    }
}

/// The controls `v`, `omega` (time-major) of a whole chunk, with noise from row `offset`.
#[allow(clippy::too_many_arguments)] // The chunk's inputs and its two outputs, all distinct.
#[inline(always)]
pub(crate) fn sample_chunk(
    p: &Problem<'_>,
    nominal_v: &[f32],
    nominal_omega: &[f32],
    offset: u32,
    scales: &[f32; LANES],
    v: &mut [f32],
    omega: &mut [f32],
) {
    let (vr, wr) = (
        v.as_chunks_mut::<LANES>().0,
        omega.as_chunks_mut::<LANES>().0,
    );
    let noise = chunk_noise(p, offset);
    sample_with(p, nominal_v, nominal_omega, scales, noise, |t, v, w| {
        if let (Some(a), Some(b)) = (vr.get_mut(t), wr.get_mut(t)) {
            (*a, *b) = (*v, *w);
        }
    });
}

/// Re-makes a chunk's controls (as [`sample_chunk`]) and adds them, weighted per lane, to
/// `acc_v[t][lane]` and `acc_omega[t][lane]`. Making them again is cheaper than storing them:
/// the work stays in registers.
#[allow(clippy::too_many_arguments)] // The chunk's inputs, its weights and two accumulators.
#[inline(always)]
pub(crate) fn accumulate_chunk(
    p: &Problem<'_>,
    nominal_v: &[f32],
    nominal_omega: &[f32],
    offset: u32,
    scales: &[f32; LANES],
    weights: &[f32; LANES],
    acc_v: &mut [[f32; LANES]],
    acc_omega: &mut [[f32; LANES]],
) {
    let noise = chunk_noise(p, offset);
    sample_with(p, nominal_v, nominal_omega, scales, noise, |t, v, w| {
        if let (Some(a), Some(b)) = (acc_v.get_mut(t), acc_omega.get_mut(t)) {
            // Summed in registers and stored once (in place, the compiler kept it scalar).
            let (mut sv, mut sw) = (*a, *b);
            for lane in 0..LANES {
                sv[lane] += weights[lane] * v[lane];
                sw[lane] += weights[lane] * w[lane];
            }
            (*a, *b) = (sv, sw);
        }
    });
}

/// The controls of eight arbitrary samples; lane `l` reads the pool from flat index `bases[l]`
/// (its chunk's row times eight plus its lane) in steps of eight.
#[inline(always)]
pub(crate) fn sample_lanes(
    p: &Problem<'_>,
    nominal_v: &[f32],
    nominal_omega: &[f32],
    bases: &[usize; LANES],
    scales: &[f32; LANES],
    buf: &mut ChunkBuf,
) {
    let (pv, pw) = (p.pool_v, p.pool_omega);
    let noise = |t| {
        let (mut ev, mut ew) = ([0.0; LANES], [0.0; LANES]);
        for lane in 0..LANES {
            let i = bases[lane] + t * LANES;
            ev[lane] = pv[i];
            ew[lane] = pw[i];
        }
        (ev, ew)
    };
    let (vr, wr) = (
        buf.v.as_chunks_mut::<LANES>().0,
        buf.omega.as_chunks_mut::<LANES>().0,
    );
    sample_with(p, nominal_v, nominal_omega, scales, noise, |t, v, w| {
        if let (Some(a), Some(b)) = (vr.get_mut(t), wr.get_mut(t)) {
            (*a, *b) = (*v, *w);
        }
    });
}

/// Turns a unit vector `(c, s)` by a small angle `d` (|d| ≤ 0.5): Taylor terms to d⁷.
#[inline(always)]
fn rotate(c: f32, s: f32, d: f32) -> (f32, f32) {
    let d2 = d * d;
    let cd = 1.0 - d2 * (0.5 - d2 * (1.0 / 24.0 - d2 * (1.0 / 720.0)));
    let sd = d * (1.0 - d2 * (1.0 / 6.0 - d2 * (1.0 / 120.0 - d2 * (1.0 / 5040.0))));
    (c * cd - s * sd, s * cd + c * sd)
}

/// How many chunks [`propagate_group`] rolls out side by side. One: compiled for AVX-512 (see
/// [`with_best_simd`]) a chunk's state fills the registers, and more chunks spill them to the
/// stack. Measured on an AMD EPYC with AVX-512, one chunk was about 10 % faster than two, and
/// two were faster than four. On the SSE baseline two would overlap the lookups' latency better.
pub(crate) const GROUP: usize = 1;

/// Propagates eq. (1) through the map for the controls of each chunk in `bufs`, [`GROUP`] chunks
/// at a time, filling its states and traction.
///
/// The traction that scales the command `u_t` is the map's at state `x_t`; `mu[t]` is the
/// traction at `x_{t+1}`, which also feeds the next step. Each step of a rollout waits for the
/// map lookup of the step before; several chunks in one loop (`GROUP` > 1) let the processor
/// overlap those waits, at the price of registers.
#[inline(always)]
pub(crate) fn propagate_group(p: &Problem<'_>, bufs: &mut [ChunkBuf]) {
    // A loop, not recursion: a recursive function cannot be inlined into `with_best_simd`.
    for group in bufs.chunks_mut(GROUP) {
        match group {
            [a, b] => propagate_n(p, &mut [a, b], None),
            [a] => propagate_n(p, &mut [a], None),
            _ => {}
        }
    }
}

/// Where a chunk's noise comes from: its row in the pools and its lanes' noise scales.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ChunkNoise {
    pub offset: u32,
    pub scales: [f32; LANES],
}

/// Samples the controls of each chunk in `bufs` (as [`sample_chunk`], chunk `g` with
/// `noise[g]`) and propagates them (as [`propagate_group`]) in the same loop over the steps,
/// so the sampling of a step overlaps the map lookups.
#[inline(always)]
pub(crate) fn rollout_group(
    p: &Problem<'_>,
    nominal_v: &[f32],
    nominal_omega: &[f32],
    noise: &[ChunkNoise],
    bufs: &mut [ChunkBuf],
) {
    let nominal = (nominal_v, nominal_omega);
    // A loop, not recursion: a recursive function cannot be inlined into `with_best_simd`.
    for (n, b) in noise.chunks(GROUP).zip(bufs.chunks_mut(GROUP)) {
        match (n, b) {
            ([n0, n1], [a, b]) => propagate_n(p, &mut [a, b], Some((nominal, [*n0, *n1]))),
            ([n0], [a]) | ([n0, _], [a]) | ([n0], [a, _]) => {
                propagate_n(p, &mut [a], Some((nominal, [*n0])));
            }
            _ => {}
        }
    }
}

/// The nominal sequence and each chunk's noise, when [`propagate_n`] samples the controls.
type Sampling<'a, const G: usize> = ((&'a [f32], &'a [f32]), [ChunkNoise; G]);

/// [`propagate_group`] (or, with `sampling`, [`rollout_group`]) for exactly `G` chunks.
#[inline(always)]
fn propagate_n<const G: usize>(
    p: &Problem<'_>,
    bufs: &mut [&mut ChunkBuf; G],
    sampling: Option<Sampling<'_, G>>,
) {
    let [x0, y0, yaw0] = p.start;
    let (s0, c0) = f64::from(yaw0).sin_cos();
    let (mu0, nu0) = p.map.sample(x0, y0);
    let (mut x, mut y, mut yaw) = ([[x0; LANES]; G], [[y0; LANES]; G], [[yaw0; LANES]; G]);
    let (mut c, mut s) = ([[c0 as f32; LANES]; G], [[s0 as f32; LANES]; G]);
    let (mut mu, mut nu) = ([[mu0; LANES]; G], [[nu0; LANES]; G]);
    // 1 while a rollout's footprint has touched nothing, 0 from its first refused move on.
    let mut alive = [[1.0f32; LANES]; G];
    let d0 = p.map.distance_lanes(&[x0; LANES], &[y0; LANES])[0];
    let mut prev_d = [[d0; LANES]; G];
    let rule = p.map.rule;
    let dt = p.dt_s;
    let steps = bufs
        .iter()
        .map(|b| {
            let st = &b.states;
            let n = [
                b.v.len(),
                b.omega.len(),
                st.x.len(),
                st.y.len(),
                st.yaw.len(),
            ];
            let m = [st.mu.len(), st.nu.len(), st.hit.len()];
            n.into_iter().chain(m).min().unwrap_or(0) / LANES
        })
        .min()
        .unwrap_or(0)
        .min(p.steps);
    let l = p.limits;
    let mut prev_v = [[clampf(p.start_cmd[0], l.v_min, l.v_max); LANES]; G];
    let mut prev_w = [[clampf(p.start_cmd[1], -l.omega_max, l.omega_max); LANES]; G];
    let (mut sv, mut sw) = ([[0.0f32; LANES]; G], [[0.0f32; LANES]; G]);
    let mut bases = [0usize; G];
    let (mut nominal_v, mut nominal_w): (&[f32], &[f32]) = (&[], &[]);
    if let Some(((nv, nw), noise)) = &sampling {
        (nominal_v, nominal_w) = (nv, nw);
        for g in 0..G {
            bases[g] = noise[g].offset as usize * LANES;
            for lane in 0..LANES {
                sv[g][lane] = p.sigma_v * noise[g].scales[lane];
                sw[g][lane] = p.sigma_omega * noise[g].scales[lane];
            }
        }
    }
    let steps = if sampling.is_some() {
        steps.min(nominal_v.len()).min(nominal_w.len())
    } else {
        steps
    };
    let (pv, pw) = (p.pool_v, p.pool_omega);
    for t in 0..steps {
        let row = t * LANES..(t + 1) * LANES;
        if sampling.is_some() {
            for g in 0..G {
                let i = bases[g] + t * LANES;
                let (mut ev, mut ew) = ([0.0; LANES], [0.0; LANES]);
                ev.copy_from_slice(&pv[i..i + LANES]);
                ew.copy_from_slice(&pw[i..i + LANES]);
                let (nv, nw) = (nominal_v[t], nominal_w[t]);
                let (pv_g, pw_g) = (&mut prev_v[g], &mut prev_w[g]);
                step_controls(&l, nv, nw, &sv[g], &sw[g], &ev, &ew, pv_g, pw_g);
                bufs[g].v[row.clone()].copy_from_slice(&prev_v[g]);
                bufs[g].omega[row.clone()].copy_from_slice(&prev_w[g]);
            }
        }
        let (mut nx_, mut ny_) = ([[0.0f32; LANES]; G], [[0.0f32; LANES]; G]);
        // Where the command would take the robot on full traction: the footprint check asks
        // about that point, since the map's μ may be lower than the ground's (the kernel lowers
        // it beside every obstacle, where a rollout would otherwise think it cannot move).
        let (mut cx_, mut cy_) = ([[0.0f32; LANES]; G], [[0.0f32; LANES]; G]);
        for g in 0..G {
            let (rv, rw) = (&bufs[g].v[row.clone()], &bufs[g].omega[row.clone()]);
            for lane in 0..LANES {
                let reach = rv[lane] * dt;
                cx_[g][lane] = x[g][lane] + reach * c[g][lane];
                cy_[g][lane] = y[g][lane] + reach * s[g][lane];
                let ds = mu[g][lane] * reach;
                nx_[g][lane] = x[g][lane] + ds * c[g][lane];
                ny_[g][lane] = y[g][lane] + ds * s[g][lane];
                let d = nu[g][lane] * rw[lane] * dt;
                yaw[g][lane] += d;
                (c[g][lane], s[g][lane]) = rotate(c[g][lane], s[g][lane], d);
            }
        }
        for g in 0..G {
            // A move the footprint check refuses does not happen, and the rollout ends there:
            // it keeps its last free position (and may only turn, which a disc allows).
            let d = p.map.distance_lanes(&cx_[g], &cy_[g]);
            for lane in 0..LANES {
                let (px, py) = (cx_[g][lane], cy_[g][lane]);
                let refused = rule.refuses(prev_d[g][lane], d[lane], px, py);
                alive[g][lane] = if refused { 0.0 } else { alive[g][lane] };
                let keep = alive[g][lane] > 0.5;
                x[g][lane] = if keep { nx_[g][lane] } else { x[g][lane] };
                y[g][lane] = if keep { ny_[g][lane] } else { y[g][lane] };
                prev_d[g][lane] = if keep { d[lane] } else { prev_d[g][lane] };
            }
        }
        for g in 0..G {
            p.map.sample_lanes(&x[g], &y[g], &mut mu[g], &mut nu[g]);
            for lane in 0..LANES {
                // A rollout that has ended stands still.
                mu[g][lane] *= alive[g][lane];
            }
        }
        for g in 0..G {
            let st = &mut bufs[g].states;
            st.x[row.clone()].copy_from_slice(&x[g]);
            st.y[row.clone()].copy_from_slice(&y[g]);
            st.yaw[row.clone()].copy_from_slice(&yaw[g]);
            st.mu[row.clone()].copy_from_slice(&mu[g]);
            st.nu[row.clone()].copy_from_slice(&nu[g]);
            for (h, &a) in st.hit[row.clone()].iter_mut().zip(&alive[g]) {
                *h = 1.0 - a;
            }
        }
    }
}

#[cfg(test)]
mod tests;
