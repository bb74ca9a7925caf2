//! The streaming receding-horizon estimator: buffers GNSS, IMU heading and commands, and on
//! each `update` solves eq. (2) over the last N steps, warm-started from the previous solution.

use std::collections::VecDeque;

use super::EstimateError;
use super::config::RheConfig;
use super::problem::{DTH, GnssTerm, Horizon, MU, NU, NZ, PX, PY, TH, YawTerm, advance};
use super::solver::{
    Bounds, Matrix, SolveReport, SolveStatus, SolverSettings, Vector, Workspace, solve, spd_inverse,
};
use crate::geo::{Datum, Enu, LatLonAlt};
use crate::model::{Command, Pose2, Traction, wrap_angle};

/// How much to trust one estimate: standard deviations from the Gauss–Newton covariance
/// `(JᵀJ)⁻¹` at the solution, the measurements used, and which parameters were observable.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct RheQuality {
    pub std_east_m: f64,
    pub std_north_m: f64,
    pub std_yaw_rad: f64,
    pub std_mu: f64,
    pub std_nu: f64,
    pub std_compass_offset_rad: f64,
    /// GNSS fixes and heading readings in this horizon.
    pub gnss_used: usize,
    pub yaw_used: usize,
    /// Whether μ, ν and Δθ were estimated this update (false: held at their prior).
    pub mu_observable: bool,
    pub nu_observable: bool,
    pub compass_observable: bool,
    /// Whether the change test fired this update, so the traction prior was released.
    pub change_detected: bool,
}

/// One estimate, for the end of the horizon (the update time).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RheEstimate {
    pub t_ns: u64,
    /// `world_from_body` in ENU about the datum, heading wrapped to [−π, π).
    pub pose: Pose2,
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub traction: Traction,
    /// Δθ, true heading minus IMU heading, wrapped to [−π, π).
    pub compass_offset_rad: f64,
    pub quality: RheQuality,
    pub iterations: usize,
    /// The cost of eq. (2) at the solution.
    pub cost: f64,
    pub projected_gradient_norm: f64,
    pub status: Option<SolveStatus>,
    /// False when there was no solve to trust: not yet initialised, or the solve failed and
    /// this is the last good estimate dead-reckoned to now.
    pub ok: bool,
    pub reason: Option<String>,
}

#[derive(Debug, Clone, Copy)]
struct Fix {
    t_ns: i64,
    enu_m: [f64; 2],
    whiten: [[f64; 2]; 2],
}

#[derive(Debug, Clone, Copy)]
struct Solution {
    t0_ns: i64,
    x0: Pose2,
    m: [f64; 3],
    /// The first solve after (re)initialisation uses the looser initial arrival cost.
    fresh: bool,
}

/// One solve of a horizon and what it was given.
struct Attempt {
    /// The start of the horizon solved.
    t0_ns: i64,
    z0: [f64; NZ],
    z: [f64; NZ],
    report: SolveReport<NZ>,
    fixes: usize,
    yaws: usize,
    mu_free: bool,
    nu_free: bool,
    compass_free: bool,
}

/// A 6 × 6 matrix over the unknowns `[px, py, θ, μ, ν, Δθ]`.
type Mat = Matrix<NZ>;

/// The diagonal covariance `diag(scale·σᵢ²)`.
fn diagonal(std: &[f64; NZ], scale: f64) -> Mat {
    Mat::from_diagonal(&Vector::from(std.map(|s| scale * s * s)))
}

/// `S` with `SᵀS = P⁻¹` (the upper factor `Lᵀ` of the information `P⁻¹ = L·Lᵀ`).
fn sqrt_information(p: &Mat) -> Option<Mat> {
    let l = nalgebra::Cholesky::new(spd_inverse(p)?)?.l();
    l.iter().all(|v| v.is_finite()).then(|| l.transpose())
}

