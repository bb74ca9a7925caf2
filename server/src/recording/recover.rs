//! Repairing a recording left unfinished by a crash: every complete chunk (and every metadata
//! record and attachment before the damage) is copied into a new, finished file, which replaces
//! the damaged one by rename.

use std::fs::File;
use std::path::{Path, PathBuf};

use super::copy::{Copier, replace_durably, temp_path};
use super::reader::Recording;
use super::{RecordingError, is_valid_name};

/// What a repair did.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RecoverReport {
    pub input: PathBuf,
    pub output: PathBuf,
    /// The file was already finished; nothing was written.
    pub was_complete: bool,
    pub messages_kept: u64,
    pub chunks_kept: u64,
    pub duration_s: f64,
    pub bytes_before: u64,
    pub bytes_after: u64,
    /// Why reading stopped (the damage), when it did.
    pub stopped_by: Option<String>,
}

impl std::fmt::Display for RecoverReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.was_complete {
            return write!(f, "{}: already complete", self.input.display());
        }
        write!(
            f,
            "{} → {}: kept {} messages in {} chunks ({:.1} s), {} → {} bytes",
            self.input.display(),
            self.output.display(),
            self.messages_kept,
            self.chunks_kept,
            self.duration_s,
            self.bytes_before,
            self.bytes_after
        )?;
        if let Some(why) = &self.stopped_by {
            write!(f, "; the rest was unreadable ({why})")?;
        }
        Ok(())
    }
}

/// Whether another process (a running recorder) holds the file's lock.
fn is_locked(path: &Path) -> Result<bool, RecordingError> {
    let f = File::open(path).map_err(|e| RecordingError::io(path, e))?;
    Ok(f.try_lock_shared().is_err())
}

/// Repairs `input` into `output` (the same path by default). A finished file is left alone.
pub fn recover_file(input: &Path, output: Option<&Path>) -> Result<RecoverReport, RecordingError> {
    if is_locked(input)? {
        return Err(RecordingError::Locked {
            path: input.to_path_buf(),
        });
    }
    let rec = Recording::open(input)?;
    let output = output.unwrap_or(input).to_path_buf();
    let bytes_before = rec.bytes().len() as u64;
    if rec.is_complete() && output == input {
        return Ok(RecoverReport {
            input: input.to_path_buf(),
            output,
            was_complete: true,
            messages_kept: 0,
            chunks_kept: 0,
            duration_s: 0.0,
            bytes_before,
            bytes_after: bytes_before,
            stopped_by: None,
        });
    }
    let tmp = temp_path(&output);
    let result = (|| {
        let mut copier = Copier::create(&tmp)?;
        let outcome = copier.copy_from(rec.bytes())?;
        let stats = copier.finish()?;
        Ok::<_, RecordingError>((outcome, stats))
    })();
    let (outcome, stats) = match result {
        Ok(v) => v,
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            return Err(e);
        }
    };
    if let Err(e) = replace_durably(&tmp, &output) {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    Ok(RecoverReport {
        input: input.to_path_buf(),
        output,
        was_complete: false,
        messages_kept: outcome.messages,
        chunks_kept: outcome.chunks,
        duration_s: stats.duration_s(),
        bytes_before,
        bytes_after: stats.file_bytes,
        stopped_by: outcome.stopped_by,
    })
}

/// Repairs, in place, every unfinished recording of `dir` that no running recorder holds.
/// Returns one result per repaired (or failed) file; finished files are not listed.
pub fn recover_unfinished(dir: &Path) -> Vec<Result<RecoverReport, RecordingError>> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut out = Vec::new();
    let mut paths: Vec<_> = entries
        .flatten()
        .filter(|e| is_valid_name(&e.file_name().to_string_lossy()))
        .map(|e| e.path())
        .collect();
    paths.sort();
    for path in paths {
        match is_locked(&path) {
            Ok(false) => {}
            Ok(true) => continue,
            Err(e) => {
                out.push(Err(e));
                continue;
            }
        }
        match Recording::open(&path) {
            Ok(r) if r.is_complete() => continue,
            Ok(_) => {}
            Err(e) => {
                out.push(Err(e));
                continue;
            }
        }
        out.push(recover_file(&path, None));
    }
    out
}

#[cfg(test)]
mod tests {
    use std::time::{Duration, Instant};

    use rand::{Rng, SeedableRng};

    use super::*;
    use crate::recording::{ChannelSpec, Recorder, RecorderConfig, SessionInfo};

