//! ROS 2 messages of a bag into readings, as a live ROS 2 run receives them: the same message
//! types (`sources::ros2::msgs`), the same conversions (`sources::ros2::convert`); the readings
//! go to [`super::write`], which records them as a live run does. Stamps are the messages' own
//! header stamps (the bag's receive time for a `Twist`, which has none).

use std::collections::BTreeMap;

use anyhow::{anyhow, bail};
use nav::model::Command;
use nav::perceive::camera::{Rigid3, rigid_to_xyzw};
use serde::de::DeserializeOwned;

use super::bag::BagMessage;
use super::write::{Output, Threads, Written};
use crate::recording::Recorder;
use crate::sources::ros2::RobotConfig;
use crate::sources::ros2::convert::{
    add_transforms, attitude_from, chain, depth_from_image, gnss_from, intrinsics_from,
    rgb_from_compressed, rgb_from_image,
};
use crate::sources::ros2::link::Role;
use crate::sources::ros2::msgs::{
    CameraInfo, CompressedImage, Header, Image, Imu, NavSatFix, Odometry, TfMessage, Twist,
    TwistStamped,
};
use crate::sources::{Frame, Sensor};

/// What happened to one topic's messages.
#[derive(Debug, Clone, Default)]
pub struct TopicTally {
    pub type_name: String,
    pub messages: u64,
    pub used: u64,
    /// Reason → count of messages not used.
    pub skipped: BTreeMap<String, u64>,
}

/// A colour or depth image waiting for its partner.
#[derive(Debug)]
struct Pending<T> {
    t_ns: u64,
    width: u32,
    height: u32,
    frame_id: String,
    pixels: T,
}

/// Decodes CDR with its 4-byte encapsulation header (as rosbag2 stores it) into `T`.
pub fn decode_cdr<T: DeserializeOwned>(data: &[u8]) -> Result<T, String> {
    use byteorder::{BigEndian, LittleEndian};
    if data.len() < 4 {
        return Err(format!("{} bytes, shorter than the CDR header", data.len()));
    }
    let (header, body) = data.split_at(4);
    let r = match header[1] {
        0x01 | 0x03 => cdr_encoding::from_bytes::<T, LittleEndian>(body),
        0x00 | 0x02 => cdr_encoding::from_bytes::<T, BigEndian>(body),
        other => return Err(format!("CDR representation {other:#04x} is not plain CDR")),
    };
    r.map(|(v, _)| v)
        .map_err(|e| format!("CDR does not decode: {e}"))
}

/// Writes the raw channels of a recording from ROS 2 messages.
pub struct Converter {
    cfg: RobotConfig,
    roles: BTreeMap<String, Role>,
    out: Output,
    pub tallies: BTreeMap<String, TopicTally>,
    intrinsics: Option<(u32, u32, [f64; 4])>,
    tf: BTreeMap<String, (String, Rigid3)>,
    color: Option<Pending<Vec<u8>>>,
    depth: Option<Pending<Vec<f32>>>,
    pub first_ns: Option<u64>,
    pub last_ns: Option<u64>,
    pub frames: u64,
}

impl std::fmt::Debug for Converter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Converter")
            .field("tallies", &self.tallies)
            .finish_non_exhaustive()
    }
}

impl Converter {
    /// A converter writing into `rec` (already created) the channels a live run records, on
    /// the threads `threads` names.
    pub fn new(cfg: RobotConfig, rec: Recorder, threads: Threads) -> anyhow::Result<Self> {
        let out = Output::new(&cfg, rec, threads)?;
        let t = &cfg.topics;
        let mut roles = BTreeMap::new();
        roles.insert(t.gnss.clone(), Role::Gnss);
        roles.insert(t.imu.clone(), Role::Imu);
        roles.insert(t.color.clone(), Role::Color);
        roles.insert(t.camera_info.clone(), Role::CameraInfo);
        roles.insert(t.depth.clone(), Role::Depth);
        roles.insert(t.tf_static.clone(), Role::TfStatic);
        roles.insert("/tf".to_owned(), Role::TfStatic);
        roles.insert(t.command.clone(), Role::Command);
        if let Some(o) = &t.odometry {
            roles.insert(o.clone(), Role::Odometry);
        }
        Ok(Self {
            cfg,
            roles,
            out,
            tallies: BTreeMap::new(),
            intrinsics: None,
            tf: BTreeMap::new(),
            color: None,
            depth: None,
            first_ns: None,
            last_ns: None,
            frames: 0,
        })
    }

    /// The robot file the converter follows.
    pub fn config(&self) -> &RobotConfig {
        &self.cfg
    }

    /// Writes the import record `meta` (the writer adds what the estimator did) and closes
    /// the recording.
    pub fn finish(self, meta: BTreeMap<String, String>) -> anyhow::Result<Written> {
        self.out.finish(meta)
    }

    /// After an error: stops the writer; returns the writer's own error if it had one.
    pub fn abandon(self) -> Option<anyhow::Error> {
        self.out.abandon()
    }

