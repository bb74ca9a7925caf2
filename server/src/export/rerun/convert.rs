//! One recorded (or live) message into Rerun: the pose, the maps, the plans, the scalars and
//! the events. The camera's part is in [`super::camera`]. The same [`Converter`] serves the
//! file export and the live sink, so both show a run the same way.

use std::collections::{BTreeMap, BTreeSet};

use prost::Message as _;
use serde_json::Value;

use super::camera::{self, Camera};
use super::layout::{self, SCALARS};
use crate::schemas::{fg, images::ramp};

/// Log times at or above this (2001-09-09 in nanoseconds since the epoch) are wall-clock
/// stamps; below it they count from the sim clock's zero.
const EPOCH_FROM_NS: u64 = 1_000_000_000_000_000_000;

/// The JSON channels the converter reads (the others are not parsed at all).
const JSON_TOPICS: &[&str] = &[
    "/rhe/estimate",
    "/raw/command",
    "/robot/state",
    "/mppi/plan",
    "/mppi/critics",
    "/plan/route",
    "/mission/state",
    "/diagnostics",
    "/labels/traction",
    "/truth/state",
];

/// The half size of the robot's box (m): a TerraSentia-sized body.
const BODY_HALF_M: [f32; 3] = [0.27, 0.2, 0.15];

/// Converts messages into Rerun log calls on one recording stream, keeping only the little
/// state that spans messages (the camera's latest frame, the last mission state), so memory
/// stays flat however long the run.
#[derive(Debug)]
pub struct Converter {
    rec: rerun::RecordingStream,
    camera: Camera,
    /// Whether a `/raw/camera/color` channel exists (it counts the frames and colours the
    /// points).
    raw_colour: bool,
    /// Whether a `/camera/color` (JPEG) channel exists: then it is the image shown, a tenth of
    /// the raw frame's size in the `.rrd`.
    jpeg_colour: bool,
    events: Events,
    /// Rows logged per entity path.
    counts: BTreeMap<String, u64>,
    /// Messages of channels it does not convert, or that did not decode.
    pub skipped: u64,
}

/// What the event log compares against.
#[derive(Debug, Default)]
struct Events {
    mission: Option<(String, Option<String>)>,
    estop: Option<bool>,
    stop_reason: Option<Option<String>>,
    faults: BTreeSet<String>,
    waypoints: Option<String>,
}

impl Converter {
    /// A converter writing to `rec`; logs the static parts (the world's axes, the body's box).
    pub fn new(rec: rerun::RecordingStream) -> Self {
        // A failed static log leaves the viewer's defaults, nothing worse.
        let _ = rec.log_static(layout::WORLD, &rerun::ViewCoordinates::RIGHT_HAND_Z_UP());
        let _ = rec.log_static(
            layout::BODY_SHAPE,
            &rerun::Boxes3D::from_centers_and_half_sizes(
                [[0.0, 0.0, BODY_HALF_M[2]]],
                [BODY_HALF_M],
            )
            .with_colors([rerun::Color::from_rgb(230, 120, 40)]),
        );
        Self {
            rec,
            camera: Camera::default(),
            raw_colour: false,
            jpeg_colour: false,
            events: Events::default(),
            counts: BTreeMap::new(),
            skipped: 0,
        }
    }

    /// The stream it writes to.
    pub fn stream(&self) -> &rerun::RecordingStream {
        &self.rec
    }

    /// Rows logged per entity path so far.
    pub fn counts(&self) -> &BTreeMap<String, u64> {
        &self.counts
    }

    /// Camera frames seen so far (the `frame` timeline's last value).
    pub fn frames(&self) -> i64 {
        self.camera.frames
    }

    /// A channel of the input: tells the converter what the recording has.
    pub fn channel(&mut self, topic: &str) {
        match topic {
            "/raw/camera/color" => self.raw_colour = true,
            "/camera/color" => self.jpeg_colour = true,
            _ => {}
        }
    }

