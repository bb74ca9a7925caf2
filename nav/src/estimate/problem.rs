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

use super::solver::LeastSquares;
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
    /// x̃_k and the square roots of the diagonal of P_x.
    pub arrival: Pose2,
    pub arrival_inv_std: [f64; 3],
    /// m̃ and the square roots of the diagonal of P_m.
    pub prior: [f64; 3],
    pub prior_inv_std: [f64; 3],
    /// The GNSS antenna in the body frame (x forward, y left), metres.
    pub lever_arm_m: [f64; 2],
    /// Scratch: states and their Jacobians at the knots.
    pub(super) states: Vec<([f64; 3], [[f64; NZ]; 3])>,
}

/// One Euler step of eq. (1) of length `dt_s`, carrying the Jacobian `∂x/∂z` along.
fn advance(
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

impl Horizon {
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
        // Arrival cost ‖x_k − x̃_k‖²_Px, with the heading difference wrapped.
        let arrival = [
            z[PX] - self.arrival.x_m,
            z[PY] - self.arrival.y_m,
            wrap_angle(z[TH] - self.arrival.yaw_rad),
        ];
        for (i, (&e, &w)) in arrival.iter().zip(&self.arrival_inv_std).enumerate() {
            let mut row = [0.0; NZ];
            row[PX + i] = w;
            push(w * e, row, &mut rows);
        }
        // Parameter prior ‖m − m̃‖²_Pm, with the compass offset difference wrapped.
        let prior = [
            z[MU] - self.prior[0],
            z[NU] - self.prior[1],
            wrap_angle(z[DTH] - self.prior[2]),
        ];
        for (i, (&e, &w)) in prior.iter().zip(&self.prior_inv_std).enumerate() {
            let mut row = [0.0; NZ];
            row[MU + i] = w;
            push(w * e, row, &mut rows);
        }
        // GNSS: the antenna at p + R(θ)·l against the fix, whitened by the fix covariance.
        let [lx, ly] = self.lever_arm_m;
        for g in &self.gnss {
            let (x, d) = self.state_at(g.knot, g.delta_s, z);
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
            for w in &g.whiten {
                let mut row = [0.0; NZ];
                for k in 0..NZ {
                    row[k] = w[0] * de[0][k] + w[1] * de[1][k];
                }
                push(w[0] * e[0] + w[1] * e[1], row, &mut rows);
            }
        }
        // IMU heading: the true heading is the compass reading plus the offset.
        for y in &self.yaw {
            let (x, d) = self.state_at(y.knot, y.delta_s, z);
            let e = wrap_angle(x[2] - y.yaw_rad - z[DTH]);
            let mut row = [0.0; NZ];
            for k in 0..NZ {
                row[k] = y.inv_std * d[2][k];
            }
            row[DTH] -= y.inv_std;
            push(y.inv_std * e, row, &mut rows);
        }
    }
}
