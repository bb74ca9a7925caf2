//! The derived channels of an imported drive: what a live run makes of the same readings.
//! The readings go to the pipeline's own estimator stage (`pipeline::estimator`) on the bag's
//! clock, which is solved and published on the pipeline's own periods, so the recording
//! carries `/gnss/fix`, `/rhe/estimate`, `/robot/pose`, `/tf`, `/robot/state` and the viewer
//! images `/camera/color` and `/camera/depth` beside the raw channels, each made by the code a
//! live run uses. The odometer (the listing's distance) and replay then see an imported drive
//! as they see a recorded one.

use std::collections::BTreeMap;

use bytes::Bytes;
use nav::geo::{Datum, LatLonAlt};
use nav::model::Command;

use crate::pipeline::estimator::{
    ESTIMATE_PERIOD_NS, Estimator, POSE_PERIOD_NS, STATE_PERIOD_NS, frame_messages,
    gnss_fix_message, pose_messages, robot_state,
};
use crate::schemas::{self, Channels};
use crate::sources::Sensor;
use crate::sources::ros2::RobotConfig;

/// The viewer JPEG's quality: the pipeline's default `camera_quality`.
const CAMERA_QUALITY: u8 = 70;

/// A gap in the readings longer than this is not filled with ticks (a bag of two drives, or
/// a stamp from another clock): the schedule resumes at the next reading.
const MAX_GAP_NS: u64 = 2_000_000_000;

/// One derived message: channel (of [`Channels`]), log time, payload.
pub type Out = (u32, u64, Bytes);

/// The estimator over an imported drive and its tick schedule.
#[derive(Debug)]
pub struct Derive {
    ch: Channels,
    /// The robot file's `[datum]`, or the first usable fix (as the live link chooses it).
    datum: Option<Datum>,
    est: Option<Estimator>,
    /// When the estimate, pose and state ticks fall due next, ns.
    next: [u64; 3],
    command: Command,
    /// Why readings were refused by the estimator → count.
    pub refused: BTreeMap<String, u64>,
    pub estimates: u64,
}

const PERIODS: [u64; 3] = [ESTIMATE_PERIOD_NS, POSE_PERIOD_NS, STATE_PERIOD_NS];

impl Derive {
    pub fn new(ch: Channels, cfg: &RobotConfig) -> anyhow::Result<Self> {
        let datum = match cfg.datum {
            Some(d) => Some(Datum::new(LatLonAlt::new(d.lat_deg, d.lon_deg, d.alt_m)?)?),
            None => None,
        };
        let est = datum.map(Estimator::new).transpose()?;
        Ok(Self {
            ch,
            datum,
            est,
            next: [0; 3],
            command: Command::STOP,
            refused: BTreeMap::new(),
            estimates: 0,
        })
    }

    /// Takes one reading (after its raw channels were written) and returns the derived
    /// messages: the ticks that fell due before it, then the reading's own viewer channels.
    pub fn push(&mut self, s: &Sensor, out: &mut Vec<Out>) -> anyhow::Result<()> {
        let t_ns = match s {
            Sensor::Gnss { t_ns, .. } | Sensor::Imu { t_ns, .. } | Sensor::Applied { t_ns, .. } => {
                *t_ns
            }
            Sensor::Camera(f) => f.t_ns,
            Sensor::Truth(_) => return Ok(()),
        };
        if self.est.is_none()
            && let Sensor::Gnss { fix, .. } = s
        {
            let datum = Datum::new(LatLonAlt::new(fix.lat_deg, fix.lon_deg, 0.0)?)?;
            self.datum = Some(datum);
            self.est = Some(Estimator::new(datum)?);
            self.next = [t_ns; 3];
        }
        // A tick at T comes after the readings stamped up to T, as in the pipeline's loop.
        self.ticks_before(t_ns, out);
        let Some(est) = self.est.as_mut() else {
            return Ok(());
        };
        let pushed = match s {
            Sensor::Gnss {
                fix, covariance_m2, ..
            } => {
                out.push((
                    self.ch.gnss_fix,
                    t_ns,
                    gnss_fix_message(t_ns, fix, covariance_m2),
                ));
                est.push_gnss(t_ns, fix, covariance_m2)
            }
            Sensor::Imu { yaw_rad, .. } => est.push_yaw(t_ns, *yaw_rad),
            Sensor::Applied { command, .. } => {
                self.command = *command;
                est.push_command(t_ns, *command)
            }
            Sensor::Camera(f) => {
                for m in frame_messages(&self.ch, f, CAMERA_QUALITY) {
                    out.push((m.channel, m.log_time_ns, m.data));
                }
                Ok(())
            }
            Sensor::Truth(_) => Ok(()),
        };
        if let Err(why) = pushed {
            // The reason without its stamp, so that like refusals count together.
            let why = why.split(" at t=").next().unwrap_or(&why).to_owned();
            *self.refused.entry(why).or_insert(0) += 1;
        }
        Ok(())
    }

