//! The labeller: runs the RHE over a whole log and returns one estimate per step, the
//! self-supervised labels (t, pose, μ, ν, Δθ) that train the perception network.

use super::EstimateError;
use super::config::RheConfig;
use super::rhe::{Rhe, RheEstimate};
use crate::geo::{Datum, LatLonAlt};
use crate::model::Command;

/// A GNSS fix in a log row.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GnssSample {
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Horizontal standard deviation reported by the receiver, metres.
    pub accuracy_m: f64,
}

/// One row of a plain log: the command applied from `t_s`, and the readings at `t_s`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LogRow {
    pub t_s: f64,
    pub command: Command,
    /// IMU heading, counter-clockwise from east; `None` when the row has no reading.
    pub yaw_rad: Option<f64>,
    /// `None` when the row has no fix (a dropout).
    pub gnss: Option<GnssSample>,
}

/// Why a log could not be labelled. Row numbers count from 0 in the slice given.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LabelError {
    #[error("the log has no rows")]
    Empty,
    #[error("row {row}: time {t_s} s goes backwards (the previous row is at {prev_t_s} s)")]
    TimeBackwards { row: usize, t_s: f64, prev_t_s: f64 },
    #[error("row {row}: {field} is not finite ({value})")]
    NonFinite {
        row: usize,
        field: &'static str,
        value: f64,
    },
    #[error("row {row}: time {t_s} s is negative or too large")]
    BadTime { row: usize, t_s: f64 },
    #[error("row {row}: GNSS accuracy {accuracy_m} m must be positive")]
    BadAccuracy { row: usize, accuracy_m: f64 },
    #[error(
        "the log has no usable GNSS fix (none with accuracy within {max_accuracy_m} m), \
         so there is nothing to anchor the estimate"
    )]
    NoFix { max_accuracy_m: f64 },
    #[error("row {row} (t = {t_s} s): {source}")]
    Estimate {
        row: usize,
        t_s: f64,
        source: EstimateError,
    },
    #[error(transparent)]
    Config(EstimateError),
}

impl LabelError {
    /// The row the error is about, if it is about one.
    pub fn row(&self) -> Option<usize> {
        match self {
            Self::TimeBackwards { row, .. }
            | Self::NonFinite { row, .. }
            | Self::BadTime { row, .. }
            | Self::BadAccuracy { row, .. }
            | Self::Estimate { row, .. } => Some(*row),
            Self::Empty | Self::NoFix { .. } | Self::Config(_) => None,
        }
    }
}

/// The labels of a log, in the ENU frame about `datum` (the first usable fix).
#[derive(Debug, Clone, PartialEq)]
pub struct LabelledLog {
    pub datum: Datum,
    /// One estimate per Δt from the first usable fix to the end of the log.
    pub labels: Vec<RheEstimate>,
}

/// Checks every row before anything runs, so a bad log produces no labels at all.
fn validate(rows: &[LogRow]) -> Result<(), LabelError> {
    if rows.is_empty() {
        return Err(LabelError::Empty);
    }
    let mut prev: Option<f64> = None;
    for (row, r) in rows.iter().enumerate() {
        let nonfinite = |field: &'static str, value: f64| -> Result<(), LabelError> {
            if value.is_finite() {
                Ok(())
            } else {
                Err(LabelError::NonFinite { row, field, value })
            }
        };
        nonfinite("t_s", r.t_s)?;
        if r.t_s < 0.0 || r.t_s > 9.0e9 {
            return Err(LabelError::BadTime { row, t_s: r.t_s });
        }
        if let Some(p) = prev
            && r.t_s < p
        {
            return Err(LabelError::TimeBackwards {
                row,
                t_s: r.t_s,
                prev_t_s: p,
            });
        }
        prev = Some(r.t_s);
        nonfinite("v_mps", r.command.v_mps)?;
        nonfinite("omega_radps", r.command.omega_radps)?;
        if let Some(y) = r.yaw_rad {
            nonfinite("yaw_rad", y)?;
        }
        if let Some(g) = r.gnss {
            nonfinite("lat_deg", g.lat_deg)?;
            nonfinite("lon_deg", g.lon_deg)?;
            nonfinite("gnss_accuracy_m", g.accuracy_m)?;
            if g.accuracy_m <= 0.0 {
                return Err(LabelError::BadAccuracy {
                    row,
                    accuracy_m: g.accuracy_m,
                });
            }
            if let Err(e) = LatLonAlt::new(g.lat_deg, g.lon_deg, 0.0) {
                return Err(LabelError::Estimate {
                    row,
                    t_s: r.t_s,
                    source: EstimateError::Geo {
                        t_ns: to_ns(r.t_s),
                        source: e,
                    },
                });
            }
        }
    }
    Ok(())
}

fn to_ns(t_s: f64) -> u64 {
    (t_s * 1e9).round() as u64
}

/// Labels a log; see [`label_log_with_progress`].
pub fn label_log(rows: &[LogRow], config: &RheConfig) -> Result<LabelledLog, LabelError> {
    label_log_with_progress(rows, config, |_, _| {})
}

/// One measurement of a log, for [`Labeller::push`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Measurement {
    /// The command applied from this time on.
    Command(Command),
    /// An IMU heading reading (counter-clockwise from east).
    Yaw(f64),
    /// A GNSS fix, with the ENU (east, north) covariance when the receiver gives one.
    Gnss {
        fix: GnssSample,
        covariance_m2: Option<[[f64; 2]; 2]>,
    },
}