    fn count(&mut self, logged: impl IntoIterator<Item = &'static str>) {
        for path in logged {
            *self.counts.entry(path.to_owned()).or_default() += 1;
        }
    }

    fn set_time(&self, t_ns: u64) {
        let Ok(t) = i64::try_from(t_ns) else { return };
        let cell = if t_ns >= EPOCH_FROM_NS {
            rerun::TimeCell::from_timestamp_nanos_since_epoch(t)
        } else {
            rerun::TimeCell::from_duration_nanos(t)
        };
        self.rec.set_time(layout::TIMELINE_TIME, cell);
        self.rec.set_time(
            layout::TIMELINE_FRAME,
            rerun::TimeCell::from_sequence(self.camera.frames),
        );
    }

    /// One message of `topic` at log time `t_ns`.
    pub fn message(&mut self, topic: &str, t_ns: u64, data: &[u8]) {
        // The frames are counted on the raw channel when there is one, else on the JPEG one.
        if topic == "/raw/camera/color" || (topic == "/camera/color" && !self.raw_colour) {
            self.camera.frames += 1;
        }
        self.set_time(t_ns);
        let logged: Vec<&'static str> = match topic {
            "/tf" => self.tf(data),
            "/raw/camera/calibration" => self.camera.calibration(&self.rec, data),
            "/raw/camera/extrinsic" => self.camera.extrinsic(&self.rec, data),
            "/raw/camera/color" => self
                .camera
                .raw_colour(&self.rec, t_ns, data, !self.jpeg_colour),
            "/camera/color" => Camera::jpeg_colour(&self.rec, data),
            "/raw/camera/depth" => self.camera.depth(&self.rec, t_ns, data),
            "/bev/grid" => self.grid(data, &[("mu", layout::BEV_MU), ("nu", layout::BEV_NU)], 0.0),
            "/truth/bev" => self.grid(
                data,
                &[("mu", layout::TRUTH_BEV_MU), ("nu", layout::TRUTH_BEV_NU)],
                -0.02,
            ),
            "/world/grid" => self.grid(data, &[("mu", layout::MEMORY_MU)], -0.05),
            _ if JSON_TOPICS.contains(&topic) => match serde_json::from_slice::<Value>(data) {
                Ok(v) if v.is_object() => self.json(topic, &v),
                _ => Vec::new(),
            },
            _ => Vec::new(),
        };
        // A raw colour frame beside JPEG ones is kept to colour the points: used, not skipped.
        if logged.is_empty() && !(topic == "/raw/camera/color" && self.jpeg_colour) {
            self.skipped += 1;
        }
        self.count(logged);
    }

    /// A metadata record of the recording: parameter changes and takeovers become events.
    pub fn metadata(&mut self, name: &str, map: &BTreeMap<String, String>) {
        let t_ns = map.get("t_ns").and_then(|t| t.parse::<u64>().ok());
        let text = match name {
            crate::recording::META_PARAMETERS => {
                let changes: Vec<String> = map
                    .iter()
                    .filter(|(k, _)| k.as_str() != "t_ns")
                    .map(|(k, v)| format!("{k} = {v}"))
                    .collect();
                if changes.is_empty() {
                    return;
                }
                format!("parameters: {}", changes.join(", "))
            }
            crate::recording::META_TAKEOVER => format!(
                "takeover: {}",
                map.iter()
                    .filter(|(k, _)| k.as_str() != "t_ns")
                    .map(|(k, v)| format!("{k} {v}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            _ => return,
        };
        if let Some(t) = t_ns {
            self.set_time(t);
        }
        self.event(&text, rerun::TextLogLevel::INFO);
    }

    fn event(&mut self, text: &str, level: &str) {
        if self
            .rec
            .log(layout::EVENTS, &rerun::TextLog::new(text).with_level(level))
            .is_ok()
        {
            self.count([layout::EVENTS]);
        }
    }

    fn tf(&self, data: &[u8]) -> Vec<&'static str> {
        let Ok(tf) = fg::FrameTransform::decode(data) else {
            return Vec::new();
        };
        let m = camera::pose7(tf.translation.as_ref(), tf.rotation.as_ref());
        if self.rec.log(layout::BODY, &camera::transform(m)).is_err() {
            return Vec::new();
        }
        vec![layout::BODY]
    }

    /// A `foxglove.Grid`'s float fields as grid maps placed at the grid's pose, `dz` m above
    /// the ground (so the maps that share a place do not flicker into each other).
    fn grid(&self, data: &[u8], fields: &[(&str, &'static str)], dz: f32) -> Vec<&'static str> {
        let Ok(g) = fg::Grid::decode(data) else {
            return Vec::new();
        };
        let (Some(pose), Some(cell)) = (g.pose.as_ref(), g.cell_size.as_ref()) else {
            return Vec::new();
        };
        let (cols, row_stride, cell_stride) = (
            g.column_count as usize,
            g.row_stride as usize,
            g.cell_stride as usize,
        );
        if cols == 0 || row_stride < cols * cell_stride || cell_stride < 4 || cell.x <= 0.0 {
            return Vec::new();
        }
        let rows = g.data.len() / row_stride;
        let m = camera::pose7(pose.position.as_ref(), pose.orientation.as_ref());
        let mut out = Vec::new();
        for (name, path) in fields {
            let Some(field) = g.fields.iter().find(|f| f.name == *name) else {
                continue;
            };
            let float = fg::packed_element_field::NumericType::Float32 as i32;
            if field.r#type != float {
                continue;
            }
            let off = field.offset as usize;
            // μ and ν are in [0, 1]: one byte each, shown through a colour map.
            let mut bytes = vec![0_u8; cols * rows];
            for j in 0..rows {
                for i in 0..cols {
                    let at = j * row_stride + i * cell_stride + off;
                    let Some(b) = g.data.get(at..at + 4) else {
                        continue;
                    };
                    let v = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
                    bytes[j * cols + i] = if v.is_finite() {
                        (v.clamp(0.0, 1.0) * 255.0).round() as u8
                    } else {
                        0
                    };
                }
            }
            let map = rerun::GridMap::new(
                bytes,
                rerun::components::ImageFormat::l8([cols as u32, rows as u32]),
                cell.x as f32,
            )
            .with_translation([m[0], m[1], m[2] + dz])
            .with_quaternion(rerun::Quaternion::from_xyzw([m[3], m[4], m[5], m[6]]))
            .with_colormap(rerun::components::Colormap::Viridis);
            if self.rec.log(*path, &map).is_ok() {
                out.push(*path);
            }
        }
        out
    }

    fn json(&mut self, topic: &str, v: &Value) -> Vec<&'static str> {
        let mut out = Vec::new();
        for s in SCALARS.iter().filter(|s| s.topic == topic) {
            if let Some(x) = (s.pick)(v)
                && self.rec.log(s.path, &rerun::Scalars::single(x)).is_ok()
            {
                out.push(s.path);
            }
        }
        match topic {
            "/mppi/plan" => out.extend(self.plan(v)),
            "/mppi/critics" => self.critics(v),
            "/plan/route" => out.extend(self.route(v)),
            "/mission/state" => out.extend(self.mission(v)),
            "/diagnostics" => self.diagnostics(v),
            "/labels/traction" => out.extend(self.label(v)),
            "/truth/state" => {
                if let Some(p) = xy(&v["pose"]) {
                    let dot = rerun::Points3D::new([[p[0], p[1], 0.3]])
                        .with_radii([0.12_f32])
                        .with_colors([rerun::Color::from_rgb(255, 255, 255)]);
                    if self.rec.log(layout::TRUTH_POSITION, &dot).is_ok() {
                        out.push(layout::TRUTH_POSITION);
                    }
                }
            }
            _ => {}
        }
        out
    }

    fn plan(&mut self, v: &Value) -> Vec<&'static str> {
        let mut out = Vec::new();
        let rollouts: Vec<(f64, Vec<[f32; 3]>)> = v["rollouts"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|r| Some((r["w"].as_f64()?, strip(&r["xy"], 0.04)?)))
            .collect();
        let w_max = rollouts.iter().map(|r| r.0).fold(0.0_f64, f64::max);
        if !rollouts.is_empty() {
            let colours: Vec<rerun::Color> = rollouts
                .iter()
                .map(|(w, _)| {
                    let [r, g, b] = ramp(if w_max > 0.0 { (w / w_max) as f32 } else { 0.0 });
                    rerun::Color::from_rgb(r, g, b)
                })
                .collect();
            let strips = rerun::LineStrips3D::new(rollouts.into_iter().map(|r| r.1))
                .with_colors(colours)
                .with_radii([0.01_f32]);
            if self.rec.log(layout::ROLLOUTS, &strips).is_ok() {
                out.push(layout::ROLLOUTS);
            }
        }
        if let Some(best) = strip(&v["best"], 0.06) {
            let chosen = rerun::LineStrips3D::new([best])
                .with_colors([rerun::Color::from_rgb(255, 60, 200)])
                .with_radii([0.03_f32]);
            if self.rec.log(layout::CHOSEN, &chosen).is_ok() {
                out.push(layout::CHOSEN);
            }
        }
        let reason = v["stop_reason"].as_str().map(str::to_owned);
        if self.events.stop_reason.as_ref() != Some(&reason) {
            let was = self.events.stop_reason.replace(reason.clone());
            match (&reason, was) {
                (Some(r), _) => self.event(&format!("stop: {r}"), rerun::TextLogLevel::WARN),
                (None, Some(Some(_))) => self.event("moving again", rerun::TextLogLevel::INFO),
                _ => {}
            }
        }
        out
    }

    fn critics(&mut self, v: &Value) {
        let mut logged = Vec::new();
        for c in v["critics"].as_array().into_iter().flatten() {
            let (Some(name), Some(cost)) = (c["name"].as_str(), c["cost"].as_f64()) else {
                continue;
            };
            if !cost.is_finite()
                || !name
                    .chars()
                    .all(|ch| ch.is_ascii_alphanumeric() || ch == '_')
            {
                continue;
            }
            let path = format!("{}/{name}", layout::CRITICS);
            if self
                .rec
                .log(path.as_str(), &rerun::Scalars::single(cost))
                .is_ok()
            {
                logged.push(path);
            }
        }
        for p in logged {
            *self.counts.entry(p).or_default() += 1;
        }
    }

    fn route(&self, v: &Value) -> Vec<&'static str> {
        let Some(points) = strip(&v["points"], 0.08) else {
            return Vec::new();
        };
        let line = rerun::LineStrips3D::new([points])
            .with_colors([rerun::Color::from_rgb(80, 200, 255)])
            .with_radii([0.04_f32]);
        if self.rec.log(layout::ROUTE, &line).is_err() {
            return Vec::new();
        }
        vec![layout::ROUTE]
    }

    fn mission(&mut self, v: &Value) -> Vec<&'static str> {
        let state = v["state"].as_str().unwrap_or("?").to_owned();
        let reason = v["reason"].as_str().map(str::to_owned);
        let now = (state.clone(), reason.clone());
        if self.events.mission.as_ref() != Some(&now) {
            let was = self.events.mission.replace(now);
            let from = was.map_or_else(|| "start".to_owned(), |w| w.0);
            let text = match reason {
                Some(r) => format!("mission: {from} → {state} ({r})"),
                None => format!("mission: {from} → {state}"),
            };
            let level = if state == "failed" || state == "stopped" {
                rerun::TextLogLevel::WARN
            } else {
                rerun::TextLogLevel::INFO
            };
            self.event(&text, level);
        }
        let estop = v["estop"].as_bool().unwrap_or(false);
        if self.events.estop != Some(estop) {
            let was = self.events.estop.replace(estop);
            if estop {
                self.event("e-stop pressed", rerun::TextLogLevel::ERROR);
            } else if was == Some(true) {
                self.event("e-stop released", rerun::TextLogLevel::INFO);
            }
        }
        // The waypoints are logged when they change, not at the state's 2 Hz.
        let key = v["waypoints"].to_string();
        if self.events.waypoints.as_deref() == Some(key.as_str()) {
            return Vec::new();
        }
        self.events.waypoints = Some(key);
        let mut positions = Vec::new();
        let mut colours = Vec::new();
        let mut labels = Vec::new();
        for (i, w) in v["waypoints"].as_array().into_iter().flatten().enumerate() {
            let (Some(x), Some(y)) = (w["x_m"].as_f64(), w["y_m"].as_f64()) else {
                continue;
            };
            positions.push([x as f32, y as f32, 0.1]);
            colours.push(if w["reached"].as_bool() == Some(true) {
                rerun::Color::from_rgb(60, 220, 90)
            } else {
                rerun::Color::from_rgb(255, 170, 0)
            });
            labels.push(format!("{i}"));
        }
        let points = rerun::Points3D::new(positions)
            .with_colors(colours)
            .with_labels(labels)
            .with_radii([0.3_f32]);
        if self.rec.log(layout::WAYPOINTS, &points).is_err() {
            return Vec::new();
        }
        vec![layout::WAYPOINTS]
    }

    fn diagnostics(&mut self, v: &Value) {
        let now: BTreeSet<String> = v["items"]
            .as_array()
            .into_iter()
            .flatten()
            .filter(|it| it["level"].as_u64() == Some(2))
            .map(|it| {
                format!(
                    "{}: {}",
                    it["name"].as_str().unwrap_or("?"),
                    it["message"].as_str().unwrap_or("")
                )
            })
            .collect();
        let new: Vec<String> = now.difference(&self.events.faults).cloned().collect();
        let cleared: Vec<String> = self.events.faults.difference(&now).cloned().collect();
        for f in new {
            self.event(&format!("fault: {f}"), rerun::TextLogLevel::ERROR);
        }
        for f in cleared {
            self.event(&format!("cleared: {f}"), rerun::TextLogLevel::INFO);
        }
        self.events.faults = now;
    }

    fn label(&self, v: &Value) -> Vec<&'static str> {
        let (Some(p), Some(mu)) = (xy(&v["pose"]), v["mu"].as_f64()) else {
            return Vec::new();
        };
        let colour = if v["ok"].as_bool() == Some(true) {
            let [r, g, b] = ramp(mu as f32);
            rerun::Color::from_rgb(r, g, b)
        } else {
            rerun::Color::from_rgb(128, 128, 128)
        };
        let dot = rerun::Points3D::new([[p[0], p[1], 0.15]])
            .with_colors([colour])
            .with_radii([0.1_f32]);
        if self.rec.log(layout::LABEL_POINTS, &dot).is_err() {
            return Vec::new();
        }
        vec![layout::LABEL_POINTS]
    }
}

/// A `pose` object's `x_m`, `y_m`.
fn xy(pose: &Value) -> Option<[f32; 2]> {
    Some([pose["x_m"].as_f64()? as f32, pose["y_m"].as_f64()? as f32])
}

/// A JSON list of `[x, y]` as a 3-D line `z` m above the ground; `None` when it has fewer
/// than two points.
fn strip(points: &Value, z: f32) -> Option<Vec<[f32; 3]>> {
    let line: Vec<[f32; 3]> = points
        .as_array()?
        .iter()
        .filter_map(|p| Some([p[0].as_f64()? as f32, p[1].as_f64()? as f32, z]))
        .collect();
    (line.len() >= 2).then_some(line)
}