/// The χ² quantile with `dof` degrees of freedom at the standard-normal score `z`
/// (Wilson–Hilferty: `(χ²/k)^(1/3)` is nearly normal with mean `1 − 2/(9k)`).
fn chi2_quantile(dof: usize, z: f64) -> f64 {
    let k = dof as f64;
    let a = 2.0 / (9.0 * k);
    k * (1.0 - a + z * a.sqrt()).max(0.0).powi(3)
}

/// The streaming estimator. Push measurements as they come (each stream in time order), and
/// call [`Rhe::update`] at the horizon rate (10 Hz by default).
#[derive(Debug)]
pub struct Rhe {
    config: RheConfig,
    datum: Datum,
    fixes: VecDeque<Fix>,
    yaws: VecDeque<(i64, f64)>,
    commands: VecDeque<(i64, Command)>,
    last_fix_ns: Option<i64>,
    last_yaw_ns: Option<i64>,
    last_command_ns: Option<i64>,
    last_update_ns: Option<i64>,
    solution: Option<Solution>,
    last_good_ns: i64,
    horizon: Horizon,
    /// The horizon of the last good solve, kept for the arrival cost of the next one.
    solved: Horizon,
    /// Where the horizon starts after a detected change, until N steps have passed.
    change_start_ns: Option<i64>,
    workspace: Workspace<NZ>,
}

fn to_i64(t_ns: u64) -> Result<i64, EstimateError> {
    i64::try_from(t_ns).map_err(|_| EstimateError::TimeTooLarge { t_ns })
}

fn finite(what: &'static str, t_ns: u64, value: f64) -> Result<(), EstimateError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(EstimateError::NonFinite { what, t_ns, value })
    }
}

fn check_order(
    what: &'static str,
    t_ns: u64,
    t: i64,
    prev: Option<i64>,
) -> Result<(), EstimateError> {
    match prev {
        Some(p) if t < p => Err(EstimateError::TimeBackwards {
            what,
            t_ns,
            prev_ns: p as u64,
        }),
        _ => Ok(()),
    }
}

/// The time average of the zero-order-held command signal over `[a, b)`; before the first
/// command the robot is taken to be stopped.
fn average_command(commands: &VecDeque<(i64, Command)>, a: i64, b: i64) -> Command {
    let i = commands.partition_point(|c| c.0 <= a);
    let mut current = if i == 0 {
        Command::STOP
    } else {
        commands[i - 1].1
    };
    if b <= a {
        return current;
    }
    let (mut t, mut v, mut w) = (a, 0.0, 0.0);
    for &(tc, c) in commands.range(i..) {
        if tc >= b {
            break;
        }
        let span = (tc - t) as f64;
        v += current.v_mps * span;
        w += current.omega_radps * span;
        current = c;
        t = tc;
    }
    let span = (b - t) as f64;
    v += current.v_mps * span;
    w += current.omega_radps * span;
    let total = (b - a) as f64;
    Command {
        v_mps: v / total,
        omega_radps: w / total,
    }
}

impl Rhe {
    /// A new estimator about `datum` (the ENU origin of the world frame).
    pub fn new(config: RheConfig, datum: Datum) -> Result<Self, EstimateError> {
        config.validate()?;
        Ok(Self {
            config,
            datum,
            fixes: VecDeque::new(),
            yaws: VecDeque::new(),
            commands: VecDeque::new(),
            last_fix_ns: None,
            last_yaw_ns: None,
            last_command_ns: None,
            last_update_ns: None,
            solution: None,
            last_good_ns: 0,
            horizon: Horizon::default(),
            solved: Horizon::default(),
            change_start_ns: None,
            workspace: Workspace::default(),
        })
    }

    pub fn config(&self) -> &RheConfig {
        &self.config
    }

    pub fn datum(&self) -> &Datum {
        &self.datum
    }

