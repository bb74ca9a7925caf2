//! [`Ros2Source`]: a robot on ROS 2 behind the pipeline's [`Source`] trait. Each step it takes
//! what has arrived on the configured topics (never waiting), checks it (types, stamps,
//! encodings, fixes), turns it into [`Sensor`]s on the wall clock (ns since the Unix epoch,
//! header stamps kept), pairs colour and depth with the `CameraInfo` and the extrinsics into
//! frames, and sends the pipeline's command on the command topic at the configured rate. The
//! command is held at zero while a required sensor is silent or refused, and zeros are sent
//! several times on every stop and when the source is dropped (shutdown).

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant, SystemTime};

use nav::geo::{Datum, LatLonAlt};
use nav::map::{BevGrid, BevMap};
use nav::model::{Command, Pose2};
use nav::perceive::Rigid3;
use nav::perceive::camera::rigid_to_xyzw;
use ros2_client::ros2::QosPolicies;
use ros2_client::{Context, MessageInfo, Node, Publisher, Subscription};

use super::config::{CommandType, RobotConfig};
use super::convert::{
    add_transforms, attitude_from, chain, depth_from_image, gnss_from, intrinsics_from,
    rgb_from_compressed, rgb_from_image,
};
use super::link::{Role, TopicSnapshot, TopicStats, check_stamp};
use super::msgs::{
    self, CameraInfo, CompressedImage, Header, Image, Imu, NavSatFix, Odometry, RosType, TfMessage,
    Twist, TwistStamped,
};
use super::{LinkError, command_qos, qos_mismatch, sensor_qos, tf_static_qos};
use crate::sources::{Frame, Sensor, Source};

/// Applied commands go to the estimator at this period (the sim's 50 Hz).
const APPLIED_PERIOD_NS: u64 = 20_000_000;
/// Discovered types are compared with the expected ones this often.
const TYPE_CHECK_PERIOD: Duration = Duration::from_secs(1);
/// At most this many messages are taken from one topic per step (a flood cannot stall the
/// loop; the rest wait for the next step or are replaced, keep-last).
const MAX_TAKE_PER_STEP: usize = 64;

/// Nanoseconds since the Unix epoch now.
pub fn wall_ns() -> u64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

enum ColorSub {
    Raw(Subscription<Image>),
    Jpeg(Subscription<CompressedImage>),
}

enum CommandPub {
    Twist(Publisher<Twist>),
    Stamped(Publisher<TwistStamped>),
}

/// A decoded colour image (width, height, packed RGB8) or why it could not be.
type Decoded = Result<(u32, u32, Vec<u8>), String>;

/// A colour or depth image waiting for its partner.
struct Pending<T> {
    t_ns: u64,
    width: u32,
    height: u32,
    frame_id: String,
    pixels: Vec<T>,
    received: Instant,
}

/// The live ROS 2 robot.
#[allow(missing_debug_implementations)] // It holds DDS entities, which have no Debug.
pub struct Ros2Source {
    cfg: RobotConfig,
    datum: Datum,
    ctx: Context,
    _node: Node,
    gnss: Subscription<NavSatFix>,
    imu: Subscription<Imu>,
    color: ColorSub,
    info: Subscription<CameraInfo>,
    depth: Subscription<Image>,
    odometry: Option<Subscription<Odometry>>,
    tf_static: Subscription<TfMessage>,
    command: CommandPub,
    /// Statistics in [`Role`] order; the odometry row only when configured.
    stats: Vec<TopicStats>,
    /// Width, height and `[fx, fy, cx, cy]` of the latest usable `CameraInfo`.
    intrinsics: Option<(u32, u32, [f64; 4])>,
    /// child frame → (parent frame, parent_from_child) from `/tf_static`.
    tf: BTreeMap<String, (String, Rigid3)>,
    color_pending: Option<Pending<u8>>,
    depth_pending: Option<Pending<f32>>,
    last_sent: Option<(Instant, Command)>,
    /// When the next command is due (a fixed schedule at the file's rate).
    next_due: Option<Instant>,
    zeros_owed: u32,
    last_applied_ns: u64,
    applied: Command,
    last_type_check: Option<Instant>,
    /// Why commands are held at zero now, if they are.
    hold: Option<String>,
    /// When each of the latest frames was received (colour receipt), for `wayfaster bench link`.
    frame_receipts: Vec<(u64, Instant)>,
}