    /// Writes a reading on its raw channels, with what the live pipeline derives from it.
    pub fn write(&mut self, s: Sensor) -> anyhow::Result<()> {
        let t_ns = match &s {
            Sensor::Gnss { t_ns, .. } | Sensor::Imu { t_ns, .. } | Sensor::Applied { t_ns, .. } => {
                *t_ns
            }
            Sensor::Camera(f) => {
                self.frames += 1;
                f.t_ns
            }
            Sensor::Truth(_) => return Ok(()),
        };
        self.first_ns = Some(self.first_ns.map_or(t_ns, |t| t.min(t_ns)));
        self.last_ns = Some(self.last_ns.map_or(t_ns, |t| t.max(t_ns)));
        self.out.write(s)
    }

    /// Counts a message that did not come from a bag (the layout's rows), used or not.
    pub fn count(&mut self, topic: &str, type_name: &str, used: bool) {
        let t = self
            .tallies
            .entry(topic.to_owned())
            .or_insert_with(|| TopicTally {
                type_name: type_name.to_owned(),
                ..TopicTally::default()
            });
        t.messages += 1;
        if used {
            t.used += 1;
        } else {
            *t.skipped.entry("not usable".into()).or_insert(0) += 1;
        }
    }

    fn skip(&mut self, topic: &str, why: String) {
        if let Some(t) = self.tallies.get_mut(topic) {
            *t.skipped.entry(why).or_insert(0) += 1;
        }
    }

    fn used(&mut self, topic: &str) {
        if let Some(t) = self.tallies.get_mut(topic) {
            t.used += 1;
        }
    }

    /// Takes one bag message. Errors are what makes the whole bag unusable (a topic of the
    /// wrong type, bytes that are not the type, an image we cannot convert); a message that is
    /// merely not usable (no fix, no orientation) is counted as skipped with its reason.
    pub fn push(&mut self, m: &BagMessage<'_>) -> anyhow::Result<()> {
        let tally = self
            .tallies
            .entry(m.topic.to_owned())
            .or_insert_with(|| TopicTally {
                type_name: m.type_name.to_owned(),
                ..TopicTally::default()
            });
        tally.messages += 1;
        let index = tally.messages;
        let Some(&role) = self.roles.get(m.topic) else {
            self.skip(m.topic, "not a topic of the robot file".into());
            return Ok(());
        };
        if !role.ros_types().contains(&m.type_name) {
            bail!(
                "topic {} is {} in the bag, but the robot file's {} takes {}",
                m.topic,
                if m.type_name.is_empty() {
                    "of no type"
                } else {
                    m.type_name
                },
                role.config_field(),
                role.ros_types().join(" or ")
            );
        }
        if m.encoding != "cdr" {
            bail!(
                "topic {} is serialised as `{}`; ROS 2 bags hold CDR",
                m.topic,
                m.encoding
            );
        }
        let at = |e: String| {
            anyhow!(
                "{} message {index} (bag time {} ns): {e}",
                m.topic,
                m.log_time_ns
            )
        };
        match role {
            Role::Gnss => {
                let fix: NavSatFix = decode_cdr(m.data).map_err(at)?;
                let Some(t_ns) = stamp(&fix.header) else {
                    self.skip(m.topic, "the header stamp is not a valid time".into());
                    return Ok(());
                };
                match gnss_from(&fix, self.cfg.gnss.unknown_sigma_m) {
                    Ok((fix, covariance_m2)) => {
                        self.used(m.topic);
                        self.write(Sensor::Gnss {
                            t_ns,
                            fix,
                            covariance_m2,
                        })?;
                    }
                    Err(why) => self.skip(m.topic, why),
                }
            }
            Role::Imu => {
                let imu: Imu = decode_cdr(m.data).map_err(at)?;
                let Some(t_ns) = stamp(&imu.header) else {
                    self.skip(m.topic, "the header stamp is not a valid time".into());
                    return Ok(());
                };
                match attitude_from(&imu) {
                    Ok((roll_rad, pitch_rad, yaw_rad)) => {
                        self.used(m.topic);
                        self.write(Sensor::Imu {
                            t_ns,
                            roll_rad,
                            pitch_rad,
                            yaw_rad,
                        })?;
                    }
                    Err(why) => self.skip(m.topic, why),
                }
            }
            Role::Command => {
                let (t_ns, twist) = if m.type_name.ends_with("TwistStamped") {
                    let ts: TwistStamped = decode_cdr(m.data).map_err(at)?;
                    let t = stamp(&ts.header)
                        .filter(|t| *t > 0)
                        .unwrap_or(m.log_time_ns);
                    (t, ts.twist)
                } else {
                    let tw: Twist = decode_cdr(m.data).map_err(at)?;
                    (m.log_time_ns, tw)
                };
                let command = Command {
                    v_mps: twist.linear.x,
                    omega_radps: twist.angular.z,
                };
                if command.v_mps.is_finite() && command.omega_radps.is_finite() {
                    self.used(m.topic);
                    self.write(Sensor::Applied { t_ns, command })?;
                } else {
                    self.skip(m.topic, "a command that is not finite".into());
                }
            }
            Role::CameraInfo => {
                let info: CameraInfo = decode_cdr(m.data).map_err(at)?;
                match intrinsics_from(&info) {
                    Ok(k) => {
                        self.intrinsics = Some((info.width, info.height, k));
                        self.used(m.topic);
                        self.pair()?;
                    }
                    Err(why) => self.skip(m.topic, why),
                }
            }
            Role::TfStatic => {
                let tf: TfMessage = decode_cdr(m.data).map_err(at)?;
                add_transforms(&mut self.tf, &tf);
                self.used(m.topic);
            }
            Role::Odometry => {
                let _: Odometry = decode_cdr(m.data).map_err(at)?;
                self.used(m.topic);
            }
            Role::Color => {
                let (header, rgb) = if m.type_name.ends_with("CompressedImage") {
                    let img: CompressedImage = decode_cdr(m.data).map_err(at)?;
                    let rgb = rgb_from_compressed(&img);
                    (img.header, rgb)
                } else {
                    let mut img: Image = decode_cdr(m.data).map_err(at)?;
                    let rgb = rgb_from_image(&mut img);
                    (img.header, rgb)
                };
                let (width, height, pixels) = rgb.map_err(at)?;
                let Some(t_ns) = stamp(&header) else {
                    self.skip(m.topic, "the header stamp is not a valid time".into());
                    return Ok(());
                };
                self.used(m.topic);
                if self.color.is_some() && self.depth.is_some() {
                    let why = format!("no CameraInfo on {}", self.cfg.topics.camera_info);
                    self.skip(m.topic, why);
                }
                self.color = Some(Pending {
                    t_ns,
                    width,
                    height,
                    frame_id: header.frame_id,
                    pixels,
                });
                self.pair()?;
            }
            Role::Depth => {
                let img: Image = decode_cdr(m.data).map_err(at)?;
                let depth = depth_from_image(&img).map_err(at)?;
                let Some(t_ns) = stamp(&img.header) else {
                    self.skip(m.topic, "the header stamp is not a valid time".into());
                    return Ok(());
                };
                self.used(m.topic);
                self.depth = Some(Pending {
                    t_ns,
                    width: img.width,
                    height: img.height,
                    frame_id: img.header.frame_id,
                    pixels: depth,
                });
                self.pair()?;
            }
        }
        Ok(())
    }

