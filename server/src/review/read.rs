//! Streams a recording for its story: one pass over the file with the mcap crate's sans-io
//! reader (memory holds one chunk, whatever the file's length), keeping only the few numbers
//! the review needs from each message. Chunks are bounded in size and checked against their CRC
//! before any of their records is used, so a damaged file is an error, never an allocation the
//! size it claims; a file cut short is read up to the damage.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use mcap::records::Record;
use serde::Deserialize;
use serde::de::{DeserializeSeed, Deserializer, IgnoredAny, MapAccess, Visitor};
use serde_json::Value;

use super::{SERIES, num};
use crate::recording::reader::{Pass, stream_records};

/// What one message said, reduced to what the review uses.
#[derive(Debug, Clone)]
pub(super) enum Obs {
    /// A value of [`SERIES`]`[index]`.
    Value(usize, f64),
    /// `/robot/state`.
    Robot {
        x_m: f64,
        y_m: f64,
        speed_mps: f64,
        perception: Option<String>,
        collisions: u32,
    },
    /// `/rhe/estimate`'s traction.
    Rhe { mu: Option<f64>, nu: Option<f64> },
    /// `/mppi/plan`'s stop reason.
    Plan { stop_reason: Option<String> },
    /// `/mission/state`.
    Mission(MissionObs),
    /// `/diagnostics`' errors (name, message).
    Faults(Vec<(String, String)>),
    /// A `/labels/traction` label: where, and the traction the estimator found there.
    Label {
        x_m: f64,
        y_m: f64,
        mu: f64,
        nu: f64,
        ok: bool,
    },
    /// A `/camera/color` image.
    Camera,
}

/// The file's content as the review reads it.
pub(super) struct Read_ {
    /// Log time and observation, in file order.
    pub obs: Vec<(u64, Obs)>,
    /// The metadata records, in file order.
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    /// The first and last log time of any message, ns: the recording's span.
    pub span_ns: Option<(u64, u64)>,
    /// Whether the file ended with its footer.
    pub complete: bool,
    /// Where and why reading stopped early, if it did.
    pub cut: Option<String>,
}

/// The top-level fields the review reads from `topic`'s messages; none: the channel is not
/// parsed at all.
fn fields(topic: &str) -> Vec<&'static str> {
    let mut out: Vec<&'static str> = SERIES
        .iter()
        .filter(|s| s.topic == topic)
        .map(|s| s.field)
        .collect();
    out.extend_from_slice(match topic {
        "/robot/state" => &["pose", "speed_mps", "perception_mode", "collisions"],
        "/rhe/estimate" => &["mu", "nu"],
        "/mppi/plan" => &["stop_reason"],
        "/diagnostics" => &["items"],
        "/labels/traction" => &["pose", "mu", "nu", "ok"],
        _ => &[],
    });
    out
}

/// A JSON object's fields named in `.0`, parsed; the others are skipped unparsed, which is what
/// makes a plan's rollouts (most of its 30 kB) cost a scan rather than a tree.
struct Slim<'a>(&'a [&'static str]);

impl<'de> DeserializeSeed<'de> for Slim<'_> {
    type Value = serde_json::Map<String, Value>;
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
        d.deserialize_map(self)
    }
}

impl<'de> Visitor<'de> for Slim<'_> {
    type Value = serde_json::Map<String, Value>;
    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("a JSON object")
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
        let mut out = serde_json::Map::new();
        while let Some(key) = map.next_key::<String>()? {
            if self.0.contains(&key.as_str()) {
                let value: Value = map.next_value()?;
                out.insert(key, value);
            } else {
                map.next_value::<IgnoredAny>()?;
            }
        }
        Ok(out)
    }
}

/// `/mission/state` as the review reads it.
#[derive(Debug, Clone, Default, Deserialize)]
pub(super) struct MissionObs {
    #[serde(default)]
    pub state: Option<String>,
    #[serde(default)]
    pub reason: Option<String>,
    /// Shared with the previous message when unchanged: a long route repeats in every state.
    #[serde(default, deserialize_with = "shared")]
    pub waypoints: Arc<Vec<WaypointObs>>,
    #[serde(default)]
    pub estop: bool,
    #[serde(default)]
    pub controller: Option<String>,
}

fn shared<'de, D: Deserializer<'de>>(d: D) -> Result<Arc<Vec<WaypointObs>>, D::Error> {
    Vec::deserialize(d).map(Arc::new)
}

/// One waypoint of a mission state.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub(super) struct WaypointObs {
    #[serde(default)]
    pub x_m: Option<f64>,
    #[serde(default)]
    pub y_m: Option<f64>,
    #[serde(default)]
    pub reached: bool,
}

/// Reduces the messages of one pass to observations: it keeps each channel's field list and
/// the last mission's waypoints.
#[derive(Default)]
struct Observer {
    fields: BTreeMap<String, Vec<&'static str>>,
    waypoints: Arc<Vec<WaypointObs>>,
}

