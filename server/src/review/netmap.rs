//! Where the map was wrong: for a labelled recording, the μ and ν the map (`/bev/grid`, made by
//! the perception mode that ran) predicted for each place the robot later drove over, taken
//! from the newest map made at least [`LEAD_S`] before the robot got there, against the label
//! the estimator found there (`/labels/traction`) and, in the sim, the truth. A second streamed
//! pass over the file reads the maps only; memory holds the labels and one map at a time.

use std::path::Path;

use serde::Serialize;

use super::Series;
use crate::schemas::fg;

/// A place's prediction comes from a map made at least this long before the robot got there.
pub const LEAD_S: f64 = 1.0;
/// Maps older than this (before the robot got there) are not looked at.
pub const HORIZON_S: f64 = 8.0;
/// Histogram bins of the error over [−1, 1].
pub const BINS: usize = 20;

/// A label with its place (log time, world x, y, μ, ν).
#[derive(Debug, Clone, Copy)]
pub(super) struct LabelAt {
    pub t_ns: u64,
    pub x_m: f64,
    pub y_m: f64,
    pub mu: f64,
    pub nu: f64,
}

/// One place the map predicted before the robot drove there.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MapError {
    pub t_s: f64,
    pub x_m: f64,
    pub y_m: f64,
    /// How long before the robot got there the map was made.
    pub map_age_s: f64,
    pub predicted_mu: f64,
    pub predicted_nu: f64,
    pub label_mu: f64,
    pub label_nu: f64,
    pub true_mu: Option<f64>,
    pub true_nu: Option<f64>,
}

/// The map's error over a recording.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct MapErrors {
    /// Labels with a usable estimate, and how many of them a map had predicted.
    pub labels: usize,
    pub matched: usize,
    pub lead_s: f64,
    /// Mean absolute and mean signed error (predicted − label).
    pub mae_mu: f64,
    pub mae_nu: f64,
    pub bias_mu: f64,
    pub bias_nu: f64,
    /// The same against the sim's truth, where the recording has it.
    pub true_mae_mu: Option<f64>,
    pub true_mae_nu: Option<f64>,
    /// Counts of predicted − label in [`BINS`] bins over [−1, 1].
    pub histogram_mu: Vec<usize>,
    pub histogram_nu: Vec<usize>,
    pub points: Vec<MapError>,
}

/// The yaw of a quaternion about z.
fn yaw_of(q: &fg::Quaternion) -> f64 {
    (2.0 * (q.w * q.z + q.x * q.y)).atan2(1.0 - 2.0 * (q.y * q.y + q.z * q.z))
}

/// A decoded grid: where it lies and how to read μ and ν at a world place.
struct Placed {
    x0: f64,
    y0: f64,
    cos: f64,
    sin: f64,
    cell_x: f64,
    cell_y: f64,
    columns: usize,
    rows: usize,
    row_stride: usize,
    cell_stride: usize,
    mu_at: usize,
    nu_at: usize,
    data: bytes::Bytes,
}

impl Placed {
    fn new(g: fg::Grid) -> Option<Self> {
        let pose = g.pose.as_ref()?;
        let p = pose.position.as_ref()?;
        let yaw = pose.orientation.as_ref().map_or(0.0, yaw_of);
        let cell = g.cell_size.as_ref()?;
        let offset = |name: &str| {
            g.fields
                .iter()
                .find(|f| f.name == name)
                .map(|f| f.offset as usize)
        };
        let (row_stride, cell_stride) = (g.row_stride as usize, g.cell_stride as usize);
        if row_stride == 0 || cell_stride < 4 || cell.x <= 0.0 || cell.y <= 0.0 {
            return None;
        }
        Some(Self {
            x0: p.x,
            y0: p.y,
            cos: yaw.cos(),
            sin: yaw.sin(),
            cell_x: cell.x,
            cell_y: cell.y,
            columns: g.column_count as usize,
            rows: g.data.len() / row_stride,
            row_stride,
            cell_stride,
            mu_at: offset("mu")?,
            nu_at: offset("nu")?,
            data: g.data,
        })
    }

