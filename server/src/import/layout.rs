//! The original WayFASTER layout into a recording: a folder with `states.csv` (timestamp,
//! position `[x y z]` in a local metric frame, quaternion `[w x y z]`, action `[v ω]`,
//! traversability `[μ ν]`) and `images.csv` (timestamp, image, depth, intrinsics `[[3×3]]`,
//! cam2base `[[4×4]]`) with PNG colour and 16-bit PNG depth in millimetres; or a root whose
//! `rosbags.csv` lists one such folder.
//!
//! The layout has positions, not fixes: they are placed on the robot file's `[datum]` (else
//! [`DEFAULT_DATUM`]) as fixes of [`POSITION_SIGMA_M`], so the estimator sees a GNSS-like
//! track. The quaternion is reordered to x, y, z, w where it is read, here.

use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use anyhow::{Context, anyhow, bail};
use nav::geo::{Datum, Enu, LatLonAlt};
use nav::model::Command;
use nav::perceive::camera::rigid_to_xyzw;

use super::convert::Converter;
use crate::sources::ros2::msgs::{Quaternion, roll_pitch_yaw};
use crate::sources::{Frame, Sensor};

/// Where the layout's local frame is placed without a `[datum]`: a point at the University of
/// Illinois at Urbana-Champaign, the paper's authors' home (any point would do; the labels
/// depend on the track, not on where it lies).
pub const DEFAULT_DATUM: (f64, f64) = (40.0631, -88.2075);
/// The standard deviation given to the layout's positions (filtered, centimetre-level).
pub const POSITION_SIGMA_M: f64 = 0.05;

/// Whether `src` is a layout folder (or a root listing one).
pub fn is_layout(src: &Path) -> bool {
    src.is_dir()
        && !src.join("metadata.yaml").exists()
        && (src.join("rosbags.csv").is_file() || src.join("states.csv").is_file())
}

/// The one recording folder of `src`.
fn recording_folder(src: &Path) -> anyhow::Result<PathBuf> {
    if src.join("states.csv").is_file() {
        return Ok(src.to_path_buf());
    }
    let listing = src.join("rosbags.csv");
    let text = std::fs::read_to_string(&listing)
        .with_context(|| format!("{}: cannot read", listing.display()))?;
    let folders: Vec<PathBuf> = text
        .lines()
        .filter_map(|l| l.split(',').next())
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| src.join(l))
        .filter(|p| p.join("states.csv").is_file())
        .collect();
    match folders.as_slice() {
        [one] => Ok(one.clone()),
        [] => bail!("{}: lists no folder with a states.csv", listing.display()),
        many => bail!(
            "{}: lists {} recordings; import them one at a time (SRC = {})",
            listing.display(),
            many.len(),
            many[0].display()
        ),
    }
}

/// Numbers in `[1 2 3]`, `[[1, 2], [3, 4]]` or `1,2,3`.
fn numbers(text: &str, n: usize, what: &str) -> anyhow::Result<Vec<f64>> {
    let v: Result<Vec<f64>, _> = text
        .split(|c: char| c == '[' || c == ']' || c == ',' || c.is_whitespace())
        .filter(|s| !s.is_empty())
        .map(str::parse::<f64>)
        .collect();
    let v = v.map_err(|e| anyhow!("{what}: {e} in {text:?}"))?;
    if v.len() != n {
        bail!("{what}: {} numbers, want {n}, in {text:?}", v.len());
    }
    Ok(v)
}

/// A timestamp in seconds or nanoseconds as nanoseconds.
fn stamp_ns(text: &str, what: &str) -> anyhow::Result<u64> {
    let v: f64 = text
        .trim()
        .parse()
        .map_err(|e| anyhow!("{what}: timestamp {text:?}: {e}"))?;
    let ns = if v.abs() > 1e12 { v } else { v * 1e9 };
    if !(ns.is_finite() && ns >= 0.0) {
        bail!("{what}: timestamp {text:?} is not a time");
    }
    Ok(ns.round() as u64)
}

