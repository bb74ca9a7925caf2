//! A bounded Levenberg–Marquardt solver for small dense least-squares problems.
//!
//! The RHE has six unknowns, so dense normal equations in nalgebra's stack-allocated static
//! matrices and their Cholesky solve cost microseconds, and a general-purpose optimiser (IPOPT
//! through CasADi in the original, or PANOC) would spend more time on set-up than on the solve.
//! Bounds are kept exactly by an active-set projection: a variable that sits on a bound with the
//! gradient pushing it outward is held fixed for the step, the Gauss–Newton step is solved over
//! the others, and the trial point is clamped back into the box. Increasing the damping turns the step into a diagonally scaled
//! gradient step, whose projection is a descent direction, so every accepted step lowers the
//! cost and every iterate is feasible.

// Reason: the bound and active-set loops index several arrays at once, as in the formulas.
#![allow(clippy::needless_range_loop)]

use nalgebra::{Cholesky, SMatrix, SVector};

/// A vector over the `N` unknowns, on the stack.
pub type Vector<const N: usize> = SVector<f64, N>;
/// An `N × N` matrix over the unknowns, on the stack.
pub type Matrix<const N: usize> = SMatrix<f64, N, N>;

/// A least-squares problem `min Σ rᵢ(z)²` with `N` unknowns.
pub trait LeastSquares<const N: usize> {
    /// Fills `r` with the residuals at `z` and, when asked, `jac` with one row `∂rᵢ/∂z` per
    /// residual. Both vectors are cleared by the callee.
    fn residuals(&mut self, z: &[f64; N], r: &mut Vec<f64>, jac: Option<&mut Vec<[f64; N]>>);
}

/// Box bounds and frozen variables. A frozen variable keeps its starting value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds<const N: usize> {
    pub lower: [f64; N],
    pub upper: [f64; N],
    pub frozen: [bool; N],
}

impl<const N: usize> Bounds<N> {
    /// No bounds and nothing frozen.
    pub fn free() -> Self {
        Self {
            lower: [f64::NEG_INFINITY; N],
            upper: [f64::INFINITY; N],
            frozen: [false; N],
        }
    }

    /// Clamps `z` into the box.
    pub fn project(&self, z: &mut [f64; N]) {
        for i in 0..N {
            z[i] = z[i].clamp(self.lower[i], self.upper[i]);
        }
    }

    /// The projected gradient `z − P(z − g)` (zero for frozen variables), as a max-norm.
    pub fn projected_gradient_norm(&self, z: &[f64; N], g: &[f64; N]) -> f64 {
        let mut worst = 0.0_f64;
        for i in 0..N {
            if self.frozen[i] {
                continue;
            }
            let moved = (z[i] - g[i]).clamp(self.lower[i], self.upper[i]);
            worst = worst.max((z[i] - moved).abs());
        }
        worst
    }
}

/// Solver settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolverSettings {
    /// Iteration cap (each cost evaluation of a trial step counts as one iteration).
    pub max_iterations: usize,
    /// Converged when the projected gradient's max-norm is at most this times `1 + cost`.
    pub gradient_tolerance: f64,
    /// Starting Levenberg–Marquardt damping.
    pub initial_damping: f64,
}

impl Default for SolverSettings {
    fn default() -> Self {
        Self {
            max_iterations: 60,
            gradient_tolerance: 1e-6,
            initial_damping: 1e-6,
        }
    }
}

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum SolveStatus {
    /// The projected gradient fell below the tolerance.
    Converged,
    /// No further decrease is possible in floating point; the point is a minimum to precision.
    Stalled,
    /// The iteration cap was reached first.
    IterationLimit,
    /// The cost or a residual was not finite at the start.
    NonFinite,
}

/// The convergence report of one solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveReport<const N: usize> {
    pub status: SolveStatus,
    pub iterations: usize,
    /// `Σ rᵢ²` at the returned point.
    pub cost: f64,
    /// Max-norm of the projected gradient of the cost at the returned point.
    pub projected_gradient_norm: f64,
    /// The Gauss–Newton matrix `2·JᵀJ` at the returned point (the cost's Hessian estimate).
    pub hessian: Matrix<N>,
}

impl<const N: usize> SolveReport<N> {
    /// Whether the returned point can be trusted as a minimum.
    pub fn ok(&self) -> bool {
        matches!(self.status, SolveStatus::Converged | SolveStatus::Stalled)
            && self.cost.is_finite()
    }
}

