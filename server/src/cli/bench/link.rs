//! `wayfaster bench link`: the live ROS 2 link over loopback DDS. A second participant in this
//! process plays the robot: 640×360 RGB-D (rgb8 + 32FC1 + CameraInfo) at 15 Hz, GNSS at 10 Hz
//! and IMU at 100 Hz, stamped with the wall clock. The [`Ros2Source`] is stepped every 10 ms as
//! the pipeline steps it, and each frame it delivers goes through the map stage the pipeline's
//! geometric mode runs (back-projection into the BEV grid, then the clearance kernel). Prints
//! JSON: receive-to-map and publish-to-map latency (median, p99, ms), the dropped-frame
//! fraction, and how often a step overran its 10 ms.

use std::time::{Duration, Instant};

use nav::map::{BevGrid, BevMap, Clearance};
use nav::model::Command;
use nav::perceive::{DepthImage, Geometric, GeometricConfig, Intrinsics};
use serde_json::json;

use super::{median_p99, print_summary};
use crate::sources::ros2::config::RobotConfig;
use crate::sources::ros2::msgs::{self, CameraInfo, Header, Image, Imu, NavSatFix, NavSatStatus};
use crate::sources::ros2::source::wall_ns;
use crate::sources::ros2::{Ros2Source, open_node, publisher, sensor_qos};
use crate::sources::{Sensor, Source};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Seconds measured (after a 2 s warm-up).
    #[arg(long, default_value_t = 20.0)]
    seconds: f64,
    /// Image width, pixels.
    #[arg(long, default_value_t = 640)]
    width: u32,
    /// Image height, pixels.
    #[arg(long, default_value_t = 360)]
    height: u32,
    /// Camera rate, Hz.
    #[arg(long, default_value_t = 15.0)]
    camera_hz: f64,
}

const CONFIG: &str = r#"
[robot]
name = "bench"
profile = "terrasentia"
[topics]
gnss = "/bench/fix"
imu = "/bench/imu"
color = "/bench/color"
camera_info = "/bench/camera_info"
depth = "/bench/depth"
command = "/bench/cmd_vel"
[camera]
translation_m = [0.17, 0.06, 0.30]
rotation_xyzw = [-0.5416752, 0.5416752, -0.4545195, 0.4545195]
[datum]
lat_deg = 40.1106
lon_deg = -88.2073
"#;

const STEP: Duration = Duration::from_millis(10);

/// The depth of flat ground 0.30 m below a camera pitched 10° down (0 above the horizon).
fn ground_depth(w: u32, h: u32, fx: f64, cx: f64, cy: f64, cfg: &RobotConfig) -> Vec<u8> {
    let Some((t, q)) = cfg.base_from_camera() else {
        return vec![0; (w * h * 4) as usize];
    };
    let rig = nav::perceive::camera::rigid_from_xyzw(t, q);
    let mut out = Vec::with_capacity((w * h * 4) as usize);
    for v in 0..h {
        for u in 0..w {
            let d = nalgebra::Vector3::new((f64::from(u) - cx) / fx, (f64::from(v) - cy) / fx, 1.0);
            let down = -(rig.rotation * d).z;
            let z = if down > 1e-3 { t[2] / down } else { 0.0 };
            let z = if z < 20.0 { z as f32 } else { 0.0 };
            out.extend_from_slice(&z.to_le_bytes());
        }
    }
    out
}

