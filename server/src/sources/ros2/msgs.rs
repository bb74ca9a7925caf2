//! The ROS 2 message types of the robot link, as serde structs laid out field for field like
//! their `.msg` definitions (Humble and later), so RustDDS's CDR serializer puts the same bytes
//! on the wire as any ROS 2 node. Each type knows its ROS name ([`RosType`]), which is what DDS
//! matches on (`sensor_msgs::msg::dds_::NavSatFix_`).

use ros2_client::{Message, MessageTypeName};
use serde::{Deserialize, Serialize};

/// A message type of the link with its ROS 2 package and name.
pub trait RosType: Message + Clone + Send + 'static {
    /// The package, e.g. `sensor_msgs`.
    const PACKAGE: &'static str;
    /// The type's name, e.g. `NavSatFix`.
    const NAME: &'static str;
    /// The name ros2-client registers the topic with.
    fn type_name() -> MessageTypeName {
        MessageTypeName::new(Self::PACKAGE, Self::NAME)
    }
    /// The name DDS carries on the wire, e.g. `sensor_msgs::msg::dds_::NavSatFix_`.
    fn dds_name() -> String {
        format!("{}::msg::dds_::{}_", Self::PACKAGE, Self::NAME)
    }
}

macro_rules! ros_type {
    ($t:ty, $pkg:literal, $name:literal) => {
        impl Message for $t {}
        impl RosType for $t {
            const PACKAGE: &'static str = $pkg;
            const NAME: &'static str = $name;
        }
    };
}

/// `builtin_interfaces/Time`: seconds and nanoseconds since the Unix epoch.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    /// Whole seconds.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}

impl Time {
    /// From nanoseconds since the epoch (negative times clamp to zero).
    pub fn from_ns(t_ns: u64) -> Self {
        Self {
            sec: i32::try_from(t_ns / 1_000_000_000).unwrap_or(i32::MAX),
            nanosec: (t_ns % 1_000_000_000) as u32,
        }
    }

    /// Nanoseconds since the epoch, `None` for a negative time or a nanosecond field past one
    /// second.
    pub fn to_ns(self) -> Option<u64> {
        if self.sec < 0 || self.nanosec >= 1_000_000_000 {
            return None;
        }
        Some(self.sec as u64 * 1_000_000_000 + u64::from(self.nanosec))
    }
}

/// `std_msgs/Header`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// The time of the data.
    pub stamp: Time,
    /// The frame the data is in.
    pub frame_id: String,
}

/// `geometry_msgs/Vector3`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/Quaternion`, stored x, y, z, w as on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Self {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

/// A fixed array of 36 numbers (the 6 × 6 covariances of `nav_msgs/Odometry`): serde derives
/// arrays up to 32 only, and CDR writes a fixed array as its elements with no length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cov36(pub [f64; 36]);

impl Default for Cov36 {
    fn default() -> Self {
        Self([0.0; 36])
    }
}

impl Serialize for Cov36 {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeTuple;
        let mut t = s.serialize_tuple(36)?;
        for v in &self.0 {
            t.serialize_element(v)?;
        }
        t.end()
    }
}

impl<'de> Deserialize<'de> for Cov36 {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = Cov36;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("36 numbers")
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut a: A) -> Result<Cov36, A::Error> {
                let mut out = [0.0; 36];
                for (i, slot) in out.iter_mut().enumerate() {
                    *slot = a
                        .next_element()?
                        .ok_or_else(|| serde::de::Error::invalid_length(i, &self))?;
                }
                Ok(Cov36(out))
            }
        }
        d.deserialize_tuple(36, V)
    }
}

/// `sensor_msgs/NavSatStatus`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct NavSatStatus {
    /// −1 no fix, 0 fix, 1 SBAS, 2 GBAS (RTK).
    pub status: i8,
    /// Which constellations (a bit mask).
    pub service: u16,
}

/// `NavSatStatus::STATUS_NO_FIX`.
pub const STATUS_NO_FIX: i8 = -1;
/// `NavSatStatus::STATUS_GBAS_FIX` (RTK and other ground-based augmentation).
pub const STATUS_GBAS_FIX: i8 = 2;
/// `NavSatFix::COVARIANCE_TYPE_UNKNOWN`.
pub const COVARIANCE_TYPE_UNKNOWN: u8 = 0;
/// `NavSatFix::COVARIANCE_TYPE_KNOWN`.
pub const COVARIANCE_TYPE_KNOWN: u8 = 3;

