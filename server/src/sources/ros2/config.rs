//! `robot.toml`: what the live ROS 2 link needs to know about a robot (its topics, frames,
//! profile, camera extrinsics, time bounds and command limits). A file is parsed strictly
//! (unknown fields are errors) and then checked; every error names the file, the field and the
//! reason. `robots/*.toml` are the commented examples.

use std::path::{Path, PathBuf};

use serde::Deserialize;

/// Why a robot file was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: cannot read the robot file: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The reason.
        source: std::io::Error,
    },
    /// The TOML did not parse into the schema (toml names the field and the line).
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// toml's message: the line, the field and the reason.
        message: String,
    },
    /// A value parsed but is not usable.
    #[error("{path}: field `{field}`: {reason}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The field's dotted name.
        field: String,
        /// Why.
        reason: String,
    },
}

/// The whole file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// Who the robot is.
    pub robot: RobotSection,
    /// The robot's own limits where they differ from its profile's.
    #[serde(default)]
    pub limits: Limits,
    /// Where its data comes from and its commands go.
    pub topics: Topics,
    /// Its frame names.
    #[serde(default)]
    pub frames: Frames,
    /// The camera's pose on the body when `/tf_static` does not carry it.
    #[serde(default)]
    pub camera: Option<CameraExtrinsics>,
    /// Command output.
    #[serde(default)]
    pub command: CommandConfig,
    /// Time bounds of the input.
    #[serde(default)]
    pub time: TimeConfig,
    /// GNSS handling.
    #[serde(default)]
    pub gnss: GnssConfig,
    /// The world frame's origin; without it, the first good fix.
    #[serde(default)]
    pub datum: Option<DatumConfig>,
}

/// `[robot]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSection {
    /// A name for the session and the recordings.
    pub name: String,
    /// The robot profile (`terrasentia` or `go1`): goal radius, limits and traction scaling.
    pub profile: String,
}

/// `[limits]`: a robot that is neither of the paper's takes the nearer profile and sets its own
/// figures here; each one left out is the profile's.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    /// The radius of a disc round the body that must stay clear of obstacles.
    pub footprint_radius_m: Option<f64>,
    /// How close counts as reaching a waypoint.
    pub goal_radius_m: Option<f64>,
    /// The fastest turn the controller plans.
    pub max_yaw_rate_radps: Option<f64>,
    /// The largest change of speed per second the controller plans.
    pub max_accel_mps2: Option<f64>,
    /// The largest change of yaw rate per second the controller plans.
    pub max_yaw_accel_radps2: Option<f64>,
    /// The robot's turning traction relative to a wheeled robot's on the same ground (ν scale:
    /// 1 for skid-steer wheels, 2.5 for the Go1's legs).
    pub nu_scale: Option<f64>,
}

impl Limits {
    /// Each set figure with its dotted field name.
    fn set(&self) -> impl Iterator<Item = (&'static str, f64)> {
        [
            ("limits.footprint_radius_m", self.footprint_radius_m),
            ("limits.goal_radius_m", self.goal_radius_m),
            ("limits.max_yaw_rate_radps", self.max_yaw_rate_radps),
            ("limits.max_accel_mps2", self.max_accel_mps2),
            ("limits.max_yaw_accel_radps2", self.max_yaw_accel_radps2),
            ("limits.nu_scale", self.nu_scale),
        ]
        .into_iter()
        .filter_map(|(f, v)| v.map(|v| (f, v)))
    }
}

/// `[topics]`: ROS names (absolute, as `ros2 topic list` prints them).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Topics {
    /// `sensor_msgs/NavSatFix`.
    pub gnss: String,
    /// `sensor_msgs/Imu` (its orientation gives the heading).
    pub imu: String,
    /// The colour image: `sensor_msgs/Image` (rgb8/bgr8) or, with `color_compressed`,
    /// `sensor_msgs/CompressedImage` (JPEG).
    pub color: String,
    /// Whether `color` is a `CompressedImage`.
    #[serde(default)]
    pub color_compressed: bool,
    /// `sensor_msgs/CameraInfo` of the colour camera.
    pub camera_info: String,
    /// The depth image registered to the colour one: `16UC1` (mm) or `32FC1` (m).
    pub depth: String,
    /// `nav_msgs/Odometry`, optional (shown on the link panel).
    #[serde(default)]
    pub odometry: Option<String>,
    /// `tf2_msgs/TFMessage` with the static transforms.
    #[serde(default = "default_tf_static")]
    pub tf_static: String,
    /// Where the commands go.
    pub command: String,
}

fn default_tf_static() -> String {
    "/tf_static".into()
}

