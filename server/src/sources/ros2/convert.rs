//! The conversions from ROS messages to the pipeline's terms, shared by the live link
//! ([`super::Ros2Source`]) and the bag importer: fixes, attitude, intrinsics, colour and depth
//! images, and the static transforms. Each says why a message is not usable.

use std::collections::BTreeMap;

use nav::geo::LatLonAlt;
use nav::perceive::Rigid3;
use nav::perceive::camera::rigid_from_xyzw;

use super::msgs::{self, CameraInfo, CompressedImage, Image, Imu, NavSatFix, TfMessage};

/// Adds a `/tf` or `/tf_static` message's transforms to `tf` (child frame → (parent frame,
/// parent_from_child)), frame names without a leading slash; a transform with a non-finite
/// value or no child frame is passed over.
pub fn add_transforms(tf: &mut BTreeMap<String, (String, Rigid3)>, m: &TfMessage) {
    for t in &m.transforms {
        let tr = t.transform.translation;
        let q = t.transform.rotation;
        let ok = [tr.x, tr.y, tr.z, q.x, q.y, q.z, q.w]
            .iter()
            .all(|v| v.is_finite());
        if ok && !t.child_frame_id.is_empty() {
            let rigid = rigid_from_xyzw([tr.x, tr.y, tr.z], [q.x, q.y, q.z, q.w]);
            tf.insert(
                t.child_frame_id.trim_start_matches('/').to_owned(),
                (t.header.frame_id.trim_start_matches('/').to_owned(), rigid),
            );
        }
    }
}

/// The transform `base_from_camera` by walking `/tf_static` from the camera up to the base.
pub fn chain(tf: &BTreeMap<String, (String, Rigid3)>, base: &str, camera: &str) -> Option<Rigid3> {
    let mut frame = camera.to_owned();
    let mut acc = Rigid3::identity();
    for _ in 0..32 {
        if frame == base {
            return Some(acc);
        }
        let (parent, parent_from_child) = tf.get(&frame)?;
        acc = parent_from_child * acc;
        frame.clone_from(parent);
    }
    None
}

/// The fix and its ENU covariance, or why the message is not a usable fix.
pub fn gnss_from(m: &NavSatFix, unknown_sigma_m: f64) -> Result<(LatLonAlt, [f64; 9]), String> {
    if m.status.status <= msgs::STATUS_NO_FIX {
        return Err(format!("no fix (status {})", m.status.status));
    }
    if !(m.latitude.is_finite() && m.longitude.is_finite() && m.altitude.is_finite()) {
        return Err(format!(
            "non-finite fix ({}, {}, {})",
            m.latitude, m.longitude, m.altitude
        ));
    }
    let fix = LatLonAlt::new(m.latitude, m.longitude, m.altitude)
        .map_err(|e| format!("not a position: {e}"))?;
    let c = m.position_covariance;
    let known = m.position_covariance_type != msgs::COVARIANCE_TYPE_UNKNOWN
        && c.iter().all(|v| v.is_finite())
        && c[0] > 0.0
        && c[4] > 0.0
        && c[8] > 0.0;
    let cov = if known {
        c
    } else {
        let s2 = unknown_sigma_m * unknown_sigma_m;
        [s2, 0.0, 0.0, 0.0, s2, 0.0, 0.0, 0.0, 4.0 * s2]
    };
    Ok((fix, cov))
}

/// Roll, pitch and yaw from the IMU's orientation, or why there is none.
pub fn attitude_from(m: &Imu) -> Result<(f64, f64, f64), String> {
    if (m.orientation_covariance[0] + 1.0).abs() < 1e-9 {
        return Err("the IMU has no orientation (orientation_covariance[0] = -1)".into());
    }
    msgs::roll_pitch_yaw(m.orientation).ok_or_else(|| {
        let q = m.orientation;
        format!(
            "orientation ({}, {}, {}, {}) is not a unit quaternion",
            q.x, q.y, q.z, q.w
        )
    })
}

/// `[fx, fy, cx, cy]` from a `CameraInfo`, or why it is not usable.
pub fn intrinsics_from(m: &CameraInfo) -> Result<[f64; 4], String> {
    let k = m.k;
    let v = [k[0], k[4], k[2], k[5]];
    if m.width == 0 || m.height == 0 {
        return Err(format!("CameraInfo of {}×{} pixels", m.width, m.height));
    }
    if !v.iter().all(|x| x.is_finite()) || v[0] <= 0.0 || v[1] <= 0.0 {
        return Err(format!("CameraInfo k has no focal length ({:?})", m.k));
    }
    Ok(v)
}

