//! `wayfaster import`: drives recorded elsewhere become recordings of ours. A ROS 2 bag (a
//! folder with `metadata.yaml` and MCAP or SQLite `.db3` files, or one such file) or a folder
//! of the original WayFASTER layout is read message by message and written to the raw channels
//! a live run records (`/raw/gnss`, `/raw/imu`, `/raw/command`, `/raw/camera/*`), with the
//! original stamps, so `wayfaster label`, replay and training take it like any recording.
//!
//! The output is written to a temporary file beside it and renamed only when complete; on any
//! error the temporary file is removed and nothing is left behind.

pub mod bag;
pub mod convert;
pub mod layout;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};

use crate::recording::copy::{replace_durably, temp_path};
use crate::recording::{Recorder, RecorderConfig, SessionInfo};
use crate::sources::ros2::RobotConfig;

pub use bag::{Bag, Storage};
pub use convert::{Converter, TopicTally};

/// The metadata record an imported recording carries: where it came from and what was taken.
pub const META_IMPORT: &str = "wayfaster.import";

/// What an import did.
#[derive(Debug, Clone)]
pub struct ImportReport {
    /// `rosbag2 mcap`, `rosbag2 sqlite3` or `wayfaster layout`.
    pub format: String,
    pub source_bytes: u64,
    pub elapsed_s: f64,
    /// From the first to the last stamp written, s.
    pub duration_s: f64,
    pub frames: u64,
    pub tallies: BTreeMap<String, TopicTally>,
    /// Things the user should know (no commands, say).
    pub warnings: Vec<String>,
    pub out: PathBuf,
    pub out_bytes: u64,
}

impl ImportReport {
    /// Megabytes per second of source read.
    pub fn read_mbps(&self) -> f64 {
        self.source_bytes as f64 / 1e6 / self.elapsed_s.max(1e-9)
    }

    /// The one-line summary.
    pub fn summary(&self) -> String {
        let topics: Vec<String> = self
            .tallies
            .iter()
            .map(|(topic, t)| format!("{topic} {}/{}", t.used, t.messages))
            .collect();
        let mut skipped = Vec::new();
        for (topic, t) in &self.tallies {
            for (why, n) in &t.skipped {
                skipped.push(format!("{topic} {n} ({why})"));
            }
        }
        let skipped = if skipped.is_empty() {
            "none".to_owned()
        } else {
            skipped.join("; ")
        };
        format!(
            "imported {} ({:.1} MB in {:.2} s, {:.0} MB/s): {:.1} s of drive, {} frames; used/read \
             per topic: {}; skipped: {skipped}; wrote {} ({:.1} MB)",
            self.format,
            self.source_bytes as f64 / 1e6,
            self.elapsed_s,
            self.read_mbps(),
            self.duration_s,
            self.frames,
            topics.join(", "),
            self.out.display(),
            self.out_bytes as f64 / 1e6
        )
    }
}