/// The longest gap between two measurements that a log may have (a day).
pub const MAX_GAP_NS: u64 = 86_400_000_000_000;

/// Runs the RHE over a log given as a time-ordered stream of measurements, with one update per
/// Δt from the first measurement on. Used by [`label_log`] and by the MCAP labeller.
#[derive(Debug)]
pub struct Labeller {
    rhe: Rhe,
    dt_ns: u64,
    next_update_ns: Option<u64>,
    last_ns: Option<u64>,
    labels: Vec<RheEstimate>,
}

impl Labeller {
    pub fn new(config: RheConfig, datum: Datum) -> Result<Self, EstimateError> {
        let dt_ns = ((config.dt_s * 1e9).round() as u64).max(1);
        Ok(Self {
            rhe: Rhe::new(config, datum)?,
            dt_ns,
            next_update_ns: None,
            last_ns: None,
            labels: Vec::new(),
        })
    }

    /// Runs every update due strictly before `t_ns`.
    fn run_until(&mut self, t_ns: u64, inclusive: bool) -> Result<(), EstimateError> {
        let Some(mut next) = self.next_update_ns else {
            return Ok(());
        };
        while next < t_ns || (inclusive && next == t_ns) {
            let estimate = self.rhe.update(next)?;
            // Before the first usable fix there is nothing to label.
            if estimate.status.is_some() {
                self.labels.push(estimate);
            }
            next += self.dt_ns;
        }
        self.next_update_ns = Some(next);
        Ok(())
    }

    /// Adds one measurement; measurements must come in time order across all streams.
    pub fn push(&mut self, t_ns: u64, m: Measurement) -> Result<(), EstimateError> {
        if i64::try_from(t_ns).is_err() {
            return Err(EstimateError::TimeTooLarge { t_ns });
        }
        if let Some(prev_ns) = self.last_ns
            && t_ns.saturating_sub(prev_ns) > MAX_GAP_NS
        {
            return Err(EstimateError::TimeGap { t_ns, prev_ns });
        }
        if let Some(prev_ns) = self.last_ns
            && t_ns < prev_ns
        {
            return Err(EstimateError::TimeBackwards {
                what: "measurement",
                t_ns,
                prev_ns,
            });
        }
        self.last_ns = Some(t_ns);
        self.next_update_ns.get_or_insert(t_ns);
        self.run_until(t_ns, false)?;
        match m {
            Measurement::Command(c) => self.rhe.push_command(t_ns, c),
            Measurement::Yaw(y) => self.rhe.push_yaw(t_ns, y),
            Measurement::Gnss { fix, covariance_m2 } => self
                .rhe
                .push_gnss(
                    t_ns,
                    fix.lat_deg,
                    fix.lon_deg,
                    fix.accuracy_m,
                    covariance_m2,
                )
                .map(|_| ()),
        }
    }

    /// Runs the updates up to and including the last measurement's time and returns the labels.
    pub fn finish(mut self) -> Result<Vec<RheEstimate>, EstimateError> {
        if let Some(last) = self.last_ns {
            self.run_until(last, true)?;
        }
        Ok(self.labels)
    }

    /// The labels so far.
    pub fn labels(&self) -> &[RheEstimate] {
        &self.labels
    }
}

/// Runs the RHE over `rows` at its Δt and returns one estimate per step, from the first
/// usable fix on. `progress(done_rows, total_rows)` is called now and then.
pub fn label_log_with_progress(
    rows: &[LogRow],
    config: &RheConfig,
    mut progress: impl FnMut(usize, usize),
) -> Result<LabelledLog, LabelError> {
    config.validate().map_err(LabelError::Config)?;
    validate(rows)?;
    let max_acc = config.max_gnss_accuracy_m;
    let first_fix = rows
        .iter()
        .find_map(|r| r.gnss.filter(|g| g.accuracy_m <= max_acc))
        .ok_or(LabelError::NoFix {
            max_accuracy_m: max_acc,
        })?;
    let datum = LatLonAlt::new(first_fix.lat_deg, first_fix.lon_deg, 0.0)
        .and_then(Datum::new)
        .map_err(|e| LabelError::Estimate {
            row: 0,
            t_s: rows[0].t_s,
            source: EstimateError::Geo { t_ns: 0, source: e },
        })?;
    let mut labeller = Labeller::new(config.clone(), datum).map_err(LabelError::Config)?;
    let total = rows.len();
    for (row, r) in rows.iter().enumerate() {
        let t_ns = to_ns(r.t_s);
        let err = |source| LabelError::Estimate {
            row,
            t_s: r.t_s,
            source,
        };
        labeller
            .push(t_ns, Measurement::Command(r.command))
            .map_err(err)?;
        if let Some(y) = r.yaw_rad {
            labeller.push(t_ns, Measurement::Yaw(y)).map_err(err)?;
        }
        if let Some(fix) = r.gnss {
            labeller
                .push(
                    t_ns,
                    Measurement::Gnss {
                        fix,
                        covariance_m2: None,
                    },
                )
                .map_err(err)?;
        }
        if (row + 1) % 1000 == 0 {
            progress(row + 1, total);
        }
    }
    let last = rows.len() - 1;
    let labels = labeller.finish().map_err(|source| LabelError::Estimate {
        row: last,
        t_s: rows[last].t_s,
        source,
    })?;
    progress(total, total);
    Ok(LabelledLog { datum, labels })
}
