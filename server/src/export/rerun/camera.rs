//! The camera in Rerun: its mounting and pinhole, the colour and depth images, and the depth
//! lifted into a point cloud in the camera's optical frame (x right, y down, z forward),
//! coloured by the colour frame of the same time.

use prost::Message as _;

use super::layout;
use crate::schemas::fg;

/// Every how many pixels (in each direction) a depth pixel becomes a point: 4 keeps a
/// 320×180 frame to 80×45 points, enough to see the ground and the obstacles, and keeps a
/// ten-minute export small.
pub const POINT_STRIDE: usize = 4;

/// The camera's intrinsics as the recording gave them (pixels).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Intrinsics {
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    width: u32,
    height: u32,
}

/// What the camera conversion keeps between messages: the latest intrinsics and mounting
/// (logged again only when they change) and the latest colour frame (to colour the points).
#[derive(Debug, Default)]
pub struct Camera {
    intrinsics: Option<Intrinsics>,
    mounting: Option<[f32; 7]>,
    colour: Option<(u64, u32, u32, Vec<u8>)>,
    /// A depth frame that came before the first intrinsics (the recorder writes a frame's
    /// depth before its calibration): lifted when they come.
    pending: Option<(u64, usize, usize, Vec<u16>)>,
    /// Colour frames seen: the `frame` timeline.
    pub frames: i64,
}

/// The result of one camera message: which entities it wrote.
pub type Logged = Vec<&'static str>;

impl Camera {
    /// `/raw/camera/calibration`: the pinhole, when it changed.
    pub fn calibration(&mut self, rec: &rerun::RecordingStream, data: &[u8]) -> Logged {
        let Ok(c) = fg::CameraCalibration::decode(data) else {
            return Vec::new();
        };
        if c.k.len() < 9 || c.width == 0 || c.height == 0 {
            return Vec::new();
        }
        let k = Intrinsics {
            fx: c.k[0],
            fy: c.k[4],
            cx: c.k[2],
            cy: c.k[5],
            width: c.width,
            height: c.height,
        };
        if self.intrinsics == Some(k) || k.fx <= 0.0 || k.fy <= 0.0 {
            return Vec::new();
        }
        self.intrinsics = Some(k);
        let mut out = Vec::new();
        if let Some((t_ns, w, h, mm)) = self.pending.take()
            && self.points(rec, t_ns, w, h, &mm)
        {
            out.push(layout::CAMERA_POINTS);
        }
        let pinhole = rerun::Pinhole::from_focal_length_and_resolution(
            [k.fx as f32, k.fy as f32],
            [k.width as f32, k.height as f32],
        )
        .with_principal_point([k.cx as f32, k.cy as f32])
        .with_camera_xyz(rerun::components::ViewCoordinates::RDF)
        .with_image_plane_distance(0.5);
        if rec.log(layout::CAMERA_IMAGE, &pinhole).is_ok() {
            out.push(layout::CAMERA_IMAGE);
        }
        out
    }

    /// `/raw/camera/extrinsic`: `body_from_camera`, when it changed.
    pub fn extrinsic(&mut self, rec: &rerun::RecordingStream, data: &[u8]) -> Logged {
        let Ok(tf) = fg::FrameTransform::decode(data) else {
            return Vec::new();
        };
        let m = pose7(tf.translation.as_ref(), tf.rotation.as_ref());
        if self.mounting == Some(m) {
            return Vec::new();
        }
        self.mounting = Some(m);
        if rec.log(layout::CAMERA, &transform(m)).is_err() {
            return Vec::new();
        }
        vec![layout::CAMERA]
    }

