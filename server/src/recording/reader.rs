//! Reading recordings: the listing (name, duration, distance, scenario), message iteration in
//! time order for the labeller and replay, and copying a recording while adding channels.
//!
//! Every reader here is lenient: a file cut short by a crash yields the messages of its complete
//! chunks and stops, it never panics.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::read::Options;

use super::writer::{RecorderStats, register_channel, summary_metadata};
use super::{ChannelSpec, META_SESSION, META_SUMMARY, RecordingError, is_valid_name};

/// The topic the odometer follows: the robot state carries the pose in the world frame.
pub const ODOMETRY_TOPIC: &str = "/robot/state";

/// One line of the recordings listing (`GET /api/recordings`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RecordingInfo {
    pub name: String,
    pub size_bytes: u64,
    pub duration_s: f64,
    pub distance_m: f64,
    pub scenario: String,
    pub start_utc: String,
    /// False when the file was left unfinished (no summary section): a crash, or still being
    /// written.
    pub complete: bool,
}

/// Sums the planar distance travelled along the odometry topic.
#[derive(Debug, Default, Clone)]
pub struct Odometer {
    last_xy: Option<(f64, f64)>,
    distance_m: f64,
}

impl Odometer {
    /// Feeds one message; messages of other topics are ignored.
    pub fn observe(&mut self, topic: &str, data: &[u8]) {
        if topic != ODOMETRY_TOPIC {
            return;
        }
        let Ok(v) = serde_json::from_slice::<serde_json::Value>(data) else {
            return;
        };
        let pose = &v["pose"];
        let (Some(x), Some(y)) = (pose["x_m"].as_f64(), pose["y_m"].as_f64()) else {
            return;
        };
        if !(x.is_finite() && y.is_finite()) {
            return;
        }
        if let Some((x0, y0)) = self.last_xy {
            self.distance_m += (x - x0).hypot(y - y0);
        }
        self.last_xy = Some((x, y));
    }

    pub fn distance_m(&self) -> f64 {
        self.distance_m
    }
}

/// A recording read into memory.
#[derive(Debug)]
pub struct Recording {
    path: PathBuf,
    bytes: Vec<u8>,
}