/// `sensor_msgs/NavSatFix`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct NavSatFix {
    /// Stamp and the antenna's frame.
    pub header: Header,
    /// Whether there is a fix.
    pub status: NavSatStatus,
    /// Degrees north.
    pub latitude: f64,
    /// Degrees east.
    pub longitude: f64,
    /// Metres above the WGS84 ellipsoid.
    pub altitude: f64,
    /// ENU covariance, m², row-major.
    pub position_covariance: [f64; 9],
    /// 0 unknown, 1 approximated, 2 diagonal known, 3 known.
    pub position_covariance_type: u8,
}
ros_type!(NavSatFix, "sensor_msgs", "NavSatFix");

/// `sensor_msgs/Imu`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Imu {
    /// Stamp and the IMU's frame.
    pub header: Header,
    /// Attitude in ENU (REP-145); x, y, z, w.
    pub orientation: Quaternion,
    /// Its covariance; element 0 is −1 when there is no orientation.
    pub orientation_covariance: [f64; 9],
    /// rad/s.
    pub angular_velocity: Vector3,
    /// Its covariance.
    pub angular_velocity_covariance: [f64; 9],
    /// m/s².
    pub linear_acceleration: Vector3,
    /// Its covariance.
    pub linear_acceleration_covariance: [f64; 9],
}
ros_type!(Imu, "sensor_msgs", "Imu");

/// `sensor_msgs/Image`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Image {
    /// Stamp and the camera's optical frame.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// `rgb8`, `bgr8`, `16UC1`, `32FC1`, ….
    pub encoding: String,
    /// 1 when multi-byte pixels are big-endian.
    pub is_bigendian: u8,
    /// Bytes per row.
    pub step: u32,
    /// The pixels.
    pub data: serde_bytes::ByteBuf,
}
ros_type!(Image, "sensor_msgs", "Image");

/// `sensor_msgs/CompressedImage`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CompressedImage {
    /// Stamp and the camera's optical frame.
    pub header: Header,
    /// `jpeg`, `png`, or `rgb8; jpeg compressed bgr8` as image_transport writes it.
    pub format: String,
    /// The compressed bytes.
    pub data: serde_bytes::ByteBuf,
}
ros_type!(CompressedImage, "sensor_msgs", "CompressedImage");

/// `sensor_msgs/RegionOfInterest`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RegionOfInterest {
    /// Left column.
    pub x_offset: u32,
    /// Top row.
    pub y_offset: u32,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Whether to rectify.
    pub do_rectify: bool,
}

/// `sensor_msgs/CameraInfo`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    /// Stamp and the camera's optical frame.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// `plumb_bob`, ….
    pub distortion_model: String,
    /// Distortion coefficients.
    pub d: Vec<f64>,
    /// Intrinsics, row-major 3 × 3: fx 0 cx / 0 fy cy / 0 0 1.
    pub k: [f64; 9],
    /// Rectification.
    pub r: [f64; 9],
    /// Projection, 3 × 4.
    pub p: [f64; 12],
    /// Horizontal binning.
    pub binning_x: u32,
    /// Vertical binning.
    pub binning_y: u32,
    /// The region of interest.
    pub roi: RegionOfInterest,
}
ros_type!(CameraInfo, "sensor_msgs", "CameraInfo");

/// `geometry_msgs/Point`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/Pose`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position.
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}

/// `geometry_msgs/PoseWithCovariance`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    /// The pose.
    pub pose: Pose,
    /// Its 6 × 6 covariance.
    pub covariance: Cov36,
}

/// `geometry_msgs/Twist`: the command.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    /// m/s in the body frame (x forward).
    pub linear: Vector3,
    /// rad/s about the body axes (z up).
    pub angular: Vector3,
}
ros_type!(Twist, "geometry_msgs", "Twist");

/// `geometry_msgs/TwistStamped`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TwistStamped {
    /// Stamp and the base frame.
    pub header: Header,
    /// The command.
    pub twist: Twist,
}
ros_type!(TwistStamped, "geometry_msgs", "TwistStamped");

