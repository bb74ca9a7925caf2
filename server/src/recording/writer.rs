//! The MCAP writer: chunks bounded in size (≤ 1 MiB uncompressed) and in time (closed and
//! written through to the file at least every second of wall time or of log time), so a crash
//! loses at most the open chunk.
//!
//! Compression is zstd on the caller's thread (no zstd worker threads). Schema and channel
//! records are written in a chunk of their own as soon as a channel is added, so a crash can
//! never keep messages whose channel record was lost.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime};

use super::stats::{Odometer, RecorderStats, summary_metadata};
use super::{
    ATTACHMENT_MISSION_PLAN, ChannelSpec, META_PARAMETERS, META_SESSION, META_SUMMARY,
    RecordingError, SessionInfo,
};

/// Size of a message record's fixed part: opcode, record length, channel, sequence, two times.
const MESSAGE_RECORD_OVERHEAD: u64 = 1 + 8 + 2 + 4 + 8 + 8;

/// How the recorder bounds and compresses its chunks.
#[derive(Debug, Clone)]
pub struct RecorderConfig {
    /// Upper bound of a chunk's uncompressed records; a single larger message gets a chunk of
    /// its own.
    pub max_chunk_bytes: u64,
    /// The open chunk is closed and written through once it is this old, in wall time or in log
    /// time, whichever comes first.
    pub flush_interval: Duration,
    pub compression: Option<mcap::Compression>,
    /// The compressor's level; 0 is its default (zstd's 3). The importer takes 1, which
    /// compresses about twice as fast.
    pub compression_level: u32,
    /// `fsync` the data on every flush, so a power cut loses no more than a process crash.
    pub sync_on_flush: bool,
    /// Free bytes on the recording's file system below which the recorder sink finishes the
    /// file cleanly and stops recording (the run goes on, the reason in `/diagnostics`).
    pub min_free_bytes: u64,
}

/// The default free-space floor: room for the summary and what the rest of the system needs.
pub const MIN_FREE_BYTES_DEFAULT: u64 = 256 * 1024 * 1024;

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            max_chunk_bytes: 1024 * 1024,
            flush_interval: Duration::from_secs(1),
            compression: Some(mcap::Compression::Zstd),
            compression_level: 0,
            sync_on_flush: true,
            min_free_bytes: MIN_FREE_BYTES_DEFAULT,
        }
    }
}

/// A file that the MCAP writer writes through a buffer; `flush` can also `fsync`. It holds an
/// exclusive advisory lock, so start-up recovery leaves a file that is being written alone.
#[derive(Debug)]
struct DurableFile {
    inner: BufWriter<File>,
    sync: bool,
}

impl Write for DurableFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.inner.write(buf)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()?;
        if self.sync {
            self.inner.get_ref().sync_data()?;
        }
        Ok(())
    }
}

impl Seek for DurableFile {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.inner.seek(pos)
    }
}

