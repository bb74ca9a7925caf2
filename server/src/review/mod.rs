//! Mission review: a recording's whole story (its time series, its events, the driven track, a
//! summary with one row per leg, the parameter history and what the file lacks), read from the
//! channels and records a run writes. `wayfaster report` turns a story into a self-contained
//! HTML page or JSON ([`report`]); the console's timeline asks the server for the same story
//! with its series decimated to the pixels it draws ([`Series::decimated`]).

pub mod netmap;
mod read;
pub mod report;
mod series;
mod svg;

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;
use serde_json::Value;

use series::num;
pub use series::{Decimated, SERIES, Series, SeriesSpec};

use crate::recording::{META_MODEL_SWITCH, META_PARAMETERS, META_SESSION, META_TAKEOVER};

/// The most track points [`Story::to_json`] sends (the console's map draws at most this many).
pub const MAX_TRACK_POINTS: usize = 4000;

/// Below this speed the robot counts as standing.
pub const STANDING_MPS: f64 = 0.05;

/// Something that happened, with its reason, where the robot was.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Event {
    pub t_s: f64,
    /// `mission`, `waypoint`, `stop`, `estop`, `lease`, `takeover`, `parameter`, `model`,
    /// `perception`, `collision` or `fault`.
    pub kind: &'static str,
    pub text: String,
    pub x_m: Option<f64>,
    pub y_m: Option<f64>,
}

/// One point of the driven track.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TrackPoint {
    pub t_s: f64,
    pub x_m: f64,
    pub y_m: f64,
    pub speed_mps: f64,
    /// The estimator's μ and ν at that time (the latest before it).
    pub mu: Option<f64>,
    pub nu: Option<f64>,
}

/// One leg of the mission: from its start (or the previous waypoint) to a waypoint.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Leg {
    /// The mission (1-based: each new set of waypoints begins one).
    pub mission: usize,
    /// The waypoint the leg leads to (1-based, as the console numbers them).
    pub waypoint: usize,
    pub start_s: f64,
    pub end_s: f64,
    pub reached: bool,
    pub distance_m: f64,
    pub duration_s: f64,
    pub mean_speed_mps: f64,
    pub collisions: u32,
    pub stops: usize,
}

/// The figures of the whole recording.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Summary {
    pub duration_s: f64,
    pub distance_m: f64,
    pub mean_speed_mps: f64,
    /// Distance over the time the robot moved (faster than [`STANDING_MPS`]).
    pub moving_speed_mps: f64,
    pub moving_s: f64,
    pub stopped_s: f64,
    /// Standing time by its reason, seconds.
    pub stopped_by_reason_s: BTreeMap<String, f64>,
    /// E-stops, takeovers and pauses.
    pub interventions: usize,
    pub waypoints_total: usize,
    pub waypoints_reached: usize,
    /// The mission's last state (`reached` is success), or `none`.
    pub final_state: String,
    pub success: bool,
    pub collisions: u32,
    pub labels: usize,
}

/// A parameter's change.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ParamChange {
    pub t_s: f64,
    pub name: String,
    pub old: Option<String>,
    pub new: String,
}

/// Everything the review shows of one recording.
#[derive(Debug, Clone, Serialize)]
pub struct Story {
    pub name: String,
    /// The session record (scenario, robot, mode, perception, seed, version, start).
    pub session: BTreeMap<String, String>,
    /// Log time of the story's zero, ns.
    pub t0_ns: u64,
    pub summary: Summary,
    pub legs: Vec<Leg>,
    pub events: Vec<Event>,
    pub parameters: Vec<ParamChange>,
    /// The parameters at the start (the first record).
    pub initial_parameters: BTreeMap<String, String>,
    pub track: Vec<TrackPoint>,
    /// The waypoints (world x, y) of the last mission state.
    pub waypoints: Vec<[f64; 2]>,
    /// By [`SeriesSpec::key`].
    #[serde(skip)]
    pub series: BTreeMap<&'static str, Series>,
    /// What the recording lacks, in words (the rest is reported).
    pub missing: Vec<String>,
    /// Where the map was wrong (a labelled recording with maps).
    pub map_errors: Option<netmap::MapErrors>,
    /// Whether the file was finished cleanly.
    pub complete: bool,
}

/// Why a story could not be told.
#[derive(Debug, thiserror::Error)]
pub enum ReviewError {
    #[error("{0}: {1}")]
    Io(String, std::io::Error),
    #[error("{0}: no message could be read (not a recording of this console, or damaged)")]
    Empty(String),
}

