//! The figures of a recording that both the writer and the readers compute: message count,
//! time bounds and the distance travelled, and the `wayfaster.summary` record made of them.

use std::collections::BTreeMap;
use std::time::Duration;

/// The topic the odometer follows: the robot state carries the pose in the world frame.
pub const ODOMETRY_TOPIC: &str = "/robot/state";

/// What the recorder did, for the run's summary and the tests.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RecorderStats {
    pub messages: u64,
    pub chunks: u64,
    /// Largest chunk's uncompressed records, as counted by the recorder.
    pub max_chunk_bytes: u64,
    /// Longest wall time a written message waited before its chunk reached the file.
    pub max_flush_wait: Duration,
    /// Longest log-time span of one chunk, in nanoseconds.
    pub max_chunk_span_ns: u64,
    pub first_log_ns: Option<u64>,
    pub last_log_ns: Option<u64>,
    pub distance_m: f64,
    pub file_bytes: u64,
}

impl RecorderStats {
    pub fn duration_s(&self) -> f64 {
        match (self.first_log_ns, self.last_log_ns) {
            (Some(a), Some(b)) => b.saturating_sub(a) as f64 * 1e-9,
            _ => 0.0,
        }
    }
}

/// Sums the planar distance travelled along the odometry topic.
#[derive(Debug, Default, Clone)]
pub struct Odometer {
    last_xy: Option<(f64, f64)>,
    distance_m: f64,
}

impl Odometer {
    /// Feeds one message; messages of other topics are ignored.
    pub fn observe(&mut self, topic: &str, data: &[u8]) {
        if topic != ODOMETRY_TOPIC {
            return;
        }
        let Ok(v) = serde_json::from_slice::<serde_json::Value>(data) else {
            return;
        };
        let pose = &v["pose"];
        let (Some(x), Some(y)) = (pose["x_m"].as_f64(), pose["y_m"].as_f64()) else {
            return;
        };
        if !(x.is_finite() && y.is_finite()) {
            return;
        }
        if let Some((x0, y0)) = self.last_xy {
            self.distance_m += (x - x0).hypot(y - y0);
        }
        self.last_xy = Some((x, y));
    }

    pub fn distance_m(&self) -> f64 {
        self.distance_m
    }
}

/// The `wayfaster.summary` record for the given figures.
pub(crate) fn summary_metadata(stats: &RecorderStats, distance_m: f64) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    m.insert("duration_s".into(), format!("{:.3}", stats.duration_s()));
    m.insert("distance_m".into(), format!("{distance_m:.3}"));
    m.insert("messages".into(), stats.messages.to_string());
    if let Some(t) = stats.first_log_ns {
        m.insert("first_log_ns".into(), t.to_string());
    }
    if let Some(t) = stats.last_log_ns {
        m.insert("last_log_ns".into(), t.to_string());
    }
    m
}
