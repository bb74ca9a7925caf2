//! Camera geometry shared by every perception mode: intrinsics, rigid transforms, the ego frame
//! of a frame, and the one back-projection of a depth image into that frame.
//!
//! Camera convention: optical frame (z forward, x right, y down), pixel `(u, v)` has its centre
//! at integer coordinates (OpenCV), and depth is z-depth in metres with 0 meaning invalid.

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

/// A rigid transform `a_from_b` in 3-D: `p_a = rotation · p_b + translation_m`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Rigid3 {
    /// Row-major rotation matrix.
    pub rotation: [[f64; 3]; 3],
    pub translation_m: [f64; 3],
}

impl Rigid3 {
    pub const IDENTITY: Self = Self {
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        translation_m: [0.0; 3],
    };

    /// From a row-major homogeneous 4×4 matrix; refuses a bottom row other than `[0 0 0 1]`,
    /// a non-finite entry, or a rotation that is not orthonormal within 1e-3.
    pub fn from_matrix4(m: &[[f64; 4]; 4]) -> Result<Self, PerceiveError> {
        let t = Self {
            rotation: [
                [m[0][0], m[0][1], m[0][2]],
                [m[1][0], m[1][1], m[1][2]],
                [m[2][0], m[2][1], m[2][2]],
            ],
            translation_m: [m[0][3], m[1][3], m[2][3]],
        };
        let bottom_ok = m[3]
            .iter()
            .zip([0.0, 0.0, 0.0, 1.0])
            .all(|(a, b)| (a - b).abs() < 1e-9);
        if !bottom_ok || !m.iter().flatten().all(|v| v.is_finite()) {
            return Err(PerceiveError::BadTransform {
                reason: format!("not a finite homogeneous matrix: {m:?}"),
            });
        }
        let err = t.orthonormality_error();
        if err > 1e-3 {
            return Err(PerceiveError::BadTransform {
                reason: format!("rotation is not orthonormal (‖RᵀR − I‖ = {err:.2e})"),
            });
        }
        Ok(t)
    }

    /// The row-major homogeneous 4×4 matrix.
    pub fn to_matrix4(&self) -> [[f64; 4]; 4] {
        let r = &self.rotation;
        let t = &self.translation_m;
        [
            [r[0][0], r[0][1], r[0][2], t[0]],
            [r[1][0], r[1][1], r[1][2], t[1]],
            [r[2][0], r[2][1], r[2][2], t[2]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }

    fn orthonormality_error(&self) -> f64 {
        let r = &self.rotation;
        let mut worst = 0.0_f64;
        for i in 0..3 {
            for j in 0..3 {
                let dot: f64 = (0..3).map(|k| r[k][i] * r[k][j]).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                worst = worst.max((dot - want).abs());
            }
        }
        worst
    }

    /// A rotation about z by `yaw_rad` followed by a translation.
    pub fn planar(x_m: f64, y_m: f64, yaw_rad: f64) -> Self {
        let (s, c) = yaw_rad.sin_cos();
        Self {
            rotation: [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]],
            translation_m: [x_m, y_m, 0.0],
        }
    }

    /// The gravity-aligned frame from the body frame for a body at `roll_rad` and `pitch_rad`
    /// (ZYX Euler angles with the yaw removed): `R = Ry(pitch) · Rx(roll)`.
    pub fn level_from_body(roll_rad: f64, pitch_rad: f64) -> Self {
        let (sr, cr) = roll_rad.sin_cos();
        let (sp, cp) = pitch_rad.sin_cos();
        Self {
            rotation: [
                [cp, sp * sr, sp * cr],
                [0.0, cr, -sr],
                [-sp, cp * sr, cp * cr],
            ],
            translation_m: [0.0; 3],
        }
    }

    /// Composition `self ∘ other`: with `self = a_from_b` and `other = b_from_c`, gives `a_from_c`.
    pub fn compose(&self, other: &Self) -> Self {
        let a = &self.rotation;
        let b = &other.rotation;
        let mut rotation = [[0.0; 3]; 3];
        for (i, row) in rotation.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = (0..3).map(|k| a[i][k] * b[k][j]).sum();
            }
        }
        Self {
            rotation,
            translation_m: self.transform_point(other.translation_m),
        }
    }

    /// The inverse transform (`b_from_a` for `a_from_b`).
    pub fn inverse(&self) -> Self {
        let r = &self.rotation;
        let rt = [
            [r[0][0], r[1][0], r[2][0]],
            [r[0][1], r[1][1], r[2][1]],
            [r[0][2], r[1][2], r[2][2]],
        ];
        let t = &self.translation_m;
        let translation_m =
            [0, 1, 2].map(|i| -(rt[i][0] * t[0] + rt[i][1] * t[1] + rt[i][2] * t[2]));
        Self {
            rotation: rt,
            translation_m,
        }
    }

    /// Maps a point from frame b into frame a.
    #[inline]
    pub fn transform_point(&self, p: [f64; 3]) -> [f64; 3] {
        let r = &self.rotation;
        let t = &self.translation_m;
        [
            r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2] + t[0],
            r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2] + t[1],
            r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2] + t[2],
        ]
    }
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
    mut visit: impl FnMut([f64; 3]),
) {
    let stride = stride.max(1);
    let (inv_fx, inv_fy) = (1.0 / intrinsics.fx, 1.0 / intrinsics.fy);
    for v in (0..depth.height).step_by(stride) {
        let ray_y = (v as f64 - intrinsics.cy) * inv_fy;
        let row = &depth.depth_m[v * depth.width..(v + 1) * depth.width];
        for u in (0..depth.width).step_by(stride) {
            let z = f64::from(row[u]);
            if !(z.is_finite() && z > 0.0) {
                continue;
            }
            let ray_x = (u as f64 - intrinsics.cx) * inv_fx;
            visit(ego_from_camera.transform_point([ray_x * z, ray_y * z, z]));
        }
    }
}