fn check_size(m: &Image, bytes_per_pixel: u32) -> Result<(), String> {
    let row = m
        .width
        .checked_mul(bytes_per_pixel)
        .ok_or("width overflows")?;
    let need = u64::from(m.step) * u64::from(m.height);
    if m.width == 0 || m.height == 0 || m.step < row || (m.data.len() as u64) < need {
        return Err(format!(
            "{} image {}×{} with step {} has {} bytes (needs {need})",
            m.encoding,
            m.width,
            m.height,
            m.step,
            m.data.len()
        ));
    }
    Ok(())
}

/// Packed RGB8 from an `rgb8` or `bgr8` image. An `rgb8` image whose rows are already packed
/// gives up its data (it is left empty) instead of being copied.
pub fn rgb_from_image(m: &mut Image) -> Result<(u32, u32, Vec<u8>), String> {
    let bgr = match m.encoding.as_str() {
        "rgb8" => false,
        "bgr8" => true,
        other => {
            return Err(format!(
                "colour encoding `{other}` is not taken (rgb8 or bgr8)"
            ));
        }
    };
    check_size(m, 3)?;
    let (w, h, step) = (m.width as usize, m.height as usize, m.step as usize);
    if !bgr && step == 3 * w && m.data.len() == step * h {
        return Ok((m.width, m.height, std::mem::take(&mut m.data).into_vec()));
    }
    let mut out = Vec::with_capacity(w * h * 3);
    for row in m.data.chunks(step).take(h) {
        if bgr {
            for px in row[..w * 3].chunks_exact(3) {
                out.extend_from_slice(&[px[2], px[1], px[0]]);
            }
        } else {
            out.extend_from_slice(&row[..w * 3]);
        }
    }
    Ok((m.width, m.height, out))
}

/// Packed RGB8 from a JPEG `CompressedImage`.
pub fn rgb_from_compressed(m: &CompressedImage) -> Result<(u32, u32, Vec<u8>), String> {
    let f = m.format.to_ascii_lowercase();
    if !(f.contains("jpeg") || f.contains("jpg")) {
        return Err(format!(
            "compressed format `{}` is not taken (JPEG)",
            m.format
        ));
    }
    let mut d = jpeg_decoder::Decoder::new(m.data.as_slice());
    let pixels = d
        .decode()
        .map_err(|e| format!("JPEG does not decode: {e}"))?;
    let info = d.info().ok_or("JPEG without a header")?;
    let (w, h) = (u32::from(info.width), u32::from(info.height));
    let rgb = match info.pixel_format {
        jpeg_decoder::PixelFormat::RGB24 => pixels,
        jpeg_decoder::PixelFormat::L8 => pixels.iter().flat_map(|&l| [l, l, l]).collect(),
        other => {
            return Err(format!(
                "JPEG pixel format {other:?} is not taken (RGB or grey)"
            ));
        }
    };
    Ok((w, h, rgb))
}

/// Depth in metres (0 where invalid) from a `16UC1` (mm) or `32FC1` (m) image.
pub fn depth_from_image(m: &Image) -> Result<Vec<f32>, String> {
    let (bpp, mm) = match m.encoding.as_str() {
        "16UC1" | "mono16" => (2, true),
        "32FC1" => (4, false),
        other => {
            return Err(format!(
                "depth encoding `{other}` is not taken (16UC1 in mm or 32FC1 in m)"
            ));
        }
    };
    check_size(m, bpp)?;
    let (w, h, step) = (m.width as usize, m.height as usize, m.step as usize);
    let big = m.is_bigendian != 0;
    let mut out = Vec::with_capacity(w * h);
    for row in m.data.chunks(step).take(h) {
        if mm {
            let row = row[..w * 2].chunks_exact(2);
            if big {
                out.extend(row.map(|b| f32::from(u16::from_be_bytes([b[0], b[1]])) / 1000.0));
            } else {
                out.extend(row.map(|b| f32::from(u16::from_le_bytes([b[0], b[1]])) / 1000.0));
            }
        } else {
            for b in row[..w * 4].chunks_exact(4) {
                let a = [b[0], b[1], b[2], b[3]];
                let v = if big {
                    f32::from_be_bytes(a)
                } else {
                    f32::from_le_bytes(a)
                };
                out.push(if v.is_finite() && v > 0.0 { v } else { 0.0 });
            }
        }
    }
    Ok(out)
}
