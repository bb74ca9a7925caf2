//! The paper's discrete kinodynamic model (eq. 1): a unicycle whose commands are scaled by the
//! traction coefficients μ (linear) and ν (angular).
//!
//! `x_{k+1} = x_k + [μ·cos θ, 0; μ·sin θ, 0; 0, ν] · [v, ω]ᵀ · Δt`
//!
//! The estimator uses the constant-parameter form ([`step`]); the controller uses the
//! map-parameterized form ([`step_in_field`]), where μ and ν are looked up at the robot's position.

use std::f64::consts::PI;

/// A planar pose: position in metres and heading in radians, counter-clockwise from +x.
///
/// Used as `world_from_body` (or `world_from_ego`): it maps body coordinates into the world.
///
/// This stays its own type rather than nalgebra's `Isometry2`: the heading is a state of eq. (1)
/// that the estimator and the controller read and integrate as an angle, which `Isometry2` keeps
/// only as a unit complex number (an `atan2` away), and `{x_m, y_m, yaw_rad}` is the form the
/// labels, the protocol and the recordings carry.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Pose2 {
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
}

impl Pose2 {
    pub const fn new(x_m: f64, y_m: f64, yaw_rad: f64) -> Self {
        Self { x_m, y_m, yaw_rad }
    }

    /// Whether every component is finite.
    pub fn is_finite(&self) -> bool {
        self.x_m.is_finite() && self.y_m.is_finite() && self.yaw_rad.is_finite()
    }

    /// Maps a point from this pose's local frame into the parent frame.
    pub fn transform_point(&self, local: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.yaw_rad.sin_cos();
        [
            self.x_m + c * local[0] - s * local[1],
            self.y_m + s * local[0] + c * local[1],
        ]
    }

    /// The inverse transform: `parent_from_local.inverse()` is `local_from_parent`.
    pub fn inverse(&self) -> Self {
        let (s, c) = self.yaw_rad.sin_cos();
        Self {
            x_m: -(c * self.x_m + s * self.y_m),
            y_m: s * self.x_m - c * self.y_m,
            yaw_rad: -self.yaw_rad,
        }
    }

    /// Composition `self ∘ other`: with `self = a_from_b` and `other = b_from_c`, gives `a_from_c`.
    pub fn compose(&self, other: &Self) -> Self {
        let [x_m, y_m] = self.transform_point([other.x_m, other.y_m]);
        Self {
            x_m,
            y_m,
            yaw_rad: wrap_angle(self.yaw_rad + other.yaw_rad),
        }
    }
}

/// A velocity command: forward speed and yaw rate.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Command {
    pub v_mps: f64,
    pub omega_radps: f64,
}

impl Command {
    pub const STOP: Self = Self {
        v_mps: 0.0,
        omega_radps: 0.0,
    };
}

/// The traction coefficients: μ scales the linear command and ν the angular one, both in [0, 1]
/// for a wheeled robot (a quadruped's ν may be scaled above 1 by its profile).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Traction {
    pub mu: f64,
    pub nu: f64,
}

impl Traction {
    pub const FULL: Self = Self { mu: 1.0, nu: 1.0 };
    pub const NONE: Self = Self { mu: 0.0, nu: 0.0 };
}

/// A traversability field over the plane: μ(px, py) and ν(px, py).
pub trait TractionField {
    fn traction_at(&self, x_m: f64, y_m: f64) -> Traction;
}

/// One step of eq. (1) with constant μ and ν.
pub fn step(pose: Pose2, cmd: Command, traction: Traction, dt_s: f64) -> Pose2 {
    let (s, c) = pose.yaw_rad.sin_cos();
    let ds = traction.mu * cmd.v_mps * dt_s;
    Pose2 {
        x_m: pose.x_m + ds * c,
        y_m: pose.y_m + ds * s,
        yaw_rad: pose.yaw_rad + traction.nu * cmd.omega_radps * dt_s,
    }
}

/// One step of eq. (1) with μ and ν taken from a field at the current position.
pub fn step_in_field(pose: Pose2, cmd: Command, field: &impl TractionField, dt_s: f64) -> Pose2 {
    step(pose, cmd, field.traction_at(pose.x_m, pose.y_m), dt_s)
}

