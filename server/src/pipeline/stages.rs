//! Wall time per pipeline stage: the source's step, the sensor handling, each tick and the
//! sinks, and the age of the map each control tick acts on. `wayfaster bench pipeline` prints
//! them; they are kept for any run, in bounded rings, so a long run costs no more memory than a
//! short one. A paced run also counts the steps that fell behind their clock, each charged to the
//! slowest stage since the last step that was on time (or to the machine, when no stage took
//! even half of the lag: the pipeline waited for a CPU).

use std::collections::BTreeMap;
use std::time::Duration;

/// The prefix of a stage timed inside another one (the sinks, inside the ticks that emit).
pub const NESTED: &str = "of which: ";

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
    /// The late steps by the stage they are charged to (see the module comment), the most
    /// first.
    pub late_after: Vec<(String, u64)>,
}

/// What a late step is charged to when no stage since the last on-time step took half its lag.
pub const WAITED_FOR_A_CPU: &str = "no slow stage (waiting for a CPU)";

/// The pacing of a paced run: its late steps, the worst lag and who they are charged to.
#[derive(Debug, Default)]
struct Pacing {
    late_steps: u64,
    worst_lag: Duration,
    /// The slowest stage since the last step that was on time.
    slowest: Option<(&'static str, Duration)>,
    late_after: BTreeMap<&'static str, u64>,
}

/// The timed series by name. Names are `&'static str` so that timing a call allocates nothing.
#[derive(Debug, Default)]
pub struct Stages {
    by_name: BTreeMap<&'static str, (usize, Series)>,
    map_age: Series,
    network: Series,
    maps_taken: u64,
    last_map_ns: Option<u64>,
    pacing: Pacing,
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
        if !stage.starts_with(NESTED)
            && self
                .pacing
                .slowest
                .is_none_or(|(_, slowest)| took > slowest)
        {
            self.pacing.slowest = Some((stage, took));
        }
    }

    /// A step of a paced run began `lag` after it was due; it is late when that is more than
    /// `late_after`.
    pub fn step_began(&mut self, lag: Duration, late_after: Duration) {
        let p = &mut self.pacing;
        p.worst_lag = p.worst_lag.max(lag);
        if lag <= late_after {
            p.slowest = None;
            return;
        }
        p.late_steps += 1;
        let culprit = match p.slowest {
            Some((stage, took)) if took * 2 >= lag => stage,
            _ => WAITED_FOR_A_CPU,
        };
        *p.late_after.entry(culprit).or_default() += 1;
    }

    /// Steps that began late so far, and the worst lag.
    pub fn late(&self) -> (u64, Duration) {
        (self.pacing.late_steps, self.pacing.worst_lag)
    }

    /// The stages the most late steps are charged to, with how many, the most first (at most
    /// `n` of them).
    pub fn most_late_after(&self, n: usize) -> Vec<(&'static str, u64)> {
        let mut by: Vec<_> = (self.pacing.late_after.iter())
            .map(|(name, count)| (*name, *count))
            .collect();
        by.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(b.0)));
        by.truncate(n);
        by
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
    pub fn figures(&self) -> StageFigures {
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
            late_steps: self.pacing.late_steps,
            worst_lag_ms: self.pacing.worst_lag.as_secs_f64() * 1e3,
            late_after: (self.most_late_after(usize::MAX).into_iter())
                .map(|(name, n)| (name.to_owned(), n))
                .collect(),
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
        let f = s.figures();
        let names: Vec<_> = f.stages.iter().map(|x| x.name.as_str()).collect();
        assert_eq!(names, ["step", "control"]);
        let step = &f.stages[0];
        assert_eq!(step.count, 100);
        assert!((step.median_ms - 50.0).abs() <= 1.0, "{step:?}");
        assert!((step.p99_ms - 99.0).abs() <= 1.0, "{step:?}");
        assert!((step.total_ms - 5050.0).abs() < 1e-6);
        let age = f.map_age.expect("map ages");
        assert_eq!((age.count, f.maps_taken, f.late_steps), (2, 1, 0));
        assert!(f.network.is_none());
    }

    #[test]
    fn a_late_step_is_charged_to_the_slowest_stage_since_the_last_on_time_step() {
        let ms = Duration::from_millis;
        let mut s = Stages::default();
        // On time: whatever ran before is forgotten.
        s.record("route", ms(40));
        s.step_began(ms(1), ms(12));
        // Two steps of work, then a late step: the slower stage is charged.
        s.record("map", ms(9));
        s.record("of which: the sinks", ms(30));
        s.step_began(ms(5), ms(12));
        s.record("control", ms(14));
        s.step_began(ms(20), ms(12));
        // Still behind: the same stage is charged again until a step is on time.
        s.step_began(ms(15), ms(12));
        // Late with no stage near the lag: the pipeline waited for a CPU.
        s.step_began(ms(0), ms(12));
        s.record("state", ms(1));
        s.step_began(ms(30), ms(12));
        let f = s.figures();
        assert_eq!((f.late_steps, f.worst_lag_ms), (3, 30.0));
        let by: Vec<_> = f.late_after.iter().map(|(n, c)| (n.as_str(), *c)).collect();
        assert_eq!(by, [("control", 2), (WAITED_FOR_A_CPU, 1)]);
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
