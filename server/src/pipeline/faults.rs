//! Injected faults (`wayfaster run --fault KIND@START+DURATION`, repeatable): a schedule on the
//! source clock, counted from the run's start, applied where the source's data enters the
//! pipeline (the sensor kinds and the robot link) and in the map stage (the perception model
//! and a hung map stage). What the pipeline does about each is [`super::health`]'s and the
//! controller's business; the table is in docs/reliability.md.

use std::fmt;
use std::str::FromStr;

use crate::sources::Sensor;

/// What goes wrong.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum FaultKind {
    /// No GNSS fixes arrive.
    GnssDropout,
    /// The camera keeps sending its last picture before the fault, with fresh stamps.
    CameraFreeze,
    /// The IMU's attitude reads NaN.
    ImuNan,
    /// The perception stage fails on every map (whatever the mode).
    ModelFail,
    /// The map stage hangs: no new map, the last one is kept.
    MapStale,
    /// The robot link drops: no data of any kind arrives from the robot.
    LinkDrop,
}

impl FaultKind {
    /// Every kind, in the order of the docs.
    pub const ALL: [Self; 6] = [
        Self::GnssDropout,
        Self::CameraFreeze,
        Self::ImuNan,
        Self::ModelFail,
        Self::MapStale,
        Self::LinkDrop,
    ];

    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::GnssDropout => "gnss-dropout",
            Self::CameraFreeze => "camera-freeze",
            Self::ImuNan => "imu-nan",
            Self::ModelFail => "model-fail",
            Self::MapStale => "map-stale",
            Self::LinkDrop => "link-drop",
        }
    }
}

/// One fault: a kind over a window of source time counted from the run's start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fault {
    /// What goes wrong.
    pub kind: FaultKind,
    /// When it starts, after the run's start.
    pub start_ns: u64,
    /// How long it lasts.
    pub duration_ns: u64,
}

impl Fault {
    /// Whether the fault is on at `t_ns` after the run's start.
    pub fn active_at(&self, t_ns: u64) -> bool {
        t_ns >= self.start_ns && t_ns - self.start_ns < self.duration_ns
    }
}

impl fmt::Display for Fault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}@{}s+{}s",
            self.kind.name(),
            self.start_ns as f64 * 1e-9,
            self.duration_ns as f64 * 1e-9
        )
    }
}

/// Why a fault spec was refused; the message shows the form it takes.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("--fault {spec:?}: {why} (the form is KIND@START+DURATION, e.g. gnss-dropout@30s+10s; kinds: {kinds}; times in s or ms)", kinds = kind_list())]
pub struct FaultSpecError {
    spec: String,
    why: String,
}

fn kind_list() -> String {
    FaultKind::ALL.map(FaultKind::name).join(", ")
}

/// The longest a fault may start after the run's start, or last (a day).
const MAX_TIME_NS: u64 = 86_400_000_000_000;

/// A time: a number with `s` or `ms` (a bare number is seconds), finite, ≥ 0, at most a day.
fn parse_time(text: &str) -> Result<u64, String> {
    let t = text.trim();
    let (number, scale) = if let Some(n) = t.strip_suffix("ms") {
        (n, 1e6)
    } else if let Some(n) = t.strip_suffix('s') {
        (n, 1e9)
    } else {
        (t, 1e9)
    };
    let v: f64 = number
        .trim()
        .parse()
        .map_err(|_| format!("{text:?} is not a time"))?;
    let ns = v * scale;
    if !(ns.is_finite() && ns >= 0.0 && ns <= MAX_TIME_NS as f64) {
        return Err(format!("{text:?} must be between 0 and 24 h"));
    }
    Ok(ns.round() as u64)
}

impl FromStr for Fault {
    type Err = FaultSpecError;

    fn from_str(spec: &str) -> Result<Self, Self::Err> {
        let err = |why: String| FaultSpecError {
            spec: spec.to_owned(),
            why,
        };
        let (name, when) = spec
            .split_once('@')
            .ok_or_else(|| err("no '@' before the start time".into()))?;
        let kind = FaultKind::ALL
            .into_iter()
            .find(|k| k.name() == name.trim())
            .ok_or_else(|| err(format!("unknown kind {:?}", name.trim())))?;
        let (start, duration) = when
            .split_once('+')
            .ok_or_else(|| err("no '+' before the duration".into()))?;
        let start_ns = parse_time(start).map_err(err)?;
        let duration_ns = parse_time(duration).map_err(err)?;
        if duration_ns == 0 {
            return Err(err("the duration must be more than 0".into()));
        }
        Ok(Self {
            kind,
            start_ns,
            duration_ns,
        })
    }
}