/// Rows of a CSV file as (line, column → value), the column names trimmed and lower-cased.
fn rows(path: &Path) -> anyhow::Result<Vec<(usize, std::collections::BTreeMap<String, String>)>> {
    let mut r = csv::ReaderBuilder::new()
        .flexible(true)
        .from_path(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    let names: Vec<String> = r
        .headers()
        .with_context(|| format!("{}: no header", path.display()))?
        .iter()
        .map(|h| h.trim().to_lowercase())
        .collect();
    let mut out = Vec::new();
    for (i, rec) in r.records().enumerate() {
        let rec = rec.with_context(|| format!("{}:{}", path.display(), i + 2))?;
        let m = names
            .iter()
            .cloned()
            .zip(rec.iter().map(str::to_owned))
            .collect();
        out.push((i + 2, m));
    }
    Ok(out)
}

fn col<'a>(
    row: &'a std::collections::BTreeMap<String, String>,
    names: &[&str],
    what: &str,
) -> anyhow::Result<&'a str> {
    names
        .iter()
        .find_map(|n| row.get(*n))
        .map(String::as_str)
        .ok_or_else(|| anyhow!("{what}: no column {}", names.join(" or ")))
}

/// Imports the layout folder at `src` into `conv`; returns the bytes read.
pub fn import(
    src: &Path,
    conv: &mut Converter,
    progress: &mut dyn FnMut(u64, u64),
) -> anyhow::Result<u64> {
    let folder = recording_folder(src)?;
    let states = folder.join("states.csv");
    let images = folder.join("images.csv");
    let (lat, lon) = conv
        .config()
        .datum
        .map_or(DEFAULT_DATUM, |d| (d.lat_deg, d.lon_deg));
    let datum = Datum::new(LatLonAlt::new(lat, lon, 0.0)?)?;
    let var = POSITION_SIGMA_M * POSITION_SIGMA_M;
    let covariance_m2 = [var, 0.0, 0.0, 0.0, var, 0.0, 0.0, 0.0, 4.0 * var];
    let mut bytes = std::fs::metadata(&states).map_or(0, |m| m.len());
    let state_rows = rows(&states)?;
    let image_rows = if images.is_file() {
        rows(&images)?
    } else {
        Vec::new()
    };
    let total = (state_rows.len() + image_rows.len()) as u64;
    let gnss = conv.config().topics.gnss.clone();
    let imu = conv.config().topics.imu.clone();
    let command = conv.config().topics.command.clone();
    for (done, (line, row)) in state_rows.iter().enumerate() {
        let what = format!("{}:{line}", states.display());
        let t_ns = stamp_ns(col(row, &["timestamp", "time", "stamp"], &what)?, &what)?;
        let p = numbers(
            col(row, &["position"], &what)?,
            3,
            &format!("{what} position"),
        )?;
        let q = numbers(
            col(row, &["quaternion", "orientation"], &what)?,
            4,
            &format!("{what} quaternion"),
        )?;
        // The layout's [w x y z], reordered here.
        let q = Quaternion {
            x: q[1],
            y: q[2],
            z: q[3],
            w: q[0],
        };
        let fix = datum.to_geodetic(Enu {
            east_m: p[0],
            north_m: p[1],
            up_m: p[2],
        })?;
        conv.count(&gnss, "layout/position", true);
        conv.write(Sensor::Gnss {
            t_ns,
            fix,
            covariance_m2,
        })?;
        match roll_pitch_yaw(q) {
            Some((roll_rad, pitch_rad, yaw_rad)) => {
                conv.count(&imu, "layout/quaternion", true);
                conv.write(Sensor::Imu {
                    t_ns,
                    roll_rad,
                    pitch_rad,
                    yaw_rad,
                })?;
            }
            None => conv.count(&imu, "layout/quaternion", false),
        }
        if let Some(a) = row.get("action").filter(|a| !a.trim().is_empty()) {
            let a = numbers(a, 2, &format!("{what} action"))?;
            conv.count(&command, "layout/action", true);
            conv.write(Sensor::Applied {
                t_ns,
                command: Command {
                    v_mps: a[0],
                    omega_radps: a[1],
                },
            })?;
        }
        if done.is_multiple_of(256) {
            progress(done as u64, total);
        }
    }
    let color = conv.config().topics.color.clone();
    for (done, (line, row)) in image_rows.iter().enumerate() {
        let what = format!("{}:{line}", images.display());
        let t_ns = stamp_ns(col(row, &["timestamp", "time", "stamp"], &what)?, &what)?;
        let rgb_path =
            folder.join(col(row, &["image", "image_path", "rgb", "color"], &what)?.trim());
        let depth_path = folder.join(col(row, &["depth", "depth_path"], &what)?.trim());
        let k = numbers(
            col(row, &["intrinsics", "k", "camera_matrix"], &what)?,
            9,
            &format!("{what} intrinsics"),
        )?;
        let m = numbers(
            col(row, &["cam2base", "extrinsics"], &what)?,
            16,
            &format!("{what} cam2base"),
        )?;
        let (w, h, rgb) = read_rgb(&rgb_path).with_context(|| what.clone())?;
        let (dw, dh, depth_m) = read_depth_mm(&depth_path).with_context(|| what.clone())?;
        if (w, h) != (dw, dh) {
            bail!(
                "{what}: colour {w}×{h} and depth {dw}×{dh} differ; the depth must be registered \
                 to the colour image"
            );
        }
        bytes += [&rgb_path, &depth_path]
            .iter()
            .filter_map(|p| std::fs::metadata(p).ok())
            .map(|m| m.len())
            .sum::<u64>();
        let rot = nalgebra::Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]);
        let rotation = nalgebra::UnitQuaternion::from_matrix(&rot);
        let base_from_camera = rigid_to_xyzw(&nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(m[3], m[7], m[11]),
            rotation,
        ));
        conv.count(&color, "layout/image", true);
        conv.write(Sensor::Camera(Box::new(Frame {
            t_ns,
            width: w,
            height: h,
            rgb: rgb.into(),
            depth_m,
            intrinsics: [k[0], k[4], k[2], k[5]],
            base_from_camera,
        })))?;
        if done.is_multiple_of(16) {
            progress((state_rows.len() + done) as u64, total);
        }
    }
    progress(total, total);
    Ok(bytes)
}

