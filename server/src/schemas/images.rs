//! Image payloads: JPEG colour frames (with per-quality variants for client adaptation) and
//! colour-mapped PNGs of depth and of the BEV map.

use std::collections::HashMap;
use std::sync::Mutex;

use bytes::Bytes;

use super::{encode_proto, fg, stamp};
use crate::sinks::Reencode;

/// JPEG-encodes RGB8 at `quality` (clamped to 10–95); empty on an encoder error.
pub fn jpeg(rgb: &[u8], width: u32, height: u32, quality: u8) -> Vec<u8> {
    let mut out = Vec::new();
    let enc = jpeg_encoder::Encoder::new(&mut out, quality.clamp(10, 95));
    let (Ok(w), Ok(h)) = (u16::try_from(width), u16::try_from(height)) else {
        return Vec::new();
    };
    if enc.encode(rgb, w, h, jpeg_encoder::ColorType::Rgb).is_err() {
        return Vec::new();
    }
    out
}

/// PNG-encodes RGB8 (fast compression); empty on an encoder error.
pub fn png_rgb(rgb: &[u8], width: u32, height: u32) -> Vec<u8> {
    png_raw(
        rgb,
        width,
        height,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
    )
}

/// PNG-encodes 16-bit grey (big-endian samples, as PNG stores them); empty on an error.
pub fn png_gray16(mm: &[u16], width: u32, height: u32) -> Vec<u8> {
    let be: Vec<u8> = mm.iter().flat_map(|v| v.to_be_bytes()).collect();
    png_raw(
        &be,
        width,
        height,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
    )
}

fn png_raw(data: &[u8], width: u32, height: u32, ct: png::ColorType, bd: png::BitDepth) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, width, height);
        enc.set_color(ct);
        enc.set_depth(bd);
        enc.set_compression(png::Compression::Fast);
        let Ok(mut w) = enc.write_header() else {
            return Vec::new();
        };
        if w.write_image_data(data).is_err() {
            return Vec::new();
        }
    }
    out
}

/// A perceptual-ish colour ramp (dark blue → green → yellow) for t ∈ [0, 1].
pub fn ramp(t: f32) -> [u8; 3] {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let r = (255.0 * (1.5 * t - 0.5).clamp(0.0, 1.0)) as u8;
    let g = (255.0 * (1.6 * t).clamp(0.0, 1.0) * (0.4 + 0.6 * t)) as u8;
    let b = (255.0 * (0.6 - 0.8 * t).clamp(0.0, 1.0) + 40.0 * (1.0 - t)) as u8;
    [r, g, b]
}

/// Steps of the depth table per metre: 1 mm, finer than the log ramp changes a level.
const DEPTH_STEPS_PER_M: f32 = 1000.0;

/// [`protocol::depth_view`]'s colour of every millimetre from 0 to its far end; entry 0 (no
/// depth, or less than half a millimetre) is black.
fn depth_table() -> &'static [[u8; 3]] {
    static TABLE: std::sync::OnceLock<Vec<[u8; 3]>> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let n = (protocol::depth_view::FAR_M * DEPTH_STEPS_PER_M).ceil() as usize;
        std::iter::once([0; 3])
            .chain((1..=n).map(|i| {
                let d = (i as f32 / DEPTH_STEPS_PER_M).max(protocol::depth_view::NEAR_M);
                protocol::depth_view::colour(protocol::depth_view::position(d).unwrap_or(0.0))
            }))
            .collect()
    })
}

/// Colour-maps depth into RGB8 by [`protocol::depth_view`] (near warm, far cool, log depth over
/// the network's range; no depth is black), through a table of each millimetre (computing the
/// colour per pixel was a fifth of an import's time).
pub fn depth_colours(depth_m: &[f32]) -> Vec<u8> {
    let mut out = Vec::new();
    depth_colours_into(depth_m, &mut out);
    out
}

/// [`depth_colours`] into a buffer the caller keeps from frame to frame (a fresh buffer of a
/// megabyte per frame is a fresh page fault per 4 KiB).
pub fn depth_colours_into(depth_m: &[f32], out: &mut Vec<u8>) {
    let table = depth_table();
    let last = table.len() - 1;
    out.clear();
    out.reserve(3 * depth_m.len());
    // The cast saturates: a NaN or a negative depth is entry 0 (black), infinity the far end.
    out.extend(
        depth_m
            .iter()
            .flat_map(|&d| table[((d * DEPTH_STEPS_PER_M + 0.5) as usize).min(last)]),
    );
}

/// A `foxglove.CompressedImage` payload.
pub fn compressed(t_ns: u64, frame_id: &str, format: &str, data: Vec<u8>) -> Bytes {
    encode_proto(&fg::CompressedImage {
        timestamp: Some(stamp(t_ns)),
        frame_id: frame_id.to_owned(),
        data: Bytes::from(data),
        format: format.to_owned(),
    })
}

/// A colour frame kept raw so that each client can get it at its own JPEG quality; encodings
/// are cached per quality step, so ten clients at one quality cost one encode.
#[derive(Debug)]
pub struct JpegVariants {
    t_ns: u64,
    frame_id: String,
    rgb: Bytes,
    width: u32,
    height: u32,
    cache: Mutex<HashMap<u8, Bytes>>,
}

impl JpegVariants {
    /// Wraps a frame.
    pub fn new(t_ns: u64, frame_id: &str, rgb: Bytes, width: u32, height: u32) -> Self {
        Self {
            t_ns,
            frame_id: frame_id.to_owned(),
            rgb,
            width,
            height,
            cache: Mutex::new(HashMap::new()),
        }
    }
}

impl Reencode for JpegVariants {
    fn at_quality(&self, quality: u8) -> Bytes {
        // Quantize to steps of 5 so that the cache is shared.
        let q = (quality.clamp(10, 95) / 5) * 5;
        if let Ok(c) = self.cache.lock()
            && let Some(b) = c.get(&q)
        {
            return b.clone();
        }
        let b = compressed(
            self.t_ns,
            &self.frame_id,
            "jpeg",
            jpeg(&self.rgb, self.width, self.height, q),
        );
        if let Ok(mut c) = self.cache.lock() {
            c.insert(q, b.clone());
        }
        b
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(quality: u8) -> usize {
        let (w, h) = (64_u32, 32_u32);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 7 % 251) as u8).collect();
        let v = JpegVariants::new(5, "camera", rgb.into(), w, h);
        let a = v.at_quality(quality);
        let b = v.at_quality(quality);
        assert_eq!(a, b, "cached");
        a.len()
    }

    #[test]
    fn lower_quality_is_smaller() {
        assert!(check(20) < check(90));
        assert!(!png_gray16(&[0, 1000, 20000, 65535], 2, 2).is_empty());
        assert_eq!(depth_colours(&[0.0, f32::NAN]), vec![0; 6]);
        // The table is the contract's colour map to within a level.
        for d in [0.001_f32, 0.3, 0.5, 1.0, 3.3, 7.77, 8.0, 12.0, 35.0] {
            let got = depth_colours(&[d]);
            let want =
                protocol::depth_view::colour(protocol::depth_view::position(d).unwrap_or(0.0));
            for c in 0..3 {
                assert!(
                    got[c].abs_diff(want[c]) <= 1,
                    "{d} m: {got:?} against {want:?}"
                );
            }
        }
    }
}
