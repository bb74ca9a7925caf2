//! Tests of the estimation problem's mathematics on horizons built from synthetic drives: the
//! analytic Jacobian against finite differences, and the solver's result against the bounded
//! minimum found by a slow reference.

// Reason: the reference solver indexes matrices as in the formulas.
#![allow(clippy::needless_range_loop)]
// Reason: exact equality is the point here (bounds held exactly).
#![allow(clippy::float_cmp)]

use super::problem::{DTH, GnssTerm, Horizon, MU, NU, NZ, YawTerm, diagonal_sqrt_info};
use super::solver::{Bounds, LeastSquares, SolverSettings, Workspace, solve};
use super::synth::{SynthSpec, synth_datum, synthesize, weave};
use super::tests::spec;
use crate::geo::LatLonAlt;
use crate::model::{Pose2, Traction};

/// A horizon built directly from a synthetic drive, for the solver-level tests.
fn horizon(seed: u64, mu: f64, nu: f64, lever_arm_m: [f64; 2]) -> (Horizon, [f64; NZ]) {
    let spec = SynthSpec {
        lever_arm_m,
        ..spec(2.0, seed)
    };
    let truth = Traction { mu, nu };
    let log = synthesize(&spec, weave(1.2, 0.7, 6.0), |_| truth).unwrap();
    let datum = synth_datum().unwrap();
    let mut h = Horizon {
        dt_s: 0.1,
        lever_arm_m,
        ..Horizon::default()
    };
    for (k, r) in log.rows.iter().enumerate() {
        if k < 20 {
            h.commands.push(r.command);
        }
        let g = r.gnss.unwrap();
        let enu = datum
            .to_enu(LatLonAlt::new(g.lat_deg, g.lon_deg, 0.0).unwrap())
            .unwrap();
        // Odd rows are placed mid-step to exercise the partial steps.
        let (knot, delta_s) = if k % 2 == 1 && k < 20 {
            (k, 0.05)
        } else {
            (k.min(19), if k == 20 { 0.1 } else { 0.0 })
        };
        h.gnss.push(GnssTerm {
            knot,
            delta_s,
            enu_m: [enu.east_m, enu.north_m],
            whiten: [[20.0, 0.0], [-3.0, 18.0]],
        });
        h.yaw.push(YawTerm {
            knot,
            delta_s,
            yaw_rad: r.yaw_rad.unwrap(),
            inv_std: 50.0,
        });
    }
    let x0 = log.truth[0].0;
    h.arrival = Pose2::new(x0.x_m + 0.03, x0.y_m - 0.02, x0.yaw_rad + 0.01);
    h.sqrt_info = diagonal_sqrt_info([20.0, 20.0, 50.0], [20.0, 20.0, 200.0]);
    h.prior = [0.9, 0.5, 0.15];
    let z0 = [
        h.arrival.x_m,
        h.arrival.y_m,
        h.arrival.yaw_rad,
        0.9,
        0.5,
        0.15,
    ];
    (h, z0)
}

fn box_bounds() -> Bounds<NZ> {
    let mut b = Bounds::free();
    b.lower[MU] = 0.0;
    b.upper[MU] = 1.0;
    b.lower[NU] = 0.0;
    b.upper[NU] = 1.0;
    b
}

/// Gives the horizon's prior cross terms between every pair of unknowns (`S` upper triangular).
fn correlate(h: &mut Horizon) {
    for i in 0..NZ {
        for j in i + 1..NZ {
            h.sqrt_info[(i, j)] = 4.0 * (1.0 + (i + 2 * j) as f64 % 3.0) - 6.0;
        }
    }
}

#[test]
fn the_analytic_jacobian_matches_finite_differences() {
    let (mut h, z0) = horizon(1, 0.8, 0.6, [0.3, -0.2]);
    correlate(&mut h);
    let z = [z0[0] + 0.1, z0[1] - 0.05, z0[2] + 0.2, 0.7, 0.4, 0.3];
    let (mut r, mut jac) = (Vec::new(), Vec::new());
    h.residuals(&z, &mut r, Some(&mut jac));
    for k in 0..NZ {
        let step_k = 1e-6;
        let (mut zp, mut zm) = (z, z);
        zp[k] += step_k;
        zm[k] -= step_k;
        let (mut rp, mut rm) = (Vec::new(), Vec::new());
        h.residuals(&zp, &mut rp, None);
        h.residuals(&zm, &mut rm, None);
        for i in 0..r.len() {
            let fd = (rp[i] - rm[i]) / (2.0 * step_k);
            assert!(
                (fd - jac[i][k]).abs() < 1e-5 * (1.0 + fd.abs()),
                "residual {i}, unknown {k}: analytic {} vs finite difference {fd}",
                jac[i][k]
            );
        }
    }
}