impl Recording {
    pub fn open(path: &Path) -> Result<Self, RecordingError> {
        let bytes = std::fs::read(path).map_err(|e| RecordingError::io(path, e))?;
        if !bytes.starts_with(mcap::MAGIC) {
            return Err(RecordingError::NotMcap {
                path: path.to_path_buf(),
                len: bytes.len(),
            });
        }
        Ok(Self {
            path: path.to_path_buf(),
            bytes,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn bytes(&self) -> &[u8] {
        &self.bytes
    }

    /// Whether the file has a valid footer and summary (a clean finish).
    pub fn is_complete(&self) -> bool {
        self.bytes.ends_with(mcap::MAGIC) && matches!(mcap::Summary::read(&self.bytes), Ok(Some(_)))
    }

    /// Every message in file order, stopping quietly at the first damaged record.
    pub fn messages(&self) -> impl Iterator<Item = mcap::Message<'static>> + '_ {
        let stream =
            mcap::MessageStream::new_with_options(&self.bytes, Options::IgnoreEndMagic.into());
        stream.into_iter().flatten().map_while(Result::ok)
    }

    /// The messages of the given topics (all topics when empty), sorted by log time (stable, so
    /// equal times keep file order). This is what the labeller iterates.
    pub fn messages_in_time_order(&self, topics: &[&str]) -> Vec<mcap::Message<'static>> {
        let mut out: Vec<_> = self
            .messages()
            .filter(|m| topics.is_empty() || topics.contains(&m.channel.topic.as_str()))
            .collect();
        out.sort_by_key(|m| m.log_time);
        out
    }

    /// The channels that have at least one readable message, as specs (topic → spec).
    pub fn channels(&self) -> BTreeMap<String, ChannelSpec> {
        let mut out = BTreeMap::new();
        for m in self.messages() {
            if out.contains_key(&m.channel.topic) {
                continue;
            }
            let (schema_name, schema_encoding, schema) = match &m.channel.schema {
                Some(s) => (s.name.clone(), s.encoding.clone(), s.data.to_vec()),
                None => (String::new(), String::new(), Vec::new()),
            };
            out.insert(
                m.channel.topic.clone(),
                ChannelSpec {
                    topic: m.channel.topic.clone(),
                    message_encoding: m.channel.message_encoding.clone(),
                    schema_name,
                    schema_encoding,
                    schema,
                },
            );
        }
        out
    }

    /// Every metadata record of the data section, in file order (name, map).
    pub fn metadata(&self) -> Vec<(String, BTreeMap<String, String>)> {
        self.records()
            .filter_map(|r| match r {
                mcap::records::Record::Metadata(m) => Some((m.name, m.metadata)),
                _ => None,
            })
            .collect()
    }

    /// Every attachment of the data section, in file order.
    pub fn attachments(&self) -> Vec<mcap::Attachment<'static>> {
        self.records()
            .filter_map(|r| match r {
                mcap::records::Record::Attachment { header, data, .. } => Some(mcap::Attachment {
                    log_time: header.log_time,
                    create_time: header.create_time,
                    name: header.name,
                    media_type: header.media_type,
                    data: std::borrow::Cow::Owned(data.into_owned()),
                }),
                _ => None,
            })
            .collect()
    }

    /// The records of the data section with chunks opened, up to the data end or the first
    /// damaged record.
    pub(crate) fn records(&self) -> impl Iterator<Item = mcap::records::Record<'_>> + '_ {
        mcap::read::ChunkFlattener::new_with_options(&self.bytes, Options::IgnoreEndMagic.into())
            .into_iter()
            .flatten()
            .map_while(Result::ok)
            .take_while(|r| !matches!(r, mcap::records::Record::DataEnd(_)))
    }

    /// The listing line of this recording. Uses the summary metadata when the file has it and
    /// reads every message otherwise.
    pub fn info(&self) -> RecordingInfo {
        let complete = self.is_complete();
        let name = self
            .path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let mut info = RecordingInfo {
            name,
            size_bytes: self.bytes.len() as u64,
            duration_s: 0.0,
            distance_m: 0.0,
            scenario: String::new(),
            start_utc: String::new(),
            complete,
        };
        let have_summary = apply_metadata(&mut info, self.metadata());
        if !have_summary {
            let (stats, distance_m) = self.scan();
            info.duration_s = stats.duration_s();
            info.distance_m = distance_m;
        }
        info
    }

    /// Message count, time bounds and distance from reading every message.
    pub(crate) fn scan(&self) -> (RecorderStats, f64) {
        let mut stats = RecorderStats::default();
        let mut odo = Odometer::default();
        for m in self.messages() {
            stats.messages += 1;
            let t = m.log_time;
            stats.first_log_ns = Some(stats.first_log_ns.map_or(t, |a| a.min(t)));
            stats.last_log_ns = Some(stats.last_log_ns.map_or(t, |a| a.max(t)));
            odo.observe(&m.channel.topic, &m.data);
        }
        (stats, odo.distance_m())
    }
}

/// The listing line of the file at `path`, reading only its summary section when it has one
/// (so listing large recordings is cheap) and the whole file otherwise.
pub fn read_info(path: &Path) -> Result<RecordingInfo, RecordingError> {
    if let Some(info) = info_from_summary(path).map_err(|e| RecordingError::io(path, e))? {
        return Ok(info);
    }
    Ok(Recording::open(path)?.info())
}

/// The listing line from the footer and the indexed metadata, or `None` when the file has no
/// usable summary (unfinished, or written without one).
fn info_from_summary(path: &Path) -> std::io::Result<Option<RecordingInfo>> {
    use std::io::{Read, Seek, SeekFrom};
    const TAIL: u64 = 1 + 8 + 8 + 8 + 4 + 8; // footer record and the closing magic
    let mut f = File::open(path)?;
    let len = f.metadata()?.len();
    if len < mcap::MAGIC.len() as u64 + TAIL {
        return Ok(None);
    }
    let mut read_at = |offset: u64, n: u64| -> std::io::Result<Vec<u8>> {
        let mut buf = vec![0; usize::try_from(n).map_err(std::io::Error::other)?];
        f.seek(SeekFrom::Start(offset))?;
        f.read_exact(&mut buf)?;
        Ok(buf)
    };
    let mut framed = read_at(0, mcap::MAGIC.len() as u64)?;
    framed.extend(read_at(len - TAIL, TAIL)?);
    let Ok(footer) = mcap::read::footer(&framed) else {
        return Ok(None);
    };
    if footer.summary_start == 0 || footer.summary_start > len - TAIL {
        return Ok(None);
    }
    let summary = read_at(footer.summary_start, len - TAIL - footer.summary_start)?;
    let mut metadata = Vec::new();
    for r in mcap::read::LinearReader::sans_magic(&summary) {
        let Ok(r) = r else { return Ok(None) };
        if let mcap::records::Record::MetadataIndex(idx) = r {
            if idx
                .offset
                .checked_add(idx.length)
                .is_none_or(|end| end > len)
            {
                return Ok(None);
            }
            let body = read_at(idx.offset, idx.length)?;
            match mcap::read::LinearReader::sans_magic(&body).next() {
                Some(Ok(mcap::records::Record::Metadata(m))) => metadata.push((m.name, m.metadata)),
                _ => return Ok(None),
            }
        }
    }
    let mut info = RecordingInfo {
        name: path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
        size_bytes: len,
        duration_s: 0.0,
        distance_m: 0.0,
        scenario: String::new(),
        start_utc: String::new(),
        complete: true,
    };
    Ok(apply_metadata(&mut info, metadata).then_some(info))
}

/// Fills the listing fields from the session and summary records; true when a summary was
/// among them.
fn apply_metadata(
    info: &mut RecordingInfo,
    metadata: Vec<(String, BTreeMap<String, String>)>,
) -> bool {
    let mut have_summary = false;
    for (name, m) in metadata {
        if name == META_SESSION {
            // A later session record (the pipeline's) completes the recorder's first one.
            let field = |k: &str| m.get(k).filter(|v| !v.is_empty()).cloned();
            if let Some(v) = field("scenario") {
                info.scenario = v;
            }
            if info.start_utc.is_empty() {
                info.start_utc = field("start_utc").unwrap_or_default();
            }
        } else if name == META_SUMMARY {
            let num = |k: &str| m.get(k).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
            info.duration_s = num("duration_s");
            info.distance_m = num("distance_m");
            have_summary = true;
        }
    }
    have_summary
}

/// Lists the recordings of `dir` (valid names only), newest name first. Unreadable files are
/// listed with what is known (name and size).
pub fn list_recordings(dir: &Path) -> Result<Vec<RecordingInfo>, RecordingError> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(RecordingError::io(dir, e)),
    };
    let mut out = Vec::new();
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if !is_valid_name(&name) || !entry.file_type().is_ok_and(|t| t.is_file()) {
            continue;
        }
        let path = entry.path();
        match read_info(&path) {
            Ok(info) => out.push(info),
            Err(_) => out.push(RecordingInfo {
                name,
                size_bytes: entry.metadata().map(|m| m.len()).unwrap_or(0),
                duration_s: 0.0,
                distance_m: 0.0,
                scenario: String::new(),
                start_utc: String::new(),
                complete: false,
            }),
        }
    }
    out.sort_by(|a, b| b.name.cmp(&a.name));
    Ok(out)
}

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
        let file = File::create(path).map_err(|e| RecordingError::io(path, e))?;
        let writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_threads(0)
            .chunk_size(Some(768 * 1024))
            .profile("")
            .library(concat!("wayfaster ", env!("CARGO_PKG_VERSION")))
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
                    let inner = match mcap::read::ChunkReader::new(header, &data)
                        .and_then(|r| r.collect::<Result<Vec<_>, _>>())
                    {
                        Ok(v) => v,
                        Err(e) => {
                            outcome.stopped_by = Some(e.to_string());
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
            std::fs::rename(&tmp, output).map_err(|e| RecordingError::io(output, e))?;
            Ok(stats)
        }
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            Err(e)
        }
    }
}

/// The temporary file a copy or repair is written to before it is renamed into place.
pub(crate) fn temp_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".tmp");
    path.with_file_name(name)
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
