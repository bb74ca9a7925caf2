//! Sensor data in: each reading goes to the estimator (or the perception stage) and out on
//! its topics, the raw channels included, so a recording can be re-labelled and trained on.

use bytes::Bytes;
use protocol::{PerceptionMode, messages};

use super::pose_msg;
use crate::pipeline::{Pipeline, STEP_NS, estimator};
use crate::schemas::Channels;
use crate::schemas::{self, fg};
use crate::sources::{Frame, Sensor};

impl Pipeline {
    pub(in crate::pipeline) fn on_sensor(&mut self, s: Sensor) {
        match s {
            Sensor::Gnss {
                t_ns,
                fix,
                covariance_m2,
            } => {
                if let Err(e) = self.est.push_gnss(t_ns, &fix, &covariance_m2) {
                    self.stop_reason = Some(e);
                } else {
                    self.health.gnss_ns = Some(t_ns);
                }
                let data = estimator::gnss_fix_message(t_ns, &fix, &covariance_m2);
                self.emit(self.ch.gnss_fix, t_ns, data);
                self.emit_raw(&s);
            }
            Sensor::Imu {
                t_ns,
                roll_rad,
                pitch_rad,
                yaw_rad,
            } => {
                // A non-finite attitude is refused: the map would tilt by NaN.
                if roll_rad.is_finite() && pitch_rad.is_finite() {
                    self.attitude = (roll_rad, pitch_rad);
                }
                if let Err(e) = self.est.push_yaw(t_ns, yaw_rad) {
                    self.stop_reason = Some(e);
                } else {
                    self.health.yaw_ns = Some(t_ns);
                }
                self.emit_raw(&s);
            }
            Sensor::Applied { t_ns, command } => {
                self.health.link_ns = Some(t_ns);
                if let Err(e) = self.est.push_command(t_ns, command) {
                    self.stop_reason = Some(e);
                }
                // Recorded at the control rate's resolution is enough for labelling; the
                // applied command changes only when the controller runs.
                if t_ns % 50_000_000 < STEP_NS {
                    self.emit_raw(&s);
                }
            }
            Sensor::Camera(ref frame) => {
                // A frame that repeats the last one's pixels is a frozen camera: shown and
                // recorded as it came, but not mapped, so the map ages and the robot stops.
                let digest = crate::pipeline::faults::frame_digest(frame);
                let frozen = self.frame_digest.replace(digest) == Some(digest);
                if frozen {
                    self.frozen_frames += 1;
                } else if self.params.perception == PerceptionMode::Learned {
                    // The network first, so that encoding the frame for viewers and the
                    // recorder does not age its map.
                    self.submit_learned(frame);
                }
                self.on_frame(frame);
                self.emit_raw(&s);
                if let (false, Sensor::Camera(frame)) = (frozen, s) {
                    self.last_frame = Some(frame);
                }
            }
            Sensor::Truth(t) => {
                self.truth_pose = Some(t.pose);
                self.collisions = t.collisions;
                self.speed_mps = t.speed_mps;
                let v = messages::TruthState {
                    t_ns: t.t_ns,
                    pose: pose_msg(t.pose),
                    mu: t.mu,
                    nu: t.nu,
                    collisions: t.collisions,
                    dtheta_rad: t.dtheta_rad,
                    speed_mps: t.speed_mps,
                };
                self.emit(self.ch.truth_state, t.t_ns, schemas::encode_json(&v));
            }
        }
    }

    /// A camera frame out: JPEG for viewers (re-encoded per client on demand) and the depth as
    /// a colour map.
    fn on_frame(&mut self, f: &Frame) {
        for m in estimator::frame_messages(&self.ch, f, self.params.camera_quality) {
            self.emit_msg(&m);
        }
    }

    /// The raw channels of a reading (what `wayfaster label` and training read back).
    fn emit_raw(&mut self, s: &Sensor) {
        for (channel, t_ns, data) in raw_messages(&self.ch, s) {
            self.emit(channel, t_ns, data);
        }
    }
}