fn png_reader(path: &Path) -> anyhow::Result<png::Reader<BufReader<File>>> {
    let f = File::open(path).with_context(|| format!("{}: cannot open", path.display()))?;
    let mut d = png::Decoder::new(BufReader::new(f));
    d.set_transformations(png::Transformations::EXPAND);
    d.read_info()
        .map_err(|e| anyhow!("{}: not a PNG: {e}", path.display()))
}

fn png_pixels(path: &Path) -> anyhow::Result<(png::OutputInfo, Vec<u8>)> {
    let mut r = png_reader(path)?;
    let size = r
        .output_buffer_size()
        .ok_or_else(|| anyhow!("{}: image too large", path.display()))?;
    let mut buf = vec![0; size];
    let info = r
        .next_frame(&mut buf)
        .map_err(|e| anyhow!("{}: does not decode: {e}", path.display()))?;
    buf.truncate(info.buffer_size());
    Ok((info, buf))
}

/// RGB8 pixels of a colour (or grey) PNG.
fn read_rgb(path: &Path) -> anyhow::Result<(u32, u32, Vec<u8>)> {
    use png::{BitDepth, ColorType};
    let (info, buf) = png_pixels(path)?;
    if info.bit_depth != BitDepth::Eight {
        bail!(
            "{}: colour PNG of {:?} bits; 8-bit colour is taken",
            path.display(),
            info.bit_depth
        );
    }
    let rgb = match info.color_type {
        ColorType::Rgb => buf,
        ColorType::Rgba => buf
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect(),
        ColorType::Grayscale => buf.iter().flat_map(|&l| [l, l, l]).collect(),
        ColorType::GrayscaleAlpha => buf.chunks_exact(2).flat_map(|p| [p[0]; 3]).collect(),
        other => bail!("{}: colour PNG of type {other:?}", path.display()),
    };
    Ok((info.width, info.height, rgb))
}

/// Depth in metres of a 16-bit single-channel PNG in millimetres.
fn read_depth_mm(path: &Path) -> anyhow::Result<(u32, u32, Vec<f32>)> {
    use png::{BitDepth, ColorType};
    let (info, buf) = png_pixels(path)?;
    if info.color_type != ColorType::Grayscale || info.bit_depth != BitDepth::Sixteen {
        bail!(
            "{}: depth PNG is {:?} of {:?} bits; a 16-bit single-channel PNG in mm is taken",
            path.display(),
            info.color_type,
            info.bit_depth
        );
    }
    let depth = buf
        .chunks_exact(2)
        .map(|b| f32::from(u16::from_be_bytes([b[0], b[1]])) / 1000.0)
        .collect();
    Ok((info.width, info.height, depth))
}