    /// Adds a GNSS fix. `accuracy_m` is the receiver's horizontal standard deviation; the
    /// optional `covariance_m2` is the ENU (east, north) covariance, which then sets the weight.
    /// Returns whether the fix was kept (false: its accuracy is worse than the threshold).
    pub fn push_gnss(
        &mut self,
        t_ns: u64,
        lat_deg: f64,
        lon_deg: f64,
        accuracy_m: f64,
        covariance_m2: Option<[[f64; 2]; 2]>,
    ) -> Result<bool, EstimateError> {
        let t = to_i64(t_ns)?;
        finite("GNSS latitude", t_ns, lat_deg)?;
        finite("GNSS longitude", t_ns, lon_deg)?;
        finite("GNSS accuracy", t_ns, accuracy_m)?;
        if accuracy_m <= 0.0 {
            return Err(EstimateError::BadAccuracy { t_ns, accuracy_m });
        }
        check_order("GNSS fix", t_ns, t, self.last_fix_ns)?;
        let min2 = self.config.min_gnss_std_m.powi(2);
        let cov = match covariance_m2 {
            Some(c) => {
                for row in c {
                    for v in row {
                        finite("GNSS covariance", t_ns, v)?;
                    }
                }
                let off = 0.5 * (c[0][1] + c[1][0]);
                if !(c[0][0] > 0.0 && c[1][1] > 0.0 && c[0][0] * c[1][1] - off * off > 0.0) {
                    return Err(EstimateError::BadCovariance {
                        t_ns,
                        c00: c[0][0],
                        c01: c[0][1],
                        c10: c[1][0],
                        c11: c[1][1],
                    });
                }
                [[c[0][0] + min2, off], [off, c[1][1] + min2]]
            }
            None => {
                let v = accuracy_m * accuracy_m + min2;
                [[v, 0.0], [0.0, v]]
            }
        };
        let p = LatLonAlt::new(lat_deg, lon_deg, self.datum.origin().alt_m)
            .map_err(|source| EstimateError::Geo { t_ns, source })?;
        let enu = self
            .datum
            .to_enu(p)
            .map_err(|source| EstimateError::Geo { t_ns, source })?;
        self.last_fix_ns = Some(t);
        if accuracy_m > self.config.max_gnss_accuracy_m {
            return Ok(false);
        }
        // Σ = L·Lᵀ with L lower triangular; the whitening matrix is L⁻¹.
        let l00 = cov[0][0].sqrt();
        let l10 = cov[0][1] / l00;
        let l11 = (cov[1][1] - l10 * l10).sqrt();
        let whiten = [[1.0 / l00, 0.0], [-l10 / (l00 * l11), 1.0 / l11]];
        self.fixes.push_back(Fix {
            t_ns: t,
            enu_m: [enu.east_m, enu.north_m],
            whiten,
        });
        Ok(true)
    }

    /// Adds an IMU heading reading (counter-clockwise from east, radians, any wrap).
    pub fn push_yaw(&mut self, t_ns: u64, yaw_rad: f64) -> Result<(), EstimateError> {
        let t = to_i64(t_ns)?;
        finite("IMU yaw", t_ns, yaw_rad)?;
        check_order("IMU yaw", t_ns, t, self.last_yaw_ns)?;
        self.last_yaw_ns = Some(t);
        self.yaws.push_back((t, yaw_rad));
        Ok(())
    }

    /// Adds the command applied from `t_ns` on (held until the next one).
    pub fn push_command(&mut self, t_ns: u64, cmd: Command) -> Result<(), EstimateError> {
        let t = to_i64(t_ns)?;
        finite("command speed", t_ns, cmd.v_mps)?;
        finite("command yaw rate", t_ns, cmd.omega_radps)?;
        check_order("command", t_ns, t, self.last_command_ns)?;
        self.last_command_ns = Some(t);
        self.commands.push_back((t, cmd));
        Ok(())
    }

    /// Drops what no horizon starting at or after `keep_from` can use.
    fn prune(&mut self, keep_from: i64) {
        while self.fixes.front().is_some_and(|f| f.t_ns < keep_from) {
            self.fixes.pop_front();
        }
        while self.yaws.front().is_some_and(|y| y.0 < keep_from) {
            self.yaws.pop_front();
        }
        // Keep the command in effect at `keep_from`.
        while self.commands.len() >= 2 && self.commands[1].0 <= keep_from {
            self.commands.pop_front();
        }
    }

