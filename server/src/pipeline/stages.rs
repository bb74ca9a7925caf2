//! Wall time per pipeline stage: the source's step, the sensor handling, each tick and the
//! sinks, and the age of the map each control tick acts on. `wayfaster bench pipeline` prints
//! them; they are kept for any run, in bounded rings, so a long run costs no more memory than a
//! short one. A paced run also counts the steps that fell behind their clock and charges each
//! (see [`Stages::step_began`]): to the machine when the step would not have been late had the
//! thread woken on time from its last sleep and kept its CPU since, else to the slowest stage
//! since the last step that was on time.
//!
//! The machine's two are told apart from the pipeline's own work by the kernel's account of the
//! thread ([`ThreadClock`]): the time it ran, which leaves out time a hypervisor took its CPU
//! (paravirtual steal accounting), and how many times it was switched in. Wall time the thread
//! did not run, with no switch, is time its CPU was paused under it: on this project's 2-core
//! virtual machine a trace showed the control thread running a 13.7 ms control tick with no
//! timer interrupt for 13.3 ms, where the tick takes 2 ms (docs/reliability.md).

use std::collections::BTreeMap;
use std::os::unix::fs::FileExt;
use std::time::{Duration, Instant};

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
    /// Of the late steps, those charged to the machine.
    pub late_by_the_machine: u64,
}

/// A late step made late mostly by the thread's late wake-up from its last pacing sleep: the
/// kernel ran it late (a timer or wake-up interrupt held back, another thread in a kernel path
/// that does not yield, the hypervisor). The machine's, not the pipeline's work.
pub const WOKE_LATE: &str = "the machine: woke late from its sleep";
/// A late step made late mostly by time the thread, running, was not on its CPU without being
/// switched out: the CPU was paused under it (a hypervisor's steal). The machine's.
pub const CPU_PAUSED: &str = "the machine: its CPU paused while it ran";
/// A late step of the pipeline's own that no one stage explains (several stages each under half
/// the lag, or waits on other threads).
pub const NO_SLOW_STAGE: &str = "no one slow stage";

/// The kernel's account of one thread: the time it ran on a CPU and how many times it was
/// switched in (`/proc/thread-self/schedstat`, opened on that thread). Off Linux, or without the
/// file, it reads nothing and late steps are charged by wall time alone.
#[derive(Debug, Default)]
pub struct ThreadClock {
    file: Option<std::fs::File>,
}

/// One reading of a [`ThreadClock`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ThreadTimes {
    /// Time on a CPU (without a hypervisor's steal).
    pub ran: Duration,
    /// Times it was switched in.
    pub switches: u64,
}

impl ThreadClock {
    /// The calling thread's clock.
    pub fn of_this_thread() -> Self {
        Self {
            file: std::fs::File::open("/proc/thread-self/schedstat").ok(),
        }
    }

    /// The thread's times now, when its file reads as the kernel writes it.
    pub fn read(&self) -> Option<ThreadTimes> {
        let mut buf = [0u8; 96];
        let n = self.file.as_ref()?.read_at(&mut buf, 0).ok()?;
        parse_schedstat(std::str::from_utf8(&buf[..n]).ok()?)
    }
}

/// `exec_ns run_delay_ns timeslices` as the kernel writes it.
fn parse_schedstat(text: &str) -> Option<ThreadTimes> {
    let mut fields = text.split_whitespace();
    let ran_ns: u64 = fields.next()?.parse().ok()?;
    let _waiting_ns: u64 = fields.next()?.parse().ok()?;
    let switches = fields.next()?.parse().ok()?;
    Some(ThreadTimes {
        ran: Duration::from_nanos(ran_ns),
        switches,
    })
}