/// `[frames]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Frames {
    /// The body frame (x forward, y left, z up).
    #[serde(default = "default_base")]
    pub base: String,
    /// The colour camera's optical frame; default: the image's `header.frame_id`.
    #[serde(default)]
    pub camera: Option<String>,
}

fn default_base() -> String {
    "base_link".into()
}

impl Default for Frames {
    fn default() -> Self {
        Self {
            base: default_base(),
            camera: None,
        }
    }
}

/// `[camera]`: the optical frame's pose in the body frame.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraExtrinsics {
    /// Metres, body frame.
    pub translation_m: [f64; 3],
    /// base_from_camera as x, y, z, w.
    pub rotation_xyzw: [f64; 4],
}

/// Which message the commands are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CommandType {
    /// `geometry_msgs/Twist`.
    Twist,
    /// `geometry_msgs/TwistStamped`.
    TwistStamped,
}

/// `[command]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandConfig {
    /// The message type.
    #[serde(default = "default_command_type", rename = "type")]
    pub kind: CommandType,
    /// How often a command is sent, Hz.
    #[serde(default = "default_rate_hz")]
    pub rate_hz: f64,
    /// The largest forward speed sent, m/s (also the largest backward one).
    #[serde(default = "default_max_speed")]
    pub max_speed_mps: f64,
    /// The largest yaw rate sent, rad/s.
    #[serde(default = "default_max_yaw_rate")]
    pub max_yaw_rate_radps: f64,
    /// How many zero commands are sent on a stop and at shutdown.
    #[serde(default = "default_zero_repeats")]
    pub zero_repeats: u32,
}

fn default_command_type() -> CommandType {
    CommandType::Twist
}
fn default_rate_hz() -> f64 {
    20.0
}
fn default_max_speed() -> f64 {
    1.0
}
fn default_max_yaw_rate() -> f64 {
    1.5
}
fn default_zero_repeats() -> u32 {
    5
}

impl Default for CommandConfig {
    fn default() -> Self {
        Self {
            kind: default_command_type(),
            rate_hz: default_rate_hz(),
            max_speed_mps: default_max_speed(),
            max_yaw_rate_radps: default_max_yaw_rate(),
            zero_repeats: default_zero_repeats(),
        }
    }
}

/// `[time]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimeConfig {
    /// A message whose stamp is older than its receipt by more than this is stale, ms.
    #[serde(default = "default_max_lag_ms")]
    pub max_lag_ms: f64,
    /// A message stamped later than its receipt by more than this is from the future, ms.
    #[serde(default = "default_max_future_ms")]
    pub max_future_ms: f64,
    /// A required sensor with nothing usable for this long is silent, ms.
    #[serde(default = "default_silent_ms")]
    pub silent_after_ms: f64,
    /// Colour and depth whose stamps differ by at most this form one frame, ms.
    #[serde(default = "default_pair_ms")]
    pub pair_tolerance_ms: f64,
    /// How long start-up waits for the first fix when there is no `[datum]`, s.
    #[serde(default = "default_startup_s")]
    pub startup_timeout_s: f64,
}

fn default_max_lag_ms() -> f64 {
    500.0
}
fn default_max_future_ms() -> f64 {
    100.0
}
fn default_silent_ms() -> f64 {
    1000.0
}
fn default_pair_ms() -> f64 {
    30.0
}
fn default_startup_s() -> f64 {
    30.0
}

impl Default for TimeConfig {
    fn default() -> Self {
        Self {
            max_lag_ms: default_max_lag_ms(),
            max_future_ms: default_max_future_ms(),
            silent_after_ms: default_silent_ms(),
            pair_tolerance_ms: default_pair_ms(),
            startup_timeout_s: default_startup_s(),
        }
    }
}

/// `[gnss]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GnssConfig {
    /// The horizontal σ assumed when a fix says its covariance is unknown, m.
    #[serde(default = "default_unknown_sigma")]
    pub unknown_sigma_m: f64,
}

fn default_unknown_sigma() -> f64 {
    1.0
}

impl Default for GnssConfig {
    fn default() -> Self {
        Self {
            unknown_sigma_m: default_unknown_sigma(),
        }
    }
}

/// `[datum]`.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatumConfig {
    /// Degrees north.
    pub lat_deg: f64,
    /// Degrees east.
    pub lon_deg: f64,
    /// Metres above the ellipsoid.
    #[serde(default)]
    pub alt_m: f64,
}

impl RobotConfig {
    /// Reads and checks a robot file.
    pub fn from_path(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::from_str(path, &text)
    }