/// The closed form of `n` steps of eq. (1) under a constant command and constant traction.
///
/// With `d = ν·ω·Δt`, the heading after `k` steps is `θ₀ + k·d` and the position is a
/// geometric sum of unit vectors, which has the closed form used here.
pub fn closed_form(pose: Pose2, cmd: Command, traction: Traction, dt_s: f64, n: u32) -> Pose2 {
    let ds = traction.mu * cmd.v_mps * dt_s;
    let d = traction.nu * cmd.omega_radps * dt_s;
    let nf = f64::from(n);
    let (sum_c, sum_s) = if d.abs() < 1e-12 {
        (nf * pose.yaw_rad.cos(), nf * pose.yaw_rad.sin())
    } else {
        let gain = (nf * d / 2.0).sin() / (d / 2.0).sin();
        let mid = pose.yaw_rad + (nf - 1.0) * d / 2.0;
        (gain * mid.cos(), gain * mid.sin())
    };
    Pose2 {
        x_m: pose.x_m + ds * sum_c,
        y_m: pose.y_m + ds * sum_s,
        yaw_rad: pose.yaw_rad + nf * d,
    }
}

/// Wraps an angle to [-π, π).
pub fn wrap_angle(a_rad: f64) -> f64 {
    let w = (a_rad + PI).rem_euclid(2.0 * PI) - PI;
    // `rem_euclid` can round up to exactly 2π for tiny negative inputs.
    if w >= PI { w - 2.0 * PI } else { w }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Runs `n` steps and compares with the closed form.
    fn check(cmd: Command, traction: Traction, n: u32) {
        let dt_s = 0.1;
        let start = Pose2::new(1.0, -2.0, 0.3);
        let mut p = start;
        for _ in 0..n {
            p = step(p, cmd, traction, dt_s);
        }
        let want = closed_form(start, cmd, traction, dt_s, n);
        assert!((p.x_m - want.x_m).abs() < 1e-9, "{p:?} vs {want:?}");
        assert!((p.y_m - want.y_m).abs() < 1e-9, "{p:?} vs {want:?}");
        assert!((p.yaw_rad - want.yaw_rad).abs() < 1e-9, "{p:?} vs {want:?}");
    }

    #[test]
    fn straight_lines_cover_mu_v_t() {
        let cmd = Command {
            v_mps: 0.7,
            omega_radps: 0.0,
        };
        check(cmd, Traction { mu: 0.3, nu: 0.4 }, 100);
        let p = closed_form(
            Pose2::default(),
            cmd,
            Traction { mu: 0.3, nu: 1.0 },
            0.1,
            100,
        );
        assert!((p.x_m - 0.3 * 0.7 * 10.0).abs() < 1e-12 && p.y_m.abs() < 1e-12);
    }

    #[test]
    fn arcs_match_the_closed_form_and_the_continuous_circle() {
        let cmd = Command {
            v_mps: 0.7,
            omega_radps: 0.5,
        };
        let t = Traction { mu: 0.8, nu: 0.6 };
        check(cmd, t, 250);
        // As Δt → 0 the discrete arc approaches a circle of radius μv/(νω).
        let r = t.mu * cmd.v_mps / (t.nu * cmd.omega_radps);
        let quarter_s = std::f64::consts::FRAC_PI_2 / (t.nu * cmd.omega_radps);
        let n = 100_000;
        let p = closed_form(Pose2::default(), cmd, t, quarter_s / f64::from(n), n);
        assert!(
            (p.x_m - r).abs() < 1e-4 && (p.y_m - r).abs() < 1e-4,
            "{p:?} r={r}"
        );
    }

    #[test]
    fn field_form_uses_the_local_traction() {
        struct Half;
        impl TractionField for Half {
            fn traction_at(&self, x_m: f64, _y_m: f64) -> Traction {
                if x_m < 0.95 {
                    Traction::FULL
                } else {
                    Traction { mu: 0.5, nu: 0.5 }
                }
            }
        }
        let cmd = Command {
            v_mps: 1.0,
            omega_radps: 0.0,
        };
        let mut p = Pose2::default();
        for _ in 0..20 {
            p = step_in_field(p, cmd, &Half, 0.1);
        }
        // 1 m at full speed (10 steps), then 10 steps at half speed.
        assert!((p.x_m - 1.5).abs() < 1e-9, "{p:?}");
    }

    #[test]
    fn pose_algebra() {
        let a = Pose2::new(2.0, 1.0, 0.7);
        let id = a.compose(&a.inverse());
        assert!(id.x_m.abs() < 1e-12 && id.y_m.abs() < 1e-12 && id.yaw_rad.abs() < 1e-12);
        let p = a.inverse().transform_point(a.transform_point([0.3, -4.0]));
        assert!((p[0] - 0.3).abs() < 1e-12 && (p[1] + 4.0).abs() < 1e-12);
        assert!((wrap_angle(3.0 * PI) + PI).abs() < 1e-12);
        assert!((wrap_angle(-PI) + PI).abs() < 1e-12);
        assert!(wrap_angle(PI) < PI);
    }
}
