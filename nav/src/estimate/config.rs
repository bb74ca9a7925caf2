//! The estimator's settings: the horizon, the weights of each term, the bounds and the prior,
//! with their checks.

use std::f64::consts::PI;

use super::EstimateError;
use crate::model::Traction;

/// Settings of the estimator. The defaults are the paper's horizon (N = 20 at 0.1 s) and
/// weights that suit a GNSS receiver of a few centimetres and a consumer IMU.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct RheConfig {
    /// Horizon length N in steps.
    pub horizon_steps: usize,
    /// Step Δt in seconds.
    pub dt_s: f64,
    /// Fixes whose reported accuracy is worse than this are ignored.
    pub max_gnss_accuracy_m: f64,
    /// Added in quadrature to every fix's standard deviation, so no fix gets infinite weight.
    pub min_gnss_std_m: f64,
    /// Standard deviation of an IMU heading reading.
    pub yaw_std_rad: f64,
    /// Process noise of the arrival cost, as random walks (standard deviation per √s): the
    /// start state (slip and other motion that eq. (1) does not model) and the parameters
    /// (how fast μ, ν and Δθ may drift). The arrival cost and parameter prior of each solve
    /// is the previous solve's covariance carried forward (see [`Rhe::update`]) plus these.
    pub position_walk_m_per_sqrt_s: f64,
    pub yaw_walk_rad_per_sqrt_s: f64,
    pub mu_walk_per_sqrt_s: f64,
    pub nu_walk_per_sqrt_s: f64,
    pub compass_walk_rad_per_sqrt_s: f64,
    /// The change test: when the GNSS residuals of the newest `change_window_s` are not
    /// consistent with their noise (χ² above its quantile at the standard-normal score
    /// `change_test_z`), μ and ν have changed (driving into mud), and their prior is released
    /// to `released_traction_std` and the start state's to `released_position_std_m` and
    /// `released_yaw_std_rad` before the horizon is solved again.
    pub change_window_s: f64,
    pub change_test_z: f64,
    pub released_traction_std: f64,
    pub released_position_std_m: f64,
    pub released_yaw_std_rad: f64,
    /// The starting parameters and the loose arrival cost and prior of the first solve.
    pub initial_traction: Traction,
    pub initial_compass_offset_rad: f64,
    pub initial_position_std_m: f64,
    pub initial_yaw_std_rad: f64,
    pub initial_traction_std: f64,
    pub initial_compass_std_rad: f64,
    /// The GNSS antenna in the body frame (x forward, y left), metres.
    pub lever_arm_m: [f64; 2],
    /// μ and Δθ are estimated only when the commanded path over the horizon is at least this
    /// long (and enough fixes are in it); otherwise they keep their prior, so a robot at a
    /// standstill does not drift its labels.
    pub min_distance_m: f64,
    /// ν is estimated only when the commanded turn over the horizon is at least this.
    pub min_turn_rad: f64,
    /// The fewest GNSS fixes in a horizon for μ and Δθ to be estimated.
    pub min_fixes: usize,
    pub max_iterations: usize,
    pub gradient_tolerance: f64,
    /// After this long without a good solve the estimator starts over from the next fix.
    pub max_dead_reckoning_s: f64,
}

impl Default for RheConfig {
    fn default() -> Self {
        Self {
            horizon_steps: 20,
            dt_s: 0.1,
            max_gnss_accuracy_m: 10.0,
            min_gnss_std_m: 0.005,
            yaw_std_rad: 0.02,
            position_walk_m_per_sqrt_s: 0.003,
            yaw_walk_rad_per_sqrt_s: 0.001,
            mu_walk_per_sqrt_s: 0.003,
            nu_walk_per_sqrt_s: 0.003,
            compass_walk_rad_per_sqrt_s: 0.0001,
            change_window_s: 0.5,
            change_test_z: 4.5,
            released_traction_std: 0.5,
            released_position_std_m: 0.05,
            released_yaw_std_rad: 0.02,
            initial_traction: Traction::FULL,
            initial_compass_offset_rad: 0.0,
            initial_position_std_m: 5.0,
            initial_yaw_std_rad: PI,
            initial_traction_std: 0.5,
            initial_compass_std_rad: PI,
            lever_arm_m: [0.0, 0.0],
            min_distance_m: 0.5,
            min_turn_rad: 0.05,
            min_fixes: 10,
            max_iterations: 60,
            gradient_tolerance: 1e-6,
            max_dead_reckoning_s: 10.0,
        }
    }
}

