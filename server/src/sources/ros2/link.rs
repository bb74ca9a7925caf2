//! Per-topic statistics of the live link: messages received and used, the rate over the last
//! seconds, the age of the latest usable message, drops (gaps in the publisher's sequence
//! numbers) and refusals (messages read but not used), and the latest problem in words. Time is
//! passed in, so the rules are tested without waiting.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// The rate is counted over this window.
const RATE_WINDOW: Duration = Duration::from_secs(2);

/// What a topic is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// GNSS fixes.
    Gnss,
    /// The IMU (heading).
    Imu,
    /// The colour image.
    Color,
    /// The colour camera's calibration.
    CameraInfo,
    /// The depth image.
    Depth,
    /// Wheel or leg odometry (optional).
    Odometry,
    /// The static transforms.
    TfStatic,
    /// The commands we send.
    Command,
}

impl Role {
    /// Its short name on the link panel.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Gnss => "gnss",
            Self::Imu => "imu",
            Self::Color => "color",
            Self::CameraInfo => "camera_info",
            Self::Depth => "depth",
            Self::Odometry => "odometry",
            Self::TfStatic => "tf_static",
            Self::Command => "command",
        }
    }

    /// The robot file's field that names its topic.
    pub fn config_field(self) -> &'static str {
        match self {
            Self::Gnss => "topics.gnss",
            Self::Imu => "topics.imu",
            Self::Color => "topics.color",
            Self::CameraInfo => "topics.camera_info",
            Self::Depth => "topics.depth",
            Self::Odometry => "topics.odometry",
            Self::TfStatic => "topics.tf_static",
            Self::Command => "topics.command",
        }
    }

    /// The ROS 2 types it takes, as a bag names them (`package/msg/Name`).
    pub fn ros_types(self) -> &'static [&'static str] {
        match self {
            Self::Gnss => &["sensor_msgs/msg/NavSatFix"],
            Self::Imu => &["sensor_msgs/msg/Imu"],
            Self::Color => &["sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"],
            Self::CameraInfo => &["sensor_msgs/msg/CameraInfo"],
            Self::Depth => &["sensor_msgs/msg/Image"],
            Self::Odometry => &["nav_msgs/msg/Odometry"],
            Self::TfStatic => &["tf2_msgs/msg/TFMessage"],
            Self::Command => &["geometry_msgs/msg/Twist", "geometry_msgs/msg/TwistStamped"],
        }
    }

    /// What a mission misses without it (`None`: it is not required).
    pub fn needed_for(self) -> Option<&'static str> {
        match self {
            Self::Gnss => Some("GNSS"),
            Self::Imu => Some("heading"),
            Self::Color | Self::CameraInfo | Self::Depth => Some("camera"),
            Self::Odometry | Self::TfStatic | Self::Command => None,
        }
    }
}

/// One topic's statistics.
#[derive(Debug, Clone)]
pub struct TopicStats {
    /// What it is for.
    pub role: Role,
    /// The ROS topic name.
    pub topic: String,
    /// The DDS type name we expect on it.
    pub type_name: String,
    /// Messages read (or, for the command, sent).
    pub received: u64,
    /// Messages used.
    pub used: u64,
    /// Messages the publisher sent that never arrived (sequence gaps).
    pub dropped: u64,
    /// Messages read but not used (stale, from the future, out of order, bad content).
    pub refused: u64,
    /// The latest problem, in words; cleared by the next usable message.
    pub problem: Option<String>,
    /// A problem that holds until it is fixed elsewhere (a wrong type on the topic).
    pub fault: Option<String>,
    /// How many remote publishers (subscribers, for the command) discovery found on the
    /// topic; `None` before the first look.
    pub peers: Option<usize>,
    last_used: Option<Instant>,
    last_seq: Option<i64>,
    /// The stamp of the latest usable message (ns since the epoch).
    pub last_stamp_ns: Option<u64>,
    recent: VecDeque<Instant>,
}

/// The figures of one topic at one moment, for the console and the logs.
#[derive(Debug, Clone, PartialEq)]
pub struct TopicSnapshot {
    /// Its role's name.
    pub role: &'static str,
    /// The topic.
    pub topic: String,
    /// The expected type.
    pub type_name: String,
    /// Whether a mission needs it.
    pub required: bool,
    /// Usable messages per second over the last two seconds.
    pub rate_hz: f64,
    /// Time since the latest usable message, `None` before the first.
    pub age_s: Option<f64>,
    /// Messages read.
    pub received: u64,
    /// Sequence gaps.
    pub dropped: u64,
    /// Read but not used.
    pub refused: u64,
    /// `ok`, `silent`, `stale` or `error`.
    pub status: &'static str,
    /// What is wrong, in words.
    pub problem: Option<String>,
}

