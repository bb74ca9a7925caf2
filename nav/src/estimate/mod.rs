//! The receding-horizon estimator (RHE) of eq. (2): pose, traction μ and ν, and the compass
//! offset Δθ from GNSS fixes, IMU heading and the commands, plus the batch labeller.
//!
//! - [`problem`]: one horizon as a six-unknown least-squares problem (single shooting).
//! - [`solver`]: the bounded Levenberg–Marquardt solver that keeps μ, ν ∈ [0, 1] exactly.
//! - [`rhe`]: the streaming estimator ([`Rhe`]) that the pipeline runs at 10 Hz, with the
//!   carried (EKF-form) arrival cost and the traction change test.
//! - [`label`]: [`label_log`], which runs the RHE over a whole log and returns the labels.
//! - [`synth`]: synthetic logs made from eq. (1) with known parameters, for tests and benches.

pub mod config;
pub mod label;
pub mod problem;
pub mod rhe;
pub mod solver;
pub mod synth;

pub use config::RheConfig;
pub use label::{
    GnssSample, LabelError, LabelledLog, Labeller, LogRow, Measurement, label_log,
    label_log_with_progress,
};
pub use rhe::{Rhe, RheEstimate, RheQuality};

/// Why the estimator refused an input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EstimateError {
    #[error("{what} at t = {t_ns} ns is not finite ({value})")]
    NonFinite {
        what: &'static str,
        t_ns: u64,
        value: f64,
    },
    #[error("{what} at t = {t_ns} ns is older than the previous one at {prev_ns} ns")]
    TimeBackwards {
        what: &'static str,
        t_ns: u64,
        prev_ns: u64,
    },
    #[error("time {t_ns} ns does not fit in a signed 64-bit nanosecond count")]
    TimeTooLarge { t_ns: u64 },
    #[error("time jumps from {prev_ns} ns to {t_ns} ns, more than a day without a measurement")]
    TimeGap { t_ns: u64, prev_ns: u64 },
    #[error("GNSS accuracy {accuracy_m} m at t = {t_ns} ns must be positive")]
    BadAccuracy { t_ns: u64, accuracy_m: f64 },
    #[error(
        "GNSS covariance at t = {t_ns} ns is not positive definite \
         ([[{c00}, {c01}], [{c10}, {c11}]] m²)"
    )]
    BadCovariance {
        t_ns: u64,
        c00: f64,
        c01: f64,
        c10: f64,
        c11: f64,
    },
    #[error("GNSS fix at t = {t_ns} ns: {source}")]
    Geo {
        t_ns: u64,
        source: crate::geo::GeoError,
    },
    #[error("invalid RHE configuration: {what}")]
    BadConfig { what: String },
}

#[cfg(test)]
mod problem_tests;
#[cfg(test)]
mod tests;