/// One mission of a recording: when its waypoints were set, when it started, how many
/// waypoints it had and when each (1-based) was reached.
type MissionSpan = (f64, Option<f64>, usize, BTreeMap<usize, f64>);

/// The mission's state as the review follows it.
#[derive(Default)]
struct MissionTrack {
    state: String,
    reason: Option<String>,
    estop: bool,
    controller: Option<String>,
    reached: Vec<bool>,
    seen: bool,
}

impl Story {
    /// Reads the recording at `path` in one streamed pass.
    pub fn read(path: &Path) -> Result<Self, ReviewError> {
        Self::read_with_progress(path, &mut |_| {})
    }

    /// As [`Story::read`], telling `progress` the bytes read so far.
    pub fn read_with_progress(
        path: &Path,
        progress: &mut dyn FnMut(u64),
    ) -> Result<Self, ReviewError> {
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let io = |e| ReviewError::Io(path.display().to_string(), e);
        let mut got = read::read(path, progress).map_err(io)?;
        got.obs.sort_by_key(|(t, _)| *t);
        let Some((t0_ns, end_ns)) = got.span_ns else {
            return Err(ReviewError::Empty(name));
        };
        let t_of = |ns: u64| ns.saturating_sub(t0_ns) as f64 * 1e-9;
        let mut story = Self {
            name,
            session: BTreeMap::new(),
            t0_ns,
            summary: Summary::default(),
            legs: Vec::new(),
            events: Vec::new(),
            parameters: Vec::new(),
            initial_parameters: BTreeMap::new(),
            track: Vec::new(),
            waypoints: Vec::new(),
            series: BTreeMap::new(),
            missing: Vec::new(),
            map_errors: None,
            complete: got.complete,
        };
        let mut mission = MissionTrack::default();
        let mut last_stop: Option<String> = None;
        let mut perception: Option<String> = None;
        let mut collisions = 0_u32;
        let mut faults: BTreeMap<String, String> = BTreeMap::new();
        let mut latest_rhe: (Option<f64>, Option<f64>) = (None, None);
        let mut has_camera = false;
        let mut stop_reason_now: Option<String> = None;
        let mut labels: Vec<netmap::LabelAt> = Vec::new();
        for (t_ns, o) in got.obs {
            let t = t_of(t_ns);
            match o {
                read::Obs::Value(i, x) => {
                    let e = story.series.entry(SERIES[i].key).or_default();
                    e.t_s.push(t);
                    e.v.push(x);
                }
                read::Obs::Camera => has_camera = true,
                read::Obs::Label {
                    x_m,
                    y_m,
                    mu,
                    nu,
                    ok,
                } => {
                    story.summary.labels += 1;
                    if ok {
                        labels.push(netmap::LabelAt {
                            t_ns,
                            x_m,
                            y_m,
                            mu,
                            nu,
                        });
                    }
                }
                read::Obs::Rhe { mu, nu } => latest_rhe = (mu, nu),
                read::Obs::Robot {
                    x_m,
                    y_m,
                    speed_mps,
                    perception: p,
                    collisions: c,
                } => {
                    story.track.push(TrackPoint {
                        t_s: t,
                        x_m,
                        y_m,
                        speed_mps,
                        mu: latest_rhe.0,
                        nu: latest_rhe.1,
                    });
                    if let Some(p) = p
                        && perception.as_deref() != Some(p.as_str())
                    {
                        if let Some(old) = &perception {
                            story.event(t, "perception", format!("perception {old} → {p}"));
                        }
                        perception = Some(p);
                    }
                    if c > collisions {
                        story.event(t, "collision", format!("collision ({c} so far)"));
                        collisions = c;
                    }
                    story.stand(&mission, stop_reason_now.as_deref());
                }
                read::Obs::Plan { stop_reason } => {
                    if stop_reason != last_stop {
                        if let Some(r) = &stop_reason {
                            story.event(t, "stop", format!("controller stop: {r}"));
                        }
                        last_stop = stop_reason.clone();
                    }
                    stop_reason_now = stop_reason;
                }
                read::Obs::Mission(v) => story.mission_state(t, &v, &mut mission),
                read::Obs::Faults(items) => {
                    let now: BTreeMap<String, String> = items.into_iter().collect();
                    for (name, msg) in &now {
                        if faults.get(name) != Some(msg) {
                            story.event(t, "fault", format!("{name}: {msg}"));
                        }
                    }
                    faults = now;
                }
            }
        }
        story.summary.collisions = collisions;
        story.summary.duration_s = t_of(end_ns);
        story.read_records(got.metadata, t0_ns);
        story.finish(&mission, has_camera, got.cut);
        if !labels.is_empty() {
            labels.sort_by_key(|l| l.t_ns);
            let truth = (story.series.get("true_mu"), story.series.get("true_nu"));
            match netmap::measure(path, t0_ns, &labels, truth) {
                Ok(m) if m.matched > 0 => story.map_errors = Some(m),
                Ok(_) => story.missing.push(
                    "no map error: no /bev/grid map covered a labelled place before the robot \
                     got there"
                        .into(),
                ),
                Err(e) => story.missing.push(format!("no map error: {e}")),
            }
        }
        story.place_events();
        Ok(story)
    }