    /// Parses and checks the text of a robot file (`path` names it in errors).
    pub fn from_str(path: &Path, text: &str) -> Result<Self, ConfigError> {
        let cfg: Self = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_owned(),
            message: e.to_string().trim_end().to_owned(),
        })?;
        cfg.check(path)?;
        Ok(cfg)
    }

    /// The robot's profile: the named one with the `[limits]` this file sets.
    pub fn profile(&self) -> ::sim::RobotProfile {
        let base = ::sim::RobotProfile::from_name(&self.robot.profile)
            .unwrap_or(::sim::RobotProfile::TERRASENTIA);
        let l = &self.limits;
        ::sim::RobotProfile {
            footprint_radius_m: l.footprint_radius_m.unwrap_or(base.footprint_radius_m),
            goal_radius_m: l.goal_radius_m.unwrap_or(base.goal_radius_m),
            max_yaw_rate_radps: l.max_yaw_rate_radps.unwrap_or(base.max_yaw_rate_radps),
            max_accel_mps2: l.max_accel_mps2.unwrap_or(base.max_accel_mps2),
            max_yaw_accel_radps2: l.max_yaw_accel_radps2.unwrap_or(base.max_yaw_accel_radps2),
            nu_scale: l.nu_scale.unwrap_or(base.nu_scale),
            ..base
        }
    }

    fn check(&self, path: &Path) -> Result<(), ConfigError> {
        let bad = |field: &str, reason: String| ConfigError::Invalid {
            path: path.to_owned(),
            field: field.to_owned(),
            reason,
        };
        if ::sim::RobotProfile::from_name(&self.robot.profile).is_err() {
            return Err(bad(
                "robot.profile",
                format!(
                    "`{}` is not a profile (terrasentia or go1)",
                    self.robot.profile
                ),
            ));
        }
        for (field, v) in self.limits.set() {
            if !(v.is_finite() && v > 0.0 && v <= 100.0) {
                return Err(bad(field, format!("{v} must be a number in (0, 100]")));
            }
        }
        let t = &self.topics;
        let mut topics = vec![
            ("topics.gnss", &t.gnss),
            ("topics.imu", &t.imu),
            ("topics.color", &t.color),
            ("topics.camera_info", &t.camera_info),
            ("topics.depth", &t.depth),
            ("topics.tf_static", &t.tf_static),
            ("topics.command", &t.command),
        ];
        if let Some(o) = &t.odometry {
            topics.push(("topics.odometry", o));
        }
        for (field, name) in &topics {
            if let Err(why) = check_topic_name(name) {
                return Err(bad(field, format!("`{name}`: {why}")));
            }
        }
        for (i, (fa, a)) in topics.iter().enumerate() {
            if let Some((fb, _)) = topics[..i].iter().find(|(_, b)| b == a) {
                return Err(bad(fa, format!("`{a}` is also {fb}")));
            }
        }
        let positive = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(bad(field, format!("{v} must be a finite number > 0")))
            }
        };
        let c = &self.command;
        positive("command.rate_hz", c.rate_hz)?;
        if c.rate_hz > 200.0 {
            return Err(bad(
                "command.rate_hz",
                format!("{} is above 200 Hz", c.rate_hz),
            ));
        }
        positive("command.max_speed_mps", c.max_speed_mps)?;
        positive("command.max_yaw_rate_radps", c.max_yaw_rate_radps)?;
        if !(1..=50).contains(&c.zero_repeats) {
            return Err(bad(
                "command.zero_repeats",
                format!("{} must be 1 to 50", c.zero_repeats),
            ));
        }
        let tm = &self.time;
        positive("time.max_lag_ms", tm.max_lag_ms)?;
        positive("time.max_future_ms", tm.max_future_ms)?;
        positive("time.silent_after_ms", tm.silent_after_ms)?;
        positive("time.pair_tolerance_ms", tm.pair_tolerance_ms)?;
        positive("time.startup_timeout_s", tm.startup_timeout_s)?;
        positive("gnss.unknown_sigma_m", self.gnss.unknown_sigma_m)?;
        if let Some(cam) = &self.camera {
            if !cam
                .translation_m
                .iter()
                .all(|v| v.is_finite() && v.abs() < 10.0)
            {
                return Err(bad(
                    "camera.translation_m",
                    "each entry must be finite and within 10 m".into(),
                ));
            }
            let n = cam.rotation_xyzw.iter().map(|v| v * v).sum::<f64>().sqrt();
            if !n.is_finite() || (n - 1.0).abs() > 1e-3 {
                return Err(bad(
                    "camera.rotation_xyzw",
                    format!("not a unit quaternion (norm {n:.4})"),
                ));
            }
        }
        if let Some(d) = &self.datum
            && nav::geo::LatLonAlt::new(d.lat_deg, d.lon_deg, d.alt_m).is_err()
        {
            return Err(bad(
                "datum",
                format!(
                    "({}, {}, {}) is not a position",
                    d.lat_deg, d.lon_deg, d.alt_m
                ),
            ));
        }
        Ok(())
    }

    /// The camera's pose on the body from the file, if it gives one.
    pub fn base_from_camera(&self) -> Option<([f64; 3], [f64; 4])> {
        self.camera.map(|c| (c.translation_m, c.rotation_xyzw))
    }
}