    /// Dead-reckons the start state of `sol` from its time to `to_ns` with the buffered
    /// commands, with the Jacobian `F` of `[x, m]` at `to_ns` by `[x, m]` at the start.
    fn propagate(&self, sol: &Solution, to_ns: i64) -> (Pose2, Mat) {
        let dt_ns = self.config.dt_ns();
        let [mu, nu, _] = sol.m;
        let mut x = [sol.x0.x_m, sol.x0.y_m, sol.x0.yaw_rad];
        let mut d = [[0.0; NZ]; 3];
        for (i, row) in d.iter_mut().enumerate() {
            row[PX + i] = 1.0;
        }
        let mut t = sol.t0_ns;
        while t < to_ns {
            let next = (t + dt_ns).min(to_ns);
            let u = average_command(&self.commands, t, next);
            (x, d) = advance(x, &d, u, mu, nu, (next - t) as f64 * 1e-9);
            t = next;
        }
        // The start state rows come from the roll-out; the parameters carry over unchanged.
        let f = Mat::from_fn(|i, j| match i {
            0..3 => d[i][j],
            _ if i == j => 1.0,
            _ => 0.0,
        });
        (Pose2::new(x[0], x[1], x[2]), f)
    }

    /// The covariance of `[x, m]` for a solve that starts from `sol` with nothing carried
    /// over: the loose initial arrival cost and parameter prior.
    fn initial_covariance(&self) -> Mat {
        let cfg = &self.config;
        let std = [
            cfg.initial_position_std_m,
            cfg.initial_position_std_m,
            cfg.initial_yaw_std_rad,
            cfg.initial_traction_std,
            cfg.initial_traction_std,
            cfg.initial_compass_std_rad,
        ];
        diagonal(&std, 1.0)
    }

    /// The arrival cost of the horizon starting at `t0`: its mean (the previous solution
    /// dead-reckoned to `t0`) and covariance.
    ///
    /// This is the EKF form of the arrival cost update. The previous solve's prior is updated
    /// with the measurements that leave the window (those before `t0`), linearised at the
    /// previous solution, which gives the filtered information at the previous start; that is
    /// carried to `t0` through the dynamics (`P = F·Λ⁻¹·Fᵀ`) and the random walks are added.
    ///
    /// Chosen by measurement (constant-parameter test, 8 seeds, every update after 5 s; step
    /// μ 1 → 0.3). The first version had a fixed diagonal prior: the start state within 5 cm
    /// and 0.02 rad of the shifted previous one, and μ within 0.02 of the previous estimate
    /// per update. Its worst errors were μ 0.039 and Δθ 1.37° (RMS 0.011, 0.38°), because a
    /// fixed weight cannot tell an estimate built from minutes of data from one built from
    /// the last two seconds. Tightening it to 0.005 per update halved nothing (worst μ 0.025)
    /// but slowed the step to 4.5 s and held Δθ up to 9° off for tens of seconds. Carrying
    /// the covariance gives worst μ 0.015 and Δθ 0.89° (RMS 0.004, 0.11°); with the change
    /// test ([`RheConfig::change_test_z`]) the step settles in 0.6–1.1 s instead of 1.9 s.
    /// A longer horizon (N = 30, 40) lowered the worst μ only to 0.013 and 0.012 and left Δθ,
    /// which converges from the GNSS track over the first seconds, where it was.
    fn arrival_cost(&mut self, sol: &Solution, t0: i64) -> (Pose2, Mat) {
        let (arrival, f) = self.propagate(sol, t0);
        if sol.fresh || self.solved.steps() == 0 {
            return (arrival, self.initial_covariance());
        }
        let z = [
            sol.x0.x_m,
            sol.x0.y_m,
            sol.x0.yaw_rad,
            sol.m[0],
            sol.m[1],
            sol.m[2],
        ];
        let moved_s = (t0 - sol.t0_ns) as f64 * 1e-9;
        let s = self.solved.sqrt_info;
        let info = self.solved.information_before(&z, moved_s) + s.transpose() * s;
        let Some(filtered) = spd_inverse(&info) else {
            return (arrival, self.initial_covariance());
        };
        let p = f * filtered * f.transpose();
        let cfg = &self.config;
        let walk = [
            cfg.position_walk_m_per_sqrt_s,
            cfg.position_walk_m_per_sqrt_s,
            cfg.yaw_walk_rad_per_sqrt_s,
            cfg.mu_walk_per_sqrt_s,
            cfg.nu_walk_per_sqrt_s,
            cfg.compass_walk_rad_per_sqrt_s,
        ];
        (arrival, p + diagonal(&walk, moved_s))
    }

