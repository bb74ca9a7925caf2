//! Synthetic logs made from eq. (1) with known μ, ν and Δθ, for the estimator's tests and the
//! `wayfaster bench rhe` benchmark. The noise comes from a small seeded generator, so a log is
//! the same on every machine.

use super::label::{GnssSample, LogRow};
use crate::geo::{Datum, Enu, GeoError, LatLonAlt};
use crate::model::{Command, Pose2, Traction, step};

/// What to synthesize. Times are seconds from the start of the log.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthSpec {
    pub duration_s: f64,
    pub dt_s: f64,
    pub start: Pose2,
    /// True heading minus IMU heading.
    pub compass_offset_rad: f64,
    /// Per-axis GNSS noise (also reported as the fix accuracy).
    pub gnss_std_m: f64,
    pub yaw_std_rad: f64,
    /// The antenna in the body frame (x forward, y left).
    pub lever_arm_m: [f64; 2],
    /// Intervals `[from_s, to_s)` without GNSS.
    pub dropouts_s: Vec<(f64, f64)>,
    pub seed: u64,
}

impl Default for SynthSpec {
    fn default() -> Self {
        Self {
            duration_s: 30.0,
            dt_s: 0.1,
            start: Pose2::new(0.0, 0.0, 0.3),
            compass_offset_rad: 0.0,
            gnss_std_m: 0.05,
            yaw_std_rad: 0.01,
            lever_arm_m: [0.0, 0.0],
            dropouts_s: Vec::new(),
            seed: 1,
        }
    }
}

/// A synthetic log with its ground truth.
#[derive(Debug, Clone)]
pub struct SynthLog {
    pub datum: Datum,
    pub rows: Vec<LogRow>,
    /// The true pose and traction at each row.
    pub truth: Vec<(Pose2, Traction)>,
}

/// The datum of synthetic logs (Urbana-Champaign, where WayFASTER was tested).
pub fn synth_datum() -> Result<Datum, GeoError> {
    Datum::new(LatLonAlt::new(40.1106, -88.2073, 0.0)?)
}

/// A deterministic standard-normal generator (SplitMix64 and Box–Muller).
#[derive(Debug, Clone)]
pub struct Gaussian {
    state: u64,
    spare: Option<f64>,
}

impl Gaussian {
    pub fn new(seed: u64) -> Self {
        Self {
            state: seed ^ 0x9E37_79B9_7F4A_7C15,
            spare: None,
        }
    }

    fn uniform(&mut self) -> f64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        // 53 random bits in (0, 1].
        ((z >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }

    /// One standard-normal sample.
    pub fn sample(&mut self) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let r = (-2.0 * self.uniform().ln()).sqrt();
        let a = std::f64::consts::TAU * self.uniform();
        self.spare = Some(r * a.sin());
        r * a.cos()
    }
}

/// Drives eq. (1) with `command(t)` and `traction(t)` and records noisy GNSS and heading.
pub fn synthesize(
    spec: &SynthSpec,
    command: impl Fn(f64) -> Command,
    traction: impl Fn(f64) -> Traction,
) -> Result<SynthLog, GeoError> {
    let datum = synth_datum()?;
    let mut noise = Gaussian::new(spec.seed);
    let steps = (spec.duration_s / spec.dt_s).round() as usize;
    let mut rows = Vec::with_capacity(steps + 1);
    let mut truth = Vec::with_capacity(steps + 1);
    let mut pose = spec.start;
    for k in 0..=steps {
        let t_s = k as f64 * spec.dt_s;
        let u = command(t_s);
        let tr = traction(t_s);
        let (s, c) = pose.yaw_rad.sin_cos();
        let [lx, ly] = spec.lever_arm_m;
        let dropped = spec.dropouts_s.iter().any(|&(a, b)| t_s >= a && t_s < b);
        let gnss = if dropped {
            None
        } else {
            let enu = Enu {
                east_m: pose.x_m + c * lx - s * ly + spec.gnss_std_m * noise.sample(),
                north_m: pose.y_m + s * lx + c * ly + spec.gnss_std_m * noise.sample(),
                up_m: 0.0,
            };
            let g = datum.to_geodetic(enu)?;
            Some(GnssSample {
                lat_deg: g.lat_deg,
                lon_deg: g.lon_deg,
                accuracy_m: spec.gnss_std_m,
            })
        };
        let yaw_rad = crate::model::wrap_angle(pose.yaw_rad - spec.compass_offset_rad)
            + spec.yaw_std_rad * noise.sample();
        rows.push(LogRow {
            t_s,
            command: u,
            yaw_rad: Some(yaw_rad),
            gnss,
        });
        truth.push((pose, tr));
        pose = step(pose, u, tr, spec.dt_s);
    }
    Ok(SynthLog { datum, rows, truth })
}

/// A weaving drive: forward at `v_mps` with a sinusoidal yaw rate.
pub fn weave(v_mps: f64, omega_amp_radps: f64, period_s: f64) -> impl Fn(f64) -> Command + Copy {
    move |t_s| Command {
        v_mps,
        omega_radps: omega_amp_radps * (std::f64::consts::TAU * t_s / period_s).sin(),
    }
}
