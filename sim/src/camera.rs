//! The camera model: pinhole intrinsics, the cam2base extrinsic, and the rigid-transform
//! helpers that place the camera in the world.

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
    pub base_from_camera: [[f64; 4]; 4],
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

/// `base_from_camera` for an optical frame at `t_m` on the base, pitched down by `pitch_rad`.
pub fn base_from_optical(t_m: [f64; 3], pitch_rad: f64) -> [[f64; 4]; 4] {
    // Optical axes in base coordinates: x_opt = −y_base, y_opt = −z_base, z_opt = x_base.
    let r0 = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]];
    let ry = rot_y(pitch_rad);
    let r = mat3_mul(&ry, &r0);
    from_rt(&r, t_m)
}

/// `R = Rz(yaw) · Ry(pitch) · Rx(roll)`.
pub fn rot_zyx(yaw: f64, pitch: f64, roll: f64) -> [[f64; 3]; 3] {
    mat3_mul(&rot_z(yaw), &mat3_mul(&rot_y(pitch), &rot_x(roll)))
}

pub fn rot_x(a: f64) -> [[f64; 3]; 3] {
    let (s, c) = a.sin_cos();
    [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
}

pub fn rot_y(a: f64) -> [[f64; 3]; 3] {
    let (s, c) = a.sin_cos();
    [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
}

pub fn rot_z(a: f64) -> [[f64; 3]; 3] {
    let (s, c) = a.sin_cos();
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

pub fn mat3_mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

/// A 4×4 rigid transform from a rotation and a translation.
pub fn from_rt(r: &[[f64; 3]; 3], t: [f64; 3]) -> [[f64; 4]; 4] {
    let mut m = [[0.0; 4]; 4];
    for i in 0..3 {
        m[i][..3].copy_from_slice(&r[i]);
        m[i][3] = t[i];
    }
    m[3][3] = 1.0;
    m
}

pub fn mat4_mul(a: &[[f64; 4]; 4], b: &[[f64; 4]; 4]) -> [[f64; 4]; 4] {
    let mut m = [[0.0; 4]; 4];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

/// The inverse of a rigid transform.
pub fn rigid_inverse(m: &[[f64; 4]; 4]) -> [[f64; 4]; 4] {
    let mut r = [[0.0; 3]; 3];
    for (i, row) in r.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = m[j][i];
        }
    }
    let t = [m[0][3], m[1][3], m[2][3]];
    let mut ti = [0.0; 3];
    for (i, v) in ti.iter_mut().enumerate() {
        *v = -(0..3).map(|k| r[i][k] * t[k]).sum::<f64>();
    }
    from_rt(&r, ti)
}

/// Applies a rigid transform to a point.
pub fn transform(m: &[[f64; 4]; 4], p: [f64; 3]) -> [f64; 3] {
    let mut q = [0.0; 3];
    for (i, v) in q.iter_mut().enumerate() {
        *v = m[i][0] * p[0] + m[i][1] * p[1] + m[i][2] * p[2] + m[i][3];
    }
    q
}

/// `world_from_base` for a base at `(x, y, z)` with the given yaw, pitch and roll.
pub fn world_from_base(x: f64, y: f64, z: f64, yaw: f64, pitch: f64, roll: f64) -> [[f64; 4]; 4] {
    from_rt(&rot_zyx(yaw, pitch, roll), [x, y, z])
}