/// The robot's side: publishes until `stop`, returns the colour stamps it sent.
fn publish(
    cfg: &RobotConfig,
    args_w: u32,
    args_h: u32,
    camera_hz: f64,
    stop: &std::sync::atomic::AtomicBool,
) -> anyhow::Result<Vec<u64>> {
    let (_ctx, mut node) = open_node("wayfaster_bench_robot")?;
    let t = &cfg.topics;
    let gnss = publisher::<NavSatFix>(&mut node, &t.gnss, sensor_qos(10))?;
    let imu = publisher::<Imu>(&mut node, &t.imu, sensor_qos(20))?;
    let color = publisher::<Image>(&mut node, &t.color, sensor_qos(2))?;
    let info = publisher::<CameraInfo>(&mut node, &t.camera_info, sensor_qos(2))?;
    let depth = publisher::<Image>(&mut node, &t.depth, sensor_qos(2))?;
    let (w, h) = (args_w, args_h);
    let fx = f64::from(w) * 0.4125;
    let (cx, cy) = (f64::from(w) / 2.0 - 0.5, f64::from(h) / 2.0 - 0.5);
    let depth_bytes = ground_depth(w, h, fx, cx, cy, cfg);
    let rgb: Vec<u8> = (0..w * h).flat_map(|i| [60, 140, (i % 97) as u8]).collect();
    let started = Instant::now();
    let mut sent = Vec::new();
    let (mut next_cam, mut next_gnss, mut next_imu) = (0.0, 0.0, 0.0);
    while !stop.load(std::sync::atomic::Ordering::SeqCst) {
        let now_s = started.elapsed().as_secs_f64();
        let hdr = |frame: &str| Header {
            stamp: msgs::Time::from_ns(wall_ns()),
            frame_id: frame.to_owned(),
        };
        if now_s >= next_imu {
            next_imu += 0.01;
            let _ = imu.publish(Imu {
                header: hdr("imu"),
                orientation: msgs::quaternion_from_rpy(0.0, 0.0, 0.3),
                orientation_covariance: [1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-4],
                ..Imu::default()
            });
        }
        if now_s >= next_gnss {
            next_gnss += 0.1;
            let _ = gnss.publish(NavSatFix {
                header: hdr("gnss"),
                status: NavSatStatus {
                    status: msgs::STATUS_GBAS_FIX,
                    service: 1,
                },
                latitude: 40.1106,
                longitude: -88.2073,
                altitude: 200.0,
                position_covariance: [4e-4, 0.0, 0.0, 0.0, 4e-4, 0.0, 0.0, 0.0, 1e-3],
                position_covariance_type: msgs::COVARIANCE_TYPE_KNOWN,
            });
        }
        if now_s >= next_cam {
            next_cam += 1.0 / camera_hz;
            let hd = hdr("camera");
            let _ = info.publish(CameraInfo {
                header: hd.clone(),
                height: h,
                width: w,
                distortion_model: "plumb_bob".into(),
                d: vec![0.0; 5],
                k: [fx, 0.0, cx, 0.0, fx, cy, 0.0, 0.0, 1.0],
                ..CameraInfo::default()
            });
            let _ = color.publish(Image {
                header: hd.clone(),
                height: h,
                width: w,
                encoding: "rgb8".into(),
                is_bigendian: 0,
                step: w * 3,
                data: serde_bytes::ByteBuf::from(rgb.clone()),
            });
            let _ = depth.publish(Image {
                header: hd.clone(),
                height: h,
                width: w,
                encoding: "32FC1".into(),
                is_bigendian: 0,
                step: w * 4,
                data: serde_bytes::ByteBuf::from(depth_bytes.clone()),
            });
            if let Some(t) = hd.stamp.to_ns() {
                sent.push(t);
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(sent)
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    if !(args.seconds.is_finite() && args.seconds > 0.0 && args.camera_hz > 0.0) {
        anyhow::bail!("--seconds and --camera-hz must be > 0");
    }
    let cfg = RobotConfig::from_str(std::path::Path::new("(bench link)"), CONFIG)?;
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let robot = {
        let (cfg, stop) = (cfg.clone(), stop.clone());
        let (w, h, hz) = (args.width, args.height, args.camera_hz);
        std::thread::Builder::new()
            .name("bench-robot".into())
            .spawn(move || publish(&cfg, w, h, hz, &stop))?
    };
    let mut source = Ros2Source::new(cfg)?;
    let mut geometric = Geometric::new(GeometricConfig::PAPER)?;
    let mut clearance = Clearance::default();
    let grid = BevGrid::PAPER;
    let mut cleared = BevMap::filled(grid, 0.0, 0.0);
    let warmup = Duration::from_secs(2);
    let started = Instant::now();
    let measured = Duration::from_secs_f64(args.seconds);
    let (mut receive_ms, mut publish_ms, mut step_ms) = (Vec::new(), Vec::new(), Vec::new());
    let mut mapped: Vec<u64> = Vec::new();
    let (mut gnss, mut imu, mut overruns, mut steps) = (0_u64, 0_u64, 0_u64, 0_u64);
    let mut measure_from_ns = None;
    let mut next = Instant::now();
    while started.elapsed() < warmup + measured {
        let t_step = Instant::now();
        let in_window = started.elapsed() >= warmup;
        if in_window && measure_from_ns.is_none() {
            measure_from_ns = Some(wall_ns());
        }
        for s in source.step(Command::STOP, STEP.as_nanos() as u64) {
            match s {
                Sensor::Gnss { .. } => gnss += u64::from(in_window),
                Sensor::Imu { .. } => imu += u64::from(in_window),
                Sensor::Camera(f) => {
                    let depth =
                        DepthImage::new(f.width as usize, f.height as usize, f.depth_m.clone())?;
                    let [fx, fy, cx, cy] = f.intrinsics;
                    let raw = geometric.map(
                        &depth,
                        &Intrinsics { fx, fy, cx, cy },
                        &f.rigid_base_from_camera(),
                        0.0,
                        0.0,
                    )?;
                    clearance.apply(&raw, 3, &mut cleared)?;
                    let done = Instant::now();
                    if in_window && measure_from_ns.is_some_and(|m| f.t_ns >= m) {
                        if let Some(rx) = source.frame_receipt(f.t_ns) {
                            receive_ms.push(done.duration_since(rx).as_secs_f64() * 1e3);
                        }
                        publish_ms.push(wall_ns().saturating_sub(f.t_ns) as f64 * 1e-6);
                        mapped.push(f.t_ns);
                    }
                }
                Sensor::Applied { .. } | Sensor::Truth(_) => {}
            }
        }
        let busy = t_step.elapsed();
        if in_window {
            steps += 1;
            step_ms.push(busy.as_secs_f64() * 1e3);
            if busy > STEP {
                overruns += 1;
            }
        }
        next += STEP;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            next = now;
        }
    }
    let end_ns = wall_ns();
    stop.store(true, std::sync::atomic::Ordering::SeqCst);
    let sent = robot
        .join()
        .map_err(|_| anyhow::anyhow!("the bench robot thread panicked"))??;
    let from = measure_from_ns.unwrap_or(0);
    // Frames sent in the window, less the last 100 ms (still in flight when it closed).
    let expected = sent
        .iter()
        .filter(|t| **t >= from && **t + 100_000_000 <= end_ns)
        .count();
    let got = mapped
        .iter()
        .filter(|t| **t + 100_000_000 <= end_ns)
        .count();
    let dropped = if expected == 0 {
        1.0
    } else {
        1.0 - (got as f64 / expected as f64).min(1.0)
    };
    let (rx_med, rx_p99) = median_p99(&mut receive_ms);
    let (pub_med, pub_p99) = median_p99(&mut publish_ms);
    let (step_med, step_p99) = median_p99(&mut step_ms);
    let link: Vec<serde_json::Value> = source
        .snapshot()
        .into_iter()
        .map(|t| json!({"topic": t.topic, "rate_hz": t.rate_hz, "dropped": t.dropped, "refused": t.refused, "status": t.status}))
        .collect();
    print_summary(&json!({
        "bench": "link",
        "image": format!("{}x{}", args.width, args.height),
        "camera_hz": args.camera_hz,
        "seconds": args.seconds,
        "frames_sent": expected,
        "frames_mapped": got,
        "dropped_frame_fraction": dropped,
        "receive_to_map_ms": {"median": rx_med, "p99": rx_p99},
        "publish_to_map_ms": {"median": pub_med, "p99": pub_p99},
        "gnss_per_s": gnss as f64 / args.seconds,
        "imu_per_s": imu as f64 / args.seconds,
        "step_ms": {"median": step_med, "p99": step_p99},
        "steps_over_10ms_fraction": if steps == 0 { 0.0 } else { overruns as f64 / steps as f64 },
        "link": link,
    }));
    Ok(())
}