    fn event(&mut self, t_s: f64, kind: &'static str, text: String) {
        self.events.push(Event {
            t_s,
            kind,
            text,
            x_m: None,
            y_m: None,
        });
    }

    /// Follows `/mission/state`: state changes, waypoints reached, the e-stop and the lease.
    fn mission_state(&mut self, t: f64, v: &read::MissionObs, m: &mut MissionTrack) {
        m.seen = true;
        let wps = &v.waypoints;
        let reached: Vec<bool> = wps.iter().map(|w| w.reached).collect();
        let places: Vec<[f64; 2]> = wps
            .iter()
            .filter_map(|w| Some([w.x_m?, w.y_m?]))
            .filter(|p| p.iter().all(|c| c.is_finite()))
            .collect();
        // The same places: the same mission; other places (or another number): a new one.
        if places == self.waypoints {
            for (i, (&now, &before)) in reached.iter().zip(&m.reached).enumerate() {
                if now && !before {
                    self.event(t, "waypoint", format!("waypoint {} reached", i + 1));
                }
            }
        } else if !wps.is_empty() {
            self.event(t, "mission", format!("{} waypoints set", wps.len()));
        }
        m.reached = reached;
        self.waypoints = places;
        let state = v.state.clone().unwrap_or_else(|| "idle".to_owned());
        let reason = v.reason.clone();
        if state != m.state {
            let because = reason
                .as_deref()
                .map(|r| format!(": {r}"))
                .unwrap_or_default();
            match state.as_str() {
                "running" if m.state == "paused" => self.event(t, "mission", "resumed".into()),
                "running" => self.event(t, "mission", "started".into()),
                "paused" => {
                    self.summary.interventions += 1;
                    self.event(t, "stop", format!("paused{because}"));
                }
                "reached" => self.event(t, "mission", "every waypoint reached".into()),
                "failed" | "aborted" => self.event(t, "stop", format!("{state}{because}")),
                _ => {}
            }
            m.state = state;
        }
        m.reason = reason;
        let estop = v.estop;
        if estop != m.estop {
            if estop {
                self.summary.interventions += 1;
            }
            let text = if estop {
                "e-stop pressed"
            } else {
                "e-stop released"
            };
            self.event(t, "estop", text.into());
            m.estop = estop;
        }
        let controller = v.controller.clone();
        if controller != m.controller {
            let who = |c: &Option<String>| c.clone().unwrap_or_else(|| "nobody".into());
            let text = format!("control: {} → {}", who(&m.controller), who(&controller));
            self.event(t, "lease", text);
            m.controller = controller;
        }
    }

    /// Adds the time since the previous track point to the standing time, by reason, when the
    /// robot stood.
    fn stand(&mut self, m: &MissionTrack, controller_stop: Option<&str>) {
        let n = self.track.len();
        if n < 2 {
            return;
        }
        let (a, b) = (self.track[n - 2], self.track[n - 1]);
        let dt = (b.t_s - a.t_s).max(0.0);
        if b.speed_mps.abs() >= STANDING_MPS {
            self.summary.moving_s += dt;
            return;
        }
        self.summary.stopped_s += dt;
        let reason = if m.estop {
            "e-stop".to_owned()
        } else if m.state != "running" {
            match &m.reason {
                Some(r) => format!(
                    "{}: {r}",
                    if m.state.is_empty() { "idle" } else { &m.state }
                ),
                None if m.state.is_empty() => "no mission".to_owned(),
                None => m.state.clone(),
            }
        } else {
            controller_stop.map_or_else(|| "running, standing".to_owned(), str::to_owned)
        };
        *self.summary.stopped_by_reason_s.entry(reason).or_default() += dt;
    }