    /// `/raw/camera/color` (`rgb8`): kept to colour the depth frame of its stamp, and logged
    /// as the image when `show` (the recording has no JPEG frames).
    pub fn raw_colour(
        &mut self,
        rec: &rerun::RecordingStream,
        t_ns: u64,
        data: &[u8],
        show: bool,
    ) -> Logged {
        let Ok(img) = fg::RawImage::decode(data) else {
            return Vec::new();
        };
        let (w, h) = (img.width, img.height);
        let n = w as usize * h as usize * 3;
        if img.encoding != "rgb8" || img.data.len() < n || n == 0 {
            return Vec::new();
        }
        let rgb = tight(&img.data, w as usize * 3, img.step as usize, h as usize);
        let logged = show
            && rec
                .log(
                    layout::CAMERA_IMAGE,
                    &rerun::Image::from_rgb24(rgb.clone(), [w, h]),
                )
                .is_ok();
        self.colour = Some((t_ns, w, h, rgb));
        if logged {
            vec![layout::CAMERA_IMAGE]
        } else {
            Vec::new()
        }
    }

    /// `/camera/color` (JPEG), for recordings without the raw frames.
    pub fn jpeg_colour(rec: &rerun::RecordingStream, data: &[u8]) -> Logged {
        let Ok(img) = fg::CompressedImage::decode(data) else {
            return Vec::new();
        };
        if img.format != "jpeg" || img.data.is_empty() {
            return Vec::new();
        }
        let encoded = rerun::EncodedImage::from_file_contents(img.data.to_vec())
            .with_media_type(rerun::MediaType::JPEG);
        if rec.log(layout::CAMERA_IMAGE, &encoded).is_err() {
            return Vec::new();
        }
        vec![layout::CAMERA_IMAGE]
    }

    /// `/raw/camera/depth` (`16UC1`, millimetres): the depth image, and the points lifted
    /// from it when the intrinsics are known.
    pub fn depth(&mut self, rec: &rerun::RecordingStream, t_ns: u64, data: &[u8]) -> Logged {
        let Ok(img) = fg::RawImage::decode(data) else {
            return Vec::new();
        };
        let (w, h) = (img.width as usize, img.height as usize);
        if img.encoding != "16UC1" || w == 0 || h == 0 || img.data.len() < w * h * 2 {
            return Vec::new();
        }
        let bytes = tight(&img.data, w * 2, img.step as usize, h);
        // Foxglove's RawImage has no byte-order field; `16UC1` is little-endian as the
        // recorder and the importer write it.
        let mm: Vec<u16> = bytes
            .chunks_exact(2)
            .map(|b| u16::from_le_bytes([b[0], b[1]]))
            .collect();
        let mut out = Vec::new();
        let depth = rerun::DepthImage::new(
            bytes,
            rerun::components::ImageFormat::depth(
                [w as u32, h as u32],
                rerun::ChannelDatatype::U16,
            ),
        )
        .with_meter(1000.0)
        .with_colormap(rerun::components::Colormap::Turbo);
        if rec.log(layout::CAMERA_DEPTH, &depth).is_ok() {
            out.push(layout::CAMERA_DEPTH);
        }
        if self.intrinsics.is_none() {
            self.pending = Some((t_ns, w, h, mm));
        } else if self.points(rec, t_ns, w, h, &mm) {
            out.push(layout::CAMERA_POINTS);
        }
        out
    }

    /// Lifts a depth frame into the point cloud (when the intrinsics fit it); true if logged.
    fn points(
        &self,
        rec: &rerun::RecordingStream,
        t_ns: u64,
        w: usize,
        h: usize,
        mm: &[u16],
    ) -> bool {
        let Some(k) = self
            .intrinsics
            .filter(|k| k.width as usize == w && k.height as usize == h)
        else {
            return false;
        };
        let colour = self
            .colour
            .as_ref()
            .filter(|(t, cw, ch, _)| *t == t_ns && *cw as usize == w && *ch as usize == h)
            .map(|(_, _, _, rgb)| rgb.as_slice());
        let (points, colours) = lift(mm, w, h, k, colour);
        let cloud = rerun::Points3D::new(points)
            .with_colors(colours)
            .with_radii([0.02_f32]);
        rec.log(layout::CAMERA_POINTS, &cloud).is_ok()
    }
}

