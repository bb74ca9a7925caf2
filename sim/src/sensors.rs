//! What the simulated sensors emit, and how noisy they are.

use crate::camera::{CameraIntrinsics, CameraRig};
use nav::model::{Command, Pose2, Traction};
use nav::perceive::Rigid3;

/// One sample of one sensor, stamped on the sim clock.
#[derive(Debug, Clone, PartialEq)]
pub enum SensorEvent {
    Gnss(GnssFix),
    Imu(ImuSample),
    Command(AppliedCommand),
    Camera(CameraFrame),
    Truth(TruthSample),
}

impl SensorEvent {
    /// The sample's time on the sim clock, nanoseconds.
    pub fn t_ns(&self) -> u64 {
        match self {
            Self::Gnss(e) => e.t_ns,
            Self::Imu(e) => e.t_ns,
            Self::Command(e) => e.t_ns,
            Self::Camera(e) => e.t_ns,
            Self::Truth(e) => e.t_ns,
        }
    }
}

/// A GNSS fix of the antenna (at the base origin).
#[derive(Debug, Clone, PartialEq)]
pub struct GnssFix {
    pub t_ns: u64,
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
    /// One-sigma horizontal accuracy per axis (east and north), metres.
    pub horizontal_accuracy_m: f64,
    /// The position covariance in ENU, row-major 3×3, m².
    pub covariance_enu_m2: [f64; 9],
}

/// IMU attitude: roll and pitch about the gravity-aligned axes, and a compass yaw that carries
/// a constant offset Δθ plus noise (REP-103: positive pitch is nose down).
#[derive(Debug, Clone, PartialEq)]
pub struct ImuSample {
    pub t_ns: u64,
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub yaw_rad: f64,
}

/// The (v, ω) the drive applied: the setpoint after the speed limits and acceleration bounds
/// (while an obstacle holds the robot, the drive still pushes at this setpoint).
#[derive(Debug, Clone, PartialEq)]
pub struct AppliedCommand {
    pub t_ns: u64,
    pub cmd: Command,
}

/// A colour + metric depth frame from the camera.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraFrame {
    pub t_ns: u64,
    pub width: u32,
    pub height: u32,
    /// RGB8, row-major, `3·width·height` bytes.
    pub rgb: Vec<u8>,
    /// z-depth along the optical axis in metres, row-major; 0 marks an invalid pixel.
    pub depth_m: Vec<f32>,
    /// Pinhole intrinsics, OpenCV convention (pixel centres at integers).
    pub intrinsics: CameraIntrinsics,
    /// The camera's optical frame (z forward, x right, y down) into base_link.
    pub base_from_camera: Rigid3,
    /// The base's roll and pitch at capture (true, gravity-aligned).
    pub roll_rad: f64,
    pub pitch_rad: f64,
}

/// Ground truth, only the simulator knows it.
#[derive(Debug, Clone, PartialEq)]
pub struct TruthSample {
    pub t_ns: u64,
    /// `world_from_body` in the ENU world.
    pub pose: Pose2,
    /// Ground height under the robot, metres.
    pub z_m: f64,
    /// The true μ, ν of the ground under the robot for this platform (ν scaled by its profile).
    pub traction: Traction,
    /// The traction in effect this instant: `traction` with the slip noise applied.
    pub effective_traction: Traction,
    /// The applied command.
    pub applied: Command,
    /// Collisions so far (each contact that stopped the robot counts once).
    pub collisions: u32,
    pub in_collision: bool,
}

/// How the GNSS position is perturbed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GnssNoise {
    /// Exact positions.
    None,
    /// RTK fixed: centimetre-level white noise.
    Rtk { sigma_h_m: f64, sigma_v_m: f64 },
    /// Stand-alone: a slowly wandering bias (Gauss-Markov with time constant `bias_tau_s`)
    /// plus white noise; the sigmas are the totals.
    Metre {
        sigma_h_m: f64,
        sigma_v_m: f64,
        bias_tau_s: f64,
    },
}

