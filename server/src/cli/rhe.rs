//! `wayfaster rhe --csv IN.csv --out OUT.csv`: labels a plain CSV log with the receding-horizon
//! estimator, for users with logs of their own. The columns are documented in the README.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, anyhow, bail};
use nav::estimate::{GnssSample, LabelledLog, LogRow, RheConfig, label_log_with_progress};
use nav::model::Command;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The input log: CSV with a header naming the columns (see the README).
    #[arg(long)]
    csv: PathBuf,
    /// The output labels (CSV). Written to a temporary file beside it, renamed when complete.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    estimator: EstimatorArgs,
}

/// The estimator settings that `wayfaster rhe` and `wayfaster label` share.
#[derive(Debug, Clone, clap::Args)]
pub struct EstimatorArgs {
    /// The GNSS antenna in the body frame, x forward and y left, in metres: `--lever-arm-m 0.3,0.1`.
    #[arg(
        long,
        value_delimiter = ',',
        num_args = 2,
        allow_negative_numbers = true
    )]
    lever_arm_m: Option<Vec<f64>>,
    /// Fixes with a reported accuracy worse than this are ignored.
    #[arg(long, default_value_t = 10.0)]
    max_gnss_accuracy_m: f64,
    /// Horizon length N in steps of 0.1 s.
    #[arg(long, default_value_t = 20)]
    horizon: usize,
}

impl Default for EstimatorArgs {
    fn default() -> Self {
        Self {
            lever_arm_m: None,
            max_gnss_accuracy_m: 10.0,
            horizon: 20,
        }
    }
}

impl EstimatorArgs {
    /// The estimator configuration these arguments select.
    pub fn config(&self) -> RheConfig {
        let mut config = RheConfig {
            max_gnss_accuracy_m: self.max_gnss_accuracy_m,
            horizon_steps: self.horizon,
            ..RheConfig::default()
        };
        if let Some(l) = &self.lever_arm_m {
            config.lever_arm_m = [l[0], l[1]];
        }
        config
    }
}

/// The input columns, in the order the README lists them.
pub const INPUT_COLUMNS: [&str; 7] = [
    "t_s",
    "v_mps",
    "omega_radps",
    "lat_deg",
    "lon_deg",
    "gnss_accuracy_m",
    "yaw_rad",
];

/// The output columns.
pub const OUTPUT_COLUMNS: [&str; 24] = [
    "t_s",
    "east_m",
    "north_m",
    "yaw_rad",
    "lat_deg",
    "lon_deg",
    "mu",
    "nu",
    "compass_offset_rad",
    "std_east_m",
    "std_north_m",
    "std_yaw_rad",
    "std_mu",
    "std_nu",
    "std_compass_offset_rad",
    "gnss_used",
    "mu_observable",
    "nu_observable",
    "compass_observable",
    "iterations",
    "cost",
    "projected_gradient_norm",
    "ok",
    "reason",
];

/// A parsed log with the file line of each row, for error messages.
#[derive(Debug)]
pub struct CsvLog {
    pub rows: Vec<LogRow>,
    pub lines: Vec<u64>,
}

fn parse_cell(value: &str, column: &str, line: u64) -> anyhow::Result<Option<f64>> {
    if value.is_empty() {
        return Ok(None);
    }
    value
        .parse::<f64>()
        .map(Some)
        .map_err(|_| anyhow!("line {line}, column {column}: `{value}` is not a number"))
}

/// Reads a CSV log; every problem names the line and the column.
pub fn read_csv_log(path: &Path) -> anyhow::Result<CsvLog> {
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_path(path)
        .with_context(|| format!("cannot open {}", path.display()))?;
    let header = reader
        .headers()
        .with_context(|| format!("{}: cannot read the header line", path.display()))?
        .clone();
    if header.iter().all(str::is_empty) {
        bail!(
            "{}: the file is empty; it needs a header line with the columns {}",
            path.display(),
            INPUT_COLUMNS.join(",")
        );
    }
    let mut index = [0usize; 7];
    let mut missing = Vec::new();
    for (slot, name) in index.iter_mut().zip(INPUT_COLUMNS) {
        match header.iter().position(|h| h == name) {
            Some(i) => *slot = i,
            None => missing.push(name),
        }
    }
    if !missing.is_empty() {
        bail!(
            "{}: missing column(s) {} (the header has: {}; expected: {})",
            path.display(),
            missing.join(", "),
            header.iter().collect::<Vec<_>>().join(","),
            INPUT_COLUMNS.join(",")
        );
    }
    let mut log = CsvLog {
        rows: Vec::new(),
        lines: Vec::new(),
    };
    for record in reader.records() {
        let record = record.with_context(|| format!("{}: malformed CSV", path.display()))?;
        let line = record.position().map_or(0, |p| p.line());
        let at = |k: usize| -> anyhow::Result<Option<f64>> {
            parse_cell(record.get(index[k]).unwrap_or(""), INPUT_COLUMNS[k], line)
        };
        let required = |k: usize| -> anyhow::Result<f64> {
            at(k)?.ok_or_else(|| anyhow!("line {line}, column {}: empty", INPUT_COLUMNS[k]))
        };
        let t_s = required(0)?;
        let command = Command {
            v_mps: required(1)?,
            omega_radps: required(2)?,
        };
        let gnss = match (at(3)?, at(4)?) {
            (Some(lat_deg), Some(lon_deg)) => Some(GnssSample {
                lat_deg,
                lon_deg,
                accuracy_m: at(5)?.ok_or_else(|| {
                    anyhow!("line {line}: a GNSS fix needs gnss_accuracy_m (it is empty)")
                })?,
            }),
            (None, None) => None,
            _ => bail!(
                "line {line}: lat_deg and lon_deg must both be given (a fix) or both be empty \
                 (no fix)"
            ),
        };
        log.rows.push(LogRow {
            t_s,
            command,
            yaw_rad: at(6)?,
            gnss,
        });
        log.lines.push(line);
    }
    Ok(log)
}