impl TopicStats {
    /// A topic with nothing received yet.
    pub fn new(role: Role, topic: &str, type_name: String) -> Self {
        Self {
            role,
            topic: topic.to_owned(),
            type_name,
            received: 0,
            used: 0,
            dropped: 0,
            refused: 0,
            problem: None,
            fault: None,
            peers: None,
            last_used: None,
            last_seq: None,
            last_stamp_ns: None,
            recent: VecDeque::new(),
        }
    }

    /// A message was read, with the publisher's sequence number.
    pub fn read(&mut self, seq: i64) {
        self.received += 1;
        if let Some(last) = self.last_seq
            && seq > last + 1
        {
            self.dropped += (seq - last - 1) as u64;
        }
        // A lower number is a new publisher (or a restarted one): counting starts again.
        self.last_seq = Some(seq);
    }

    /// The message read last was used.
    pub fn used(&mut self, now: Instant, stamp_ns: Option<u64>) {
        self.used += 1;
        self.last_used = Some(now);
        if stamp_ns.is_some() {
            self.last_stamp_ns = stamp_ns;
        }
        self.problem = None;
        self.recent.push_back(now);
        self.trim(now);
    }

    /// The message read last was not used, for `why`.
    pub fn refused(&mut self, why: String) {
        self.refused += 1;
        self.problem = Some(why);
    }

    fn trim(&mut self, now: Instant) {
        while self
            .recent
            .front()
            .is_some_and(|t| now.saturating_duration_since(*t) > RATE_WINDOW)
        {
            self.recent.pop_front();
        }
    }

    /// Whether the topic is `/tf_static`: its transforms are sent once (latched), so silence
    /// after them is normal.
    fn is_static(&self) -> bool {
        self.role == Role::TfStatic
    }

    /// Time since the last usable message.
    pub fn age(&self, now: Instant) -> Option<Duration> {
        self.last_used.map(|t| now.saturating_duration_since(t))
    }

    /// Why a mission may not rely on this topic now (`None`: it is fine), given how long
    /// silence may last.
    pub fn unusable(&self, now: Instant, silent_after: Duration) -> Option<String> {
        if let Some(f) = &self.fault {
            return Some(format!("{}: {f}", self.topic));
        }
        match self.age(now) {
            None => Some(match (&self.problem, self.peers) {
                (Some(p), _) => format!("{}: {p}", self.topic),
                (None, Some(0)) => format!(
                    "{}: no publisher of this topic was discovered (check the name in the robot \
                     file and ROS_DOMAIN_ID)",
                    self.topic
                ),
                (None, _) => format!("{}: no message yet", self.topic),
            }),
            Some(a) if a > silent_after && !self.is_static() => Some(match &self.problem {
                Some(p) => format!(
                    "{}: nothing usable for {:.1} s ({p})",
                    self.topic,
                    a.as_secs_f64()
                ),
                None => format!("{}: silent for {:.1} s", self.topic, a.as_secs_f64()),
            }),
            Some(_) => None,
        }
    }

    /// The figures now.
    pub fn snapshot(&mut self, now: Instant, silent_after: Duration) -> TopicSnapshot {
        self.trim(now);
        let age = self.age(now);
        let rate_hz = match (self.recent.front(), self.recent.len()) {
            (Some(first), n) if n >= 2 => {
                let span = now.saturating_duration_since(*first).as_secs_f64();
                if span > 0.0 {
                    (n - 1) as f64 / span
                } else {
                    0.0
                }
            }
            _ => 0.0,
        };
        let status = if self.fault.is_some() {
            "error"
        } else if age.is_none_or(|a| a > silent_after && !self.is_static()) {
            if self.problem.is_some() {
                "stale"
            } else {
                "silent"
            }
        } else {
            "ok"
        };
        TopicSnapshot {
            role: self.role.as_str(),
            topic: self.topic.clone(),
            type_name: self.type_name.clone(),
            required: self.role.needed_for().is_some(),
            rate_hz,
            age_s: age.map(|a| a.as_secs_f64()),
            received: self.received,
            dropped: self.dropped,
            refused: self.refused,
            status,
            problem: self
                .fault
                .clone()
                .or_else(|| self.problem.clone())
                .or_else(|| {
                    (self.peers == Some(0) && self.role != Role::Command)
                        .then(|| "no publisher of this topic was discovered".to_owned())
                }),
        }
    }
}

