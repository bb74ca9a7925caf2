//! One horizon of eq. (2) as a least-squares problem in six unknowns, with analytic Jacobians.
//!
//! The dynamics of eq. (1) are deterministic (no process noise enters eq. 2), so the equality
//! constraints `x_{i+1} = f(x_i, u_i; μ, ν)` fix every state once `x_k` and `m` are known.
//! Single shooting therefore eliminates the states exactly: the unknowns are
//! `z = [px_k, py_k, θ_k, μ, ν, Δθ]`, the states are rolled out from `x_k`, and the problem is
//! the same optimum as eq. (2) with the constraints kept to machine precision. That keeps the
//! solve at six dense unknowns (microseconds) instead of 3(N+1)+3 with constraint multipliers.
//! Over a 2 s window the rollout is short and smooth, so single shooting loses nothing in
//! conditioning that multiple shooting would win back.

// Reason: the Jacobian loops index several rows at once, as in the formulas.
#![allow(clippy::needless_range_loop)]

use super::solver::{LeastSquares, Matrix, Vector};
use crate::model::{Command, Pose2, wrap_angle};

/// Index of the start-of-window east position in the unknowns.
pub const PX: usize = 0;
/// Index of the start-of-window north position.
pub const PY: usize = 1;
/// Index of the start-of-window heading.
pub const TH: usize = 2;
/// Index of μ.
pub const MU: usize = 3;
/// Index of ν.
pub const NU: usize = 4;
/// Index of the compass offset Δθ.
pub const DTH: usize = 5;
/// Number of unknowns.
pub const NZ: usize = 6;

/// A GNSS position residual at `knot + delta_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GnssTerm {
    pub knot: usize,
    pub delta_s: f64,
    /// The measured antenna position in ENU metres (east, north).
    pub enu_m: [f64; 2],
    /// `L⁻¹` for the fix covariance `Σ = L·Lᵀ` (lower triangular), so `‖L⁻¹e‖² = eᵀΣ⁻¹e`.
    pub whiten: [[f64; 2]; 2],
}

/// An IMU heading residual at `knot + delta_s`: `wrap(θ − (yaw + Δθ)) / σ`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct YawTerm {
    pub knot: usize,
    pub delta_s: f64,
    pub yaw_rad: f64,
    pub inv_std: f64,
}

/// The data of one horizon: commands per step, measurements, arrival cost and parameter prior.
#[derive(Debug, Clone, Default)]
pub struct Horizon {
    pub dt_s: f64,
    /// The command applied over each of the N steps.
    pub commands: Vec<Command>,
    pub gnss: Vec<GnssTerm>,
    pub yaw: Vec<YawTerm>,
    /// x̃_k, the mean of the arrival cost.
    pub arrival: Pose2,
    /// m̃, the mean of the parameter prior.
    pub prior: [f64; 3],
    /// The arrival cost and parameter prior as one term `‖S·(z − z̃)‖²`: `S` is a square root
    /// of the joint information matrix `P⁻¹ = SᵀS` of `[x_k, m]`, so the cross terms between
    /// the start state and the parameters that a carried-over covariance has are kept. A
    /// diagonal `S` ([`Horizon::diagonal_sqrt_info`]) is the separate `P_x` and `P_m` of eq. (2).
    pub sqrt_info: Matrix<NZ>,
    /// The GNSS antenna in the body frame (x forward, y left), metres.
    pub lever_arm_m: [f64; 2],
    /// Scratch: states and their Jacobians at the knots.
    pub(super) states: Vec<([f64; 3], [[f64; NZ]; 3])>,
}

/// One Euler step of eq. (1) of length `dt_s`, carrying the Jacobian `∂x/∂z` along.
pub(super) fn advance(
    x: [f64; 3],
    d: &[[f64; NZ]; 3],
    u: Command,
    mu: f64,
    nu: f64,
    dt_s: f64,
) -> ([f64; 3], [[f64; NZ]; 3]) {
    let (s, c) = x[2].sin_cos();
    let ds = u.v_mps * dt_s;
    let a = mu * ds;
    let next = [x[0] + a * c, x[1] + a * s, x[2] + nu * u.omega_radps * dt_s];
    let mut nd = *d;
    for k in 0..NZ {
        nd[0][k] = d[0][k] - a * s * d[2][k];
        nd[1][k] = d[1][k] + a * c * d[2][k];
    }
    nd[0][MU] += ds * c;
    nd[1][MU] += ds * s;
    nd[2][NU] += u.omega_radps * dt_s;
    (next, nd)
}