impl Observer {
    fn observe(&mut self, topic: &str, data: &[u8]) -> Vec<Obs> {
        if topic == "/camera/color" {
            return vec![Obs::Camera];
        }
        if topic == "/mission/state" {
            let Ok(mut m) = serde_json::from_slice::<MissionObs>(data) else {
                return Vec::new();
            };
            if m.waypoints == self.waypoints {
                m.waypoints = self.waypoints.clone();
            } else {
                self.waypoints = m.waypoints.clone();
            }
            return vec![Obs::Mission(m)];
        }
        let fields = self
            .fields
            .entry(topic.to_owned())
            .or_insert_with(|| fields(topic));
        if fields.is_empty() {
            return Vec::new();
        }
        let mut de = serde_json::Deserializer::from_slice(data);
        let Ok(v) = Slim(fields).deserialize(&mut de).map(Value::Object) else {
            return Vec::new();
        };
        observe(topic, &v)
    }
}

/// The observations in one message `v` of `topic` (its needed fields only).
fn observe(topic: &str, v: &Value) -> Vec<Obs> {
    if topic == "/labels/traction" {
        let label = (|| {
            Some(Obs::Label {
                x_m: num(&v["pose"]["x_m"])?,
                y_m: num(&v["pose"]["y_m"])?,
                mu: num(&v["mu"])?,
                nu: num(&v["nu"])?,
                ok: v["ok"].as_bool() == Some(true),
            })
        })();
        return label.into_iter().collect();
    }
    let mut out: Vec<Obs> = SERIES
        .iter()
        .enumerate()
        .filter(|(_, s)| s.topic == topic)
        .filter_map(|(i, s)| (s.pick)(&v[s.field]).map(|x| Obs::Value(i, x)))
        .collect();
    match topic {
        "/robot/state" => {
            if let (Some(x_m), Some(y_m)) = (num(&v["pose"]["x_m"]), num(&v["pose"]["y_m"])) {
                out.push(Obs::Robot {
                    x_m,
                    y_m,
                    speed_mps: num(&v["speed_mps"]).unwrap_or(0.0),
                    perception: v["perception_mode"].as_str().map(str::to_owned),
                    collisions: v["collisions"].as_u64().unwrap_or(0) as u32,
                });
            }
        }
        "/rhe/estimate" => out.push(Obs::Rhe {
            mu: num(&v["mu"]),
            nu: num(&v["nu"]),
        }),
        "/mppi/plan" => out.push(Obs::Plan {
            stop_reason: v["stop_reason"].as_str().map(str::to_owned),
        }),
        "/diagnostics" => out.push(Obs::Faults(
            v["items"]
                .as_array()
                .into_iter()
                .flatten()
                .filter(|it| it["level"].as_u64() == Some(2))
                .map(|it| {
                    (
                        it["name"].as_str().unwrap_or("?").to_owned(),
                        it["message"].as_str().unwrap_or("").to_owned(),
                    )
                })
                .collect(),
        )),
        _ => {}
    }
    out
}

/// Streams `path` once: each message to `on_message` (topic, log time, payload), each metadata
/// record to `on_metadata`; `progress` is told the bytes read so far.
fn stream(
    path: &Path,
    progress: &mut dyn FnMut(u64),
    on_message: &mut dyn FnMut(&str, u64, &[u8]),
    on_metadata: &mut dyn FnMut(String, BTreeMap<String, String>),
) -> std::io::Result<Pass> {
    let mut topics: BTreeMap<u16, String> = BTreeMap::new();
    stream_records(path, progress, &mut |record| match record {
        Record::Channel(c) => {
            topics.insert(c.id, c.topic.clone());
        }
        Record::Message { header, data } => {
            if let Some(topic) = topics.get(&header.channel_id) {
                on_message(topic, header.log_time, &data);
            }
        }
        Record::Metadata(m) => on_metadata(m.name, m.metadata),
        _ => {}
    })
}

/// Reads `path` once for the story; `progress` is told the bytes read so far.
pub(super) fn read(path: &Path, progress: &mut dyn FnMut(u64)) -> std::io::Result<Read_> {
    let mut obs = Vec::new();
    let mut metadata = Vec::new();
    let mut observer = Observer::default();
    let mut span_ns: Option<(u64, u64)> = None;
    let pass = stream(
        path,
        progress,
        &mut |topic, t, data| {
            span_ns = Some(span_ns.map_or((t, t), |(a, b)| (a.min(t), b.max(t))));
            obs.extend(observer.observe(topic, data).into_iter().map(|o| (t, o)));
        },
        &mut |name, map| metadata.push((name, map)),
    )?;
    Ok(Read_ {
        obs,
        metadata,
        span_ns,
        complete: pass.complete,
        cut: pass.cut,
    })
}

/// Streams the `/bev/grid` maps of `path` to `on_grid` (log time, the map), in file order.
pub(super) fn grids(
    path: &Path,
    progress: &mut dyn FnMut(u64),
    on_grid: &mut dyn FnMut(u64, crate::schemas::fg::Grid),
) -> std::io::Result<Pass> {
    stream(
        path,
        progress,
        &mut |topic, t, data| {
            if topic == "/bev/grid"
                && let Ok(g) = <crate::schemas::fg::Grid as prost::Message>::decode(data)
            {
                on_grid(t, g);
            }
        },
        &mut |_, _| {},
    )
}