impl GnssNoise {
    pub const RTK: Self = Self::Rtk {
        sigma_h_m: 0.02,
        sigma_v_m: 0.04,
    };
    pub const METRE: Self = Self::Metre {
        sigma_h_m: 1.0,
        sigma_v_m: 2.0,
        bias_tau_s: 60.0,
    };

    /// The one-sigma (horizontal, vertical) accuracy the fix reports.
    pub fn sigmas_m(&self) -> (f64, f64) {
        match *self {
            Self::None => (0.005, 0.01),
            Self::Rtk {
                sigma_h_m,
                sigma_v_m,
            }
            | Self::Metre {
                sigma_h_m,
                sigma_v_m,
                ..
            } => (sigma_h_m, sigma_v_m),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GnssOptions {
    /// 5–10 Hz.
    pub rate_hz: f64,
    pub noise: GnssNoise,
    /// Probability that a fix is lost.
    pub dropout_prob: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuOptions {
    /// At least 50 Hz.
    pub rate_hz: f64,
    pub roll_pitch_sigma_rad: f64,
    pub yaw_sigma_rad: f64,
    /// The compass's constant heading offset Δθ.
    pub compass_offset_rad: f64,
    pub dropout_prob: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraOptions {
    /// 2–10 Hz.
    pub rate_hz: f64,
    pub rig: CameraRig,
    /// Depth noise: σ(z) = `depth_sigma_m` + `depth_sigma_per_m2`·z², stereo-like.
    pub depth_sigma_m: f64,
    pub depth_sigma_per_m2: f64,
    /// Probability that a pixel's depth is a hole (0).
    pub hole_prob: f64,
    pub min_range_m: f64,
    pub max_range_m: f64,
    /// Probability that a whole frame is lost.
    pub dropout_prob: f64,
}

/// Rates and noise of everything the simulator emits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimOptions {
    /// Render camera frames (needs a wgpu adapter). Without it no camera events are emitted.
    pub render: bool,
    /// Render on a thread of its own (paced runs): the step does not wait for the frame, which
    /// comes out of a later step, stamped with its exposure time, and an exposure that falls
    /// due while the last frame still renders is skipped. Frames then depend on the wall
    /// clock, so a run is no longer repeatable bit for bit.
    pub render_on_thread: bool,
    pub physics_rate_hz: f64,
    pub gnss: GnssOptions,
    pub imu: ImuOptions,
    pub command_rate_hz: f64,
    pub camera: CameraOptions,
    pub truth_rate_hz: f64,
    /// Apply the slip noise to μ and ν.
    pub slip_noise: bool,
}

impl Default for SimOptions {
    fn default() -> Self {
        Self {
            render: true,
            render_on_thread: false,
            physics_rate_hz: 200.0,
            gnss: GnssOptions {
                rate_hz: 10.0,
                noise: GnssNoise::RTK,
                dropout_prob: 0.01,
            },
            imu: ImuOptions {
                rate_hz: 100.0,
                roll_pitch_sigma_rad: 0.003,
                yaw_sigma_rad: 0.01,
                compass_offset_rad: 0.12,
                dropout_prob: 0.0,
            },
            command_rate_hz: 50.0,
            camera: CameraOptions {
                rate_hz: 5.0,
                rig: CameraRig::zed2_like(),
                depth_sigma_m: 0.003,
                depth_sigma_per_m2: 0.002,
                hole_prob: 0.01,
                min_range_m: 0.3,
                max_range_m: 20.0,
                dropout_prob: 0.0,
            },
            truth_rate_hz: 50.0,
            slip_noise: true,
        }
    }
}

impl SimOptions {
    /// No noise, no dropouts, no slip: for tests that compare with analytic values.
    pub fn noiseless(render: bool) -> Self {
        let mut o = Self {
            render,
            ..Self::default()
        };
        o.gnss.noise = GnssNoise::None;
        o.gnss.dropout_prob = 0.0;
        o.imu.roll_pitch_sigma_rad = 0.0;
        o.imu.yaw_sigma_rad = 0.0;
        o.camera.depth_sigma_m = 0.0;
        o.camera.depth_sigma_per_m2 = 0.0;
        o.camera.hole_prob = 0.0;
        o.slip_noise = false;
        o
    }
}