/// Labels a parsed log, turning row numbers in errors into file lines.
pub fn label_csv_log(
    log: &CsvLog,
    config: &RheConfig,
    progress: impl FnMut(usize, usize),
) -> anyhow::Result<LabelledLog> {
    label_log_with_progress(&log.rows, config, progress).map_err(|e| match e.row() {
        Some(row) => anyhow!(
            "line {}: {e}",
            log.lines.get(row).copied().unwrap_or(row as u64 + 2)
        ),
        None => anyhow!(e),
    })
}

/// Writes the labels as CSV to `out`, through a temporary file that is renamed when complete.
pub fn write_labels(out: &Path, labelled: &LabelledLog) -> anyhow::Result<()> {
    let dir = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let tmp = tempfile::NamedTempFile::new_in(dir)
        .with_context(|| format!("cannot create a temporary file in {}", dir.display()))?;
    {
        let mut w = csv::Writer::from_writer(std::io::BufWriter::new(tmp.as_file()));
        w.write_record(OUTPUT_COLUMNS)?;
        for e in &labelled.labels {
            let q = &e.quality;
            let num = |v: f64| format!("{v}");
            w.write_record([
                num(e.t_ns as f64 * 1e-9),
                num(e.pose.x_m),
                num(e.pose.y_m),
                num(e.pose.yaw_rad),
                format!("{:.9}", e.lat_deg),
                format!("{:.9}", e.lon_deg),
                num(e.traction.mu),
                num(e.traction.nu),
                num(e.compass_offset_rad),
                num(q.std_east_m),
                num(q.std_north_m),
                num(q.std_yaw_rad),
                num(q.std_mu),
                num(q.std_nu),
                num(q.std_compass_offset_rad),
                q.gnss_used.to_string(),
                q.mu_observable.to_string(),
                q.nu_observable.to_string(),
                q.compass_observable.to_string(),
                e.iterations.to_string(),
                num(e.cost),
                num(e.projected_gradient_norm),
                e.ok.to_string(),
                e.reason.clone().unwrap_or_default(),
            ])?;
        }
        let mut inner = w
            .into_inner()
            .map_err(|e| anyhow!("cannot write {}: {e}", out.display()))?;
        inner.flush()?;
    }
    tmp.as_file().sync_all()?;
    tmp.persist(out).map_err(|e| {
        anyhow!(
            "cannot rename the labels into {}: {}",
            out.display(),
            e.error
        )
    })?;
    Ok(())
}

