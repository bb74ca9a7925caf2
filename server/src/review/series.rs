//! The timeline's series: where each comes from, how it is read, and how it is cut to the
//! pixels a plot draws.

use serde::Serialize;
use serde_json::Value;

/// One time series of the timeline: where it comes from and how it is read.
#[derive(Debug)]
pub struct SeriesSpec {
    /// The key in the story's JSON (with its unit).
    pub key: &'static str,
    /// The label a person reads.
    pub label: &'static str,
    /// The unit shown on the axis ("" for none).
    pub unit: &'static str,
    /// The channel it is read from.
    pub topic: &'static str,
    /// The message's top-level field it is read from: the reader parses only the fields some
    /// series or event needs, and skips the rest (a plan's rollouts, a mission's route).
    pub field: &'static str,
    /// The value, from that field's content, if the message has one.
    pub pick: fn(&Value) -> Option<f64>,
}

pub(super) fn num(v: &Value) -> Option<f64> {
    v.as_f64().filter(|x| x.is_finite())
}

/// Every series the review shows, in the order the timeline stacks them.
pub const SERIES: &[SeriesSpec] = &[
    SeriesSpec {
        key: "mu",
        label: "RHE μ",
        unit: "",
        topic: "/rhe/estimate",
        field: "mu",
        pick: num,
    },
    SeriesSpec {
        key: "nu",
        label: "RHE ν",
        unit: "",
        topic: "/rhe/estimate",
        field: "nu",
        pick: num,
    },
    SeriesSpec {
        key: "dtheta_deg",
        label: "RHE Δθ",
        unit: "°",
        topic: "/rhe/estimate",
        field: "dtheta_rad",
        pick: |v| num(v).map(f64::to_degrees),
    },
    SeriesSpec {
        key: "speed_cmd_mps",
        label: "commanded speed",
        unit: "m/s",
        topic: "/robot/state",
        field: "command",
        pick: |v| num(&v["v_mps"]),
    },
    SeriesSpec {
        key: "speed_mps",
        label: "achieved speed",
        unit: "m/s",
        topic: "/robot/state",
        field: "speed_mps",
        pick: num,
    },
    SeriesSpec {
        key: "mppi_cost",
        label: "MPPI total cost",
        unit: "",
        topic: "/mppi/critics",
        field: "total",
        pick: num,
    },
    SeriesSpec {
        key: "mppi_ess",
        label: "MPPI effective samples",
        unit: "",
        topic: "/mppi/plan",
        field: "effective_samples",
        pick: num,
    },
    SeriesSpec {
        key: "gnss_sigma_m",
        label: "GNSS σ (horizontal)",
        unit: "m",
        topic: "/raw/gnss",
        field: "covariance_enu_m2",
        pick: |c| Some(((num(&c[0])? + num(&c[4])?) / 2.0).max(0.0).sqrt()),
    },
    SeriesSpec {
        key: "rhe_quality",
        label: "RHE quality",
        unit: "",
        topic: "/rhe/estimate",
        field: "quality",
        pick: num,
    },
    SeriesSpec {
        key: "link_age_s",
        label: "robot link: oldest required sensor",
        unit: "s",
        topic: "/robot/link",
        field: "topics",
        pick: |v| {
            v.as_array()?
                .iter()
                .filter(|t| t["required"].as_bool() == Some(true))
                .filter_map(|t| num(&t["age_s"]))
                .reduce(f64::max)
        },
    },
    SeriesSpec {
        key: "true_mu",
        label: "true μ (sim)",
        unit: "",
        topic: "/truth/state",
        field: "mu",
        pick: num,
    },
    SeriesSpec {
        key: "true_nu",
        label: "true ν (sim)",
        unit: "",
        topic: "/truth/state",
        field: "nu",
        pick: num,
    },
];

/// A time series: seconds from the recording's start and values.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Series {
    pub t_s: Vec<f64>,
    pub v: Vec<f64>,
}

/// A series reduced to buckets of equal time: each bucket's time, least and greatest value.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Decimated {
    pub t_s: Vec<f64>,
    pub min: Vec<f64>,
    pub max: Vec<f64>,
}

impl Series {
    /// At most `buckets` (time, min, max) triples over `[t0_s, t1_s]`: what a plot of that many
    /// pixels can show, whatever the series' length. Empty buckets are left out.
    pub fn decimated(&self, t0_s: f64, t1_s: f64, buckets: usize) -> Decimated {
        let mut out = Decimated::default();
        if buckets == 0 || t1_s <= t0_s || self.t_s.is_empty() {
            return out;
        }
        let width_s = (t1_s - t0_s) / buckets as f64;
        let mut current: Option<(usize, f64, f64)> = None;
        let flush = |b: (usize, f64, f64), out: &mut Decimated| {
            out.t_s.push(t0_s + (b.0 as f64 + 0.5) * width_s);
            out.min.push(b.1);
            out.max.push(b.2);
        };
        for (&t, &v) in self.t_s.iter().zip(&self.v) {
            if t < t0_s || t > t1_s {
                continue;
            }
            let k = (((t - t0_s) / width_s) as usize).min(buckets - 1);
            current = match current {
                Some((b, lo, hi)) if b == k => Some((b, lo.min(v), hi.max(v))),
                Some(done) => {
                    flush(done, &mut out);
                    Some((k, v, v))
                }
                None => Some((k, v, v)),
            };
        }
        if let Some(done) = current {
            flush(done, &mut out);
        }
        out
    }
}