    /// Loosens the traction prior (and the start state) after a detected change.
    fn release(&self, p: &mut Mat) {
        let cfg = &self.config;
        let loosen = |p: &mut Mat, i: usize, std: f64| {
            let keep = p[(i, i)].max(std * std);
            p.row_mut(i).fill(0.0);
            p.column_mut(i).fill(0.0);
            p[(i, i)] = keep;
        };
        loosen(p, MU, cfg.released_traction_std);
        loosen(p, NU, cfg.released_traction_std);
        for (i, std) in [
            (PX, cfg.released_position_std_m),
            (PY, cfg.released_position_std_m),
            (TH, cfg.released_yaw_std_rad),
        ] {
            p[(i, i)] += std * std;
        }
    }

    /// Solves the horizon ending at `t_ns` and returns the estimate for that time.
    pub fn update(&mut self, t_ns: u64) -> Result<RheEstimate, EstimateError> {
        let t = to_i64(t_ns)?;
        check_order("update", t_ns, t, self.last_update_ns)?;
        self.last_update_ns = Some(t);
        let n = self.config.horizon_steps;
        let dt_ns = self.config.dt_ns();
        let t0 = t - n as i64 * dt_ns;

        if let Some(sol) = self.solution
            && t - self.last_good_ns > (self.config.max_dead_reckoning_s * 1e9) as i64
            && !sol.fresh
        {
            self.solution = None;
        }
        let keep_from = self.solution.map_or(t0, |s| s.t0_ns.min(t0));
        self.prune(keep_from);

        let sol = match self.solution {
            Some(s) => s,
            None => match self.initial_solution(t0) {
                Some(s) => s,
                None => return Ok(self.waiting(t_ns)),
            },
        };
        // After a detected change the horizon starts at the change, and grows back to N steps.
        let t0 = match self.change_start_ns {
            Some(tc) if tc > t0 => t - ((t - tc) / dt_ns).max(1) * dt_ns,
            _ => {
                self.change_start_ns = None;
                t0
            }
        };
        let Some(mut attempt) = self.solve_window(&sol, t0, t, false) else {
            // Not reachable with positive walks; start over rather than solve without a prior.
            self.solution = None;
            return Ok(self.waiting(t_ns));
        };
        // The change test on the newest fixes. When it fires, μ and ν have changed within the
        // test window: the horizon is cut to start there, with the traction prior released,
        // and solved again. A constant-μ window that still holds the old ground would settle
        // only once the old ground has left it (2 s); the cut one follows within about 1 s.
        let mut change_detected = false;
        if attempt.report.ok() && !sol.fresh && attempt.mu_free {
            let cfg = &self.config;
            let window_s = (t - t0) as f64 * 1e-9;
            let from_s = (window_s - cfg.change_window_s).max(0.0);
            let (chi2, count) = self.horizon.newest_gnss_chi2(&attempt.z, from_s);
            if count > 0 && chi2 > chi2_quantile(2 * count, cfg.change_test_z) {
                change_detected = true;
                let steps = (cfg.change_window_s / cfg.dt_s).round().max(1.0) as i64;
                let tc = (t - steps * dt_ns).max(t0);
                if tc > t0 {
                    self.change_start_ns = Some(tc);
                }
                if let Some(second) = self.solve_window(&sol, tc, t, true) {
                    let first = attempt.report.iterations;
                    attempt = second;
                    attempt.report.iterations += first;
                }
            }
        }
        let Attempt {
            t0_ns: t0,
            z0,
            mut z,
            report,
            fixes,
            yaws,
            mu_free,
            nu_free,
            compass_free,
        } = attempt;
        let cfg = &self.config;
        let finite_z = z.iter().all(|v| v.is_finite());
        let mut quality = RheQuality {
            gnss_used: fixes,
            yaw_used: yaws,
            mu_observable: mu_free,
            nu_observable: nu_free,
            compass_observable: compass_free,
            change_detected,
            ..RheQuality::default()
        };
        let (ok, reason) = if report.ok() && finite_z {
            z[TH] = wrap_angle(z[TH]);
            z[DTH] = wrap_angle(z[DTH]);
            self.solution = Some(Solution {
                t0_ns: t0,
                x0: Pose2::new(z[PX], z[PY], z[TH]),
                m: [z[MU], z[NU], z[DTH]],
                fresh: false,
            });
            self.last_good_ns = t;
            (true, None)
        } else {
            // Keep the last good estimate, dead-reckoned to now, and say why.
            z = z0;
            let why = format!(
                "solve failed ({:?} after {} iterations, cost {:.3e}); \
                 dead reckoning from the last good estimate",
                report.status, report.iterations, report.cost
            );
            (false, Some(why))
        };
        let (end, g) = self.horizon.end_pose(&z);
        if ok {
            // Keep this horizon for the next arrival cost (a swap, so nothing is allocated).
            std::mem::swap(&mut self.horizon, &mut self.solved);
        }
        // Covariance of z is (JᵀJ)⁻¹ = 2·H⁻¹ with H = 2·JᵀJ; that of the end pose is G·Σ·Gᵀ.
        if let Some(inv) = spd_inverse(&report.hessian).filter(|_| ok) {
            let cov = inv * 2.0;
            let g = nalgebra::SMatrix::<f64, 3, NZ>::from_fn(|i, j| g[i][j]);
            let pose_cov = g * cov * g.transpose();
            let std = |c: f64| c.max(0.0).sqrt();
            quality.std_east_m = std(pose_cov[(0, 0)]);
            quality.std_north_m = std(pose_cov[(1, 1)]);
            quality.std_yaw_rad = std(pose_cov[(2, 2)]);
            quality.std_mu = std(cov[(MU, MU)]);
            quality.std_nu = std(cov[(NU, NU)]);
            quality.std_compass_offset_rad = std(cov[(DTH, DTH)]);
        } else {
            quality.std_east_m = cfg.initial_position_std_m;
            quality.std_north_m = cfg.initial_position_std_m;
            quality.std_yaw_rad = cfg.initial_yaw_std_rad;
            quality.std_mu = cfg.initial_traction_std;
            quality.std_nu = cfg.initial_traction_std;
            quality.std_compass_offset_rad = cfg.initial_compass_std_rad;
        }
        let pose = Pose2::new(end.x_m, end.y_m, wrap_angle(end.yaw_rad));
        let mut estimate = RheEstimate {
            t_ns,
            pose,
            lat_deg: self.datum.origin().lat_deg,
            lon_deg: self.datum.origin().lon_deg,
            traction: Traction {
                mu: z[MU],
                nu: z[NU],
            },
            compass_offset_rad: wrap_angle(z[DTH]),
            quality,
            iterations: report.iterations,
            cost: if report.cost.is_finite() {
                report.cost
            } else {
                0.0
            },
            projected_gradient_norm: if report.projected_gradient_norm.is_finite() {
                report.projected_gradient_norm
            } else {
                0.0
            },
            status: Some(report.status),
            ok,
            reason,
        };
        let geo = self.datum.to_geodetic(Enu {
            east_m: pose.x_m,
            north_m: pose.y_m,
            up_m: 0.0,
        });
        match geo {
            Ok(g) if pose.is_finite() => {
                estimate.lat_deg = g.lat_deg;
                estimate.lon_deg = g.lon_deg;
            }
            _ => {
                estimate.ok = false;
                estimate.reason = Some("the pose could not be converted to lat/lon".into());
            }
        }
        Ok(estimate)
    }