impl Ros2Source {
    /// Joins the DDS domain, subscribes to the robot's topics and advertises the command topic;
    /// without a `[datum]` in the file it waits for the first usable fix (up to the file's
    /// `time.startup_timeout_s`).
    pub fn new(cfg: RobotConfig) -> Result<Self, LinkError> {
        Self::on_domain(cfg, super::domain_id()?)
    }

    /// As [`Ros2Source::new`], on a given DDS domain instead of `ROS_DOMAIN_ID`'s.
    pub fn on_domain(cfg: RobotConfig, domain: u16) -> Result<Self, LinkError> {
        let (ctx, mut node) = super::open_node_on("wayfaster", domain)?;
        let t = cfg.topics.clone();
        let gnss = super::subscription::<NavSatFix>(&mut node, &t.gnss, sensor_qos(10))?;
        let imu = super::subscription::<Imu>(&mut node, &t.imu, sensor_qos(20))?;
        let color = if t.color_compressed {
            ColorSub::Jpeg(super::subscription::<CompressedImage>(
                &mut node,
                &t.color,
                sensor_qos(2),
            )?)
        } else {
            ColorSub::Raw(super::subscription::<Image>(
                &mut node,
                &t.color,
                sensor_qos(2),
            )?)
        };
        let info = super::subscription::<CameraInfo>(&mut node, &t.camera_info, sensor_qos(2))?;
        let depth = super::subscription::<Image>(&mut node, &t.depth, sensor_qos(2))?;
        let odometry = match &t.odometry {
            Some(o) => Some(super::subscription::<Odometry>(
                &mut node,
                o,
                sensor_qos(10),
            )?),
            None => None,
        };
        let tf_static = super::subscription::<TfMessage>(&mut node, &t.tf_static, tf_static_qos())?;
        let command = match cfg.command.kind {
            CommandType::Twist => {
                CommandPub::Twist(super::publisher(&mut node, &t.command, command_qos())?)
            }
            CommandType::TwistStamped => {
                CommandPub::Stamped(super::publisher(&mut node, &t.command, command_qos())?)
            }
        };
        let color_type = if t.color_compressed {
            CompressedImage::dds_name()
        } else {
            Image::dds_name()
        };
        let command_type = match cfg.command.kind {
            CommandType::Twist => Twist::dds_name(),
            CommandType::TwistStamped => TwistStamped::dds_name(),
        };
        let mut stats = vec![
            TopicStats::new(Role::Gnss, &t.gnss, NavSatFix::dds_name()),
            TopicStats::new(Role::Imu, &t.imu, Imu::dds_name()),
            TopicStats::new(Role::Color, &t.color, color_type),
            TopicStats::new(Role::CameraInfo, &t.camera_info, CameraInfo::dds_name()),
            TopicStats::new(Role::Depth, &t.depth, Image::dds_name()),
            TopicStats::new(Role::TfStatic, &t.tf_static, TfMessage::dds_name()),
            TopicStats::new(Role::Command, &t.command, command_type),
        ];
        if let Some(o) = &t.odometry {
            stats.push(TopicStats::new(Role::Odometry, o, Odometry::dds_name()));
        }
        // Replaced below, before the source is handed out.
        let placeholder = LatLonAlt::new(0.0, 0.0, 0.0)
            .and_then(Datum::new)
            .map_err(|e| LinkError::Datum(e.to_string()))?;
        let mut src = Self {
            datum: placeholder,
            ctx,
            _node: node,
            gnss,
            imu,
            color,
            info,
            depth,
            odometry,
            tf_static,
            command,
            stats,
            intrinsics: None,
            tf: BTreeMap::new(),
            color_pending: None,
            depth_pending: None,
            last_sent: None,
            next_due: None,
            zeros_owed: 0,
            last_applied_ns: 0,
            applied: Command::STOP,
            last_type_check: None,
            hold: None,
            frame_receipts: Vec::new(),
            cfg,
        };
        src.datum = match src.cfg.datum {
            Some(d) => LatLonAlt::new(d.lat_deg, d.lon_deg, d.alt_m)
                .and_then(Datum::new)
                .map_err(|e| LinkError::Datum(e.to_string()))?,
            None => src.wait_for_datum()?,
        };
        Ok(src)
    }

    /// Reads the robot file and builds the source.
    pub fn from_path(path: &Path) -> anyhow::Result<Self> {
        let cfg = RobotConfig::from_path(path)?;
        Ok(Self::new(cfg)?)
    }

