//! Copying recordings: the [`Copier`] that recovery and the labeller share (records from one
//! or more sources into a new file with bounded chunks), and [`copy_adding_channels`].

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::read::Options;

use super::reader::Recording;
use super::stats::{Odometer, RecorderStats, summary_metadata};
use super::writer::register_channel;
use super::{ChannelSpec, META_SUMMARY, RecordingError};

/// Writes records copied from recordings into a new MCAP file with bounded chunks. Recovery and
/// the labeller's copy share it.
pub(crate) struct Copier {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    odometer: Odometer,
    topics: BTreeMap<u16, String>,
    pub(crate) stats: RecorderStats,
}

impl std::fmt::Debug for Copier {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Copier")
            .field("path", &self.path)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

/// The outcome of copying one source.
#[derive(Debug, Default)]
pub(crate) struct CopyOutcome {
    pub messages: u64,
    pub chunks: u64,
    /// The error that stopped the copy, when the source is damaged.
    pub stopped_by: Option<String>,
}

impl Copier {
    /// Creates `path` (overwriting it).
    pub(crate) fn create(path: &Path) -> Result<Self, RecordingError> {
        // A fresh file only: a temporary name is unique, so an existing file is someone else's.
        let file = File::create_new(path).map_err(|e| RecordingError::io(path, e))?;
        let writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_threads(0)
            .chunk_size(Some(768 * 1024))
            .profile("")
            .library(super::library())
            .create(BufWriter::new(file))
            .map_err(|e| RecordingError::mcap(path, e))?;
        Ok(Self {
            path: path.to_path_buf(),
            writer,
            odometer: Odometer::default(),
            topics: BTreeMap::new(),
            stats: RecorderStats::default(),
        })
    }

    fn err(&self, e: mcap::McapError) -> RecordingError {
        RecordingError::mcap(&self.path, e)
    }

    /// Copies the data section of `src` (schemas, channels, messages, metadata except the
    /// summary, attachments), stopping at the first damaged record. Ids are kept.
    pub(crate) fn copy_from(&mut self, src: &[u8]) -> Result<CopyOutcome, RecordingError> {
        use mcap::records::Record;
        let mut outcome = CopyOutcome::default();
        let mut reader =
            mcap::read::LinearReader::new_with_options(src, Options::IgnoreEndMagic.into())
                .map_err(|e| self.err(e))?;
        loop {
            let record = match reader.next() {
                None => break,
                Some(Err(e)) => {
                    outcome.stopped_by = Some(e.to_string());
                    break;
                }
                Some(Ok(r)) => r,
            };
            match record {
                Record::DataEnd(_) | Record::Footer(_) => break,
                Record::Chunk { header, data } => {
                    // Open the chunk completely before writing any of it, so a damaged chunk
                    // adds nothing.
                    let inner = match super::reader::chunk_records(&header, &data) {
                        Ok(v) => v,
                        Err(e) => {
                            outcome.stopped_by = Some(e);
                            break;
                        }
                    };
                    for r in inner {
                        self.copy_record(r, &mut outcome)?;
                    }
                    outcome.chunks += 1;
                }
                other => self.copy_record(other, &mut outcome)?,
            }
        }
        Ok(outcome)
    }

    fn copy_record(
        &mut self,
        record: mcap::records::Record<'_>,
        outcome: &mut CopyOutcome,
    ) -> Result<(), RecordingError> {
        use mcap::records::Record;
        match record {
            Record::Schema { header, data } => {
                self.writer
                    .add_schema_with_id(header.id, &header.name, &header.encoding, &data)
                    .map_err(|e| self.err(e))?;
            }
            Record::Channel(c) => {
                self.writer
                    .add_channel_with_id(
                        c.id,
                        c.schema_id,
                        &c.topic,
                        &c.message_encoding,
                        &c.metadata,
                    )
                    .map_err(|e| self.err(e))?;
                self.topics.insert(c.id, c.topic);
            }
            Record::Message { header, data } => {
                self.writer
                    .write_to_known_channel(&header, &data)
                    .map_err(|e| self.err(e))?;
                self.note_message(header.channel_id, header.log_time, &data);
                outcome.messages += 1;
            }
            Record::Metadata(m) if m.name != META_SUMMARY => {
                self.writer.write_metadata(&m).map_err(|e| self.err(e))?;
            }
            Record::Attachment { header, data, .. } => {
                self.writer
                    .attach(&mcap::Attachment {
                        log_time: header.log_time,
                        create_time: header.create_time,
                        name: header.name,
                        media_type: header.media_type,
                        data,
                    })
                    .map_err(|e| self.err(e))?;
            }
            _ => {}
        }
        Ok(())
    }

    fn note_message(&mut self, channel: u16, t: u64, data: &[u8]) {
        let s = &mut self.stats;
        s.messages += 1;
        s.first_log_ns = Some(s.first_log_ns.map_or(t, |a| a.min(t)));
        s.last_log_ns = Some(s.last_log_ns.map_or(t, |a| a.max(t)));
        if let Some(topic) = self.topics.get(&channel) {
            self.odometer.observe(topic, data);
        }
    }

    /// Adds a new channel (its id is allocated past the copied ones).
    pub(crate) fn add_channel(&mut self, spec: &ChannelSpec) -> Result<u16, RecordingError> {
        let id = register_channel(&mut self.writer, spec).map_err(|e| self.err(e))?;
        self.topics.insert(id, spec.topic.clone());
        Ok(id)
    }

    pub(crate) fn write(
        &mut self,
        channel: u16,
        sequence: u32,
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<(), RecordingError> {
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| self.err(e))?;
        self.note_message(channel, log_time_ns, data);
        Ok(())
    }