/// Scratch buffers, kept between solves so a solve allocates nothing.
#[derive(Debug, Default, Clone)]
pub struct Workspace<const N: usize> {
    r: Vec<f64>,
    jac: Vec<[f64; N]>,
    r_trial: Vec<f64>,
}

fn cost_of(r: &[f64]) -> f64 {
    r.iter().map(|x| x * x).sum()
}

/// Solves the bounded problem from `z0` (projected into the box first).
pub fn solve<const N: usize, P: LeastSquares<N>>(
    problem: &mut P,
    z0: [f64; N],
    bounds: &Bounds<N>,
    settings: &SolverSettings,
    ws: &mut Workspace<N>,
) -> ([f64; N], SolveReport<N>) {
    let mut z = z0;
    bounds.project(&mut z);
    let mut lambda = settings.initial_damping;
    let mut iterations = 0;
    let mut report = SolveReport {
        status: SolveStatus::IterationLimit,
        iterations: 0,
        cost: f64::NAN,
        projected_gradient_norm: f64::NAN,
        hessian: Matrix::zeros(),
    };
    problem.residuals(&z, &mut ws.r, Some(&mut ws.jac));
    let mut cost = cost_of(&ws.r);
    if !cost.is_finite() {
        report.status = SolveStatus::NonFinite;
        return (z0, report);
    }
    loop {
        let (g, h) = normal_equations(&ws.r, &ws.jac);
        let pg = bounds.projected_gradient_norm(&z, &g.into());
        report.cost = cost;
        report.projected_gradient_norm = pg;
        report.hessian = h;
        if pg <= settings.gradient_tolerance * (1.0 + cost) {
            report.status = SolveStatus::Converged;
            break;
        }
        // The active set: frozen variables and those on a bound that the gradient pushes out.
        let mut active = bounds.frozen;
        for i in 0..N {
            if (z[i] <= bounds.lower[i] && g[i] > 0.0) || (z[i] >= bounds.upper[i] && g[i] < 0.0) {
                active[i] = true;
            }
        }
        // Damped steps until one lowers the cost.
        let mut accepted = false;
        while iterations < settings.max_iterations {
            iterations += 1;
            // The damped Gauss–Newton system over the free variables, with the identity on the
            // held ones (whose step is then zero).
            let mut a = Matrix::<N>::from_fn(|i, j| {
                if active[i] || active[j] {
                    0.0
                } else {
                    h[(i, j)]
                }
            });
            for i in 0..N {
                a[(i, i)] += if active[i] {
                    1.0
                } else {
                    lambda * h[(i, i)].max(1e-12)
                };
            }
            let rhs = Vector::<N>::from_fn(|i, _| if active[i] { 0.0 } else { -g[i] });
            let Some(step) = cholesky_solve(&a, &rhs) else {
                lambda = (lambda * 10.0).max(1e-9);
                continue;
            };
            let mut trial = z;
            for i in 0..N {
                trial[i] += step[i];
            }
            bounds.project(&mut trial);
            problem.residuals(&trial, &mut ws.r_trial, None);
            let trial_cost = cost_of(&ws.r_trial);
            if trial_cost.is_finite() && trial_cost < cost {
                let decrease = cost - trial_cost;
                let moved = (0..N).any(|i| trial[i].to_bits() != z[i].to_bits());
                z = trial;
                cost = trial_cost;
                lambda = (lambda * 0.1).max(1e-12);
                accepted = moved;
                if decrease <= 1e-15 * cost.max(f64::MIN_POSITIVE) {
                    // Below floating-point resolution: one more gradient evaluation, then stop.
                    problem.residuals(&z, &mut ws.r, Some(&mut ws.jac));
                    report.status = SolveStatus::Stalled;
                    finish(&ws.r, &ws.jac, &z, bounds, &mut report);
                    report.iterations = iterations;
                    return (z, report);
                }
                break;
            }
            if trial_cost.is_finite() && trial_cost - cost <= 1e-14 * cost {
                // The model predicts a decrease that floating point cannot show: a minimum.
                break;
            }
            lambda *= 10.0;
            if lambda > 1e16 {
                break;
            }
        }
        if !accepted {
            report.status = if iterations >= settings.max_iterations {
                SolveStatus::IterationLimit
            } else {
                SolveStatus::Stalled
            };
            break;
        }
        problem.residuals(&z, &mut ws.r, Some(&mut ws.jac));
    }
    report.iterations = iterations;
    (z, report)
}