    fn wait_for_datum(&mut self) -> Result<Datum, LinkError> {
        let timeout_s = self.cfg.time.startup_timeout_s;
        let started = Instant::now();
        while started.elapsed().as_secs_f64() < timeout_s {
            for s in self.take_gnss() {
                if let Sensor::Gnss { fix, .. } = s {
                    return Datum::new(fix).map_err(|e| LinkError::Datum(e.to_string()));
                }
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        Err(LinkError::NoDatum {
            topic: self.cfg.topics.gnss.clone(),
            timeout_s,
            why: self.stats[0]
                .problem
                .clone()
                .unwrap_or_else(|| "no message arrived".into()),
        })
    }

    fn stat(&mut self, role: Role) -> &mut TopicStats {
        let i = self.stats.iter().position(|s| s.role == role).unwrap_or(0);
        &mut self.stats[i]
    }

    fn silent_after(&self) -> Duration {
        Duration::from_secs_f64(self.cfg.time.silent_after_ms * 1e-3)
    }

    /// Checks the header of a message just read on `role`'s topic; `None` (and a refusal)
    /// when it is not usable. `ordered` also refuses a stamp older than the last one.
    fn stamp(&mut self, role: Role, header: &Header, ordered: bool) -> Option<u64> {
        let max_lag = Duration::from_secs_f64(self.cfg.time.max_lag_ms * 1e-3);
        let max_future = Duration::from_secs_f64(self.cfg.time.max_future_ms * 1e-3);
        let now = wall_ns();
        let st = self.stat(role);
        let previous = if ordered { st.last_stamp_ns } else { None };
        match check_stamp(header.stamp.to_ns(), now, previous, max_lag, max_future) {
            Ok(t) => Some(t),
            Err(why) => {
                st.refused(why);
                None
            }
        }
    }

    /// Takes from a subscription: each message with its info, or the decode error recorded.
    fn take_all<M: RosType>(sub: &Subscription<M>, st: &mut TopicStats) -> Vec<(M, MessageInfo)> {
        let mut out = Vec::new();
        for _ in 0..MAX_TAKE_PER_STEP {
            match sub.take() {
                Ok(Some((m, info))) => {
                    st.read(info.sequence_number());
                    out.push((m, info));
                }
                Ok(None) => break,
                Err(e) => {
                    st.received += 1;
                    st.refused(format!(
                        "could not decode a message as {}: {e:?}",
                        st.type_name
                    ));
                }
            }
        }
        out
    }

    fn take_gnss(&mut self) -> Vec<Sensor> {
        let i = self
            .stats
            .iter()
            .position(|s| s.role == Role::Gnss)
            .unwrap_or(0);
        let msgs = Self::take_all(&self.gnss, &mut self.stats[i]);
        let mut out = Vec::new();
        for (m, _) in msgs {
            let Some(t_ns) = self.stamp(Role::Gnss, &m.header, true) else {
                continue;
            };
            let sigma = self.cfg.gnss.unknown_sigma_m;
            match gnss_from(&m, sigma) {
                Ok((fix, covariance_m2)) => {
                    self.stat(Role::Gnss).used(Instant::now(), Some(t_ns));
                    out.push(Sensor::Gnss {
                        t_ns,
                        fix,
                        covariance_m2,
                    });
                }
                Err(why) => self.stat(Role::Gnss).refused(why),
            }
        }
        out
    }

    fn take_imu(&mut self, out: &mut Vec<Sensor>) {
        let i = self
            .stats
            .iter()
            .position(|s| s.role == Role::Imu)
            .unwrap_or(0);
        for (m, _) in Self::take_all(&self.imu, &mut self.stats[i]) {
            let Some(t_ns) = self.stamp(Role::Imu, &m.header, true) else {
                continue;
            };
            match attitude_from(&m) {
                Ok((roll_rad, pitch_rad, yaw_rad)) => {
                    self.stat(Role::Imu).used(Instant::now(), Some(t_ns));
                    out.push(Sensor::Imu {
                        t_ns,
                        roll_rad,
                        pitch_rad,
                        yaw_rad,
                    });
                }
                Err(why) => self.stat(Role::Imu).refused(why),
            }
        }
    }

    /// Compares the endpoints DDS discovery found on our topics with what we expect: a
    /// writer (or, on the command topic, a reader) of another type is a fault of the topic
    /// until it goes away, and a sensor topic nobody publishes is said to be so.
    fn check_types(&mut self) {
        let now = Instant::now();
        if self
            .last_type_check
            .is_some_and(|t| now.duration_since(t) < TYPE_CHECK_PERIOD)
        {
            return;
        }
        self.last_type_check = Some(now);
        let dp = self.ctx.domain_participant();
        // (DDS topic name, type name, QoS) of every remote writer and reader.
        let writers: Vec<(String, String, QosPolicies)> = dp
            .discovered_writers()
            .into_iter()
            .map(|w| {
                let t = w.publication_topic_data;
                let qos = t.qos();
                (t.topic_name, t.type_name, qos)
            })
            .collect();
        let readers: Vec<(String, String, QosPolicies)> = dp
            .discovered_readers()
            .into_iter()
            .map(|r| {
                let t = r.subscription_topic_data;
                (t.topic_name().clone(), t.type_name().clone(), t.qos())
            })
            .collect();
        for st in &mut self.stats {
            let dds_name = format!("rt/{}", st.topic.trim_start_matches('/'));
            let command = st.role == Role::Command;
            let ends = if command { &readers } else { &writers };
            let on_topic: Vec<&(String, String, QosPolicies)> =
                ends.iter().filter(|(t, _, _)| *t == dds_name).collect();
            let mut others: Vec<&str> = on_topic
                .iter()
                .filter(|(_, ty, _)| *ty != st.type_name)
                .map(|(_, ty, _)| ty.as_str())
                .collect();
            others.dedup();
            st.fault = (!others.is_empty()).then(|| {
                format!(
                    "wrong message type: a {} on this topic has {}, expected {}",
                    if command { "subscriber" } else { "publisher" },
                    others.join(", "),
                    st.type_name
                )
            });
            if st.fault.is_none() {
                st.fault = qos_mismatch(st.role, &on_topic);
            }
            st.peers = Some(on_topic.len());
        }
    }

    /// Why a mission may not run now: each missing kind of data with its topic's reason.
    fn missing(&self) -> Vec<String> {
        let now = Instant::now();
        let silent = self.silent_after();
        let mut out: Vec<String> = Vec::new();
        for st in &self.stats {
            let Some(what) = st.role.needed_for() else {
                continue;
            };
            if let Some(why) = st.unusable(now, silent) {
                out.push(format!("{what} missing ({why})"));
            }
        }
        if self.intrinsics.is_none() && !out.iter().any(|m| m.starts_with("camera")) {
            out.push(format!(
                "camera missing ({}: no usable CameraInfo)",
                self.cfg.topics.camera_info
            ));
        }
        out
    }

    /// Sends `cmd` (clamped to the file's limits) when the period has passed or it just
    /// became zero; owes `zero_repeats` zeros after every stop.
    fn send(&mut self, cmd: Command) {
        let c = &self.cfg.command;
        let mut cmd = Command {
            v_mps: cmd.v_mps.clamp(-c.max_speed_mps, c.max_speed_mps),
            omega_radps: cmd
                .omega_radps
                .clamp(-c.max_yaw_rate_radps, c.max_yaw_rate_radps),
        };
        if !(cmd.v_mps.is_finite() && cmd.omega_radps.is_finite()) {
            cmd = Command::STOP;
        }
        let now = Instant::now();
        let period = Duration::from_secs_f64(1.0 / c.rate_hz);
        let is_zero = cmd.v_mps == 0.0 && cmd.omega_radps == 0.0;
        let was_moving = self
            .last_sent
            .is_some_and(|(_, p)| p.v_mps != 0.0 || p.omega_radps != 0.0);
        if is_zero && was_moving {
            self.zeros_owed = c.zero_repeats;
        }
        let due = self.next_due.is_none_or(|t| now >= t);
        let owed = is_zero && self.zeros_owed > 0;
        if !(due || owed) {
            return;
        }
        if due {
            // On schedule, unless the loop fell a whole period behind: then from now.
            let base = self
                .next_due
                .filter(|t| now.saturating_duration_since(*t) < period)
                .unwrap_or(now);
            self.next_due = Some(base + period);
        }
        if owed {
            self.zeros_owed -= 1;
        }
        self.publish(cmd);
        self.last_sent = Some((now, cmd));
        self.applied = cmd;
    }

    fn publish(&mut self, cmd: Command) {
        let twist = Twist {
            linear: msgs::Vector3 {
                x: cmd.v_mps,
                y: 0.0,
                z: 0.0,
            },
            angular: msgs::Vector3 {
                x: 0.0,
                y: 0.0,
                z: cmd.omega_radps,
            },
        };
        let result = match &self.command {
            CommandPub::Twist(p) => p.publish(twist).map_err(|e| format!("{e:?}")),
            CommandPub::Stamped(p) => p
                .publish(TwistStamped {
                    header: Header {
                        stamp: msgs::Time::from_ns(wall_ns()),
                        frame_id: self.cfg.frames.base.clone(),
                    },
                    twist,
                })
                .map_err(|e| format!("{e:?}")),
        };
        let st = self.stat(Role::Command);
        st.read(st.received as i64 + 1);
        match result {
            Ok(()) => st.used(Instant::now(), None),
            Err(e) => st.refused(format!("sending failed: {e}")),
        }
    }

    /// The link's figures per topic now (the console's link panel).
    pub fn snapshot(&mut self) -> Vec<TopicSnapshot> {
        let now = Instant::now();
        let silent = self.silent_after();
        self.stats
            .iter_mut()
            .map(|s| s.snapshot(now, silent))
            .collect()
    }

    /// Why the commands are held at zero now, if they are.
    pub fn hold_reason(&self) -> Option<&str> {
        self.hold.as_deref()
    }

    /// Receipt instants of the latest frames by their stamp (for `wayfaster bench link`).
    pub fn frame_receipt(&self, t_ns: u64) -> Option<Instant> {
        self.frame_receipts
            .iter()
            .find(|(t, _)| *t == t_ns)
            .map(|(_, i)| *i)
    }
}

impl Drop for Ros2Source {
    /// Shutdown: the robot is told to stop, several times, so one lost packet cannot leave it
    /// moving.
    fn drop(&mut self) {
        for _ in 0..self.cfg.command.zero_repeats {
            self.publish(Command::STOP);
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Source for Ros2Source {
    fn scenario(&self) -> &str {
        &self.cfg.robot.name
    }

    fn robot(&self) -> &str {
        &self.cfg.robot.profile
    }

    fn profile(&self) -> ::sim::RobotProfile {
        self.cfg.profile()
    }

    fn datum(&self) -> Datum {
        self.datum
    }

    fn default_waypoints(&self) -> Vec<LatLonAlt> {
        Vec::new()
    }

    fn now_ns(&self) -> u64 {
        wall_ns()
    }

    fn step(&mut self, command: Command, _dt_ns: u64) -> Vec<Sensor> {
        self.check_types();
        let mut out = self.take_gnss();
        self.take_imu(&mut out);
        self.take_camera();
        if let Some(f) = self.pair() {
            out.push(Sensor::Camera(Box::new(f)));
        }
        let missing = self.missing();
        self.hold = (!missing.is_empty()).then(|| missing.join("; "));
        let cmd = if self.hold.is_some() {
            Command::STOP
        } else {
            command
        };
        self.send(cmd);
        let now = wall_ns();
        if now >= self.last_applied_ns + APPLIED_PERIOD_NS {
            self.last_applied_ns = now;
            out.push(Sensor::Applied {
                t_ns: now,
                command: self.applied,
            });
        }
        // Sensors of one step go to the pipeline in time order.
        out.sort_by_key(sensor_time);
        out
    }

    fn truth_map(&self, _pose: Pose2, _ego: &BevGrid) -> Option<BevMap> {
        None
    }

    fn describe(&self) -> String {
        format!(
            "ROS 2 robot {} ({}) on DDS domain {}",
            self.cfg.robot.name,
            self.cfg.robot.profile,
            self.ctx.domain_id()
        )
    }

    fn live(&self) -> bool {
        true
    }

    fn link(&mut self, t_ns: u64) -> Option<protocol::messages::RobotLink> {
        let missing = self.missing();
        let topics = self
            .snapshot()
            .into_iter()
            .map(|t| protocol::messages::LinkTopic {
                role: t.role.to_owned(),
                topic: t.topic,
                type_name: t.type_name,
                required: t.required,
                rate_hz: t.rate_hz,
                age_s: t.age_s,
                received: t.received,
                dropped: t.dropped,
                refused: t.refused,
                status: t.status.to_owned(),
                problem: t.problem,
            })
            .collect();
        Some(protocol::messages::RobotLink {
            t_ns,
            source: self.describe(),
            ready: missing.is_empty(),
            missing,
            hold: self.hold.clone(),
            topics,
        })
    }

    fn ready(&self) -> Result<(), String> {
        let missing = self.missing();
        if missing.is_empty() {
            Ok(())
        } else {
            Err(missing.join("; "))
        }
    }
}

fn sensor_time(s: &Sensor) -> u64 {
    match s {
        Sensor::Gnss { t_ns, .. } | Sensor::Imu { t_ns, .. } | Sensor::Applied { t_ns, .. } => {
            *t_ns
        }
        Sensor::Camera(f) => f.t_ns,
        Sensor::Truth(t) => t.t_ns,
    }
}

mod camera;

#[cfg(test)]
mod tests;
