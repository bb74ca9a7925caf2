//! The controller's tunable parameters and fixed configuration, with their validation.

use super::ControlError;
use super::critics::LANES;
use super::noise::POOL_ROWS;

/// The tunable parameters, settable at run time (protocol names: `clearance_k`, `q_pos`, …).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MppiParams {
    /// The clearance kernel size: odd, 1–9.
    pub clearance_k: usize,
    /// Path position weight (Q on x, y).
    pub q_pos: f64,
    /// Path heading weight (Q on θ).
    pub q_yaw: f64,
    /// Speed tracking weight (R on v).
    pub r_v: f64,
    /// Yaw-rate tracking weight (R on ω).
    pub r_omega: f64,
    /// Terminal position weight (Q_N).
    pub qn_pos: f64,
    /// Reward weight of μ.
    pub w_mu: f64,
    /// Reward weight of ν.
    pub w_nu: f64,
    /// The temperature λ of the importance weights, relative to the cost spread: the weights
    /// are `exp(−(c − c_min) / (λ · (c_mean − c_min)))`, so a sample as costly as the average
    /// weighs `e^(−1/λ)` of the best one, whatever the scale of the critics' weights. Smaller is
    /// greedier (fewer effective samples).
    pub lambda: f64,
    /// The speed limit, in (0, `MppiConfig::speed_ceiling_mps`].
    pub max_speed_mps: f64,
}

impl Default for MppiParams {
    fn default() -> Self {
        Self {
            clearance_k: 3,
            q_pos: 1.0,
            q_yaw: 0.05,
            r_v: 0.5,
            r_omega: 0.1,
            qn_pos: 4.0,
            w_mu: 6.0,
            w_nu: 1.0,
            lambda: 0.1,
            max_speed_mps: 1.0,
        }
    }
}

impl MppiParams {
    /// Checks every parameter; the error names the first bad one.
    pub fn validate(&self, speed_ceiling_mps: f64) -> Result<(), ControlError> {
        let k = self.clearance_k;
        if !(1..=9).contains(&k) || k.is_multiple_of(2) {
            return Err(ControlError::BadParam {
                name: "clearance_k",
                value: k as f64,
                rule: "odd, 1-9",
            });
        }
        for (name, value) in [
            ("q_pos", self.q_pos),
            ("q_yaw", self.q_yaw),
            ("r_v", self.r_v),
            ("r_omega", self.r_omega),
            ("qn_pos", self.qn_pos),
            ("w_mu", self.w_mu),
            ("w_nu", self.w_nu),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ControlError::BadParam {
                    name,
                    value,
                    rule: "finite and >= 0",
                });
            }
        }
        if !(self.lambda.is_finite() && self.lambda > 0.0) {
            return Err(ControlError::BadParam {
                name: "lambda",
                value: self.lambda,
                rule: "finite and > 0",
            });
        }
        let v = self.max_speed_mps;
        if !(v.is_finite() && v > 0.0 && v <= speed_ceiling_mps) {
            return Err(ControlError::BadParam {
                name: "max_speed_mps",
                value: v,
                rule: "in (0, speed_ceiling_mps]",
            });
        }
        Ok(())
    }

    /// The weight of each critic, by critic name.
    pub(super) fn weight_of(&self, name: &str) -> f64 {
        match name {
            "path_position" => self.q_pos,
            "path_heading" => self.q_yaw,
            "speed" => self.r_v,
            "turn_rate" => self.r_omega,
            "terminal" => self.qn_pos,
            "traction_mu" => self.w_mu,
            "traction_nu" => self.w_nu,
            _ => 0.0,
        }
    }
}

/// The fixed configuration: sizes, horizon, noise, limits and safety thresholds.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MppiConfig {
    /// Rollouts per call: a multiple of 8, 8–65536.
    pub samples: usize,
    /// Horizon steps N.
    pub steps: usize,
    /// Horizon step Δt.
    pub dt_s: f64,
    /// How many of the best rollouts to return for display.
    pub top_k: usize,
    /// Standard deviation of the speed noise.
    pub noise_v_mps: f64,
    /// Standard deviation of the yaw-rate noise.
    pub noise_omega_radps: f64,
    /// Neighbour correlation of the coloured noise, in [0, 1): higher is smoother.
    pub noise_smoothing: f64,
    /// The lowest speed (0 forbids reversing).
    pub min_speed_mps: f64,
    /// The yaw-rate limit.
    pub max_omega_radps: f64,
    /// The acceleration limit.
    pub max_accel_mps2: f64,
    /// The angular acceleration limit.
    pub max_angular_accel_radps2: f64,
    /// The upper bound that `max_speed_mps` may be set to.
    pub speed_ceiling_mps: f64,
    /// A map older than this stops the robot.
    pub map_stale_after_ns: u64,
    /// Reference points are clipped into the map shrunk by this margin.
    pub reference_margin_m: f64,
    /// The robot stops when μ at its position in the map is below this: every rollout would
    /// stand still, so no command could move it. (Below it only after the clearance kernel, the
    /// call plans without the kernel instead.)
    pub stuck_below_mu: f64,
    /// The robot's footprint: a disc of this radius about its centre.
    pub footprint_radius_m: f64,
    /// The least clearance the footprint keeps from what the map shows, beyond the radius and
    /// the cells' quantization: no rollout goes closer.
    pub contact_margin_m: f64,
    /// The band beyond that in which rollouts may drive along or away from an obstacle but
    /// not toward it.
    pub collision_margin_m: f64,
    /// A cell whose μ (before the clearance kernel) is below this is an obstacle.
    pub obstacle_below_mu: f64,
    /// The weight of the collision critic, far above the tunable weights: it orders rollouts
    /// only when none keeps clear (otherwise touching rollouts weigh nothing).
    pub collision_weight: f64,
    /// Work blocks for rayon (fixed, so results do not depend on the thread count).
    pub blocks: usize,
    /// Seed of the noise pools and offsets.
    pub seed: u64,
    /// The initial parameters.
    pub params: MppiParams,
}