    /// The metadata records: the session, parameter changes (old → new), model switches and
    /// takeovers.
    fn read_records(&mut self, metadata: Vec<(String, BTreeMap<String, String>)>, t0_ns: u64) {
        let mut current: BTreeMap<String, String> = BTreeMap::new();
        let mut first = true;
        for (name, map) in metadata {
            let t_ns = map.get("t_ns").and_then(|t| t.parse::<u64>().ok());
            let t = t_ns.map_or(0.0, |t| t.saturating_sub(t0_ns) as f64 * 1e-9);
            match name.as_str() {
                META_SESSION => self.session.extend(map),
                META_PARAMETERS => {
                    for (k, v) in map.into_iter().filter(|(k, _)| k != "t_ns") {
                        let old = current.insert(k.clone(), v.clone());
                        if first {
                            self.initial_parameters.insert(k, v);
                        } else if old.as_ref() != Some(&v) {
                            let text = format!(
                                "{k}: {} → {v}",
                                old.clone().unwrap_or_else(|| "(unset)".into())
                            );
                            self.parameters.push(ParamChange {
                                t_s: t,
                                name: k,
                                old,
                                new: v,
                            });
                            self.event(t, "parameter", text);
                        }
                    }
                    first = false;
                }
                META_MODEL_SWITCH => {
                    let from = map.get("from").cloned().unwrap_or_default();
                    let to = map.get("to").cloned().unwrap_or_default();
                    self.event(t, "model", format!("model switched: {from} → {to}"));
                }
                META_TAKEOVER => {
                    self.summary.interventions += 1;
                    let by = map.get("by").cloned().unwrap_or_default();
                    let from = map.get("from").cloned().unwrap_or_default();
                    self.event(t, "takeover", format!("{by} took control from {from}"));
                }
                _ => {}
            }
        }
    }

    /// The summary, the legs and what is missing.
    fn finish(&mut self, m: &MissionTrack, has_camera: bool, cut: Option<String>) {
        let s = &mut self.summary;
        s.distance_m = self
            .track
            .windows(2)
            .map(|w| (w[1].x_m - w[0].x_m).hypot(w[1].y_m - w[0].y_m))
            .sum();
        if s.duration_s > 0.0 {
            s.mean_speed_mps = s.distance_m / s.duration_s;
        }
        if s.moving_s > 0.0 {
            s.moving_speed_mps = s.distance_m / s.moving_s;
        }
        // Over every mission of the recording.
        s.waypoints_total = self
            .events
            .iter()
            .filter(|e| e.kind == "mission" && e.text.ends_with("waypoints set"))
            .filter_map(|e| e.text.split(' ').next()?.parse::<usize>().ok())
            .sum();
        s.waypoints_reached = self.events.iter().filter(|e| e.kind == "waypoint").count();
        s.final_state = if m.seen {
            m.state.clone()
        } else {
            "none".into()
        };
        s.success = m.state == "reached";
        self.events.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
        self.legs = self.legs_of();
        if !m.seen {
            self.missing.push(
                "no mission: the recording has no /mission/state (the rest is reported)".into(),
            );
        }
        if let Some(why) = cut {
            self.missing.push(format!(
                "the file is damaged or cut short ({why}): the story runs to the last readable \
                 chunk"
            ));
        } else if !self.complete {
            self.missing.push(
                "the file ends without its summary (cut off or still being written): the story \
                 runs to the last readable message"
                    .into(),
            );
        }
        if self.summary.labels == 0 {
            self.missing
                .push("no labels: run `wayfaster label` on the file for /labels/traction".into());
        }
        if self.track.is_empty() {
            self.missing
                .push("no robot state: the track and the distance are empty".into());
        }
        if !has_camera {
            self.missing.push("no camera images".into());
        }
    }

