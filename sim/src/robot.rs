//! Robot profiles: the platform limits and the scaling of the ground's traction.

use crate::SimError;
use nav::model::Traction;

/// A simulated platform.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotProfile {
    pub name: &'static str,
    /// The speed the mission drives at.
    pub cruise_speed_mps: f64,
    /// How close counts as reaching a waypoint.
    pub goal_radius_m: f64,
    /// Angular traction relative to the wheeled reference (ν_robot = nu_scale · ν_ground).
    pub nu_scale: f64,
    pub max_speed_mps: f64,
    pub max_yaw_rate_radps: f64,
    pub max_accel_mps2: f64,
    pub max_yaw_accel_radps2: f64,
    /// Radius of the collision footprint.
    pub footprint_radius_m: f64,
    /// Standard deviation of the relative slip noise on μ and ν (a slow Gauss-Markov process).
    pub slip_sigma: f64,
}

impl RobotProfile {
    /// The TerraSentia-like skid-steer wheeled robot, 0.7 m/s cruise.
    pub const TERRASENTIA: Self = Self {
        name: "terrasentia",
        cruise_speed_mps: 0.7,
        goal_radius_m: 1.5,
        nu_scale: 1.0,
        max_speed_mps: 1.0,
        max_yaw_rate_radps: 1.2,
        max_accel_mps2: 1.0,
        max_yaw_accel_radps2: 3.0,
        footprint_radius_m: 0.3,
        slip_sigma: 0.03,
    };

    /// The Unitree Go1-like quadruped: ν is 2.5 times the wheeled robot's.
    pub const GO1: Self = Self {
        name: "go1",
        cruise_speed_mps: 0.7,
        goal_radius_m: 0.5,
        nu_scale: 2.5,
        max_speed_mps: 1.5,
        max_yaw_rate_radps: 2.0,
        max_accel_mps2: 1.5,
        max_yaw_accel_radps2: 5.0,
        footprint_radius_m: 0.3,
        slip_sigma: 0.05,
    };

    pub const NAMES: [&'static str; 2] = ["terrasentia", "go1"];

    /// A profile by name: `terrasentia` or `go1`.
    pub fn from_name(name: &str) -> Result<Self, SimError> {
        match name {
            "terrasentia" => Ok(Self::TERRASENTIA),
            "go1" => Ok(Self::GO1),
            _ => Err(SimError::UnknownRobot {
                name: name.to_owned(),
                known: Self::NAMES.join(", "),
            }),
        }
    }

    /// The traction this robot gets from ground of the given (wheeled) traction.
    pub fn traction_on(&self, ground: Traction) -> Traction {
        Traction {
            mu: ground.mu,
            nu: ground.nu * self.nu_scale,
        }
    }
}