    /// Writes a recording of `n` messages on two channels, 100 ms apart, with the given chunk
    /// bound; returns the path, the finished bytes, and the message count of each chunk end
    /// (the byte offset after which that many messages are durable).
    fn write_sample(dir: &Path, n: u64, chunk: u64) -> (PathBuf, Vec<u8>, Vec<(usize, u64)>) {
        let path = dir.join("s.mcap");
        let config = RecorderConfig {
            max_chunk_bytes: chunk,
            sync_on_flush: false,
            ..RecorderConfig::default()
        };
        let session = SessionInfo {
            scenario: "belltower".into(),
            ..SessionInfo::default()
        };
        let mut rec = Recorder::create(&path, &session, config).expect("create");
        let a = rec
            .add_channel(&ChannelSpec::json("/robot/state", "x", "{}"))
            .expect("a");
        let b = rec
            .add_channel(&ChannelSpec::json("/b", "y", "{}"))
            .expect("b");
        rec.parameters(0, [("clearance_k".to_owned(), "3".to_owned())])
            .expect("params");
        let t0 = Instant::now();
        let mut durable = Vec::new();
        let mut last_chunks = 0;
        for i in 0..n {
            let body = format!(
                r#"{{"pose":{{"x_m":{},"y_m":0}},"pad":"{}"}}"#,
                i,
                "p".repeat(200)
            );
            let ch = if i % 3 == 0 { b } else { a };
            rec.write(
                ch,
                i * 100_000_000,
                body.as_bytes(),
                t0 + Duration::from_millis(i),
            )
            .expect("write");
            if rec.stats().chunks != last_chunks {
                last_chunks = rec.stats().chunks;
                let len = std::fs::metadata(&path).expect("meta").len() as usize;
                // The message just written may sit in a fresh chunk or in the closed one.
                durable.push((len, i));
            }
        }
        rec.finish().expect("finish");
        let bytes = std::fs::read(&path).expect("read");
        (path, bytes, durable)
    }

    /// Truncates a copy of the sample at `cut` bytes, repairs it, and returns the message count.
    fn check(dir: &Path, bytes: &[u8], cut: usize) -> RecoverReport {
        let p = dir.join(format!("cut-{cut}.mcap"));
        std::fs::write(&p, &bytes[..cut]).expect("write cut");
        let report = recover_file(&p, None).expect("recover");
        let repaired = Recording::open(&p).expect("open repaired");
        assert!(
            repaired.is_complete(),
            "cut {cut}: repaired file is not complete"
        );
        assert_eq!(repaired.messages().count() as u64, report.messages_kept);
        // The summary section of the repaired file agrees with a linear read.
        let summary = mcap::Summary::read(repaired.bytes())
            .expect("summary")
            .expect("some summary");
        let total: u64 = summary
            .stats
            .as_ref()
            .map(|s| s.message_count)
            .unwrap_or_default();
        assert_eq!(total, report.messages_kept, "cut {cut}");
        report
    }

    #[test]
    fn truncation_keeps_every_complete_chunk() {
        let dir = tempfile::tempdir().expect("tempdir");
        let (_, bytes, durable) = write_sample(dir.path(), 600, 4096);
        assert!(durable.len() > 20, "{} chunks", durable.len());
        let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
        let mut cuts: Vec<usize> = (0..40).map(|_| rng.random_range(8..bytes.len())).collect();
        cuts.extend(durable.iter().map(|(len, _)| *len));
        cuts.extend([0, 1, 7, 8, 9, bytes.len() - 1]);
        for cut in cuts {
            if cut < mcap::MAGIC.len() {
                let p = dir.path().join("tiny.mcap");
                std::fs::write(&p, &bytes[..cut]).expect("write");
                assert!(recover_file(&p, None).is_err(), "cut {cut}");
                continue;
            }
            let report = check(dir.path(), &bytes, cut);
            // Every chunk that ended before the cut survives: at least the messages written
            // before the last chunk that closed at or before the cut.
            let floor = durable
                .iter()
                .filter(|(len, _)| *len <= cut)
                .map(|(_, i)| *i)
                .max()
                .unwrap_or(0);
            assert!(
                report.messages_kept >= floor,
                "cut {cut}: kept {} < {floor}",
                report.messages_kept
            );
        }
    }

    #[test]
    fn recovery_keeps_metadata_and_summary() {
        let dir = tempfile::tempdir().expect("tempdir");
        let (_, bytes, durable) = write_sample(dir.path(), 300, 4096);
        let cut = durable[durable.len() / 2].0 + 100;
        check(dir.path(), &bytes, cut);
        let p = dir.path().join(format!("cut-{cut}.mcap"));
        let r = Recording::open(&p).expect("open");
        let names: Vec<String> = r.metadata().into_iter().map(|(n, _)| n).collect();
        assert!(
            names.iter().any(|n| n == crate::recording::META_SESSION),
            "{names:?}"
        );
        assert!(
            names.iter().any(|n| n == crate::recording::META_PARAMETERS),
            "{names:?}"
        );
        let info = r.info();
        assert_eq!(info.scenario, "belltower");
        assert!(info.complete);
        assert!(info.duration_s > 1.0, "{info:?}");
        assert!(info.distance_m > 1.0, "{info:?}");
    }

