//! Camera geometry shared by every perception mode: intrinsics, rigid transforms, the ego frame
//! of a frame, and the one back-projection of a depth image into that frame.
//!
//! Camera convention: optical frame (z forward, x right, y down), pixel `(u, v)` has its centre
//! at integer coordinates (OpenCV), and depth is z-depth in metres with 0 meaning invalid.

use nalgebra::{
    Isometry3, Matrix3, Point3, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3,
};

use super::PerceiveError;

/// Pinhole intrinsics in pixels.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// Refuses non-finite or non-positive focal lengths.
    pub fn validate(&self) -> Result<(), PerceiveError> {
        let ok = [self.fx, self.fy, self.cx, self.cy]
            .iter()
            .all(|v| v.is_finite())
            && self.fx > 0.0
            && self.fy > 0.0;
        if ok {
            Ok(())
        } else {
            Err(PerceiveError::BadIntrinsics {
                fx: self.fx,
                fy: self.fy,
                cx: self.cx,
                cy: self.cy,
            })
        }
    }

    /// The intrinsics of the same camera with its image resized by `(sx, sy)`.
    pub fn scaled(&self, sx: f64, sy: f64) -> Self {
        Self {
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: (self.cx + 0.5) * sx - 0.5,
            cy: (self.cy + 0.5) * sy - 0.5,
        }
    }
}

/// A rigid transform `a_from_b` in 3-D: `p_a = a_from_b * p_b`, and `a_from_b * b_from_c` is
/// `a_from_c`. It is nalgebra's isometry (a unit quaternion and a translation), the one type for
/// rigid transforms in every crate of the workspace.
pub type Rigid3 = Isometry3<f64>;

/// A rotation about z by `yaw_rad` followed by a translation in the plane.
pub fn planar(x_m: f64, y_m: f64, yaw_rad: f64) -> Rigid3 {
    Isometry3::from_parts(
        Translation3::new(x_m, y_m, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad),
    )
}

/// The gravity-aligned frame from the body frame for a body at `roll_rad` and `pitch_rad`
/// (ZYX Euler angles with the yaw removed): `R = Ry(pitch) · Rx(roll)`.
pub fn level_from_body(roll_rad: f64, pitch_rad: f64) -> Rigid3 {
    Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_euler_angles(roll_rad, pitch_rad, 0.0),
    )
}

/// A rigid transform from a translation and a quaternion in the order `[x, y, z, w]`, the
/// order of ROS and Foxglove in which the workspace stores and sends quaternions. The
/// quaternion is normalised; it must not be zero.
pub fn rigid_from_xyzw(translation_m: [f64; 3], q_xyzw: [f64; 4]) -> Rigid3 {
    let [x, y, z, w] = q_xyzw;
    Isometry3::from_parts(
        Translation3::from(translation_m),
        UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
    )
}

/// The translation and the unit quaternion `[x, y, z, w]` of a rigid transform (the inverse of
/// [`rigid_from_xyzw`]).
pub fn rigid_to_xyzw(t: &Rigid3) -> ([f64; 3], [f64; 4]) {
    let q = t.rotation;
    (t.translation.vector.into(), [q.i, q.j, q.k, q.w])
}

/// From a row-major homogeneous 4×4 matrix; refuses a bottom row other than `[0 0 0 1]`,
/// a non-finite entry, or a rotation that is not orthonormal within 1e-3.
pub fn rigid_from_rows(m: &[[f64; 4]; 4]) -> Result<Rigid3, PerceiveError> {
    let bottom_ok = m[3]
        .iter()
        .zip([0.0, 0.0, 0.0, 1.0])
        .all(|(a, b)| (a - b).abs() < 1e-9);
    if !bottom_ok || !m.iter().flatten().all(|v| v.is_finite()) {
        return Err(PerceiveError::BadTransform {
            reason: format!("not a finite homogeneous matrix: {m:?}"),
        });
    }
    let r = Matrix3::from_fn(|i, j| m[i][j]);
    let err = (r.transpose() * r - Matrix3::identity()).amax();
    if err > 1e-3 {
        return Err(PerceiveError::BadTransform {
            reason: format!("rotation is not orthonormal (‖RᵀR − I‖ = {err:.2e})"),
        });
    }
    Ok(Isometry3::from_parts(
        Translation3::new(m[0][3], m[1][3], m[2][3]),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
    ))
}

/// The row-major homogeneous 4×4 matrix of a rigid transform.
pub fn rigid_to_rows(t: &Rigid3) -> [[f64; 4]; 4] {
    let m = t.to_homogeneous();
    std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]))
}

/// A z-depth image in metres, row-major; 0 (or any non-finite or negative value) is invalid.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    pub width: usize,
    pub height: usize,
    pub depth_m: Vec<f32>,
}

impl DepthImage {
    /// A checked depth image.
    pub fn new(width: usize, height: usize, depth_m: Vec<f32>) -> Result<Self, PerceiveError> {
        if width == 0 || height == 0 || depth_m.len() != width * height {
            return Err(PerceiveError::ImageSize {
                what: "depth",
                got: depth_m.len(),
                width,
                height,
                channels: 1,
            });
        }
        Ok(Self {
            width,
            height,
            depth_m,
        })
    }
}