/// The pacing of a paced run: its late steps, the worst lag and who they are charged to.
#[derive(Debug, Default)]
struct Pacing {
    late_steps: u64,
    worst_lag: Duration,
    /// The slowest stage since the last step that was on time.
    slowest: Option<(&'static str, Duration)>,
    late_after: BTreeMap<&'static str, u64>,
    /// The last step that slept until its time (so had caught up): when it began, the thread's
    /// times then, and how late it woke.
    caught_up: Option<(Instant, Option<ThreadTimes>, Duration)>,
}

/// How a step began: its lag behind its time, whether it slept until its time first (and how
/// late it woke; the lag then is that), and the thread's times.
#[derive(Debug, Clone, Copy)]
pub struct StepStart {
    pub lag: Duration,
    pub slept: bool,
    pub at: Instant,
    pub times: Option<ThreadTimes>,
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
    clock: ThreadClock,
}

impl Stages {
    /// Reads the calling thread's times at each step from now on (call it on the thread that
    /// runs the steps).
    pub fn clock_this_thread(&mut self) {
        self.clock = ThreadClock::of_this_thread();
    }

    /// A step beginning now, `lag` behind its time, after a sleep until its time or not.
    pub fn step_start(&self, lag: Duration, slept: bool) -> StepStart {
        StepStart {
            lag,
            slept,
            at: Instant::now(),
            times: self.clock.read(),
        }
    }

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

    /// A step of a paced run began; it is late when its lag is more than `late_after`.
    ///
    /// Since the last step that slept until its time, the lag grew by that step's late wake-up,
    /// by the time the thread ran, and by the time it did not. A late step is the machine's when
    /// taking away the late wake-up and, if the thread was never switched out since, the time
    /// it did not run (its CPU paused under it) leaves it on time: [`WOKE_LATE`] or
    /// [`CPU_PAUSED`], whichever was longer. Otherwise it is the pipeline's own, charged to the
    /// slowest stage since the last on-time step when that took at least half of what is left,
    /// else to [`NO_SLOW_STAGE`]. A wait on another thread is a switch, so it stays the
    /// pipeline's.
    pub fn step_began(&mut self, step: StepStart, late_after: Duration) {
        let p = &mut self.pacing;
        if step.slept {
            p.caught_up = Some((step.at, step.times, step.lag));
        }
        p.worst_lag = p.worst_lag.max(step.lag);
        if step.lag <= late_after {
            p.slowest = None;
            return;
        }
        p.late_steps += 1;
        let (woke_late, paused) = match p.caught_up {
            Some((since, then, woke_late)) => {
                let paused = match (then, step.times) {
                    (Some(then), Some(now)) if now.switches == then.switches => (step.at)
                        .saturating_duration_since(since)
                        .saturating_sub(now.ran.saturating_sub(then.ran)),
                    _ => Duration::ZERO,
                };
                (woke_late, paused)
            }
            None => (Duration::ZERO, Duration::ZERO),
        };
        let own = step.lag.saturating_sub(woke_late + paused);
        let culprit = if own <= late_after {
            if woke_late >= paused {
                WOKE_LATE
            } else {
                CPU_PAUSED
            }
        } else {
            match p.slowest {
                Some((stage, took)) if took * 2 >= own => stage,
                _ => NO_SLOW_STAGE,
            }
        };
        *p.late_after.entry(culprit).or_default() += 1;
    }