/// Whether a ROS topic name is one we can subscribe to: absolute, made of letters, digits,
/// underscores and single slashes, no part starting with a digit.
pub fn check_topic_name(name: &str) -> Result<(), String> {
    let Some(rest) = name.strip_prefix('/') else {
        return Err("a topic name must be absolute (start with /)".into());
    };
    if rest.is_empty() || rest.ends_with('/') {
        return Err("a topic name must not be empty or end with /".into());
    }
    for part in rest.split('/') {
        if part.is_empty() {
            return Err("a topic name must not have //".into());
        }
        if part.starts_with(|c: char| c.is_ascii_digit()) {
            return Err(format!("the part `{part}` starts with a digit"));
        }
        if !part.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
            return Err(format!(
                "the part `{part}` has a character other than A-Z a-z 0-9 _"
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"
        [robot]
        name = "test"
        profile = "terrasentia"
        [topics]
        gnss = "/fix"
        imu = "/imu"
        color = "/color"
        camera_info = "/info"
        depth = "/depth"
        command = "/cmd_vel"
    "#;

    fn check(text: &str) -> Result<RobotConfig, String> {
        RobotConfig::from_str(Path::new("robot.toml"), text).map_err(|e| e.to_string())
    }

    #[test]
    fn a_minimal_file_takes_the_defaults() {
        let Ok(c) = check(MINIMAL) else {
            panic!("minimal file refused");
        };
        assert_eq!(c.command.kind, CommandType::Twist);
        assert_eq!(c.topics.tf_static, "/tf_static");
        assert!(c.datum.is_none());
    }

    #[test]
    #[allow(clippy::float_cmp)]
    fn a_robot_of_its_own_sets_its_limits_over_the_nearer_profile() {
        let text =
            format!("{MINIMAL}\n[limits]\nfootprint_radius_m = 0.45\nmax_yaw_rate_radps = 0.8\n");
        let Ok(c) = check(&text) else {
            panic!("limits refused");
        };
        let p = c.profile();
        let base = ::sim::RobotProfile::TERRASENTIA;
        assert_eq!(p.footprint_radius_m, 0.45);
        assert_eq!(p.max_yaw_rate_radps, 0.8);
        assert_eq!(p.goal_radius_m, base.goal_radius_m);
        assert_eq!(p.nu_scale, base.nu_scale);
        let Ok(plain) = check(MINIMAL) else {
            panic!("minimal file refused");
        };
        assert_eq!(plain.profile(), base);
    }

    #[test]
    fn the_shipped_examples_parse() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../robots");
        for name in ["terrasentia.toml", "go1.toml", "sim.toml"] {
            if let Err(e) = RobotConfig::from_path(&dir.join(name)) {
                panic!("{name}: {e}");
            }
        }
    }

    #[test]
    fn bad_files_name_the_file_the_field_and_the_reason() {
        let cases = [
            (
                MINIMAL.replace("gnss = \"/fix\"", "gnss = \"/fix\"\ngnsss = \"/x\""),
                "gnsss",
            ),
            (
                MINIMAL.replace("\"terrasentia\"", "\"tank\""),
                "robot.profile",
            ),
            (MINIMAL.replace("\"/imu\"", "\"imu\""), "topics.imu"),
            (MINIMAL.replace("\"/depth\"", "\"/color\""), "topics.depth"),
            (MINIMAL.replace("gnss = \"/fix\"\n", ""), "gnss"),
            (
                format!("{MINIMAL}\n[command]\nrate_hz = -1"),
                "command.rate_hz",
            ),
            (format!("{MINIMAL}\n[command]\ntype = \"joy\""), "joy"),
            (
                format!("{MINIMAL}\n[limits]\nfootprint_radius_m = 0"),
                "limits.footprint_radius_m",
            ),
            (
                format!("{MINIMAL}\n[limits]\nwheelbase_m = 0.5"),
                "wheelbase_m",
            ),
            (
                format!(
                    "{MINIMAL}\n[camera]\ntranslation_m = [0, 0, 0]\nrotation_xyzw = [0, 0, 0, 2]"
                ),
                "camera.rotation_xyzw",
            ),
        ];
        for (text, field) in cases {
            let Err(e) = check(&text) else {
                panic!("accepted a file with a bad {field}");
            };
            assert!(e.starts_with("robot.toml"), "{e}");
            assert!(e.contains(field), "{field}: {e}");
        }
    }
}