impl Default for MppiConfig {
    fn default() -> Self {
        Self {
            samples: 2000,
            steps: 56,
            dt_s: 0.1,
            top_k: 50,
            noise_v_mps: 0.3,
            noise_omega_radps: 1.0,
            noise_smoothing: 0.9,
            min_speed_mps: 0.0,
            max_omega_radps: 1.5,
            max_accel_mps2: 1.5,
            max_angular_accel_radps2: 4.0,
            speed_ceiling_mps: 2.0,
            map_stale_after_ns: 500_000_000,
            reference_margin_m: 0.5,
            stuck_below_mu: 0.01,
            footprint_radius_m: 0.3,
            contact_margin_m: 0.05,
            collision_margin_m: 0.1,
            obstacle_below_mu: 0.15,
            collision_weight: 1000.0,
            blocks: 16,
            seed: 0x5eed,
            params: MppiParams::default(),
        }
    }
}

impl MppiConfig {
    pub(super) fn validate(&self) -> Result<(), ControlError> {
        let bad = |name, value: f64, rule| Err(ControlError::BadConfig { name, value, rule });
        let s = self.samples;
        if !(8..=65_536).contains(&s) || !s.is_multiple_of(LANES) {
            return bad("samples", s as f64, "a multiple of 8 in 8-65536");
        }
        if !(1..=1000).contains(&self.steps) || self.steps + 1 >= POOL_ROWS {
            return bad("steps", self.steps as f64, "in 1-1000");
        }
        if !(self.dt_s.is_finite() && self.dt_s > 0.0) {
            return bad("dt_s", self.dt_s, "finite and > 0");
        }
        if self.top_k > self.samples {
            return bad("top_k", self.top_k as f64, "at most samples");
        }
        if !(1..=1024).contains(&self.blocks) {
            return bad("blocks", self.blocks as f64, "in 1-1024");
        }
        for (name, value) in [
            ("noise_v_mps", self.noise_v_mps),
            ("noise_omega_radps", self.noise_omega_radps),
            ("max_omega_radps", self.max_omega_radps),
            ("max_accel_mps2", self.max_accel_mps2),
            ("max_angular_accel_radps2", self.max_angular_accel_radps2),
            ("speed_ceiling_mps", self.speed_ceiling_mps),
            ("reference_margin_m", self.reference_margin_m),
            ("footprint_radius_m", self.footprint_radius_m),
            ("contact_margin_m", self.contact_margin_m),
            ("collision_margin_m", self.collision_margin_m),
            ("collision_weight", self.collision_weight),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return bad(name, value, "finite and >= 0");
            }
        }
        if !(0.0..=1.0).contains(&self.obstacle_below_mu) {
            return bad("obstacle_below_mu", self.obstacle_below_mu, "in [0, 1]");
        }
        if !(0.0..=1.0).contains(&self.stuck_below_mu) {
            return bad("stuck_below_mu", self.stuck_below_mu, "in [0, 1]");
        }
        if !(0.0..1.0).contains(&self.noise_smoothing) {
            return bad("noise_smoothing", self.noise_smoothing, "in [0, 1)");
        }
        if !(self.min_speed_mps.is_finite() && self.min_speed_mps <= 0.0) {
            return bad("min_speed_mps", self.min_speed_mps, "finite and <= 0");
        }
        // The heading polynomial in the rollout is accurate for step angles up to 0.5 rad.
        if self.max_omega_radps * self.dt_s > 0.5 {
            return bad(
                "max_omega_radps",
                self.max_omega_radps,
                "such that max_omega_radps * dt_s <= 0.5",
            );
        }
        self.params.validate(self.speed_ceiling_mps)
    }
}