    #[test]
    fn start_up_repairs_only_unfinished_files() {
        let dir = tempfile::tempdir().expect("tempdir");
        let (path, bytes, _) = write_sample(dir.path(), 100, 4096);
        std::fs::write(dir.path().join("broken.mcap"), &bytes[..bytes.len() / 2]).expect("w");
        std::fs::write(dir.path().join("notes.txt"), b"x").expect("w");
        let reports = recover_unfinished(dir.path());
        assert_eq!(reports.len(), 1, "{reports:?}");
        let r = reports[0].as_ref().expect("ok");
        assert!(r.output.ends_with("broken.mcap"));
        assert!(Recording::open(&path).expect("open").is_complete());
        assert!(recover_unfinished(dir.path()).is_empty());
    }

    #[test]
    fn a_file_being_recorded_is_left_alone() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("live.mcap");
        let _rec = Recorder::create(&path, &SessionInfo::default(), RecorderConfig::default())
            .expect("create");
        assert!(matches!(
            recover_file(&path, None),
            Err(RecordingError::Locked { .. })
        ));
        assert!(recover_unfinished(dir.path()).is_empty());
    }

    #[test]
    fn garbage_is_a_clear_error() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("g.mcap");
        std::fs::write(&p, b"hello, this is not an mcap file").expect("w");
        let e = recover_file(&p, None).expect_err("garbage");
        assert!(e.to_string().contains("not an MCAP file"), "{e}");
        let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
        let mut junk = mcap::MAGIC.to_vec();
        junk.extend((0..5000).map(|_| rng.random::<u8>()));
        std::fs::write(&p, &junk).expect("w");
        let r = recover_file(&p, None).expect("junk after magic is an empty recording");
        assert_eq!(r.messages_kept, 0);
    }

    #[test]
    fn repairs_use_their_own_temp_file_and_leave_none_behind() {
        let dir = tempfile::tempdir().expect("tempdir");
        let (_, bytes, _) = write_sample(dir.path(), 100, 4096);
        let broken = dir.path().join("broken.mcap");
        std::fs::write(&broken, &bytes[..bytes.len() / 2]).expect("w");
        // A temp file left by an earlier repair that crashed is neither used nor clobbered.
        let stale = dir.path().join("broken.mcap.tmp");
        std::fs::write(&stale, b"stale").expect("w");
        let (a, b) = (temp_path(&broken), temp_path(&broken));
        assert_ne!(a, b);
        assert!(!is_valid_name(
            &a.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        ));
        let r = recover_file(&broken, None).expect("repair");
        assert!(!r.was_complete);
        assert!(Recording::open(&broken).expect("open").is_complete());
        assert_eq!(std::fs::read(&stale).expect("stale"), b"stale");
        let left: Vec<_> = std::fs::read_dir(dir.path())
            .expect("list")
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".tmp") && n != "broken.mcap.tmp")
            .collect();
        assert!(left.is_empty(), "{left:?}");
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig {
            cases: 48,
            ..proptest::prelude::ProptestConfig::default()
        })]

        /// A recording cut anywhere and with bytes flipped anywhere is repaired into a file that
        /// opens as complete, or refused with an error; recovery never panics or hangs.
        #[test]
        fn any_damaged_recording_recovers_or_is_refused(
            cut in 0.0..=1.0_f64,
            flips in proptest::collection::vec((0.0..1.0_f64, proptest::prelude::any::<u8>()), 0..6),
        ) {
            let dir = tempfile::tempdir().expect("tempdir");
            let (_, bytes, _) = write_sample(dir.path(), 60, 2048);
            let mut damaged = bytes[..(bytes.len() as f64 * cut) as usize].to_vec();
            for (at, byte) in flips {
                if !damaged.is_empty() {
                    let i = ((damaged.len() - 1) as f64 * at) as usize;
                    damaged[i] ^= byte;
                }
            }
            let p = dir.path().join("damaged.mcap");
            std::fs::write(&p, &damaged).expect("write");
            if recover_file(&p, None).is_ok() {
                let rec = Recording::open(&p).expect("the repaired file opens");
                proptest::prop_assert!(rec.is_complete());
            }
        }
    }
}