    /// The late steps charged to the machine ([`WOKE_LATE`], [`CPU_PAUSED`]).
    pub fn late_by_the_machine(&self) -> u64 {
        [WOKE_LATE, CPU_PAUSED]
            .iter()
            .filter_map(|k| self.pacing.late_after.get(k))
            .sum()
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
            late_by_the_machine: self.late_by_the_machine(),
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

    /// A step that began `lag` after its time, the thread having run `ran_ms` in all and been
    /// switched in `switches` times; `slept` when it slept until its time first.
    fn step(at: Instant, lag: Duration, slept: bool, ran_ms: u64, switches: u64) -> StepStart {
        StepStart {
            lag,
            slept,
            at,
            times: Some(ThreadTimes {
                ran: Duration::from_millis(ran_ms),
                switches,
            }),
        }
    }

    #[test]
    fn a_late_step_is_charged_to_the_slowest_stage_since_the_last_on_time_step() {
        let ms = Duration::from_millis;
        let t0 = Instant::now();
        let late_after = ms(12);
        let mut s = Stages::default();
        // On time: whatever ran before is forgotten.
        s.record("route", ms(40));
        s.step_began(step(t0, ms(1), true, 0, 1), late_after);
        // Two steps of work, the thread on its CPU all along, then a late step: the slower stage
        // is charged.
        s.record("map", ms(9));
        s.record("of which: the sinks", ms(30));
        s.step_began(step(t0 + ms(9), ms(5), false, 9, 1), late_after);
        s.record("control", ms(14));
        s.step_began(step(t0 + ms(23), ms(20), false, 23, 1), late_after);
        // Still behind: the same stage is charged again until a step is on time.
        s.step_began(step(t0 + ms(23), ms(15), false, 23, 1), late_after);
        // Late with no stage near the lag and the thread on its CPU: several small stages.
        s.step_began(step(t0 + ms(30), ms(0), true, 30, 2), late_after);
        s.record("state", ms(1));
        s.step_began(step(t0 + ms(60), ms(30), false, 60, 2), late_after);
        let f = s.figures();
        assert_eq!((f.late_steps, f.worst_lag_ms), (3, 30.0));
        let by: Vec<_> = f.late_after.iter().map(|(n, c)| (n.as_str(), *c)).collect();
        assert_eq!(by, [("control", 2), (NO_SLOW_STAGE, 1)]);
        assert_eq!(f.late_by_the_machine, 0);
    }

    #[test]
    fn a_step_made_late_by_the_machine_is_charged_to_it_not_to_the_stage_it_ran() {
        let ms = Duration::from_millis;
        let t0 = Instant::now();
        let late_after = ms(12);
        let mut s = Stages::default();
        s.step_began(step(t0, ms(0), true, 0, 1), late_after);
        // A control tick of 15 ms on the wall during which the thread ran 2 ms, never switched
        // out: its CPU was paused under it.
        s.record("control", ms(15));
        s.step_began(step(t0 + ms(15), ms(14), false, 2, 1), late_after);
        // The same wall time with the thread switched out in between: it waited on something
        // of the pipeline's (a lock, another thread), so the stage is charged.
        s.step_began(step(t0 + ms(20), ms(0), true, 2, 2), late_after);
        s.record("control", ms(15));
        s.step_began(step(t0 + ms(35), ms(14), false, 4, 4), late_after);
        // A wake-up 13 ms late from the pacing sleep is the machine's, and so is the step still
        // behind after it while the pipeline catches up.
        s.step_began(step(t0 + ms(40), ms(0), true, 4, 5), late_after);
        s.step_began(step(t0 + ms(55), ms(13), true, 4, 6), late_after);
        s.record("control", ms(2));
        s.step_began(step(t0 + ms(57), ms(13), false, 6, 6), late_after);
        // Still behind after the machine's delay, a tick of the pipeline's own that takes
        // 14 ms of CPU on top would have made it late by itself: its own work.
        s.record("control", ms(14));
        s.step_began(step(t0 + ms(71), ms(27), false, 20, 6), late_after);
        let f = s.figures();
        let by: BTreeMap<_, _> = f.late_after.iter().map(|(n, c)| (n.as_str(), *c)).collect();
        assert_eq!(by[CPU_PAUSED], 1);
        assert_eq!(by[WOKE_LATE], 2);
        assert_eq!(by["control"], 2);
        assert_eq!((f.late_steps, f.late_by_the_machine), (5, 3));
    }

    #[test]
    fn the_thread_clock_reads_the_kernels_account_of_this_thread() {
        assert_eq!(
            parse_schedstat("123456789 42 7\n"),
            Some(ThreadTimes {
                ran: Duration::from_nanos(123_456_789),
                switches: 7
            })
        );
        assert_eq!(parse_schedstat("garbage"), None);
        // On Linux the file is there; the thread has run, and keeps running.
        let clock = ThreadClock::of_this_thread();
        if let Some(first) = clock.read() {
            let spin = Instant::now();
            while spin.elapsed() < Duration::from_millis(5) {
                std::hint::spin_loop();
            }
            let then = clock.read().expect("a second reading");
            assert!(then.ran > first.ran, "{first:?} {then:?}");
        }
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
