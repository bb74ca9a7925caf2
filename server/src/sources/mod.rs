//! Sources: where sensor data comes from (the simulator, a recording in replay, or a live robot
//! over ROS 2), behind one [`Source`] trait that the pipeline steps on the source's own clock
//! (a live source's clock is the wall clock).

pub mod replay;
pub mod ros2;
pub mod sim;

use nav::geo::{Datum, LatLonAlt};
use nav::map::BevMap;
use nav::model::{Command, Pose2};
use nav::perceive::Rigid3;

/// One RGB-D frame with its calibration.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Sim time of the exposure.
    pub t_ns: u64,
    /// Width and height in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// RGB8, row-major; shared, so that the raw channel, the viewer's JPEG and the recorder
    /// take the frame without copying it.
    pub rgb: bytes::Bytes,
    /// z-depth in metres, 0 where invalid.
    pub depth_m: Vec<f32>,
    /// Intrinsics `[fx, fy, cx, cy]` in pixels.
    pub intrinsics: [f64; 4],
    /// Camera (optical) pose in the body frame: translation (m) and rotation quaternion
    /// `[x, y, z, w]`.
    pub base_from_camera: ([f64; 3], [f64; 4]),
}

impl Frame {
    /// The camera's pose in the body frame as a rigid transform.
    pub fn rigid_base_from_camera(&self) -> Rigid3 {
        rigid_from(self.base_from_camera)
    }
}

/// A rigid transform from a translation (m) and a unit quaternion `[x, y, z, w]`.
pub fn rigid_from((t, q): ([f64; 3], [f64; 4])) -> Rigid3 {
    nav::perceive::camera::rigid_from_xyzw(t, q)
}

/// What the sim knows and the robot does not.
#[derive(Debug, Clone)]
pub struct Truth {
    /// Sim time.
    pub t_ns: u64,
    /// True pose in the world frame (ENU about the datum).
    pub pose: Pose2,
    /// True traction under the robot.
    pub mu: f64,
    /// True angular traction under the robot.
    pub nu: f64,
    /// Collisions so far.
    pub collisions: u32,
    /// The compass offset the IMU carries.
    pub dtheta_rad: f64,
    /// True speed over ground.
    pub speed_mps: f64,
}

/// One piece of sensor data, in sim time.
#[derive(Debug, Clone)]
pub enum Sensor {
    /// A GNSS fix with its ENU covariance (3×3 row-major, m²).
    Gnss {
        /// Sim time.
        t_ns: u64,
        /// The fix.
        fix: LatLonAlt,
        /// ENU covariance.
        covariance_m2: [f64; 9],
    },
    /// IMU attitude; the yaw carries the compass offset.
    Imu {
        /// Sim time.
        t_ns: u64,
        /// Roll.
        roll_rad: f64,
        /// Pitch.
        pitch_rad: f64,
        /// Yaw (ENU, from east, counter-clockwise).
        yaw_rad: f64,
    },
    /// The command actually applied to the wheels.
    Applied {
        /// Sim time.
        t_ns: u64,
        /// The command.
        command: Command,
    },
    /// An RGB-D frame.
    Camera(Box<Frame>),
    /// Ground truth (sim only).
    Truth(Truth),
}

/// A stepped source of sensor data.
pub trait Source: Send {
    /// Scenario name.
    fn scenario(&self) -> &str;
    /// The robot profile's name.
    fn robot(&self) -> &str;
    /// The robot's limits, footprint, goal radius and traction scaling, which the controller,
    /// the mission and the world memory take.
    fn profile(&self) -> ::sim::RobotProfile;
    /// The GNSS datum of the world frame.
    fn datum(&self) -> Datum;
    /// The scenario's waypoints, if it ships some.
    fn default_waypoints(&self) -> Vec<LatLonAlt>;
    /// Current source time.
    fn now_ns(&self) -> u64;
    /// Advances by `dt_ns` with `command` applied and returns the data produced meanwhile.
    fn step(&mut self, command: Command, dt_ns: u64) -> Vec<Sensor>;
    /// The true μ/ν map around `pose`, on `ego`'s grid with heading `pose.yaw_rad` (sim only).
    fn truth_map(&self, pose: Pose2, ego: &nav::map::BevGrid) -> Option<BevMap>;
    /// The map the `oracle` perception mode drives on: the truth, unless the source is told to
    /// hide something from the driver (data collection; see `wayfaster sim record --explore`).
    fn oracle_map(&self, pose: Pose2, ego: &nav::map::BevGrid) -> Option<BevMap> {
        self.truth_map(pose, ego)
    }
    /// A short description of what produces the data (shown in diagnostics).
    fn describe(&self) -> String;
    /// Whether the source runs on the wall clock (a robot): the pipeline then paces its steps
    /// by the wall clock instead of the source's time over the speed.
    fn live(&self) -> bool {
        false
    }
    /// Whether a mission may run now; the error names each missing kind of data (GNSS,
    /// heading, camera) and why. A stepped source is always ready.
    fn ready(&self) -> Result<(), String> {
        Ok(())
    }
    /// The link's figures per topic (a live robot); a source without a link has no topics and
    /// is as ready as [`Source::ready`] says. `None` publishes nothing.
    fn link(&mut self, t_ns: u64) -> Option<protocol::messages::RobotLink> {
        let ready = self.ready();
        Some(protocol::messages::RobotLink {
            t_ns,
            source: self.describe(),
            ready: ready.is_ok(),
            missing: ready.err().into_iter().collect(),
            hold: None,
            topics: Vec::new(),
        })
    }
}