/// The weight of the joint prior with `P_x` and `P_m` diagonal: `S = diag(1/σ)`.
pub fn diagonal_sqrt_info(arrival_inv_std: [f64; 3], prior_inv_std: [f64; 3]) -> Matrix<NZ> {
    let [a, b, c] = arrival_inv_std;
    let [d, e, f] = prior_inv_std;
    Matrix::from_diagonal(&Vector::from([a, b, c, d, e, f]))
}

/// The whitened residuals of one GNSS fix at the state `x` (with `d = ∂x/∂z`), and their rows.
fn gnss_rows(
    g: &GnssTerm,
    lever_arm_m: [f64; 2],
    x: [f64; 3],
    d: &[[f64; NZ]; 3],
) -> ([f64; 2], [[f64; NZ]; 2]) {
    let [lx, ly] = lever_arm_m;
    let (s, c) = x[2].sin_cos();
    let e = [
        x[0] + c * lx - s * ly - g.enu_m[0],
        x[1] + s * lx + c * ly - g.enu_m[1],
    ];
    let dth = [-s * lx - c * ly, c * lx - s * ly];
    let mut de = [[0.0; NZ]; 2];
    for k in 0..NZ {
        de[0][k] = d[0][k] + dth[0] * d[2][k];
        de[1][k] = d[1][k] + dth[1] * d[2][k];
    }
    let mut values = [0.0; 2];
    let mut rows = [[0.0; NZ]; 2];
    for (i, w) in g.whiten.iter().enumerate() {
        for k in 0..NZ {
            rows[i][k] = w[0] * de[0][k] + w[1] * de[1][k];
        }
        values[i] = w[0] * e[0] + w[1] * e[1];
    }
    (values, rows)
}

/// The whitened residual of one heading reading and its row.
fn yaw_row(y: &YawTerm, x: [f64; 3], d: &[[f64; NZ]; 3], dth: f64) -> (f64, [f64; NZ]) {
    let e = wrap_angle(x[2] - y.yaw_rad - dth);
    let mut row = [0.0; NZ];
    for k in 0..NZ {
        row[k] = y.inv_std * d[2][k];
    }
    row[DTH] -= y.inv_std;
    (y.inv_std * e, row)
}

/// Adds `row·rowᵀ` to the information matrix `info`.
fn accumulate(info: &mut Matrix<NZ>, row: &[f64; NZ]) {
    let j = Vector::from(*row);
    info.ger(1.0, &j, &j, 1.0);
}

impl Horizon {
    /// The time of a measurement at `knot + delta_s` from the start of the horizon, seconds.
    fn offset_s(&self, knot: usize, delta_s: f64) -> f64 {
        knot as f64 * self.dt_s + delta_s
    }

    /// The information `Σ jᵀj` of the measurements taken before `before_s` (from the start of
    /// the horizon), linearised at `z`: what leaves the window when it moves on to `before_s`.
    pub fn information_before(&mut self, z: &[f64; NZ], before_s: f64) -> Matrix<NZ> {
        self.roll_out(z);
        let mut info = Matrix::zeros();
        // A microsecond of slack, so a sample at the new start stays with the new window.
        let before_s = before_s - 1e-6;
        for g in &self.gnss {
            if self.offset_s(g.knot, g.delta_s) < before_s {
                let (x, d) = self.state_at(g.knot, g.delta_s, z);
                let (_, rows) = gnss_rows(g, self.lever_arm_m, x, &d);
                rows.iter().for_each(|r| accumulate(&mut info, r));
            }
        }
        for y in &self.yaw {
            if self.offset_s(y.knot, y.delta_s) < before_s {
                let (x, d) = self.state_at(y.knot, y.delta_s, z);
                accumulate(&mut info, &yaw_row(y, x, &d, z[DTH]).1);
            }
        }
        info
    }