/// The run's faults and what injecting them needs to remember.
#[derive(Debug, Clone, Default)]
pub struct FaultPlan {
    faults: Vec<Fault>,
    /// The source time the schedule counts from (set when the run starts).
    origin_ns: u64,
    /// The last camera frame before a freeze began (what the frozen camera keeps sending).
    frozen: Option<Box<crate::sources::Frame>>,
    /// Frames, fixes and readings the faults withheld or altered.
    injected: u64,
}

impl FaultPlan {
    /// A schedule of faults.
    pub fn new(faults: Vec<Fault>) -> Self {
        Self {
            faults,
            ..Self::default()
        }
    }

    /// Whether there is nothing to inject.
    pub fn is_empty(&self) -> bool {
        self.faults.is_empty()
    }

    /// Counts the schedule from source time `origin_ns`.
    pub fn start_at(&mut self, origin_ns: u64) {
        self.origin_ns = origin_ns;
    }

    /// Whether a fault of `kind` is on at source time `now_ns`.
    pub fn active(&self, kind: FaultKind, now_ns: u64) -> bool {
        let t = now_ns.saturating_sub(self.origin_ns);
        self.faults.iter().any(|f| f.kind == kind && f.active_at(t))
    }

    /// The faults on at `now_ns`.
    pub fn active_now(&self, now_ns: u64) -> Vec<Fault> {
        let t = now_ns.saturating_sub(self.origin_ns);
        self.faults
            .iter()
            .filter(|f| f.active_at(t))
            .copied()
            .collect()
    }

    /// The diagnostics line: the faults on now and the count injected, or the schedule.
    pub fn describe(&self, now_ns: u64) -> Option<(u8, String)> {
        if self.faults.is_empty() {
            return None;
        }
        let list = |fs: &[Fault]| {
            fs.iter()
                .map(Fault::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        };
        let on = self.active_now(now_ns);
        Some(if on.is_empty() {
            (
                0,
                format!(
                    "none injected now ({} readings so far); schedule: {}",
                    self.injected,
                    list(&self.faults)
                ),
            )
        } else {
            (
                1,
                format!(
                    "injected now: {} ({} readings so far)",
                    list(&on),
                    self.injected
                ),
            )
        })
    }

    /// The source's data at `now_ns` as the faults let it through: withheld (GNSS dropout,
    /// link drop), altered (IMU NaN) or replaced (a frozen camera repeats its last picture
    /// with the new stamp).
    pub fn apply(&mut self, now_ns: u64, data: Vec<Sensor>) -> Vec<Sensor> {
        if self.faults.is_empty() {
            return data;
        }
        let link = self.active(FaultKind::LinkDrop, now_ns);
        let gnss = self.active(FaultKind::GnssDropout, now_ns);
        let imu = self.active(FaultKind::ImuNan, now_ns);
        let camera = self.active(FaultKind::CameraFreeze, now_ns);
        let mut out = Vec::with_capacity(data.len());
        for s in data {
            let passed = match s {
                // The truth is the simulator's, not the robot's: no link carries it.
                Sensor::Truth(_) => s,
                _ if link => {
                    self.injected += 1;
                    continue;
                }
                Sensor::Gnss { .. } if gnss => {
                    self.injected += 1;
                    continue;
                }
                Sensor::Imu { t_ns, .. } if imu => {
                    self.injected += 1;
                    Sensor::Imu {
                        t_ns,
                        roll_rad: f64::NAN,
                        pitch_rad: f64::NAN,
                        yaw_rad: f64::NAN,
                    }
                }
                Sensor::Camera(f) if camera => match &self.frozen {
                    Some(old) => {
                        self.injected += 1;
                        let mut same = old.clone();
                        same.t_ns = f.t_ns;
                        Sensor::Camera(same)
                    }
                    // A freeze from the run's start keeps its first picture.
                    None => {
                        self.frozen = Some(f.clone());
                        Sensor::Camera(f)
                    }
                },
                Sensor::Camera(f) => {
                    // Outside a freeze the newest frame is kept, for the next freeze.
                    self.frozen = Some(f.clone());
                    Sensor::Camera(f)
                }
                other => other,
            };
            out.push(passed);
        }
        out
    }
}

/// A cheap fingerprint of a frame's pixels (FNV-1a over the depth's bits and every 7th colour
/// byte): two consecutive frames of a working camera never agree, because depth carries noise
/// and holes.
pub fn frame_digest(f: &crate::sources::Frame) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |b: u8| {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    };
    for d in &f.depth_m {
        for b in d.to_bits().to_le_bytes() {
            eat(b);
        }
    }
    for b in f.rgb.iter().step_by(7) {
        eat(*b);
    }
    h
}

#[cfg(test)]
#[path = "faults_tests.rs"]
mod tests;
