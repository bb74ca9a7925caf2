//! The estimator stage and the messages made from a drive's readings, in one place for the
//! live pipeline and for `wayfaster import` (which runs them over a bag's readings on the
//! bag's own clock): the RHE with the rules by which readings reach it, and the payloads of
//! `/gnss/fix`, `/rhe/estimate`, `/robot/pose`, `/tf`, `/robot/state`, `/camera/color` and
//! `/camera/depth`. An imported drive therefore carries the channels a recorded one has, made
//! by the same code.

use std::sync::Arc;

use bytes::Bytes;
use nav::estimate::{Rhe, RheConfig, RheEstimate};
use nav::geo::{Datum, Enu, LatLonAlt};
use nav::model::{Command, Pose2};
use protocol::{PerceptionMode, messages};

use super::publish::{command_msg, pose_msg};
use crate::schemas::{self, Channels, fg, images};
use crate::sinks::Message;
use crate::sources::Frame;

/// When the estimator runs and the pose and state are published, on the source clock, ns.
pub const ESTIMATE_PERIOD_NS: u64 = 100_000_000;
pub const POSE_PERIOD_NS: u64 = 50_000_000;
pub const STATE_PERIOD_NS: u64 = 100_000_000;

/// The RHE and the latest estimate (or why there is none).
#[derive(Debug)]
pub struct Estimator {
    rhe: Rhe,
    last_pushed_command: Option<(u64, Command)>,
    /// The latest estimate, or why there is none.
    pub estimate: Result<RheEstimate, String>,
    /// Wall time of the latest solve, ms.
    pub solve_ms: f64,
}

impl Estimator {
    /// The paper's RHE about `datum`.
    pub fn new(datum: Datum) -> anyhow::Result<Self> {
        Ok(Self {
            rhe: Rhe::new(RheConfig::default(), datum)?,
            last_pushed_command: None,
            estimate: Err("starting".into()),
            solve_ms: 0.0,
        })
    }

    /// A GNSS fix with its ENU covariance (3×3 row-major, m²); the error says why it was
    /// refused.
    pub fn push_gnss(
        &mut self,
        t_ns: u64,
        fix: &LatLonAlt,
        covariance_m2: &[f64; 9],
    ) -> Result<(), String> {
        let accuracy_m = covariance_m2[0].max(covariance_m2[4]).max(1e-6).sqrt();
        let cov = [
            [covariance_m2[0], covariance_m2[1]],
            [covariance_m2[3], covariance_m2[4]],
        ];
        self.rhe
            .push_gnss(t_ns, fix.lat_deg, fix.lon_deg, accuracy_m, Some(cov))
            .map(|_| ())
            .map_err(|e| format!("GNSS fix refused: {e}"))
    }

    /// An IMU yaw (with its compass offset).
    pub fn push_yaw(&mut self, t_ns: u64, yaw_rad: f64) -> Result<(), String> {
        self.rhe
            .push_yaw(t_ns, yaw_rad)
            .map_err(|e| format!("IMU yaw refused: {e}"))
    }

    /// A command. The RHE takes the command signal zero-order held: it is pushed when it
    /// changes (and at 10 Hz, so its buffer always spans the horizon).
    pub fn push_command(&mut self, t_ns: u64, command: Command) -> Result<(), String> {
        let changed = self
            .last_pushed_command
            .is_none_or(|(t, c)| c != command || t_ns.saturating_sub(t) >= 100_000_000);
        if !changed {
            return Ok(());
        }
        self.last_pushed_command = Some((t_ns, command));
        self.rhe
            .push_command(t_ns, command)
            .map_err(|e| format!("command refused by the RHE: {e}"))
    }

    /// Solves the horizon ending at `now_ns`.
    pub fn update(&mut self, now_ns: u64) {
        let t0 = std::time::Instant::now();
        self.estimate = self.rhe.update(now_ns).map_err(|e| e.to_string());
        self.solve_ms = t0.elapsed().as_secs_f64() * 1e3;
    }

    /// The pose to act on: the estimate's when there is one and it is finite.
    pub fn pose(&self) -> Option<Pose2> {
        self.estimate
            .as_ref()
            .ok()
            .map(|e| e.pose)
            .filter(Pose2::is_finite)
    }