/// An MCAP recording being written.
pub struct Recorder {
    path: PathBuf,
    writer: mcap::Writer<DurableFile>,
    config: RecorderConfig,
    topics: Vec<String>,
    sequences: Vec<u32>,
    chunk_bytes: u64,
    chunk_first_log_ns: Option<u64>,
    chunk_opened_at: Option<Instant>,
    odometer: Odometer,
    stats: RecorderStats,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("path", &self.path)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl Recorder {
    /// Creates `path` (which must not exist) and writes the session metadata.
    pub fn create(
        path: &Path,
        session: &SessionInfo,
        config: RecorderConfig,
    ) -> Result<Self, RecordingError> {
        let io = |e| RecordingError::io(path, e);
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(path)
            .map_err(io)?;
        file.try_lock().map_err(|_| RecordingError::Locked {
            path: path.to_path_buf(),
        })?;
        let sink = DurableFile {
            inner: BufWriter::with_capacity(256 * 1024, file),
            sync: config.sync_on_flush,
        };
        let writer = mcap::WriteOptions::new()
            .compression(config.compression)
            .compression_level(config.compression_level)
            .compression_threads(0)
            .chunk_size(None)
            .profile("")
            .library(super::library())
            .create(sink)
            .map_err(|e| RecordingError::mcap(path, e))?;
        let mut rec = Self {
            path: path.to_path_buf(),
            writer,
            config,
            topics: Vec::new(),
            sequences: Vec::new(),
            chunk_bytes: 0,
            chunk_first_log_ns: None,
            chunk_opened_at: None,
            odometer: Odometer::default(),
            stats: RecorderStats::default(),
        };
        rec.metadata(META_SESSION, session.to_metadata(SystemTime::now()))?;
        Ok(rec)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The figures so far (the distance included; the file's size is set when it is finished).
    pub fn stats(&self) -> RecorderStats {
        RecorderStats {
            distance_m: self.odometer.distance_m(),
            ..self.stats.clone()
        }
    }

    fn err(&self, e: mcap::McapError) -> RecordingError {
        RecordingError::mcap(&self.path, e)
    }

    /// Adds a channel and writes its schema and channel records through to the file at once.
    /// Returns the MCAP channel id to pass to [`Recorder::write`]. Adding the same spec twice
    /// returns the same id.
    pub fn add_channel(&mut self, spec: &ChannelSpec) -> Result<u16, RecordingError> {
        let id = register_channel(&mut self.writer, spec).map_err(|e| self.err(e))?;
        let idx = usize::from(id);
        if idx >= self.topics.len() {
            self.topics.resize(idx + 1, String::new());
            self.sequences.resize(idx + 1, 0);
        }
        self.topics[idx] = spec.topic.clone();
        self.flush_now(Instant::now())?;
        Ok(id)
    }

    /// Writes one message. `now` is the wall clock, injected so the flush cadence is testable.
    pub fn write(
        &mut self,
        channel: u16,
        log_time_ns: u64,
        data: &[u8],
        now: Instant,
    ) -> Result<(), RecordingError> {
        let idx = usize::from(channel);
        if idx >= self.topics.len() || self.topics[idx].is_empty() {
            return Err(RecordingError::UnknownChannel {
                path: self.path.clone(),
                channel,
                count: self.topics.iter().filter(|t| !t.is_empty()).count(),
            });
        }
        let record = MESSAGE_RECORD_OVERHEAD + data.len() as u64;
        if self.chunk_bytes > 0 && self.chunk_bytes + record > self.config.max_chunk_bytes {
            self.flush_now(now)?;
        }
        let sequence = self.sequences[idx];
        self.sequences[idx] = sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| self.err(e))?;
        self.chunk_bytes += record;
        self.chunk_opened_at.get_or_insert(now);
        let first = *self.chunk_first_log_ns.get_or_insert(log_time_ns);
        self.stats.messages += 1;
        self.stats.first_log_ns = Some(
            self.stats
                .first_log_ns
                .map_or(log_time_ns, |t| t.min(log_time_ns)),
        );
        self.stats.last_log_ns = Some(
            self.stats
                .last_log_ns
                .map_or(log_time_ns, |t| t.max(log_time_ns)),
        );
        self.odometer.observe(&self.topics[idx], data);
        let interval_ns = self.config.flush_interval.as_nanos() as u64;
        if log_time_ns.saturating_sub(first) >= interval_ns {
            self.flush_now(now)?;
        } else {
            self.tick(now)?;
        }
        Ok(())
    }

    /// Closes the open chunk if it has waited for the flush interval. Call it at least a few
    /// times a second when no messages come.
    pub fn tick(&mut self, now: Instant) -> Result<(), RecordingError> {
        match self.chunk_opened_at {
            Some(t) if now.saturating_duration_since(t) >= self.config.flush_interval => {
                self.flush_now(now)
            }
            _ => Ok(()),
        }
    }

    /// Closes the open chunk (if any) and writes it through to the file.
    pub fn flush_now(&mut self, now: Instant) -> Result<(), RecordingError> {
        self.writer.flush().map_err(|e| self.err(e))?;
        if let Some(opened) = self.chunk_opened_at.take() {
            self.stats.chunks += 1;
            self.stats.max_chunk_bytes = self.stats.max_chunk_bytes.max(self.chunk_bytes);
            self.stats.max_flush_wait = self
                .stats
                .max_flush_wait
                .max(now.saturating_duration_since(opened));
            if let (Some(first), Some(last)) = (self.chunk_first_log_ns, self.stats.last_log_ns) {
                self.stats.max_chunk_span_ns =
                    self.stats.max_chunk_span_ns.max(last.saturating_sub(first));
            }
        }
        self.chunk_bytes = 0;
        self.chunk_first_log_ns = None;
        Ok(())
    }

    /// Writes a metadata record (outside any chunk) and writes it through.
    pub fn metadata(
        &mut self,
        name: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), RecordingError> {
        self.flush_now(Instant::now())?;
        self.writer
            .write_metadata(&mcap::records::Metadata {
                name: name.to_owned(),
                metadata,
            })
            .map_err(|e| self.err(e))?;
        self.flush_now(Instant::now())
    }

    /// Records accepted parameter values (name → JSON text) at log time `t_ns`.
    pub fn parameters(
        &mut self,
        t_ns: u64,
        values: impl IntoIterator<Item = (String, String)>,
    ) -> Result<(), RecordingError> {
        let mut m: BTreeMap<String, String> = values.into_iter().collect();
        m.insert("t_ns".into(), t_ns.to_string());
        self.metadata(META_PARAMETERS, m)
    }

    /// Writes an attachment (outside any chunk) and writes it through.
    pub fn attach(
        &mut self,
        name: &str,
        media_type: &str,
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<(), RecordingError> {
        self.flush_now(Instant::now())?;
        self.writer
            .attach(&mcap::Attachment {
                log_time: log_time_ns,
                create_time: log_time_ns,
                name: name.to_owned(),
                media_type: media_type.to_owned(),
                data: data.into(),
            })
            .map_err(|e| self.err(e))?;
        self.flush_now(Instant::now())
    }

    /// Records a mission plan (the waypoints as JSON) at log time `t_ns`.
    pub fn mission_plan(&mut self, t_ns: u64, plan_json: &str) -> Result<(), RecordingError> {
        self.attach(
            ATTACHMENT_MISSION_PLAN,
            "application/json",
            t_ns,
            plan_json.as_bytes(),
        )
    }

    /// Writes the summary metadata and the MCAP summary section, and closes the file.
    pub fn finish(mut self) -> Result<RecorderStats, RecordingError> {
        let summary = summary_metadata(&self.stats, self.odometer.distance_m());
        self.metadata(META_SUMMARY, summary)?;
        self.writer.finish().map_err(|e| self.err(e))?;
        self.stats.distance_m = self.odometer.distance_m();
        self.stats.file_bytes = std::fs::metadata(&self.path)
            .map_err(|e| RecordingError::io(&self.path, e))?
            .len();
        Ok(self.stats)
    }
}

/// Adds a channel (and its schema, when it has one) to an MCAP writer; returns the channel id.
pub(crate) fn register_channel<W: Write + Seek>(
    writer: &mut mcap::Writer<W>,
    spec: &ChannelSpec,
) -> Result<u16, mcap::McapError> {
    let schema_id = if spec.schema_name.is_empty() {
        0
    } else {
        writer.add_schema(&spec.schema_name, &spec.schema_encoding, &spec.schema)?
    };
    writer.add_channel(
        schema_id,
        &spec.topic,
        &spec.message_encoding,
        &BTreeMap::new(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recording::reader::Recording;

    fn spec(topic: &str) -> ChannelSpec {
        ChannelSpec::json(topic, "test.Blob", "{}")
    }

    /// Writes `n` messages of `size` bytes every `dt_ms` of log time and of wall time on two
    /// channels; returns the stats and the chunk records' uncompressed sizes and time spans.
    fn check(n: usize, size: usize, dt_ms: u64) -> (RecorderStats, Vec<(u64, u64)>) {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("t.mcap");
        let mut rec = Recorder::create(&path, &SessionInfo::default(), RecorderConfig::default())
            .expect("create");
        let a = rec.add_channel(&spec("/a")).expect("channel");
        let b = rec.add_channel(&spec("/b")).expect("channel");
        let t0 = Instant::now();
        let data = vec![7u8; size];
        for i in 0..n as u64 {
            let now = t0 + Duration::from_millis(i * dt_ms);
            let ch = if i % 2 == 0 { a } else { b };
            rec.write(ch, i * dt_ms * 1_000_000, &data, now)
                .expect("write");
        }
        let stats = rec.finish().expect("finish");
        let bytes = std::fs::read(&path).expect("read");
        let mut chunks = Vec::new();
        for r in mcap::read::LinearReader::new(&bytes).expect("reader") {
            if let mcap::records::Record::Chunk { header, .. } = r.expect("record") {
                chunks.push((
                    header.uncompressed_size,
                    header.message_end_time - header.message_start_time,
                ));
            }
        }
        let msgs = Recording::open(&path).expect("open").messages().count();
        assert_eq!(msgs, n);
        (stats, chunks)
    }

    #[test]
    fn chunks_are_bounded_in_size() {
        // 300 messages of 100 kB at 10 ms: about 30 MB, so many size-bound chunks.
        let (stats, chunks) = check(300, 100_000, 10);
        assert!(chunks.len() >= 25, "{} chunks", chunks.len());
        for (size, _) in &chunks {
            assert!(*size <= 1024 * 1024, "chunk of {size} bytes");
        }
        assert!(stats.max_chunk_bytes <= 1024 * 1024);
    }

    #[test]
    fn chunks_are_bounded_in_time() {
        // Small messages every 50 ms for 10 s: the size bound never bites, the time bound does.
        let (stats, chunks) = check(200, 100, 50);
        for (_, span_ns) in &chunks {
            assert!(*span_ns <= 1_000_000_000, "chunk spans {span_ns} ns");
        }
        assert!(stats.max_flush_wait <= Duration::from_secs(1), "{stats:?}");
        assert!(chunks.len() >= 9, "{} chunks", chunks.len());
    }

    #[test]
    fn an_idle_chunk_is_flushed_by_tick() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("t.mcap");
        let mut rec = Recorder::create(&path, &SessionInfo::default(), RecorderConfig::default())
            .expect("create");
        let a = rec.add_channel(&spec("/a")).expect("channel");
        let t0 = Instant::now();
        rec.write(a, 0, b"x", t0).expect("write");
        let before = std::fs::metadata(&path).expect("meta").len();
        rec.tick(t0 + Duration::from_millis(500)).expect("tick");
        assert_eq!(std::fs::metadata(&path).expect("meta").len(), before);
        rec.tick(t0 + Duration::from_millis(1000)).expect("tick");
        assert!(std::fs::metadata(&path).expect("meta").len() > before);
        assert_eq!(rec.stats().chunks, 1);
    }

    #[test]
    fn a_huge_message_gets_its_own_chunk() {
        let (_, chunks) = check(3, 3 * 1024 * 1024, 10);
        let big = chunks
            .iter()
            .filter(|(size, _)| *size > 1024 * 1024)
            .count();
        let huge = chunks
            .iter()
            .filter(|(size, _)| *size > 6 * 1024 * 1024)
            .count();
        assert_eq!((big, huge), (3, 0), "{chunks:?}");
    }
}