    /// Builds the horizon `[t0, t]` with the arrival cost carried from `sol` (released after
    /// a change when `release`), decides which parameters are observable, and solves it.
    fn solve_window(&mut self, sol: &Solution, t0: i64, t: i64, release: bool) -> Option<Attempt> {
        let (arrival, mut cov) = self.arrival_cost(sol, t0);
        if release {
            self.release(&mut cov);
        }
        let sqrt_info = sqrt_information(&cov)?;
        self.fill_horizon(t0, t, arrival, sol, sqrt_info);
        let cfg = &self.config;
        let h = &self.horizon;
        let distance_m: f64 = h.commands.iter().map(|u| u.v_mps.abs() * h.dt_s).sum();
        let turn_rad: f64 = h
            .commands
            .iter()
            .map(|u| u.omega_radps.abs() * h.dt_s)
            .sum();
        let fixes = h.gnss.len();
        let yaws = h.yaw.len();
        // A horizon cut short by a change needs proportionally fewer fixes.
        let min_fixes = (cfg.min_fixes * h.steps()).div_ceil(cfg.horizon_steps);
        let mu_free = fixes >= min_fixes && distance_m >= cfg.min_distance_m;
        let compass_free = mu_free && sol.m[0] * distance_m >= cfg.min_distance_m && yaws >= 1;
        let nu_free = turn_rad >= cfg.min_turn_rad && (yaws >= 2 || compass_free);

        let mut bounds = Bounds::<NZ>::free();
        bounds.lower[MU] = 0.0;
        bounds.upper[MU] = 1.0;
        bounds.lower[NU] = 0.0;
        bounds.upper[NU] = 1.0;
        bounds.frozen[MU] = !mu_free;
        bounds.frozen[NU] = !nu_free;
        bounds.frozen[DTH] = !compass_free;
        let settings = SolverSettings {
            max_iterations: cfg.max_iterations,
            gradient_tolerance: cfg.gradient_tolerance,
            ..SolverSettings::default()
        };
        let z0 = [
            arrival.x_m,
            arrival.y_m,
            arrival.yaw_rad,
            sol.m[0],
            sol.m[1],
            sol.m[2],
        ];
        let (z, report) = solve(
            &mut self.horizon,
            z0,
            &bounds,
            &settings,
            &mut self.workspace,
        );
        Some(Attempt {
            t0_ns: t0,
            z0,
            z,
            report,
            fixes,
            yaws,
            mu_free,
            nu_free,
            compass_free,
        })
    }