/// The cost's gradient `2·Jᵀr` and Gauss–Newton matrix `2·JᵀJ`, one residual row at a time
/// (a rank-one update of the lower triangle, mirrored at the end).
fn normal_equations<const N: usize>(r: &[f64], jac: &[[f64; N]]) -> (Vector<N>, Matrix<N>) {
    let mut g = Vector::<N>::zeros();
    let mut h = Matrix::<N>::zeros();
    for (row, &ri) in jac.iter().zip(r) {
        let j = Vector::<N>::from(*row);
        g.axpy(2.0 * ri, &j, 1.0);
        h.syger(2.0, &j, &j, 1.0);
    }
    h.fill_upper_triangle_with_lower_triangle();
    (g, h)
}

/// Fills the report's cost, projected gradient and Hessian from residuals and Jacobian.
fn finish<const N: usize>(
    r: &[f64],
    jac: &[[f64; N]],
    z: &[f64; N],
    bounds: &Bounds<N>,
    report: &mut SolveReport<N>,
) {
    let (g, h) = normal_equations(r, jac);
    report.cost = cost_of(r);
    report.projected_gradient_norm = bounds.projected_gradient_norm(z, &g.into());
    report.hessian = h;
}

/// Solves `a·x = b` for a symmetric positive-definite `a` by its Cholesky factor; `None` when
/// `a` is not finite or not positive definite, or the solution is not finite.
pub fn cholesky_solve<const N: usize>(a: &Matrix<N>, b: &Vector<N>) -> Option<Vector<N>> {
    if !a.iter().all(|v| v.is_finite()) {
        return None;
    }
    let x = Cholesky::new(*a)?.solve(b);
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// The inverse of a symmetric positive-definite matrix through its Cholesky factor; `None`
/// when it is not finite or not positive definite, or the inverse is not finite.
pub fn spd_inverse<const N: usize>(a: &Matrix<N>) -> Option<Matrix<N>> {
    if !a.iter().all(|v| v.is_finite()) {
        return None;
    }
    let inv = Cholesky::new(*a)?.inverse();
    inv.iter().all(|v| v.is_finite()).then_some(inv)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A Rosenbrock-like problem with a box that cuts off the unconstrained minimum at (1, 1).
    struct Banana;

    impl LeastSquares<2> for Banana {
        fn residuals(&mut self, z: &[f64; 2], r: &mut Vec<f64>, jac: Option<&mut Vec<[f64; 2]>>) {
            r.clear();
            r.push(10.0 * (z[1] - z[0] * z[0]));
            r.push(1.0 - z[0]);
            if let Some(j) = jac {
                j.clear();
                j.push([-20.0 * z[0], 10.0]);
                j.push([-1.0, 0.0]);
            }
        }
    }

    fn check(bounds: Bounds<2>, z0: [f64; 2], want: [f64; 2]) {
        let mut ws = Workspace::default();
        let (z, rep) = solve(
            &mut Banana,
            z0,
            &bounds,
            &SolverSettings::default(),
            &mut ws,
        );
        assert!(rep.ok(), "{rep:?}");
        for i in 0..2 {
            assert!(z[i] >= bounds.lower[i] && z[i] <= bounds.upper[i], "{z:?}");
            assert!((z[i] - want[i]).abs() < 1e-6, "{z:?} vs {want:?} ({rep:?})");
        }
        assert!(rep.projected_gradient_norm < 1e-6, "{rep:?}");
    }

    #[test]
    fn unconstrained_minimum_is_found() {
        check(Bounds::free(), [-1.2, 1.0], [1.0, 1.0]);
    }

    #[test]
    fn an_active_upper_bound_is_held_exactly() {
        // With z₀ ≤ 0.5 the minimum lies on the bound: z₀ = 0.5, z₁ = 0.25.
        let mut b = Bounds::free();
        b.upper[0] = 0.5;
        check(b, [-1.2, 1.0], [0.5, 0.25]);
        // Starting outside the box is projected first.
        check(b, [3.0, 3.0], [0.5, 0.25]);
    }

    #[test]
    fn frozen_variables_keep_their_value() {
        let mut b = Bounds::free();
        b.frozen[0] = true;
        check(b, [0.3, 0.0], [0.3, 0.09]);
    }

    #[test]
    fn cholesky_refuses_indefinite_matrices() {
        let indefinite = Matrix::<2>::new(1.0, 2.0, 2.0, 1.0);
        assert!(cholesky_solve(&indefinite, &Vector::<2>::new(1.0, 1.0)).is_none());
        let inv = spd_inverse(&Matrix::<2>::new(4.0, 2.0, 2.0, 3.0)).unwrap();
        assert!((inv[(0, 0)] - 3.0 / 8.0).abs() < 1e-12 && (inv[(0, 1)] + 0.25).abs() < 1e-12);
    }
}