impl RheConfig {
    /// Checks that every setting is finite and in range.
    pub fn validate(&self) -> Result<(), EstimateError> {
        let bad = |what: &str| {
            Err(EstimateError::BadConfig {
                what: what.to_string(),
            })
        };
        if self.horizon_steps == 0 || self.horizon_steps > 1000 {
            return bad(&format!(
                "horizon_steps {} is outside 1..=1000",
                self.horizon_steps
            ));
        }
        if !(self.dt_s > 0.0 && self.dt_s <= 10.0) {
            return bad(&format!("dt_s {} is outside (0, 10]", self.dt_s));
        }
        let positive = [
            ("max_gnss_accuracy_m", self.max_gnss_accuracy_m),
            ("yaw_std_rad", self.yaw_std_rad),
            ("released_traction_std", self.released_traction_std),
            ("initial_position_std_m", self.initial_position_std_m),
            ("initial_yaw_std_rad", self.initial_yaw_std_rad),
            ("initial_traction_std", self.initial_traction_std),
            ("initial_compass_std_rad", self.initial_compass_std_rad),
            ("max_dead_reckoning_s", self.max_dead_reckoning_s),
        ];
        for (what, v) in positive {
            if !(v > 0.0 && v.is_finite()) {
                return bad(&format!("{what} {v} must be positive and finite"));
            }
        }
        let non_negative = [
            ("min_gnss_std_m", self.min_gnss_std_m),
            (
                "position_walk_m_per_sqrt_s",
                self.position_walk_m_per_sqrt_s,
            ),
            ("yaw_walk_rad_per_sqrt_s", self.yaw_walk_rad_per_sqrt_s),
            ("mu_walk_per_sqrt_s", self.mu_walk_per_sqrt_s),
            ("nu_walk_per_sqrt_s", self.nu_walk_per_sqrt_s),
            (
                "compass_walk_rad_per_sqrt_s",
                self.compass_walk_rad_per_sqrt_s,
            ),
            ("change_window_s", self.change_window_s),
            ("change_test_z", self.change_test_z),
            ("released_position_std_m", self.released_position_std_m),
            ("released_yaw_std_rad", self.released_yaw_std_rad),
            ("min_distance_m", self.min_distance_m),
            ("min_turn_rad", self.min_turn_rad),
            ("gradient_tolerance", self.gradient_tolerance),
        ];
        for (what, v) in non_negative {
            if !(v >= 0.0 && v.is_finite()) {
                return bad(&format!("{what} {v} must be non-negative and finite"));
            }
        }
        if !self.lever_arm_m.iter().all(|v| v.is_finite()) {
            return bad("lever_arm_m must be finite");
        }
        let Traction { mu, nu } = self.initial_traction;
        if !((0.0..=1.0).contains(&mu) && (0.0..=1.0).contains(&nu)) {
            return bad(&format!(
                "initial traction μ={mu}, ν={nu} is outside [0, 1]"
            ));
        }
        if !self.initial_compass_offset_rad.is_finite() {
            return bad("initial_compass_offset_rad must be finite");
        }
        if self.max_iterations == 0 {
            return bad("max_iterations must be at least 1");
        }
        Ok(())
    }

    pub(super) fn dt_ns(&self) -> i64 {
        (self.dt_s * 1e9).round() as i64
    }
}