/// A slow reference: damped Newton on the scalar cost with finite-difference gradient and
/// Hessian (no analytic Jacobian), run on every face of the box (μ and ν each free, at 0 or
/// at 1), keeping the best feasible point. For a problem that is convex near its minimum this
/// is the exact bounded minimum, found by a different route.
fn reference_minimum(h: &mut Horizon, z0: [f64; NZ]) -> ([f64; NZ], f64) {
    let mut best = (z0, f64::INFINITY);
    for mu_face in [None, Some(0.0), Some(1.0)] {
        for nu_face in [None, Some(0.0), Some(1.0)] {
            let mut z = z0;
            z[MU] = mu_face.unwrap_or(z0[MU]);
            z[NU] = nu_face.unwrap_or(z0[NU]);
            let free: Vec<usize> = (0..NZ)
                .filter(|&i| !(i == MU && mu_face.is_some() || i == NU && nu_face.is_some()))
                .collect();
            for _ in 0..200 {
                let f0 = h.cost(&z);
                let n = free.len();
                let e = 1e-5;
                let mut g = vec![0.0; n];
                let mut hess = vec![vec![0.0; n]; n];
                for (a, &i) in free.iter().enumerate() {
                    let mut zp = z;
                    let mut zm = z;
                    zp[i] += e;
                    zm[i] -= e;
                    g[a] = (h.cost(&zp) - h.cost(&zm)) / (2.0 * e);
                    for (b, &j) in free.iter().enumerate() {
                        let mut c = [z; 4];
                        c[0][i] += e;
                        c[0][j] += e;
                        c[1][i] += e;
                        c[1][j] -= e;
                        c[2][i] -= e;
                        c[2][j] += e;
                        c[3][i] -= e;
                        c[3][j] -= e;
                        hess[a][b] = (h.cost(&c[0]) - h.cost(&c[1]) - h.cost(&c[2])
                            + h.cost(&c[3]))
                            / (4.0 * e * e);
                    }
                }
                // Solve hess·d = −g by Gaussian elimination with partial pivoting.
                let mut m: Vec<Vec<f64>> = (0..n)
                    .map(|a| {
                        let mut row = hess[a].clone();
                        row.push(-g[a]);
                        row
                    })
                    .collect();
                for col in 0..n {
                    let piv = (col..n)
                        .max_by(|&p, &q| m[p][col].abs().total_cmp(&m[q][col].abs()))
                        .unwrap();
                    m.swap(col, piv);
                    for row in col + 1..n {
                        let f = m[row][col] / m[col][col];
                        for k in col..=n {
                            m[row][k] -= f * m[col][k];
                        }
                    }
                }
                let mut d = vec![0.0; n];
                for row in (0..n).rev() {
                    let s: f64 = (row + 1..n).map(|k| m[row][k] * d[k]).sum();
                    d[row] = (m[row][n] - s) / m[row][row];
                }
                let mut t = 1.0;
                let mut moved = false;
                while t > 1e-12 {
                    let mut trial = z;
                    for (a, &i) in free.iter().enumerate() {
                        trial[i] += t * d[a];
                    }
                    if h.cost(&trial) < f0 {
                        z = trial;
                        moved = true;
                        break;
                    }
                    t *= 0.5;
                }
                if !moved {
                    break;
                }
            }
            let feasible = (0.0..=1.0).contains(&z[MU]) && (0.0..=1.0).contains(&z[NU]);
            let c = h.cost(&z);
            if feasible && c < best.1 {
                best = (z, c);
            }
        }
    }
    best
}

#[test]
fn the_solution_is_the_bounded_minimum() {
    // Interior, μ pulled above its bound, and ν pulled below 0, each with a lever arm; the last
    // two with a joint prior whose start state and parameters are correlated, as a carried
    // arrival cost is.
    let cases = [
        (1, 0.7, 0.6, false),
        (2, 1.2, 0.6, false),
        (3, 0.5, -0.3, false),
        (4, 1.1, 1.3, false),
        (5, 0.8, 0.7, true),
        (6, 1.2, -0.2, true),
    ];
    for (seed, mu, nu, joint) in cases {
        let (mut h, z0) = horizon(seed, mu, nu, [0.3, 0.1]);
        if joint {
            correlate(&mut h);
        }
        let mut ws = Workspace::default();
        let bounds = box_bounds();
        let (z, rep) = solve(&mut h, z0, &bounds, &SolverSettings::default(), &mut ws);
        assert!(rep.ok(), "{rep:?}");
        let (z_ref, cost_ref) = reference_minimum(&mut h, z0);
        let rel = (rep.cost - cost_ref).abs() / cost_ref;
        println!(
            "μ*={mu} ν*={nu}: cost {:.12} reference {cost_ref:.12} (rel {rel:.1e}), {} \
             iterations, projected gradient {:.1e}; μ {:.6}/{:.6} ν {:.6}/{:.6}",
            rep.cost,
            rep.iterations,
            rep.projected_gradient_norm,
            z[MU],
            z_ref[MU],
            z[NU],
            z_ref[NU]
        );
        assert!(rel < 1e-6, "cost {} vs reference {cost_ref}", rep.cost);
        assert!((h.cost(&z) - rep.cost).abs() <= 1e-12 * rep.cost);
        assert!(rep.projected_gradient_norm <= 1e-6 * (1.0 + rep.cost));
        // The projected gradient by finite differences agrees that this is a minimum.
        let mut g = [0.0; NZ];
        for (k, gk) in g.iter_mut().enumerate() {
            let e = 1e-6;
            let (mut zp, mut zm) = (z, z);
            zp[k] += e;
            zm[k] -= e;
            *gk = (h.cost(&zp) - h.cost(&zm)) / (2.0 * e);
        }
        let pg = bounds.projected_gradient_norm(&z, &g);
        assert!(pg < 1e-3, "finite-difference projected gradient {pg}");
        for i in [MU, NU] {
            assert!((0.0..=1.0).contains(&z[i]));
        }
        assert!((z[DTH] - z_ref[DTH]).abs() < 1e-4);
    }
}