/// Projects a point in the camera's optical frame to pixel coordinates (centre-at-integer) and
/// its z-depth, or `None` behind the camera.
#[inline]
pub fn project(intrinsics: &Intrinsics, p_camera: [f64; 3]) -> Option<(f64, f64, f64)> {
    let z = p_camera[2];
    (z > 1e-6).then(|| {
        (
            intrinsics.fx * p_camera[0] / z + intrinsics.cx,
            intrinsics.fy * p_camera[1] / z + intrinsics.cy,
            z,
        )
    })
}

/// The usual optical-from-body rotation for a camera looking along body +x: optical z is body x,
/// optical x is body −y, optical y is body −z. Returned as `body_from_camera` at `translation_m`.
pub fn forward_camera(translation_m: [f64; 3]) -> Rigid3 {
    Rigid3 {
        rotation: [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]],
        translation_m,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(a: [f64; 3], b: [f64; 3]) {
        for i in 0..3 {
            assert!((a[i] - b[i]).abs() < 1e-9, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn compose_inverse_and_projection_round_trip() {
        let t = Rigid3::planar(1.0, -2.0, 0.7)
            .compose(&Rigid3::level_from_body(0.1, -0.2))
            .compose(&forward_camera([0.17, 0.06, 0.3]));
        let back = t.inverse().compose(&t);
        check(back.transform_point([1.0, 2.0, 3.0]), [1.0, 2.0, 3.0]);
        let m = Rigid3::from_matrix4(&t.to_matrix4()).unwrap();
        check(
            m.transform_point([0.5, 0.0, 0.0]),
            t.transform_point([0.5, 0.0, 0.0]),
        );

        let k = Intrinsics {
            fx: 200.0,
            fy: 200.0,
            cx: 160.0,
            cy: 90.0,
        };
        let (u, v, z) = project(&k, [0.5, -0.25, 2.0]).unwrap();
        let mut depth = vec![0.0_f32; 320 * 180];
        depth[v.round() as usize * 320 + u.round() as usize] = z as f32;
        let img = DepthImage::new(320, 180, depth).unwrap();
        let mut got = vec![];
        back_project(&img, &k, &Rigid3::IDENTITY, 1, |p| got.push(p));
        assert_eq!(got.len(), 1);
        check(got[0], [0.5, -0.25, 2.0]);
        assert!(project(&k, [0.0, 0.0, -1.0]).is_none());
    }

    #[test]
    fn forward_camera_looks_along_body_x() {
        let c = forward_camera([0.0; 3]);
        check(c.transform_point([0.0, 0.0, 1.0]), [1.0, 0.0, 0.0]);
        check(c.transform_point([1.0, 0.0, 0.0]), [0.0, -1.0, 0.0]);
        check(c.transform_point([0.0, 1.0, 0.0]), [0.0, 0.0, -1.0]);
        // Nose down by pitch > 0 (REP-103: pitch about +y tips x toward −z).
        let l = Rigid3::level_from_body(0.0, 0.3);
        assert!(l.transform_point([1.0, 0.0, 0.0])[2] < 0.0);
    }

    #[test]
    fn bad_matrices_are_refused() {
        let mut m = Rigid3::IDENTITY.to_matrix4();
        m[0][0] = 2.0;
        assert!(Rigid3::from_matrix4(&m).is_err());
        let mut m = Rigid3::IDENTITY.to_matrix4();
        m[1][3] = f64::NAN;
        assert!(Rigid3::from_matrix4(&m).is_err());
    }
}