    /// A frame when colour and depth of the same moment are both here, as the live link pairs
    /// them (within `time.pair_tolerance_ms`).
    fn pair(&mut self) -> anyhow::Result<()> {
        let (Some(c), Some(d)) = (&self.color, &self.depth) else {
            return Ok(());
        };
        let tol_ns = (self.cfg.time.pair_tolerance_ms * 1e6) as u64;
        if c.t_ns.abs_diff(d.t_ns) > tol_ns {
            let topic = if c.t_ns < d.t_ns {
                self.color = None;
                self.cfg.topics.color.clone()
            } else {
                self.depth = None;
                self.cfg.topics.depth.clone()
            };
            self.skip(
                &topic,
                "no partner image within time.pair_tolerance_ms".into(),
            );
            return Ok(());
        }
        // A bag may hold a frame's CameraInfo just after its images: the pair waits for it
        // (and is replaced by the next pair if none comes).
        let Some((w, h, k)) = self.intrinsics else {
            return Ok(());
        };
        let (Some(c), Some(d)) = (self.color.take(), self.depth.take()) else {
            return Ok(());
        };
        let color_topic = self.cfg.topics.color.clone();
        if (c.width, c.height) != (d.width, d.height) || (c.width, c.height) != (w, h) {
            bail!(
                "image sizes differ: colour {}×{}, depth {}×{} ({}), CameraInfo {w}×{h}; the \
                 depth must be registered to the colour image",
                c.width,
                c.height,
                d.width,
                d.height,
                d.frame_id
            );
        }
        let camera = self
            .cfg
            .frames
            .camera
            .clone()
            .unwrap_or_else(|| c.frame_id.trim_start_matches('/').to_owned());
        let base = self.cfg.frames.base.trim_start_matches('/').to_owned();
        let base_from_camera = match chain(&self.tf, &base, &camera) {
            Some(t) => rigid_to_xyzw(&t),
            None => match self.cfg.base_from_camera() {
                Some(b) => b,
                None => {
                    let why = format!(
                        "no extrinsics: no transform chain {base} → {camera} yet and the robot \
                         file has no [camera]"
                    );
                    self.skip(&color_topic, why);
                    return Ok(());
                }
            },
        };
        let frame = Frame {
            t_ns: c.t_ns,
            width: c.width,
            height: c.height,
            rgb: c.pixels.into(),
            depth_m: d.pixels,
            intrinsics: k,
            base_from_camera,
        };
        self.write(Sensor::Camera(Box::new(frame)))
    }
}

fn stamp(h: &Header) -> Option<u64> {
    h.stamp.to_ns()
}