    /// The sum of squared whitened GNSS residuals at `z` of the fixes taken at or after
    /// `from_s` (from the start of the horizon), and how many fixes that is.
    pub fn newest_gnss_chi2(&mut self, z: &[f64; NZ], from_s: f64) -> (f64, usize) {
        self.roll_out(z);
        let (mut sum, mut count) = (0.0, 0);
        for g in &self.gnss {
            if self.offset_s(g.knot, g.delta_s) >= from_s - 1e-6 {
                let (x, d) = self.state_at(g.knot, g.delta_s, z);
                let (values, _) = gnss_rows(g, self.lever_arm_m, x, &d);
                sum += values[0] * values[0] + values[1] * values[1];
                count += 1;
            }
        }
        (sum, count)
    }

    /// Number of steps N.
    pub fn steps(&self) -> usize {
        self.commands.len()
    }

    /// Rolls the states out from `z` (single shooting) with their Jacobians.
    fn roll_out(&mut self, z: &[f64; NZ]) {
        self.states.clear();
        let mut x = [z[PX], z[PY], z[TH]];
        let mut d = [[0.0; NZ]; 3];
        d[0][PX] = 1.0;
        d[1][PY] = 1.0;
        d[2][TH] = 1.0;
        self.states.push((x, d));
        for &u in &self.commands {
            (x, d) = advance(x, &d, u, z[MU], z[NU], self.dt_s);
            self.states.push((x, d));
        }
    }

    /// The state at `knot + delta_s` and its Jacobian, from the last roll-out.
    fn state_at(&self, knot: usize, delta_s: f64, z: &[f64; NZ]) -> ([f64; 3], [[f64; NZ]; 3]) {
        let (x, d) = self.states[knot];
        if delta_s == 0.0 || knot >= self.commands.len() {
            return (x, d);
        }
        advance(x, &d, self.commands[knot], z[MU], z[NU], delta_s)
    }

    /// The pose at the end of the horizon for the unknowns `z`, with `∂pose/∂z`.
    pub fn end_pose(&mut self, z: &[f64; NZ]) -> (Pose2, [[f64; NZ]; 3]) {
        self.roll_out(z);
        let n = self.commands.len();
        let (x, d) = self.states[n];
        (Pose2::new(x[0], x[1], x[2]), d)
    }

    /// The cost of eq. (2) at `z`.
    pub fn cost(&mut self, z: &[f64; NZ]) -> f64 {
        let mut r = Vec::new();
        self.residuals(z, &mut r, None);
        r.iter().map(|v| v * v).sum()
    }
}

impl LeastSquares<NZ> for Horizon {
    fn residuals(&mut self, z: &[f64; NZ], r: &mut Vec<f64>, jac: Option<&mut Vec<[f64; NZ]>>) {
        r.clear();
        self.roll_out(z);
        let mut rows = jac;
        if let Some(j) = rows.as_deref_mut() {
            j.clear();
        }
        let mut push = |value: f64, row: [f64; NZ], rows: &mut Option<&mut Vec<[f64; NZ]>>| {
            r.push(value);
            if let Some(j) = rows.as_deref_mut() {
                j.push(row);
            }
        };
        // Arrival cost and parameter prior ‖z − z̃‖²_P, with the heading and compass offset
        // differences wrapped.
        let e = Vector::from([
            z[PX] - self.arrival.x_m,
            z[PY] - self.arrival.y_m,
            wrap_angle(z[TH] - self.arrival.yaw_rad),
            z[MU] - self.prior[0],
            z[NU] - self.prior[1],
            wrap_angle(z[DTH] - self.prior[2]),
        ]);
        let values = self.sqrt_info * e;
        for (i, value) in values.iter().enumerate() {
            let row = std::array::from_fn(|k| self.sqrt_info[(i, k)]);
            push(*value, row, &mut rows);
        }
        // GNSS: the antenna at p + R(θ)·l against the fix, whitened by the fix covariance.
        for g in &self.gnss {
            let (x, d) = self.state_at(g.knot, g.delta_s, z);
            let (values, jac_rows) = gnss_rows(g, self.lever_arm_m, x, &d);
            for (v, row) in values.into_iter().zip(jac_rows) {
                push(v, row, &mut rows);
            }
        }
        // IMU heading: the true heading is the compass reading plus the offset.
        for y in &self.yaw {
            let (x, d) = self.state_at(y.knot, y.delta_s, z);
            let (v, row) = yaw_row(y, x, &d, z[DTH]);
            push(v, row, &mut rows);
        }
    }
}