/// Checks a header stamp against the receive time (both ns since the epoch) and the stamp
/// before it; returns the stamp or why it is not usable.
pub fn check_stamp(
    stamp_ns: Option<u64>,
    now_ns: u64,
    previous_ns: Option<u64>,
    max_lag: Duration,
    max_future: Duration,
) -> Result<u64, String> {
    let Some(t) = stamp_ns else {
        return Err("the header stamp is not a valid time".into());
    };
    if t == 0 {
        return Err("the header stamp is zero (unstamped data)".into());
    }
    if t > now_ns.saturating_add(max_future.as_nanos() as u64) {
        return Err(format!(
            "stamp from the future: {:.0} ms ahead of the receive time (limit {:.0} ms; are the \
             clocks synchronized?)",
            (t - now_ns) as f64 * 1e-6,
            max_future.as_secs_f64() * 1e3
        ));
    }
    let lag_ns = now_ns.saturating_sub(t);
    if lag_ns > max_lag.as_nanos() as u64 {
        return Err(format!(
            "stale: stamp {:.0} ms behind the receive time (limit {:.0} ms)",
            lag_ns as f64 * 1e-6,
            max_lag.as_secs_f64() * 1e3
        ));
    }
    if let Some(p) = previous_ns
        && t < p
    {
        return Err(format!(
            "stamp went backwards by {:.1} ms",
            (p - t) as f64 * 1e-6
        ));
    }
    Ok(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn check(stamp: u64, previous: Option<u64>) -> Result<u64, String> {
        check_stamp(
            Some(stamp),
            10_000 * MS,
            previous,
            Duration::from_millis(500),
            Duration::from_millis(100),
        )
    }

    #[test]
    fn stamps_late_early_backwards_or_zero_are_refused_with_a_reason() {
        assert_eq!(check(9_900 * MS, None), Ok(9_900 * MS));
        assert_eq!(check(10_050 * MS, None), Ok(10_050 * MS));
        assert!(check(9_000 * MS, None).is_err_and(|e| e.starts_with("stale")));
        assert!(check(10_500 * MS, None).is_err_and(|e| e.contains("future")));
        assert!(check(9_900 * MS, Some(9_950 * MS)).is_err_and(|e| e.contains("backwards")));
        assert!(check(0, None).is_err_and(|e| e.contains("zero")));
    }

    #[test]
    fn gaps_in_sequence_numbers_count_as_drops_and_silence_is_reported() {
        let t0 = Instant::now();
        let mut s = TopicStats::new(
            Role::Gnss,
            "/fix",
            "sensor_msgs::msg::dds_::NavSatFix_".into(),
        );
        let silent = Duration::from_secs(1);
        assert_eq!(
            s.unusable(t0, silent).as_deref(),
            Some("/fix: no message yet")
        );
        for (i, seq) in [1, 2, 5, 6].into_iter().enumerate() {
            s.read(seq);
            s.used(t0 + Duration::from_millis(100 * i as u64), Some(1));
        }
        assert_eq!(s.dropped, 2);
        let now = t0 + Duration::from_millis(300);
        assert!(s.unusable(now, silent).is_none());
        let snap = s.snapshot(now, silent);
        assert_eq!(snap.status, "ok");
        assert!((snap.rate_hz - 10.0).abs() < 1e-6, "{}", snap.rate_hz);
        let later = t0 + Duration::from_secs(3);
        assert!(
            s.unusable(later, silent)
                .is_some_and(|e| e.contains("silent"))
        );
        assert_eq!(s.snapshot(later, silent).status, "silent");
        s.read(7);
        s.refused("stale: …".into());
        assert_eq!(s.snapshot(later, silent).status, "stale");
    }

    #[test]
    fn static_transforms_stay_ok_after_they_came() {
        let silent = Duration::from_millis(800);
        let t0 = Instant::now();
        let mut s = TopicStats::new(Role::TfStatic, "/tf_static", "TFMessage_".into());
        assert_eq!(s.snapshot(t0, silent).status, "silent");
        s.read(1);
        s.used(t0, None);
        let later = t0 + Duration::from_secs(60);
        assert_eq!(s.snapshot(later, silent).status, "ok");
        assert!(s.unusable(later, silent).is_none());
    }
}
