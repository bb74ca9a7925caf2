//! The camera model: pinhole intrinsics, the cam2base extrinsic, and the poses that place the
//! camera in the world. Rigid transforms are nav's [`Rigid3`], nalgebra's `Isometry3<f64>`.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use nav::perceive::camera::{Rigid3, forward_camera};

/// Pinhole intrinsics in pixels, OpenCV convention: pixel `(u, v)` has its centre at integer
/// coordinates, so the image centre of a W×H image is `((W−1)/2, (H−1)/2)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraIntrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl CameraIntrinsics {
    /// The 3×3 matrix K, row-major.
    pub fn k(&self) -> [[f64; 3]; 3] {
        [
            [self.fx, 0.0, self.cx],
            [0.0, self.fy, self.cy],
            [0.0, 0.0, 1.0],
        ]
    }
}

/// A camera on the robot: image size, intrinsics and where it sits on the base.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraRig {
    pub width: u32,
    pub height: u32,
    pub intrinsics: CameraIntrinsics,
    /// The optical frame (z forward, x right, y down) into base_link (x forward, y left, z up).
    pub base_from_camera: Rigid3,
}

/// The camera's downward pitch on the reference robot, radians.
pub const CAMERA_PITCH_DOWN_RAD: f64 = 0.1745;

impl CameraRig {
    /// A ZED2-like camera at 320×180 (about 100° horizontal field of view), 0.17 m forward,
    /// 0.06 m left and 0.30 m up on the base, pitched 10° down, like the reference robot.
    pub fn zed2_like() -> Self {
        Self {
            width: 320,
            height: 180,
            intrinsics: CameraIntrinsics {
                fx: 132.0,
                fy: 132.0,
                cx: 159.5,
                cy: 89.5,
            },
            base_from_camera: base_from_optical([0.17, 0.06, 0.30], CAMERA_PITCH_DOWN_RAD),
        }
    }
}

/// `base_from_camera` for an optical frame at `t_m` on the base, pitched down by `pitch_rad`:
/// the forward-looking optical frame (optical z along base x) turned about base y.
pub fn base_from_optical(t_m: [f64; 3], pitch_rad: f64) -> Rigid3 {
    let pitch = Isometry3::rotation(Vector3::y() * pitch_rad);
    Isometry3::translation(t_m[0], t_m[1], t_m[2]) * pitch * forward_camera([0.0; 3])
}

/// `world_from_base` for a base at `(x, y, z)` with the given yaw, pitch and roll:
/// `R = Rz(yaw) · Ry(pitch) · Rx(roll)`.
pub fn world_from_base(x: f64, y: f64, z: f64, yaw: f64, pitch: f64, roll: f64) -> Rigid3 {
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(roll, pitch, yaw),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Rotation3};

    #[test]
    fn the_base_pose_is_yaw_then_pitch_then_roll() {
        let (yaw, pitch, roll) = (0.7, -0.2, 0.1);
        let want = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw)
            * Rotation3::from_axis_angle(&Vector3::y_axis(), pitch)
            * Rotation3::from_axis_angle(&Vector3::x_axis(), roll);
        let got = world_from_base(1.0, 2.0, 3.0, yaw, pitch, roll);
        let err = (got.rotation.to_rotation_matrix().matrix() - want.matrix()).amax();
        assert!(err < 1e-12, "{err}");
        assert!((got * Point3::origin() - Point3::new(1.0, 2.0, 3.0)).norm() < 1e-12);
    }

    #[test]
    fn the_optical_axis_points_forward_and_down() {
        let b = base_from_optical([0.17, 0.06, 0.3], CAMERA_PITCH_DOWN_RAD);
        let axis = b.rotation * Vector3::z();
        assert!((axis.x - CAMERA_PITCH_DOWN_RAD.cos()).abs() < 1e-12);
        assert!(axis.y.abs() < 1e-12);
        assert!((axis.z + CAMERA_PITCH_DOWN_RAD.sin()).abs() < 1e-12);
        // Optical x (image right) is base −y whatever the pitch.
        assert!((b.rotation * Vector3::x() + Vector3::y()).norm() < 1e-12);
    }
}