/// The raw-channel messages of one reading, as (channel, log time ns, payload): `/raw/gnss`,
/// `/raw/imu`, `/raw/command` (JSON) and, for a frame, `/raw/camera/{color,depth,calibration,
/// extrinsic}` (RGB8, depth in mm, calibration, extrinsic). A live or simulated run and
/// `wayfaster import` both write these, so every recording labels and trains the same way.
pub fn raw_messages(ch: &Channels, s: &Sensor) -> Vec<(u32, u64, Bytes)> {
    match s {
        Sensor::Gnss {
            t_ns,
            fix,
            covariance_m2,
        } => {
            let raw = messages::RawGnss {
                t_ns: *t_ns,
                lat_deg: fix.lat_deg,
                lon_deg: fix.lon_deg,
                alt_m: fix.alt_m,
                covariance_enu_m2: *covariance_m2,
            };
            vec![(ch.raw_gnss, *t_ns, schemas::encode_json(&raw))]
        }
        Sensor::Imu {
            t_ns,
            roll_rad,
            pitch_rad,
            yaw_rad,
        } => {
            let raw = messages::RawImu {
                t_ns: *t_ns,
                roll_rad: *roll_rad,
                pitch_rad: *pitch_rad,
                yaw_rad: *yaw_rad,
            };
            vec![(ch.raw_imu, *t_ns, schemas::encode_json(&raw))]
        }
        Sensor::Applied { t_ns, command } => {
            let raw = messages::RawCommand {
                t_ns: *t_ns,
                v_mps: command.v_mps,
                omega_radps: command.omega_radps,
            };
            vec![(ch.raw_command, *t_ns, schemas::encode_json(&raw))]
        }
        Sensor::Camera(f) => raw_frame(ch, f),
        Sensor::Truth(_) => Vec::new(),
    }
}

fn raw_frame(ch: &Channels, f: &Frame) -> Vec<(u32, u64, Bytes)> {
    let t = f.t_ns;
    let mut out = Vec::with_capacity(4);
    let raw = fg::RawImage {
        timestamp: Some(schemas::stamp(t)),
        frame_id: "camera".into(),
        width: f.width,
        height: f.height,
        encoding: "rgb8".into(),
        step: 3 * f.width,
        data: f.rgb.clone(),
    };
    out.push((ch.raw_color, t, schemas::encode_proto(&raw)));
    // Rounded to the millimetre: depth is never negative, so adding a half and truncating is
    // rounding (and a NaN becomes 0).
    let mut mm = Vec::with_capacity(2 * f.depth_m.len());
    for d in &f.depth_m {
        mm.extend_from_slice(&((d * 1000.0 + 0.5).clamp(0.0, 65535.0) as u16).to_le_bytes());
    }
    let raw = fg::RawImage {
        timestamp: Some(schemas::stamp(t)),
        frame_id: "camera".into(),
        width: f.width,
        height: f.height,
        encoding: "16UC1".into(),
        step: 2 * f.width,
        data: Bytes::from(mm),
    };
    out.push((ch.raw_depth, t, schemas::encode_proto(&raw)));
    let [fx, fy, cx, cy] = f.intrinsics;
    let cal = fg::CameraCalibration {
        timestamp: Some(schemas::stamp(t)),
        frame_id: "camera".into(),
        width: f.width,
        height: f.height,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: vec![fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    };
    out.push((ch.raw_calibration, t, schemas::encode_proto(&cal)));
    let (tr, q) = f.base_from_camera;
    let ext = fg::FrameTransform {
        timestamp: Some(schemas::stamp(t)),
        parent_frame_id: "base_link".into(),
        child_frame_id: "camera".into(),
        translation: Some(fg::Vector3 {
            x: tr[0],
            y: tr[1],
            z: tr[2],
        }),
        rotation: Some(fg::Quaternion {
            x: q[0],
            y: q[1],
            z: q[2],
            w: q[3],
        }),
    };
    out.push((ch.raw_extrinsic, t, schemas::encode_proto(&ext)));
    out
}
