//! `wayfaster import`: drives recorded elsewhere become recordings of ours. A ROS 2 bag (a
//! folder with `metadata.yaml` and MCAP or SQLite `.db3` files, or one such file) or a folder
//! of the original WayFASTER layout is read message by message and written to the raw channels
//! a live run records (`/raw/gnss`, `/raw/imu`, `/raw/command`, `/raw/camera/*`), with the
//! original stamps, and to the channels the live pipeline derives from them (`/robot/state`,
//! `/rhe/estimate`, `/gnss/fix`, `/robot/pose`, `/tf`, `/camera/*`; see [`derive`]), so
//! `wayfaster label`, replay, the recordings listing and training take it like any recording.
//!
//! The output is written to a temporary file beside it and renamed only when complete; on any
//! error the temporary file is removed and nothing is left behind.

pub mod bag;
pub mod convert;
pub mod derive;
pub mod layout;
pub mod write;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};

use crate::recording::copy::{replace_durably, temp_path};
use crate::recording::{Recorder, RecorderConfig, SessionInfo};
use crate::sources::ros2::RobotConfig;

pub use bag::{Bag, Storage};
pub use convert::{Converter, TopicTally};
pub use write::Threads;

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
/// must not exist. `progress` gets (bytes read, bytes in all). The bag is read on this thread
/// and the recording written on another.
pub fn import(
    src: &Path,
    cfg: &RobotConfig,
    out: &Path,
    progress: &mut dyn FnMut(u64, u64),
) -> anyhow::Result<ImportReport> {
    import_with(src, cfg, out, Threads::WriterAndRecorder, progress)
}

/// Reads the drive into the converter: (format, bytes of source, where files were cut short).
fn read_drive(
    src: &Path,
    conv: &mut Converter,
    progress: &mut dyn FnMut(u64, u64),
) -> anyhow::Result<(String, u64, Vec<String>)> {
    if layout::is_layout(src) {
        let bytes = layout::import(src, conv, progress)?;
        return Ok(("wayfaster layout".to_owned(), bytes, Vec::new()));
    }
    let bag = Bag::open(src)?;
    let total = bag.bytes();
    let read = bag
        .for_each(|m| conv.push(m), |n| progress(n, total))
        .with_context(|| format!("importing {}", src.display()))?;
    Ok((format!("rosbag2 {}", bag.storage().name()), total, read.cut))
}