/// `geometry_msgs/TwistWithCovariance`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct TwistWithCovariance {
    /// The twist.
    pub twist: Twist,
    /// Its 6 × 6 covariance.
    pub covariance: Cov36,
}

/// `nav_msgs/Odometry`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Odometry {
    /// Stamp and the odometry frame.
    pub header: Header,
    /// The body frame.
    pub child_frame_id: String,
    /// The body's pose in the odometry frame.
    pub pose: PoseWithCovariance,
    /// The body's velocity in the body frame.
    pub twist: TwistWithCovariance,
}
ros_type!(Odometry, "nav_msgs", "Odometry");

/// `geometry_msgs/Transform`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    /// Metres.
    pub translation: Vector3,
    /// x, y, z, w.
    pub rotation: Quaternion,
}

/// `geometry_msgs/TransformStamped`: `child_frame_id`'s pose in `header.frame_id`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TransformStamped {
    /// Stamp and the parent frame.
    pub header: Header,
    /// The child frame.
    pub child_frame_id: String,
    /// parent_from_child.
    pub transform: Transform,
}

/// `tf2_msgs/TFMessage`: what `/tf_static` carries.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TfMessage {
    /// The transforms.
    pub transforms: Vec<TransformStamped>,
}
ros_type!(TfMessage, "tf2_msgs", "TFMessage");

/// Roll, pitch and yaw (rad; ZYX, yaw in ENU from east, counter-clockwise) of a quaternion, or
/// `None` when it is not finite or far from unit length (more than 10 %: a driver that sends a
/// zero quaternion has no orientation).
pub fn roll_pitch_yaw(q: Quaternion) -> Option<(f64, f64, f64)> {
    let n2 = q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w;
    if !n2.is_finite() || !(0.81..=1.21).contains(&n2) {
        return None;
    }
    let n = n2.sqrt();
    let (x, y, z, w) = (q.x / n, q.y / n, q.z / n, q.w / n);
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    Some((roll, pitch, yaw))
}

/// The quaternion (x, y, z, w) of roll, pitch and yaw (rad, ZYX).
pub fn quaternion_from_rpy(roll_rad: f64, pitch_rad: f64, yaw_rad: f64) -> Quaternion {
    let (sr, cr) = (roll_rad * 0.5).sin_cos();
    let (sp, cp) = (pitch_rad * 0.5).sin_cos();
    let (sy, cy) = (yaw_rad * 0.5).sin_cos();
    Quaternion {
        x: sr * cp * cy - cr * sp * sy,
        y: cr * sp * cy + sr * cp * sy,
        z: cr * cp * sy - sr * sp * cy,
        w: cr * cp * cy + sr * sp * sy,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_wire_names_are_the_ros_ones() {
        assert_eq!(NavSatFix::dds_name(), "sensor_msgs::msg::dds_::NavSatFix_");
        assert_eq!(TfMessage::dds_name(), "tf2_msgs::msg::dds_::TFMessage_");
        assert_eq!(Twist::dds_name(), "geometry_msgs::msg::dds_::Twist_");
    }

    #[test]
    fn roll_pitch_yaw_round_trips_and_refuses_a_zero_quaternion() {
        for &(r, p, y) in &[(0.0, 0.0, 0.0), (0.1, -0.2, 2.5), (-0.3, 0.4, -3.0)] {
            let q = quaternion_from_rpy(r, p, y);
            let Some((r2, p2, y2)) = roll_pitch_yaw(q) else {
                panic!("unit quaternion refused");
            };
            assert!((r - r2).abs() < 1e-9 && (p - p2).abs() < 1e-9 && (y - y2).abs() < 1e-9);
        }
        let zero = Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 0.0,
        };
        assert!(roll_pitch_yaw(zero).is_none());
        let nan = Quaternion {
            w: f64::NAN,
            ..Quaternion::default()
        };
        assert!(roll_pitch_yaw(nan).is_none());
    }

    #[test]
    fn time_converts_both_ways() {
        let t = Time::from_ns(1_700_000_000_123_456_789);
        assert_eq!(t.sec, 1_700_000_000);
        assert_eq!(t.to_ns(), Some(1_700_000_000_123_456_789));
        assert_eq!(
            Time {
                sec: -1,
                nanosec: 0
            }
            .to_ns(),
            None
        );
    }
}