    /// The start of the estimate: the newest fix, heading from the newest IMU reading.
    fn initial_solution(&mut self, t0: i64) -> Option<Solution> {
        let fix = *self.fixes.back()?;
        let yaw = self.yaws.back().map_or(0.0, |y| y.1);
        let cfg = &self.config;
        let heading = wrap_angle(yaw + cfg.initial_compass_offset_rad);
        let (s, c) = heading.sin_cos();
        let [lx, ly] = cfg.lever_arm_m;
        let sol = Solution {
            t0_ns: t0,
            x0: Pose2::new(
                fix.enu_m[0] - (c * lx - s * ly),
                fix.enu_m[1] - (s * lx + c * ly),
                heading,
            ),
            m: [
                cfg.initial_traction.mu,
                cfg.initial_traction.nu,
                wrap_angle(cfg.initial_compass_offset_rad),
            ],
            fresh: true,
        };
        self.solution = Some(sol);
        self.last_good_ns = fix.t_ns;
        self.change_start_ns = None;
        Some(sol)
    }

    /// The estimate before the first fix.
    fn waiting(&self, t_ns: u64) -> RheEstimate {
        let cfg = &self.config;
        RheEstimate {
            t_ns,
            pose: Pose2::default(),
            lat_deg: self.datum.origin().lat_deg,
            lon_deg: self.datum.origin().lon_deg,
            traction: cfg.initial_traction,
            compass_offset_rad: wrap_angle(cfg.initial_compass_offset_rad),
            quality: RheQuality {
                std_east_m: cfg.initial_position_std_m,
                std_north_m: cfg.initial_position_std_m,
                std_yaw_rad: cfg.initial_yaw_std_rad,
                std_mu: cfg.initial_traction_std,
                std_nu: cfg.initial_traction_std,
                std_compass_offset_rad: cfg.initial_compass_std_rad,
                ..RheQuality::default()
            },
            iterations: 0,
            cost: 0.0,
            projected_gradient_norm: 0.0,
            status: None,
            ok: false,
            reason: Some("waiting for the first usable GNSS fix".into()),
        }
    }