/// [`import`], with the recording written on the threads `threads` names.
pub fn import_with(
    src: &Path,
    cfg: &RobotConfig,
    out: &Path,
    threads: Threads,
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
            compression_level: 1,
            ..RecorderConfig::default()
        };
        let rec = Recorder::create(&tmp, &session, config)?;
        let mut conv = Converter::new(cfg.clone(), rec, threads)?;
        let read = read_drive(src, &mut conv, progress).and_then(|(format, bytes, cut)| {
            match check_drive(src, &conv) {
                Ok(warnings) => Ok((format, bytes, cut, warnings)),
                // What was lost to a cut explains what is missing.
                Err(e) if !cut.is_empty() => Err(anyhow::anyhow!("{e:#}; {}", cut.join("; "))),
                Err(e) => Err(e),
            }
        });
        let (format, source_bytes, mut warnings) = match read {
            Ok((format, bytes, mut cut, warnings)) => {
                cut.extend(warnings);
                (format, bytes, cut)
            }
            Err(e) => {
                return Err(match conv.abandon() {
                    Some(w) => w.context(format!("{e:#}")),
                    None => e,
                });
            }
        };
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
        let written = conv.finish(meta)?;
        if written.estimates == 0 {
            warnings.push(
                "the estimator never ran (no usable fix): the recording has no /robot/state, so \
                 replay shows no pose and the listing no distance"
                    .to_owned(),
            );
        }
        for (why, n) in &written.refused {
            warnings.push(format!("the estimator refused {n} readings: {why}"));
        }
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
            out_bytes: written.stats.file_bytes,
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::bench::import::write_bag;
    use crate::recording::Recording;

    fn robot() -> RobotConfig {
        crate::cli::import::robot_config(None).unwrap()
    }

    fn leftovers(dir: &Path) -> Vec<String> {
        std::fs::read_dir(dir)
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".tmp"))
            .collect()
    }

    fn import_err(src: &Path, out: &Path) -> String {
        match import(src, &robot(), out, &mut |_, _| {}) {
            Ok(r) => panic!("imported: {}", r.summary()),
            Err(e) => format!("{e:#}"),
        }
    }

    #[test]
    fn both_storages_import_to_the_same_raw_channels() {
        let dir = tempfile::tempdir().unwrap();
        let mut counts = Vec::new();
        for storage in [Storage::Mcap, Storage::Sqlite3] {
            let name = storage.name();
            let bag = dir.path().join(name);
            write_bag(&bag, storage, 64, 1_000_000).unwrap();
            let out = dir.path().join(format!("{name}.mcap"));
            let report = import(&bag, &robot(), &out, &mut |_, _| {}).unwrap();
            assert!(report.warnings.is_empty(), "{:?}", report.warnings);
            assert!(report.frames > 10, "{}", report.summary());
            let rec = Recording::open(&out).unwrap();
            assert!(rec.is_complete());
            let c: Vec<(String, usize)> = rec
                .channels()
                .keys()
                .map(|t| (t.clone(), rec.messages_in_time_order(&[t]).len()))
                .collect();
            // The seven raw channels and the seven the live pipeline derives from them.
            assert_eq!(c.len(), 14, "{c:?}");
            let info = rec.info();
            // The drive's fixes move 1.4 m/s (1e-5° a second each way at 40° N).
            let truth_m = 1.40 * report.duration_s;
            assert!(
                (info.distance_m - truth_m).abs() < 0.3 * truth_m,
                "{} m in {} s",
                info.distance_m,
                report.duration_s
            );
            assert!(
                (info.duration_s - report.duration_s).abs() < 0.2,
                "{info:?}"
            );
            let listed = crate::recording::reader::read_info_bounded(&out).unwrap();
            assert!(
                (listed.distance_m - info.distance_m).abs() < 1e-3,
                "{listed:?}"
            );
            counts.push(c);
        }
        assert_eq!(counts[0], counts[1]);
        assert!(leftovers(dir.path()).is_empty());
    }

    #[test]
    fn a_cut_mcap_bag_imports_to_its_last_complete_chunk_and_says_so() {
        let dir = tempfile::tempdir().unwrap();
        let bag = dir.path().join("bag");
        write_bag(&bag, Storage::Mcap, 64, 1_000_000).unwrap();
        let file = bag.join("bag_0.mcap");
        let whole_out = dir.path().join("whole.mcap");
        let whole = import(&bag, &robot(), &whole_out, &mut |_, _| {}).unwrap();
        let bytes = std::fs::read(&file).unwrap();
        std::fs::write(&file, &bytes[..bytes.len() * 2 / 3]).unwrap();
        let out = dir.path().join("cut.mcap");
        let cut = import(&bag, &robot(), &out, &mut |_, _| {}).unwrap();
        let said: Vec<&String> = cut
            .warnings
            .iter()
            .filter(|w| w.contains("cut short or damaged after"))
            .collect();
        assert_eq!(said.len(), 1, "{:?}", cut.warnings);
        assert!(said[0].contains("bag_0.mcap"), "{}", said[0]);
        // Most of two thirds of the drive is kept (the chunk that was cut is lost).
        assert!(
            cut.duration_s > 0.4 * whole.duration_s && cut.duration_s < 0.7 * whole.duration_s,
            "{} of {} s",
            cut.duration_s,
            whole.duration_s
        );
        assert!(Recording::open(&out).unwrap().is_complete());
        // Cut before the first chunk ends, nothing is usable: no GNSS, nothing written.
        std::fs::write(&file, &bytes[..bytes.len() / 20]).unwrap();
        std::fs::remove_file(&out).unwrap();
        let e = import_err(&bag, &out);
        assert!(e.contains("no GNSS") && e.contains("cut short"), "{e}");
        assert!(!out.exists() && leftovers(dir.path()).is_empty());
    }

    #[test]
    fn a_cut_db3_bag_is_refused_by_name_with_nothing_written() {
        let dir = tempfile::tempdir().unwrap();
        let bag = dir.path().join("bag");
        write_bag(&bag, Storage::Sqlite3, 64, 1_000_000).unwrap();
        let file = bag.join("bag_0.db3");
        let bytes = std::fs::read(&file).unwrap();
        std::fs::write(&file, &bytes[..bytes.len() * 2 / 3]).unwrap();
        let out = dir.path().join("out.mcap");
        let e = import_err(&bag, &out);
        assert!(e.contains("bag_0.db3"), "{e}");
        assert!(e.contains("cut short or damaged"), "{e}");
        assert!(!out.exists() && leftovers(dir.path()).is_empty());
    }

    #[test]
    fn a_lying_metadata_file_and_an_unknown_file_are_refused_with_nothing_written() {
        let dir = tempfile::tempdir().unwrap();
        let bag = dir.path().join("bag");
        write_bag(&bag, Storage::Mcap, 64, 1_000_000).unwrap();
        let file = bag.join("bag_0.mcap");
        let whole = std::fs::read(&file).unwrap();
        let out = dir.path().join("out.mcap");

        std::fs::write(&file, &whole).unwrap();
        let meta = bag.join("metadata.yaml");
        let text = std::fs::read_to_string(&meta).unwrap();
        std::fs::write(&meta, text.replace("bag_0.mcap", "bag_1.mcap")).unwrap();
        let e = import_err(&bag, &out);
        assert!(e.contains("lists bag_1.mcap, which is not in"), "{e}");
        std::fs::write(
            &meta,
            text.replace("storage_identifier: mcap", "storage_identifier: sqlite3"),
        )
        .unwrap();
        let e = import_err(&bag, &out);
        assert!(
            e.contains("says the storage is sqlite3, but bag_0.mcap is mcap"),
            "{e}"
        );
        std::fs::write(&meta, &text).unwrap();

        let junk = dir.path().join("drive.bag");
        std::fs::write(&junk, b"#ROSBAG V2.0\n").unwrap();
        let e = import_err(&junk, &out);
        assert!(e.contains("unknown storage format"), "{e}");
        assert!(!out.exists() && leftovers(dir.path()).is_empty());

        std::fs::write(&out, b"mine").unwrap();
        let e = import_err(&bag, &out);
        assert!(e.contains("exists"), "{e}");
        assert_eq!(std::fs::read(&out).unwrap(), b"mine");
    }

    #[test]
    fn cdr_decodes_in_either_byte_order() {
        use crate::sources::ros2::msgs::{Twist, Vector3};
        let t = Twist {
            linear: Vector3 {
                x: 1.5,
                ..Vector3::default()
            },
            ..Twist::default()
        };
        let mut le = vec![0, 1, 0, 0];
        le.extend(cdr_encoding::to_vec::<_, byteorder::LittleEndian>(&t).unwrap());
        let mut be = vec![0, 0, 0, 0];
        be.extend(cdr_encoding::to_vec::<_, byteorder::BigEndian>(&t).unwrap());
        assert_eq!(convert::decode_cdr::<Twist>(&le).unwrap(), t);
        assert_eq!(convert::decode_cdr::<Twist>(&be).unwrap(), t);
        assert!(convert::decode_cdr::<Twist>(&le[..10]).is_err());
        assert!(convert::decode_cdr::<Twist>(&[0, 1]).is_err());
    }
}