    /// Writes a fresh summary record and the MCAP summary, and closes the file.
    pub(crate) fn finish(mut self) -> Result<RecorderStats, RecordingError> {
        let distance_m = self.odometer.distance_m();
        self.writer
            .write_metadata(&mcap::records::Metadata {
                name: META_SUMMARY.to_owned(),
                metadata: summary_metadata(&self.stats, distance_m),
            })
            .map_err(|e| self.err(e))?;
        self.writer.finish().map_err(|e| self.err(e))?;
        self.stats.distance_m = distance_m;
        self.stats.file_bytes = std::fs::metadata(&self.path)
            .map_err(|e| RecordingError::io(&self.path, e))?
            .len();
        Ok(self.stats)
    }
}

/// A channel to add in a copy, with its messages as (log time ns, payload).
#[derive(Debug, Clone)]
pub struct ExtraChannel {
    pub spec: ChannelSpec,
    pub messages: Vec<(u64, Vec<u8>)>,
}

/// Copies `input` to `output` and adds channels with their messages (for example the
/// labeller's `/labels/traction`). The copy keeps every channel, metadata record and
/// attachment; the added messages may come in any time order.
pub fn copy_adding_channels(
    input: &Recording,
    output: &Path,
    extra: &[ExtraChannel],
) -> Result<RecorderStats, RecordingError> {
    let tmp = temp_path(output);
    let result = (|| {
        let mut copier = Copier::create(&tmp)?;
        copier.copy_from(input.bytes())?;
        for ExtraChannel { spec, messages } in extra {
            let id = copier.add_channel(spec)?;
            for (seq, (t, data)) in messages.iter().enumerate() {
                copier.write(id, seq as u32, *t, data)?;
            }
        }
        copier.finish()
    })();
    match result {
        Ok(stats) => {
            if let Err(e) = replace_durably(&tmp, output) {
                let _ = std::fs::remove_file(&tmp);
                return Err(e);
            }
            Ok(stats)
        }
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            Err(e)
        }
    }
}

/// The temporary file a copy or repair is written to before it is renamed into place: beside
/// `path`, unique to this process and call (two repairs of one file never share it), and never
/// a valid recording name (it ends in `.tmp`), so the listing skips it.
pub(crate) fn temp_path(path: &Path) -> PathBuf {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(format!(".{}-{n}.tmp", std::process::id()));
    path.with_file_name(name)
}

/// Moves a finished temporary file over `output` so that a crash at any moment leaves either
/// the old file or the whole new one: the data is synced before the rename, and the folder
/// (which holds the name) after it.
pub(crate) fn replace_durably(tmp: &Path, output: &Path) -> Result<(), RecordingError> {
    File::open(tmp)
        .and_then(|f| f.sync_all())
        .map_err(|e| RecordingError::io(tmp, e))?;
    std::fs::rename(tmp, output).map_err(|e| RecordingError::io(output, e))?;
    let dir = match output.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|e| RecordingError::io(dir, e))
}

#[cfg(test)]
mod tests {
    use std::time::{Duration, Instant};

    use super::*;
    use crate::recording::{Recorder, RecorderConfig, SessionInfo};

    /// Writes GNSS and IMU messages out of time order, copies the file adding a labels channel,
    /// and checks the time-ordered iteration and the copy.
    fn check(times_ms: &[u64]) -> (Vec<u64>, Recording) {
        let dir = tempfile::tempdir().expect("tempdir");
        let src = dir.path().join("in.mcap");
        let mut rec = Recorder::create(&src, &SessionInfo::default(), RecorderConfig::default())
            .expect("create");
        let gnss = rec
            .add_channel(&ChannelSpec::json("/raw/gnss", "wayfaster.RawGnss", "{}"))
            .expect("gnss");
        let imu = rec
            .add_channel(&ChannelSpec::json("/raw/imu", "wayfaster.RawImu", "{}"))
            .expect("imu");
        let t0 = Instant::now();
        for (i, t) in times_ms.iter().enumerate() {
            let ch = if i % 2 == 0 { gnss } else { imu };
            rec.write(ch, t * 1_000_000, b"{}", t0 + Duration::from_millis(*t))
                .expect("write");
        }
        rec.mission_plan(0, "{}").expect("plan");
        rec.finish().expect("finish");
        let input = Recording::open(&src).expect("open");
        let order: Vec<u64> = input
            .messages_in_time_order(&["/raw/gnss", "/raw/imu"])
            .iter()
            .map(|m| m.log_time / 1_000_000)
            .collect();
        let out = dir.path().join("out.mcap");
        let labels = ExtraChannel {
            spec: ChannelSpec::json("/labels/traction", "wayfaster.TractionLabel", "{}"),
            messages: vec![(1_000_000, br#"{"mu":0.9}"#.to_vec())],
        };
        copy_adding_channels(&input, &out, &[labels]).expect("copy");
        (order, Recording::open(&out).expect("open copy"))
    }

    #[test]
    fn time_order_and_copy_with_labels() {
        let (order, copy) = check(&[30, 10, 20, 0, 40]);
        assert_eq!(order, vec![0, 10, 20, 30, 40]);
        assert!(copy.is_complete());
        assert_eq!(copy.messages().count(), 6);
        let topics: Vec<String> = copy.channels().into_keys().collect();
        assert_eq!(topics, ["/labels/traction", "/raw/gnss", "/raw/imu"]);
        assert_eq!(copy.attachments().len(), 1);
        assert_eq!(copy.messages_in_time_order(&["/labels/traction"]).len(), 1);
    }
}