    /// Builds the horizon `[t0, t]`: step commands, one fix and one heading per knot at most
    /// (the sample nearest the knot), arrival cost and parameter prior.
    fn fill_horizon(&mut self, t0: i64, t: i64, arrival: Pose2, sol: &Solution, sqrt_info: Mat) {
        let cfg = &self.config;
        let dt_ns = cfg.dt_ns();
        // The horizon ends at `t`; it is N steps long unless a change cut it short.
        let n = ((t - t0) / dt_ns).max(1) as usize;
        let h = &mut self.horizon;
        h.dt_s = dt_ns as f64 * 1e-9;
        h.commands.clear();
        for j in 0..n {
            let a = t0 + j as i64 * dt_ns;
            h.commands
                .push(average_command(&self.commands, a, a + dt_ns));
        }
        // Nearest sample per knot: slot = round((τ − t0)/Δt).
        let place = |tau: i64| -> Option<(usize, i64, usize, f64)> {
            if tau < t0 || tau > t {
                return None;
            }
            let rel = tau - t0;
            let slot = ((rel + dt_ns / 2) / dt_ns) as usize;
            let dist = (rel - slot as i64 * dt_ns).abs();
            let knot = ((rel / dt_ns) as usize).min(n - 1);
            let delta_s = (rel - knot as i64 * dt_ns) as f64 * 1e-9;
            Some((slot.min(n), dist, knot, delta_s))
        };
        h.gnss.clear();
        let mut best: Vec<Option<(i64, GnssTerm)>> = vec![None; n + 1];
        for f in &self.fixes {
            if let Some((slot, dist, knot, delta_s)) = place(f.t_ns)
                && best[slot].is_none_or(|(d, _)| dist < d)
            {
                best[slot] = Some((
                    dist,
                    GnssTerm {
                        knot,
                        delta_s,
                        enu_m: f.enu_m,
                        whiten: f.whiten,
                    },
                ));
            }
        }
        h.gnss.extend(best.iter().flatten().map(|(_, g)| *g));
        h.yaw.clear();
        let mut best: Vec<Option<(i64, YawTerm)>> = vec![None; n + 1];
        let inv_std = 1.0 / cfg.yaw_std_rad;
        for &(ty, yaw_rad) in &self.yaws {
            if let Some((slot, dist, knot, delta_s)) = place(ty)
                && best[slot].is_none_or(|(d, _)| dist < d)
            {
                best[slot] = Some((
                    dist,
                    YawTerm {
                        knot,
                        delta_s,
                        yaw_rad,
                        inv_std,
                    },
                ));
            }
        }
        h.yaw.extend(best.iter().flatten().map(|(_, y)| *y));
        h.arrival = arrival;
        h.prior = sol.m;
        h.sqrt_info = sqrt_info;
        h.lever_arm_m = cfg.lever_arm_m;
    }
}