    /// Runs the ticks due up to and including `t_ns` (the end of the drive).
    pub fn finish(&mut self, t_ns: u64, out: &mut Vec<Out>) {
        self.ticks_before(t_ns.saturating_add(1), out);
    }

    /// Runs the ticks due strictly before `t_ns`, in time order (estimate, pose, state at
    /// equal times, the pipeline's order).
    fn ticks_before(&mut self, t_ns: u64, out: &mut Vec<Out>) {
        let (Some(est), Some(datum)) = (self.est.as_mut(), self.datum.as_ref()) else {
            return;
        };
        loop {
            let (i, due) = self
                .next
                .iter()
                .copied()
                .enumerate()
                .min_by_key(|&(i, due)| (due, i))
                .unwrap_or((0, u64::MAX));
            if due >= t_ns {
                return;
            }
            match i {
                0 => {
                    est.update(due);
                    self.estimates += 1;
                    out.push((self.ch.rhe_estimate, due, est.message(due)));
                }
                1 => {
                    if let Some(p) = est.pose() {
                        let (pose, tf) = pose_messages(due, p);
                        out.push((self.ch.robot_pose, due, pose));
                        out.push((self.ch.tf, due, tf));
                    }
                }
                _ => {
                    let v = robot_state(due, est.pose(), datum, self.command);
                    out.push((self.ch.robot_state, due, schemas::encode_json(&v)));
                }
            }
            self.next[i] = due + PERIODS[i];
            if self.next[i] + MAX_GAP_NS < t_ns {
                // A gap in the drive: resume at the next reading, on the same phase.
                let skip = (t_ns - self.next[i]) / PERIODS[i] * PERIODS[i];
                self.next[i] += skip;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sinks::Registry;

    fn fix(t_ns: u64, east_m: f64) -> Sensor {
        Sensor::Gnss {
            t_ns,
            fix: LatLonAlt::new(40.0, -88.0 + east_m / 85_000.0, 0.0).unwrap(),
            covariance_m2: [0.0025, 0.0, 0.0, 0.0, 0.0025, 0.0, 0.0, 0.0, 0.01],
        }
    }

    #[test]
    fn ticks_follow_the_drive_clock_in_order_and_skip_its_gaps() {
        let mut registry = Registry::default();
        let ch = Channels::register(&mut registry);
        let cfg = crate::cli::import::robot_config(None).unwrap();
        let mut d = Derive::new(ch, &cfg).unwrap();
        let mut out = Vec::new();
        let t0 = 1_000_000_000_000;
        // 2 s of fixes at 10 Hz, then one more after a gap of 100 s.
        for i in 0..20 {
            d.push(&fix(t0 + i * 100_000_000, i as f64 * 0.1), &mut out)
                .unwrap();
        }
        let last = t0 + 102_000_000_000;
        d.push(&fix(last, 2.0), &mut out).unwrap();
        d.finish(last, &mut out);
        let count = |c: u32| out.iter().filter(|m| m.0 == c).count();
        assert_eq!(count(ch.gnss_fix), 21);
        // Ticks through the 2 s, one or two on each side of the gap, not 100 s of them.
        let estimates = count(ch.rhe_estimate);
        assert!((20..=24).contains(&estimates), "{estimates}");
        assert!((20..=24).contains(&count(ch.robot_state)));
        assert_eq!(d.estimates, estimates as u64);
        // Each tick comes after the readings stamped up to it.
        let mut last_fix = 0;
        for (c, t, _) in &out {
            if *c == ch.gnss_fix {
                last_fix = *t;
            } else {
                assert!(*t >= last_fix, "a tick at {t} after a fix at {last_fix}");
            }
        }
    }
}