/// Back-projects every `stride`-th valid pixel of a depth image into the frame `ego_from_camera`
/// leads to, and hands each point (metres) to `visit`. This is the one back-projection: the
/// geometric baseline and the network's occupancy voxels both use it.
pub fn back_project(
    depth: &DepthImage,
    intrinsics: &Intrinsics,
    ego_from_camera: &Rigid3,
    stride: usize,
    mut visit: impl FnMut(Point3<f64>),
) {
    let stride = stride.max(1);
    let (inv_fx, inv_fy) = (1.0 / intrinsics.fx, 1.0 / intrinsics.fy);
    // The rotation as a matrix once, so each pixel costs nine products rather than a
    // quaternion rotation.
    let r = ego_from_camera.rotation.to_rotation_matrix().into_inner();
    let t = ego_from_camera.translation.vector;
    for v in (0..depth.height).step_by(stride) {
        let ray_y = (v as f64 - intrinsics.cy) * inv_fy;
        let row = &depth.depth_m[v * depth.width..(v + 1) * depth.width];
        for u in (0..depth.width).step_by(stride) {
            let z = f64::from(row[u]);
            if !(z.is_finite() && z > 0.0) {
                continue;
            }
            let ray_x = (u as f64 - intrinsics.cx) * inv_fx;
            visit(Point3::from(r * Vector3::new(ray_x * z, ray_y * z, z) + t));
        }
    }
}

/// Projects a point in the camera's optical frame to pixel coordinates (centre-at-integer) and
/// its z-depth, or `None` behind the camera.
#[inline]
pub fn project(intrinsics: &Intrinsics, p_camera: &Point3<f64>) -> Option<(f64, f64, f64)> {
    let z = p_camera.z;
    (z > 1e-6).then(|| {
        (
            intrinsics.fx * p_camera.x / z + intrinsics.cx,
            intrinsics.fy * p_camera.y / z + intrinsics.cy,
            z,
        )
    })
}

/// The usual optical-from-body rotation for a camera looking along body +x: optical z is body x,
/// optical x is body −y, optical y is body −z. Returned as `body_from_camera` at `translation_m`.
pub fn forward_camera(translation_m: [f64; 3]) -> Rigid3 {
    // The columns are the optical axes in body coordinates.
    let r = Matrix3::from_columns(&[-Vector3::y(), -Vector3::z(), Vector3::x()]);
    Isometry3::from_parts(
        Translation3::from(translation_m),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(a: Point3<f64>, b: [f64; 3]) {
        for i in 0..3 {
            assert!((a[i] - b[i]).abs() < 1e-9, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn compose_inverse_and_projection_round_trip() {
        let t =
            planar(1.0, -2.0, 0.7) * level_from_body(0.1, -0.2) * forward_camera([0.17, 0.06, 0.3]);
        let back = t.inverse() * t;
        check(back * Point3::new(1.0, 2.0, 3.0), [1.0, 2.0, 3.0]);
        let m = rigid_from_rows(&rigid_to_rows(&t)).unwrap();
        let p = Point3::new(0.5, 0.0, 0.0);
        check(m * p, (t * p).into());
        let (tr, q) = rigid_to_xyzw(&t);
        check(rigid_from_xyzw(tr, q) * p, (t * p).into());

        let k = Intrinsics {
            fx: 200.0,
            fy: 200.0,
            cx: 160.0,
            cy: 90.0,
        };
        let (u, v, z) = project(&k, &Point3::new(0.5, -0.25, 2.0)).unwrap();
        let mut depth = vec![0.0_f32; 320 * 180];
        depth[v.round() as usize * 320 + u.round() as usize] = z as f32;
        let img = DepthImage::new(320, 180, depth).unwrap();
        let mut got = vec![];
        back_project(&img, &k, &Rigid3::identity(), 1, |p| got.push(p));
        assert_eq!(got.len(), 1);
        check(got[0], [0.5, -0.25, 2.0]);
        assert!(project(&k, &Point3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn forward_camera_looks_along_body_x() {
        let c = forward_camera([0.0; 3]);
        check(c * Point3::new(0.0, 0.0, 1.0), [1.0, 0.0, 0.0]);
        check(c * Point3::new(1.0, 0.0, 0.0), [0.0, -1.0, 0.0]);
        check(c * Point3::new(0.0, 1.0, 0.0), [0.0, 0.0, -1.0]);
        // Nose down by pitch > 0 (REP-103: pitch about +y tips x toward −z).
        let l = level_from_body(0.0, 0.3);
        assert!((l * Point3::new(1.0, 0.0, 0.0)).z < 0.0);
        // The level frame is Ry(pitch) · Rx(roll), as the ONNX contract's level(roll, pitch).
        let (roll, pitch) = (0.1_f64, -0.2_f64);
        let (sr, cr) = roll.sin_cos();
        let (sp, cp) = pitch.sin_cos();
        let want = Matrix3::new(cp, sp * sr, sp * cr, 0.0, cr, -sr, -sp, cp * sr, cp * cr);
        let got = level_from_body(roll, pitch).rotation.to_rotation_matrix();
        assert!((got.matrix() - want).amax() < 1e-12, "{got}");
    }

    #[test]
    fn the_wire_quaternion_is_x_y_z_w() {
        // A quarter turn about z: sin(π/4) in z, cos(π/4) in w.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let t = rigid_from_xyzw([1.0, 2.0, 3.0], [0.0, 0.0, h, h]);
        check(t * Point3::new(1.0, 0.0, 0.0), [1.0, 3.0, 3.0]);
        let (tr, q) = rigid_to_xyzw(&planar(0.0, 0.0, std::f64::consts::FRAC_PI_2));
        assert!(tr.iter().all(|v| v.abs() < 1e-12), "{tr:?}");
        for (a, b) in q.iter().zip([0.0, 0.0, h, h]) {
            assert!((a - b).abs() < 1e-12, "{q:?}");
        }
    }

    #[test]
    fn bad_matrices_are_refused() {
        let mut m = rigid_to_rows(&Rigid3::identity());
        m[0][0] = 2.0;
        assert!(rigid_from_rows(&m).is_err());
        let mut m = rigid_to_rows(&Rigid3::identity());
        m[1][3] = f64::NAN;
        assert!(rigid_from_rows(&m).is_err());
    }
}
