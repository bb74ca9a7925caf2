//! The labeller: runs the RHE over a whole log and returns one estimate per step, the
//! self-supervised labels (t, pose, μ, ν, Δθ) that train the perception network.

use super::EstimateError;
use super::rhe::{Rhe, RheConfig, RheEstimate};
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
    let estimate_err =
        |row: usize, t_s: f64| move |source| LabelError::Estimate { row, t_s, source };
    let datum = LatLonAlt::new(first_fix.lat_deg, first_fix.lon_deg, 0.0)
        .and_then(Datum::new)
        .map_err(|e| LabelError::Estimate {
            row: 0,
            t_s: rows[0].t_s,
            source: EstimateError::Geo { t_ns: 0, source: e },
        })?;
    let mut rhe = Rhe::new(config.clone(), datum).map_err(LabelError::Config)?;
    let dt_ns = (config.dt_s * 1e9).round() as u64;
    let t_first = to_ns(rows[0].t_s);
    let t_last = to_ns(rows[rows.len() - 1].t_s);
    let mut labels = Vec::with_capacity(((t_last - t_first) / dt_ns.max(1)) as usize + 1);
    let mut next = 0;
    let mut t_update = t_first;
    let total = rows.len();
    while t_update <= t_last {
        while next < rows.len() && to_ns(rows[next].t_s) <= t_update {
            let r = &rows[next];
            let t_ns = to_ns(r.t_s);
            let err = estimate_err(next, r.t_s);
            rhe.push_command(t_ns, r.command).map_err(err)?;
            if let Some(y) = r.yaw_rad {
                rhe.push_yaw(t_ns, y).map_err(err)?;
            }
            if let Some(g) = r.gnss {
                rhe.push_gnss(t_ns, g.lat_deg, g.lon_deg, g.accuracy_m, None)
                    .map_err(err)?;
            }
            next += 1;
            if next % 1000 == 0 {
                progress(next, total);
            }
        }
        let row = next.saturating_sub(1);
        let estimate = rhe
            .update(t_update)
            .map_err(estimate_err(row, rows[row].t_s))?;
        if estimate.status.is_some() {
            labels.push(estimate);
        }
        t_update += dt_ns;
    }
    progress(total, total);
    Ok(LabelledLog { datum, labels })
}