    /// One leg per waypoint of each mission, from the mission's start or the previous
    /// waypoint, up to the first waypoint not reached (a mission's end or the recording's).
    fn legs_of(&self) -> Vec<Leg> {
        // The missions: each begins where its waypoints were set, and is driven from the
        // first start after that.
        let mut missions: Vec<MissionSpan> = Vec::new();
        for e in &self.events {
            if e.kind == "mission" && e.text.ends_with("waypoints set") {
                let n = e
                    .text
                    .split(' ')
                    .next()
                    .and_then(|n| n.parse().ok())
                    .unwrap_or(0);
                missions.push((e.t_s, None, n, BTreeMap::new()));
            } else if let Some(m) = missions.last_mut() {
                if e.kind == "mission" && e.text == "started" && m.1.is_none() {
                    m.1 = Some(e.t_s);
                }
                if e.kind == "waypoint"
                    && let Some(i) = e
                        .text
                        .strip_prefix("waypoint ")
                        .and_then(|r| r.split(' ').next())
                        .and_then(|n| n.parse::<usize>().ok())
                {
                    m.3.entry(i).or_insert(e.t_s);
                }
            }
        }
        let mut legs = Vec::new();
        for (k, (set_at, started, waypoints, reached_at)) in missions.iter().enumerate() {
            let Some(mut from) = *started else {
                continue;
            };
            let end = missions
                .get(k + 1)
                .map_or(self.summary.duration_s, |next| next.0)
                .max(*set_at);
            for i in 1..=*waypoints {
                let (to, reached) = reached_at.get(&i).map_or((end, false), |&t| (t, true));
                legs.push(self.leg(k + 1, i, from, to, reached));
                if !reached {
                    break;
                }
                from = to;
            }
        }
        legs
    }

    /// The figures of the leg to waypoint `waypoint` of mission `mission` over `[from, to]`.
    fn leg(&self, mission: usize, waypoint: usize, from: f64, to: f64, reached: bool) -> Leg {
        let pts: Vec<&TrackPoint> = self
            .track
            .iter()
            .filter(|p| p.t_s >= from && p.t_s <= to)
            .collect();
        let distance_m: f64 = pts
            .windows(2)
            .map(|w| (w[1].x_m - w[0].x_m).hypot(w[1].y_m - w[0].y_m))
            .sum();
        let duration_s = (to - from).max(0.0);
        let count = |kind: &str| {
            self.events
                .iter()
                .filter(|e| e.t_s >= from && e.t_s <= to && e.kind == kind)
                .count()
        };
        Leg {
            mission,
            waypoint,
            start_s: from,
            end_s: to,
            reached,
            distance_m,
            duration_s,
            mean_speed_mps: if duration_s > 0.0 {
                distance_m / duration_s
            } else {
                0.0
            },
            collisions: count("collision") as u32,
            stops: count("stop"),
        }
    }

    /// Each event at the robot's place at its time (the latest track point before it).
    fn place_events(&mut self) {
        for e in &mut self.events {
            let i = self.track.partition_point(|p| p.t_s <= e.t_s);
            if let Some(p) = self.track.get(i.saturating_sub(1)) {
                e.x_m = Some(p.x_m);
                e.y_m = Some(p.y_m);
            }
        }
    }

    /// The story as the console's timeline takes it: everything but the raw series, which come
    /// decimated to `buckets` per series over the whole recording.
    pub fn to_json(&self, buckets: usize) -> Value {
        let mut v = serde_json::to_value(self).unwrap_or(Value::Null);
        let series: serde_json::Map<String, Value> = SERIES
            .iter()
            .filter_map(|spec| {
                let s = self.series.get(spec.key)?;
                let d = s.decimated(0.0, self.summary.duration_s.max(1e-9), buckets);
                Some((
                    spec.key.to_owned(),
                    serde_json::json!({"label": spec.label, "unit": spec.unit,
                        "samples": s.t_s.len(), "t_s": d.t_s, "min": d.min, "max": d.max}),
                ))
            })
            .collect();
        v["series"] = Value::Object(series);
        v["track"] =
            serde_json::to_value(self.track_points(MAX_TRACK_POINTS)).unwrap_or(Value::Null);
        if let Some(m) = &self.map_errors {
            let step = m.points.len().div_ceil(MAX_TRACK_POINTS).max(1);
            v["map_errors"]["points"] =
                serde_json::to_value(m.points.iter().step_by(step).collect::<Vec<_>>())
                    .unwrap_or(Value::Null);
        }
        v
    }
}

impl Story {
    /// At most about `max` points of the track, evenly taken, with its last point: a map needs
    /// no more points than it has pixels along the track.
    pub fn track_points(&self, max: usize) -> Vec<TrackPoint> {
        let step = self.track.len().div_ceil(max.max(1)).max(1);
        self.track
            .iter()
            .step_by(step)
            .chain(self.track.last().filter(|_| step > 1))
            .copied()
            .collect()
    }
}

#[cfg(test)]
pub(crate) mod tests;