    /// μ and ν at world (x, y), if the grid covers it (cell centres: a cell owns the square
    /// from its corner).
    fn sample(&self, x: f64, y: f64) -> Option<(f64, f64)> {
        let (dx, dy) = (x - self.x0, y - self.y0);
        let (lx, ly) = (
            self.cos * dx + self.sin * dy,
            -self.sin * dx + self.cos * dy,
        );
        if lx < 0.0 || ly < 0.0 {
            return None;
        }
        let (i, j) = ((lx / self.cell_x) as usize, (ly / self.cell_y) as usize);
        if i >= self.columns || j >= self.rows {
            return None;
        }
        let at = j * self.row_stride + i * self.cell_stride;
        let read = |o: usize| -> Option<f64> {
            let b = self.data.get(at + o..at + o + 4)?;
            let v = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
            v.is_finite().then_some(f64::from(v))
        };
        Some((read(self.mu_at)?, read(self.nu_at)?))
    }
}

/// The value of `s` nearest in time to `t_s`.
fn at_time(s: &Series, t_s: f64) -> Option<f64> {
    let i = s.t_s.partition_point(|t| *t < t_s);
    [i.checked_sub(1), Some(i)]
        .into_iter()
        .flatten()
        .filter(|&k| k < s.t_s.len())
        .min_by(|&a, &b| (s.t_s[a] - t_s).abs().total_cmp(&(s.t_s[b] - t_s).abs()))
        .map(|k| s.v[k])
}

fn histogram(errors: impl Iterator<Item = f64>) -> Vec<usize> {
    let mut h = vec![0; BINS];
    for e in errors {
        let k = (((e.clamp(-1.0, 1.0) + 1.0) / 2.0) * BINS as f64) as usize;
        h[k.min(BINS - 1)] += 1;
    }
    h
}

/// Measures the map's error at each label (sorted by time) with a second pass over `path`.
pub(super) fn measure(
    path: &Path,
    t0_ns: u64,
    labels: &[LabelAt],
    truth: (Option<&Series>, Option<&Series>),
) -> std::io::Result<MapErrors> {
    let lead_ns = (LEAD_S * 1e9) as u64;
    let horizon_ns = (HORIZON_S * 1e9) as u64;
    // For each label: the time of the map that predicted it, and what it said.
    let mut best: Vec<Option<(u64, f64, f64)>> = vec![None; labels.len()];
    super::read::grids(path, &mut |_| {}, &mut |t_map, g| {
        let Some(grid) = Placed::new(g) else {
            return;
        };
        let from = labels.partition_point(|l| l.t_ns < t_map + lead_ns);
        for (k, l) in labels.iter().enumerate().skip(from) {
            if l.t_ns > t_map + horizon_ns {
                break;
            }
            if best[k].is_some_and(|(t, _, _)| t >= t_map) {
                continue;
            }
            if let Some((mu, nu)) = grid.sample(l.x_m, l.y_m) {
                best[k] = Some((t_map, mu, nu));
            }
        }
    })?;
    let t_of = |ns: u64| ns.saturating_sub(t0_ns) as f64 * 1e-9;
    let points: Vec<MapError> = labels
        .iter()
        .zip(&best)
        .filter_map(|(l, b)| {
            let (t_map, mu, nu) = (*b)?;
            let t_s = t_of(l.t_ns);
            Some(MapError {
                t_s,
                x_m: l.x_m,
                y_m: l.y_m,
                map_age_s: (l.t_ns - t_map) as f64 * 1e-9,
                predicted_mu: mu,
                predicted_nu: nu,
                label_mu: l.mu,
                label_nu: l.nu,
                true_mu: truth.0.and_then(|s| at_time(s, t_s)),
                true_nu: truth.1.and_then(|s| at_time(s, t_s)),
            })
        })
        .collect();
    let n = points.len().max(1) as f64;
    let mean = |f: &dyn Fn(&MapError) -> f64| points.iter().map(f).sum::<f64>() / n;
    let true_mae = |f: &dyn Fn(&MapError) -> Option<f64>| {
        let v: Vec<f64> = points.iter().filter_map(f).collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    };
    Ok(MapErrors {
        labels: labels.len(),
        matched: points.len(),
        lead_s: LEAD_S,
        mae_mu: mean(&|p| (p.predicted_mu - p.label_mu).abs()),
        mae_nu: mean(&|p| (p.predicted_nu - p.label_nu).abs()),
        bias_mu: mean(&|p| p.predicted_mu - p.label_mu),
        bias_nu: mean(&|p| p.predicted_nu - p.label_nu),
        true_mae_mu: true_mae(&|p| p.true_mu.map(|t| (p.predicted_mu - t).abs())),
        true_mae_nu: true_mae(&|p| p.true_nu.map(|t| (p.predicted_nu - t).abs())),
        histogram_mu: histogram(points.iter().map(|p| p.predicted_mu - p.label_mu)),
        histogram_nu: histogram(points.iter().map(|p| p.predicted_nu - p.label_nu)),
        points,
    })
}