/// A progress bar on stderr for inputs long enough to need one (hidden when not a terminal).
pub fn progress_bar(total: usize) -> indicatif::ProgressBar {
    if total < 20_000 {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(total as u64);
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{spinner} labelling [{bar:40}] {pos}/{len} rows ({eta} left)",
    ) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    let config = args.estimator.config();
    let started = Instant::now();
    let log = read_csv_log(&args.csv)?;
    let bar = progress_bar(log.rows.len());
    let labelled = label_csv_log(&log, &config, |done, _| bar.set_position(done as u64))
        .with_context(|| format!("cannot label {}", args.csv.display()))?;
    bar.finish_and_clear();
    write_labels(&args.out, &labelled)?;
    let failed = labelled.labels.iter().filter(|e| !e.ok).count();
    let origin = labelled.datum.origin();
    println!(
        "labelled {} rows into {} labels ({failed} flagged not ok) in {:.2} s; datum {:.7}, {:.7}; \
         wrote {}",
        log.rows.len(),
        labelled.labels.len(),
        started.elapsed().as_secs_f64(),
        origin.lat_deg,
        origin.lon_deg,
        args.out.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nav::estimate::synth::{SynthSpec, synthesize, weave};
    use nav::model::Traction;

    fn write_log(path: &Path, rows: &[LogRow]) {
        let mut s = INPUT_COLUMNS.join(",") + "\n";
        for r in rows {
            let (lat, lon, acc) =
                r.gnss
                    .map_or((String::new(), String::new(), String::new()), |g| {
                        (
                            format!("{:.10}", g.lat_deg),
                            format!("{:.10}", g.lon_deg),
                            g.accuracy_m.to_string(),
                        )
                    });
            let yaw = r.yaw_rad.map_or(String::new(), |y| y.to_string());
            s += &format!(
                "{},{},{},{lat},{lon},{acc},{yaw}\n",
                r.t_s, r.command.v_mps, r.command.omega_radps
            );
        }
        std::fs::write(path, s).unwrap();
    }

    /// Runs the subcommand on a CSV text and returns the error text, if any.
    fn check(
        text: Option<&str>,
        rows: Option<&[LogRow]>,
    ) -> (Result<(), String>, PathBuf, tempfile::TempDir) {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("in.csv");
        match (text, rows) {
            (Some(t), _) => std::fs::write(&input, t).unwrap(),
            (None, Some(r)) => write_log(&input, r),
            _ => unreachable!(),
        }
        let out = dir.path().join("out.csv");
        let args = Args {
            csv: input,
            out: out.clone(),
            estimator: EstimatorArgs::default(),
        };
        (main(&args).map_err(|e| format!("{e:#}")), out, dir)
    }

    fn synthetic() -> Vec<LogRow> {
        let spec = SynthSpec {
            duration_s: 20.0,
            dropouts_s: vec![(8.0, 9.0)],
            ..SynthSpec::default()
        };
        synthesize(&spec, weave(1.0, 0.5, 8.0), |_| Traction {
            mu: 0.7,
            nu: 0.8,
        })
        .unwrap()
        .rows
    }

    #[test]
    fn a_synthetic_log_is_labelled() {
        let rows = synthetic();
        let (res, out, _dir) = check(None, Some(&rows));
        res.unwrap();
        let mut reader = csv::Reader::from_path(&out).unwrap();
        assert_eq!(
            reader.headers().unwrap().iter().collect::<Vec<_>>(),
            OUTPUT_COLUMNS
        );
        let records: Vec<csv::StringRecord> = reader.records().map(|r| r.unwrap()).collect();
        assert_eq!(records.len(), rows.len());
        let last = records.last().unwrap();
        let mu: f64 = last[6].parse().unwrap();
        assert!((mu - 0.7).abs() < 0.05, "μ = {mu}");
        assert_eq!(&last[22], "true");
    }

    #[test]
    fn bad_logs_name_the_line_and_leave_no_output() {
        let header = INPUT_COLUMNS.join(",");
        let cases: [(String, &str); 6] = [
            (String::new(), "the file is empty"),
            (format!("{header}\n"), "no rows"),
            (
                "t_s,v_mps,omega_radps,lat_deg,lon_deg,yaw_rad\n0,0,0,,,0\n".into(),
                "missing column(s) gnss_accuracy_m",
            ),
            (
                format!(
                    "{header}\n0,0,0,40,-88,0.1,0\n0.2,0,0,40,-88,0.1,0\n0.1,0,0,40,-88,0.1,0\n"
                ),
                "line 4: row 2: time 0.1 s goes backwards",
            ),
            (
                format!("{header}\n0,0,0,40,-88,0.1,0\n0.1,NaN,0,40,-88,0.1,0\n"),
                "line 3: row 1: v_mps is not finite",
            ),
            (
                format!("{header}\n0,0,0,40,-88,0.1,0\n0.1,fast,0,40,-88,0.1,0\n"),
                "line 3, column v_mps: `fast` is not a number",
            ),
        ];
        for (text, want) in cases {
            let (res, out, dir) = check(Some(&text), None);
            let err = res.unwrap_err();
            assert!(err.contains(want), "{err:?} should contain {want:?}");
            assert!(!out.exists(), "no output after: {err}");
            // Nothing else was left behind either.
            let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
            assert_eq!(left.len(), 1, "{left:?}");
        }
    }

    #[test]
    fn an_existing_output_survives_a_failed_run() {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("in.csv");
        std::fs::write(&input, "t_s\n1\n").unwrap();
        let out = dir.path().join("out.csv");
        std::fs::write(&out, "old").unwrap();
        let args = Args {
            csv: input,
            out: out.clone(),
            estimator: EstimatorArgs {
                lever_arm_m: Some(vec![0.2, -0.1]),
                ..EstimatorArgs::default()
            },
        };
        assert!(main(&args).is_err());
        assert_eq!(std::fs::read_to_string(&out).unwrap(), "old");
    }
}

#[cfg(test)]
#[path = "rhe_fuzz.rs"]
mod fuzz;