    /// The `/rhe/estimate` payload of the latest estimate, stamped `now_ns`.
    pub fn message(&self, now_ns: u64) -> Bytes {
        let v = match &self.estimate {
            Ok(e) => {
                let q = &e.quality;
                messages::RheEstimate {
                    t_ns: now_ns,
                    pose: Some(pose_msg(e.pose)),
                    lat_deg: Some(e.lat_deg),
                    lon_deg: Some(e.lon_deg),
                    mu: Some(e.traction.mu),
                    nu: Some(e.traction.nu),
                    dtheta_rad: Some(e.compass_offset_rad),
                    quality: Some(1.0 / (1.0 + q.std_east_m.hypot(q.std_north_m))),
                    std: Some(messages::RheStd {
                        std_east_m: q.std_east_m,
                        std_north_m: q.std_north_m,
                        std_yaw_rad: q.std_yaw_rad,
                        std_mu: q.std_mu,
                        std_nu: q.std_nu,
                        std_compass_offset_rad: q.std_compass_offset_rad,
                        gnss_used: q.gnss_used,
                        yaw_used: q.yaw_used,
                        mu_observable: q.mu_observable,
                        nu_observable: q.nu_observable,
                        compass_observable: q.compass_observable,
                        change_detected: q.change_detected,
                    }),
                    solve_ms: self.solve_ms,
                    iterations: Some(e.iterations),
                    cost: Some(e.cost),
                    ok: e.ok,
                    reason: e.reason.clone(),
                }
            }
            Err(r) => messages::RheEstimate::failed(now_ns, self.solve_ms, r.clone()),
        };
        schemas::encode_json(&v)
    }
}

/// The `/gnss/fix` payload of a fix.
pub fn gnss_fix_message(t_ns: u64, fix: &LatLonAlt, covariance_m2: &[f64; 9]) -> Bytes {
    let msg = fg::LocationFix {
        timestamp: Some(schemas::stamp(t_ns)),
        frame_id: "gnss".into(),
        latitude: fix.lat_deg,
        longitude: fix.lon_deg,
        altitude: fix.alt_m,
        position_covariance: covariance_m2.to_vec(),
        position_covariance_type: fg::location_fix::PositionCovarianceType::DiagonalKnown as i32,
        ..Default::default()
    };
    schemas::encode_proto(&msg)
}

/// The `/robot/pose` and `/tf` (world → base_link) payloads of a pose.
pub fn pose_messages(now_ns: u64, p: Pose2) -> (Bytes, Bytes) {
    let pif = fg::PoseInFrame {
        timestamp: Some(schemas::stamp(now_ns)),
        frame_id: "world".into(),
        pose: Some(schemas::pose(p.x_m, p.y_m, p.yaw_rad)),
    };
    let tf = fg::FrameTransform {
        timestamp: Some(schemas::stamp(now_ns)),
        parent_frame_id: "world".into(),
        child_frame_id: "base_link".into(),
        translation: Some(fg::Vector3 {
            x: p.x_m,
            y: p.y_m,
            z: 0.0,
        }),
        rotation: Some(schemas::yaw_quaternion(p.yaw_rad)),
    };
    (schemas::encode_proto(&pif), schemas::encode_proto(&tf))
}

/// The `/robot/state` of a pose about `datum` with the command applied; speed, collisions
/// and the perception fields are the caller's to fill where it knows them.
pub fn robot_state(
    now_ns: u64,
    pose: Option<Pose2>,
    datum: &Datum,
    command: Command,
) -> messages::RobotState {
    let lla = pose.and_then(|p| {
        datum
            .to_geodetic(Enu {
                east_m: p.x_m,
                north_m: p.y_m,
                up_m: 0.0,
            })
            .ok()
    });
    let o = datum.origin();
    messages::RobotState {
        t_ns: now_ns,
        pose: pose.map(pose_msg),
        lat_deg: lla.map(|l| l.lat_deg),
        lon_deg: lla.map(|l| l.lon_deg),
        speed_mps: 0.0,
        command: command_msg(command),
        collisions: 0,
        perception_mode: PerceptionMode::Geometric,
        perception_note: None,
        model: None,
        datum: messages::Datum {
            lat_deg: o.lat_deg,
            lon_deg: o.lon_deg,
            alt_m: o.alt_m,
        },
    }
}

/// A camera frame for viewers: `/camera/color` as JPEG (at `quality`, re-encoded per client on
/// demand) and `/camera/depth` as a colour-mapped PNG.
pub fn frame_messages(ch: &Channels, f: &Frame, quality: u8) -> [Message; 2] {
    let t = f.t_ns;
    let variants = Arc::new(images::JpegVariants::new(
        t,
        "camera",
        f.rgb.clone(),
        f.width,
        f.height,
    ));
    let data = crate::sinks::Reencode::at_quality(&*variants, quality);
    let color = Message {
        channel: ch.camera_color,
        log_time_ns: t,
        data,
        variants: Some(variants),
    };
    thread_local! {
        static DEPTH_RGB: std::cell::RefCell<Vec<u8>> = const { std::cell::RefCell::new(Vec::new()) };
    }
    let png = DEPTH_RGB.with_borrow_mut(|depth_rgb| {
        images::depth_colours_into(&f.depth_m, depth_rgb);
        images::png_rgb(depth_rgb, f.width, f.height)
    });
    let depth = Message {
        channel: ch.camera_depth,
        log_time_ns: t,
        data: images::compressed(t, "camera", "png", png),
        variants: None,
    };
    [color, depth]
}