/// The rows of an image without the padding of its `step` (when it has any).
fn tight(data: &[u8], row_bytes: usize, step: usize, rows: usize) -> Vec<u8> {
    if step <= row_bytes || data.len() < step * (rows - 1) + row_bytes {
        return data[..row_bytes * rows].to_vec();
    }
    (0..rows)
        .flat_map(|r| &data[r * step..r * step + row_bytes])
        .copied()
        .collect()
}

/// Depth pixels (every [`POINT_STRIDE`]th in each direction, valid ones) as points in the
/// camera's optical frame, with the colour image's colour (grey without one).
fn lift(
    mm: &[u16],
    w: usize,
    h: usize,
    k: Intrinsics,
    colour: Option<&[u8]>,
) -> (Vec<[f32; 3]>, Vec<[u8; 3]>) {
    let cap = (w / POINT_STRIDE + 1) * (h / POINT_STRIDE + 1);
    let (mut points, mut colours) = (Vec::with_capacity(cap), Vec::with_capacity(cap));
    for v in (0..h).step_by(POINT_STRIDE) {
        for u in (0..w).step_by(POINT_STRIDE) {
            let d = mm[v * w + u];
            if d == 0 {
                continue;
            }
            let z = f64::from(d) / 1000.0;
            let x = (u as f64 - k.cx) * z / k.fx;
            let y = (v as f64 - k.cy) * z / k.fy;
            points.push([x as f32, y as f32, z as f32]);
            colours.push(match colour {
                Some(rgb) => {
                    let i = 3 * (v * w + u);
                    [rgb[i], rgb[i + 1], rgb[i + 2]]
                }
                None => [200, 200, 200],
            });
        }
    }
    (points, colours)
}

/// A translation and a rotation (x, y, z, qx, qy, qz, qw), identity where absent.
pub fn pose7(t: Option<&fg::Vector3>, q: Option<&fg::Quaternion>) -> [f32; 7] {
    let (x, y, z) = t.map_or((0.0, 0.0, 0.0), |t| (t.x, t.y, t.z));
    let (qx, qy, qz, qw) = q.map_or((0.0, 0.0, 0.0, 1.0), |q| (q.x, q.y, q.z, q.w));
    [x, y, z, qx, qy, qz, qw].map(|v| v as f32)
}

/// The parent-from-child transform of [`pose7`].
pub fn transform(m: [f32; 7]) -> rerun::Transform3D {
    rerun::Transform3D::from_translation_rotation(
        [m[0], m[1], m[2]],
        rerun::Quaternion::from_xyzw([m[3], m[4], m[5], m[6]]),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[allow(clippy::float_cmp)]
    fn depth_lifts_through_the_pinhole_and_takes_the_image_colour() {
        let k = Intrinsics {
            fx: 100.0,
            fy: 100.0,
            cx: 4.0,
            cy: 4.0,
            width: 8,
            height: 8,
        };
        let mut mm = vec![0_u16; 64];
        mm[0] = 2000; // (u, v) = (0, 0) at 2 m
        mm[4 * 8 + 4] = 1000; // the principal point at 1 m
        let mut rgb = vec![0_u8; 64 * 3];
        rgb[3 * (4 * 8 + 4)..3 * (4 * 8 + 4) + 3].copy_from_slice(&[9, 8, 7]);
        let (p, c) = lift(&mm, 8, 8, k, Some(&rgb));
        assert_eq!(p.len(), 2, "holes are left out");
        assert_eq!(p[0], [-0.08, -0.08, 2.0]);
        assert_eq!(p[1], [0.0, 0.0, 1.0]);
        assert_eq!(c[1], [9, 8, 7]);
        let (_, grey) = lift(&mm, 8, 8, k, None);
        assert_eq!(grey[0], [200, 200, 200]);
    }

    #[test]
    fn padded_rows_are_made_tight() {
        let data = [1, 2, 0, 3, 4, 0];
        assert_eq!(tight(&data, 2, 3, 2), vec![1, 2, 3, 4]);
        assert_eq!(tight(&[1, 2, 3, 4], 2, 2, 2), vec![1, 2, 3, 4]);
    }
}