/// Imports `src` (a ROS 2 bag or a WayFASTER layout folder) into the recording `out`, which
/// must not exist. `progress` gets (bytes read, bytes in all).
pub fn import(
    src: &Path,
    cfg: &RobotConfig,
    out: &Path,
    progress: &mut dyn FnMut(u64, u64),
) -> anyhow::Result<ImportReport> {
    if out.exists() {
        bail!(
            "{}: exists; choose another --out or remove it first",
            out.display()
        );
    }
    if !src.exists() {
        bail!("{}: no such file or folder", src.display());
    }
    let started = Instant::now();
    let tmp = temp_path(out);
    let result = (|| {
        let session = SessionInfo {
            scenario: src
                .file_stem()
                .map_or_else(|| "import".into(), |s| s.to_string_lossy().into_owned()),
            robot: cfg.robot.profile.clone(),
            seed: None,
            mode: "import".into(),
        };
        let config = RecorderConfig {
            // The source is still there if the machine dies: syncing each second would only
            // slow the import.
            sync_on_flush: false,
            ..RecorderConfig::default()
        };
        let rec = Recorder::create(&tmp, &session, config)?;
        let mut conv = Converter::new(cfg.clone(), rec)?;
        let (format, source_bytes) = if layout::is_layout(src) {
            let bytes = layout::import(src, &mut conv, progress)?;
            ("wayfaster layout".to_owned(), bytes)
        } else {
            let bag = Bag::open(src)?;
            let total = bag.bytes();
            bag.for_each(|m| conv.push(m), |n| progress(n, total))
                .with_context(|| format!("importing {}", src.display()))?;
            (format!("rosbag2 {}", bag.storage().name()), total)
        };
        let warnings = check_drive(src, &conv)?;
        let tallies = conv.tallies.clone();
        let (first, last, frames) = (conv.first_ns, conv.last_ns, conv.frames);
        let mut meta = BTreeMap::new();
        meta.insert("source".into(), src.display().to_string());
        meta.insert("format".into(), format.clone());
        meta.insert("robot".into(), cfg.robot.name.clone());
        for (topic, t) in &tallies {
            let v = serde_json::json!({"type": t.type_name, "messages": t.messages, "used": t.used,
                "skipped": t.skipped});
            meta.insert(format!("topic {topic}"), v.to_string());
        }
        for (i, w) in warnings.iter().enumerate() {
            meta.insert(format!("warning {i}"), w.clone());
        }
        conv.recorder().metadata(META_IMPORT, meta)?;
        let stats = conv.finish()?;
        Ok::<_, anyhow::Error>(ImportReport {
            format,
            source_bytes,
            elapsed_s: 0.0,
            duration_s: match (first, last) {
                (Some(a), Some(b)) => (b - a) as f64 * 1e-9,
                _ => 0.0,
            },
            frames,
            tallies,
            warnings,
            out: out.to_path_buf(),
            out_bytes: stats.file_bytes,
        })
    })();
    match result {
        Ok(mut report) => {
            if let Err(e) = replace_durably(&tmp, out) {
                let _ = std::fs::remove_file(&tmp);
                return Err(e.into());
            }
            report.elapsed_s = started.elapsed().as_secs_f64();
            Ok(report)
        }
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            Err(e)
        }
    }
}

/// What a drive needs to be a recording worth having: GNSS (else an error), commands (else a
/// warning: RHE cannot estimate traction without them, but pose and heading still label).
fn check_drive(src: &Path, conv: &Converter) -> anyhow::Result<Vec<String>> {
    let cfg = conv.config();
    let used = |topic: &str| conv.tallies.get(topic).map_or(0, |t| t.used);
    let present: Vec<&str> = conv.tallies.keys().map(String::as_str).collect();
    let mut warnings = Vec::new();
    if used(&cfg.topics.gnss) == 0 {
        let why = conv.tallies.get(&cfg.topics.gnss).map_or_else(
            || "the bag has no such topic".to_owned(),
            |t| {
                let reasons: Vec<String> =
                    t.skipped.iter().map(|(w, n)| format!("{n}× {w}")).collect();
                format!(
                    "{} messages, none usable: {}",
                    t.messages,
                    reasons.join("; ")
                )
            },
        );
        bail!(
            "{}: no GNSS on {} (topics.gnss): {why}; without fixes the drive cannot be placed or \
             labelled (topics present: {})",
            src.display(),
            cfg.topics.gnss,
            present.join(", ")
        );
    }
    if used(&cfg.topics.command) == 0 {
        let joy = present.iter().any(|t| t.contains("joy"));
        warnings.push(format!(
            "no commands on {} (topics.command){}: `wayfaster label` can place the drive but \
             cannot estimate μ and ν without the commanded speeds",
            cfg.topics.command,
            if joy {
                " — the bag has only the joystick (/joy); record /cmd_vel to label traction"
            } else {
                ""
            }
        ));
    }
    if conv.frames == 0 {
        warnings.push(format!(
            "no camera frames (colour {} + depth {} + {}): the recording labels but does not \
             train the perception model",
            cfg.topics.color, cfg.topics.depth, cfg.topics.camera_info
        ));
    }
    Ok(warnings)
}
