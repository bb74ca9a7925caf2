//! Wall time per pipeline stage: the source's step, the sensor handling, each tick and the
//! sinks, and the age of the map each control tick acts on. `wayfaster bench pipeline` prints
//! them; they are kept for any run, in bounded rings, so a long run costs no more memory than a
//! short one.

use std::collections::BTreeMap;
use std::time::Duration;

/// Samples kept per series: the newest ones (about 14 minutes of a 20 Hz tick).
const KEPT: usize = 16_384;

/// One timed series: how many samples came, their total, and the newest [`KEPT`] of them.
#[derive(Debug, Default, Clone)]
struct Series {
    count: u64,
    total_ms: f64,
    kept_ms: Vec<f32>,
    next: usize,
}

impl Series {
    fn push(&mut self, ms: f64) {
        self.count += 1;
        self.total_ms += ms;
        if self.kept_ms.len() < KEPT {
            self.kept_ms.push(ms as f32);
        } else {
            self.kept_ms[self.next] = ms as f32;
            self.next = (self.next + 1) % KEPT;
        }
    }
}

/// A series' figures: the count, the total and the median and 99th percentile of the kept
/// samples (milliseconds).
#[derive(Debug, Clone, serde::Serialize)]
pub struct SeriesFigures {
    pub name: String,
    pub count: u64,
    pub total_ms: f64,
    pub median_ms: f64,
    pub p99_ms: f64,
}

/// The pipeline's timing as it stands.
#[derive(Debug, Clone, serde::Serialize)]
pub struct StageFigures {
    /// Per stage, in the order the pipeline runs them.
    pub stages: Vec<SeriesFigures>,
    /// The age of the map (its stamp against the source's clock) when a control tick used it.
    pub map_age: Option<SeriesFigures>,
    /// The learned network's time per update, on its own thread.
    pub network: Option<SeriesFigures>,
    /// Maps the control ticks took (each counted once, however many ticks used it).
    pub maps_taken: u64,
    /// Steps that started more than one control period late, and the worst lag.
    pub late_steps: u64,
    pub worst_lag_ms: f64,
}

/// The timed series by name. Names are `&'static str` so that timing a call allocates nothing.
#[derive(Debug, Default)]
pub struct Stages {
    by_name: BTreeMap<&'static str, (usize, Series)>,
    map_age: Series,
    network: Series,
    maps_taken: u64,
    last_map_ns: Option<u64>,
}

impl Stages {
    /// Adds one call of `stage` that took `took`.
    pub fn record(&mut self, stage: &'static str, took: Duration) {
        let order = self.by_name.len();
        self.by_name
            .entry(stage)
            .or_insert_with(|| (order, Series::default()))
            .1
            .push(took.as_secs_f64() * 1e3);
    }

    /// A control tick at `now_ns` acted on the map stamped `stamp_ns`.
    pub fn map_used(&mut self, now_ns: u64, stamp_ns: u64) {
        self.map_age
            .push(now_ns.saturating_sub(stamp_ns) as f64 * 1e-6);
        if self.last_map_ns.replace(stamp_ns) != Some(stamp_ns) {
            self.maps_taken += 1;
        }
    }

    /// The learned network delivered a map that took `compute_ms`.
    pub fn network_update(&mut self, compute_ms: f64) {
        self.network.push(compute_ms);
    }

    /// The figures so far.
    pub fn figures(&self, late_steps: u64, worst_lag: Duration) -> StageFigures {
        let mut stages: Vec<_> = self.by_name.iter().collect();
        stages.sort_by_key(|(_, (order, _))| *order);
        let non_empty = |name: &str, s: &Series| (s.count > 0).then(|| figures(name, s));
        StageFigures {
            stages: stages
                .into_iter()
                .map(|(name, (_, s))| figures(name, s))
                .collect(),
            map_age: non_empty("map age at control", &self.map_age),
            network: non_empty("learned network", &self.network),
            maps_taken: self.maps_taken,
            late_steps,
            worst_lag_ms: worst_lag.as_secs_f64() * 1e3,
        }
    }
}

fn figures(name: &str, s: &Series) -> SeriesFigures {
    let mut kept: Vec<f64> = s.kept_ms.iter().map(|&v| f64::from(v)).collect();
    let (median_ms, p99_ms) = median_p99(&mut kept);
    SeriesFigures {
        name: name.to_owned(),
        count: s.count,
        total_ms: s.total_ms,
        median_ms,
        p99_ms,
    }
}

/// Median and 99th percentile of a set of samples, in the samples' unit (NaN when empty).
pub fn median_p99(samples: &mut [f64]) -> (f64, f64) {
    if samples.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    samples.sort_by(f64::total_cmp);
    let at = |q: f64| samples[((samples.len() - 1) as f64 * q).round() as usize];
    (at(0.5), at(0.99))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn figures_keep_the_order_of_first_use_and_the_quantiles_of_the_kept_samples() {
        let mut s = Stages::default();
        for i in 1..=100_u64 {
            s.record("step", Duration::from_millis(i));
            s.record("control", Duration::from_millis(2));
        }
        s.map_used(1_150_000_000, 1_000_000_000);
        s.map_used(1_250_000_000, 1_000_000_000);
        let f = s.figures(3, Duration::from_millis(7));
        let names: Vec<_> = f.stages.iter().map(|x| x.name.as_str()).collect();
        assert_eq!(names, ["step", "control"]);
        let step = &f.stages[0];
        assert_eq!(step.count, 100);
        assert!((step.median_ms - 50.0).abs() <= 1.0, "{step:?}");
        assert!((step.p99_ms - 99.0).abs() <= 1.0, "{step:?}");
        assert!((step.total_ms - 5050.0).abs() < 1e-6);
        let age = f.map_age.expect("map ages");
        assert_eq!((age.count, f.maps_taken, f.late_steps), (2, 1, 3));
        assert!(f.network.is_none());
    }

    #[test]
    fn a_long_run_keeps_a_bounded_number_of_samples() {
        let mut s = Series::default();
        for i in 0..(3 * KEPT) {
            s.push(i as f64);
        }
        assert_eq!(s.kept_ms.len(), KEPT);
        assert_eq!(s.count, 3 * KEPT as u64);
        // The oldest kept sample is the first of the newest KEPT.
        assert!(s.kept_ms.iter().all(|&v| v >= (2 * KEPT) as f32));
    }
}
