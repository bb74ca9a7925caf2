//! Reading recordings: the listing (name, duration, distance, scenario) and message iteration
//! in time order for the labeller and replay.
//!
//! Every reader here is lenient: a file cut short by a crash yields the messages of its complete
//! chunks and stops, it never panics.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use mcap::read::Options;

use super::stats::{Odometer, RecorderStats};
use super::{ChannelSpec, META_SESSION, META_SUMMARY, RecordingError, is_valid_name};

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

    /// Every message in file order, stopping quietly at the first damaged record. The records
    /// come from [`Recording::records`], whose chunks are opened with bounded sizes, so a file
    /// that was never repaired cannot make the reader ask for terabytes.
    pub fn messages(&self) -> impl Iterator<Item = mcap::Message<'static>> + '_ {
        use mcap::records::Record;
        use std::collections::HashMap;
        use std::sync::Arc;
        let mut schemas: HashMap<u16, Arc<mcap::Schema<'static>>> = HashMap::new();
        let mut channels: HashMap<u16, Arc<mcap::Channel<'static>>> = HashMap::new();
        self.records().filter_map(move |r| match r.into_owned() {
            Record::Schema { header, data } => {
                let schema = mcap::Schema {
                    id: header.id,
                    name: header.name,
                    encoding: header.encoding,
                    data,
                };
                schemas.insert(header.id, Arc::new(schema));
                None
            }
            Record::Channel(c) => {
                let channel = mcap::Channel {
                    id: c.id,
                    topic: c.topic,
                    schema: schemas.get(&c.schema_id).cloned(),
                    message_encoding: c.message_encoding,
                    metadata: c.metadata,
                };
                channels.insert(c.id, Arc::new(channel));
                None
            }
            Record::Message { header, data } => Some(mcap::Message {
                channel: channels.get(&header.channel_id)?.clone(),
                sequence: header.sequence,
                log_time: header.log_time,
                publish_time: header.publish_time,
                data,
            }),
            _ => None,
        })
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

    /// The records of the data section with chunks opened (each by [`chunk_records`], bounded
    /// by [`MAX_CHUNK_BYTES`]), up to the data end or the first damaged record.
    pub(crate) fn records(&self) -> impl Iterator<Item = mcap::records::Record<'_>> + '_ {
        use mcap::records::Record;
        let top =
            mcap::read::LinearReader::new_with_options(&self.bytes, Options::IgnoreEndMagic.into());
        let mut top = top.ok();
        let mut pending = std::collections::VecDeque::new();
        let mut done = false;
        std::iter::from_fn(move || {
            loop {
                if let Some(r) = pending.pop_front() {
                    return Some(r);
                }
                if done {
                    return None;
                }
                match top.as_mut().and_then(Iterator::next) {
                    Some(Ok(Record::Chunk { header, data })) => {
                        match chunk_records(&header, &data) {
                            Ok(inner) => pending.extend(inner),
                            Err(_) => done = true,
                        }
                    }
                    Some(Ok(Record::DataEnd(_) | Record::Footer(_))) | Some(Err(_)) | None => {
                        done = true;
                    }
                    Some(Ok(other)) => return Some(other),
                }
            }
        })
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

/// The largest uncompressed chunk a reader of a possibly damaged file opens.
pub const MAX_CHUNK_BYTES: u64 = 256 * 1024 * 1024;

/// The records of one chunk of a possibly damaged file. The mcap crate's chunk reader trusts
/// the record lengths it finds inside a chunk, so a damaged chunk could make it ask for
/// terabytes (an abort, not an error); here the chunk's declared size is bounded, it is
/// decompressed whole and checked against its CRC, and only then are its records parsed, each
/// bounded by the chunk.
pub(crate) fn chunk_records(
    header: &mcap::records::ChunkHeader,
    data: &[u8],
) -> Result<Vec<mcap::records::Record<'static>>, String> {
    let raw = open_chunk(header, data)?;
    Ok(parse_chunk(&raw)?
        .into_iter()
        .map(mcap::records::Record::into_owned)
        .collect())
}

/// The records of an opened chunk ([`open_chunk`]), borrowed from it. All of them are parsed
/// before any is returned, so a damaged chunk yields nothing. The framing is the MCAP
/// specification's (an opcode byte, a little-endian `u64` length, the body) and the bodies are
/// parsed by `mcap::parse_record`; the mcap crate's own chunk iterator copies the chunk once
/// into its buffer and each record once more, which was 5 % of an import.
pub(crate) fn parse_chunk(raw: &[u8]) -> Result<Vec<mcap::records::Record<'_>>, String> {
    let mut records = Vec::new();
    let mut rest = raw;
    while !rest.is_empty() {
        let (Some(&opcode), Some(len)) = (rest.first(), rest.get(1..9)) else {
            return Err(format!(
                "a chunk ends inside a record header ({} bytes left)",
                rest.len()
            ));
        };
        let len = u64::from_le_bytes(len.try_into().map_err(|_| "a short length")?);
        let body = usize::try_from(len)
            .ok()
            .and_then(|len| rest.get(9..9usize.checked_add(len)?))
            .ok_or_else(|| {
                format!(
                    "a record declares {len} bytes, more than the {} left in its chunk",
                    rest.len() - 9
                )
            })?;
        records.push(mcap::parse_record(opcode, body).map_err(|e| e.to_string())?);
        rest = &rest[9 + body.len()..];
    }
    Ok(records)
}

/// The records of one chunk, bounded and checked as [`chunk_records`] does, but decompressed
/// into bytes the caller parses ([`parse_chunk`]), so that messages can be read without a copy
/// each: the importer reads bags this way.
pub(crate) fn open_chunk<'a>(
    header: &mcap::records::ChunkHeader,
    data: &'a [u8],
) -> Result<std::borrow::Cow<'a, [u8]>, String> {
    if header.uncompressed_size > MAX_CHUNK_BYTES {
        return Err(format!(
            "a chunk declares {} bytes, more than the {MAX_CHUNK_BYTES} a chunk may hold",
            header.uncompressed_size
        ));
    }
    let size = usize::try_from(header.uncompressed_size).map_err(|e| e.to_string())?;
    let raw: std::borrow::Cow<'_, [u8]> = match header.compression.as_str() {
        "" => data.into(),
        "zstd" => zstd::bulk::decompress(data, size)
            .map_err(|e| format!("a chunk does not decompress: {e}"))?
            .into(),
        "lz4" => {
            // One byte past the declared size is read, so that a chunk that holds more than its
            // header says is refused below rather than cut to fit.
            use std::io::Read as _;
            let mut out = Vec::with_capacity(size);
            lz4::Decoder::new(data)
                .map_err(|e| format!("a chunk does not decompress: {e}"))?
                .take(size as u64 + 1)
                .read_to_end(&mut out)
                .map_err(|e| format!("a chunk does not decompress: {e}"))?;
            out.into()
        }
        other => return Err(format!("unsupported chunk compression {other:?}")),
    };
    if raw.len() != size {
        return Err(format!(
            "a chunk holds {} bytes, its header says {size}",
            raw.len()
        ));
    }
    if header.uncompressed_crc != 0 && crc32fast::hash(&raw) != header.uncompressed_crc {
        return Err("a chunk fails its CRC".into());
    }
    Ok(raw)
}

/// What [`stream_records`] met.
#[derive(Debug, Clone, Default)]
pub struct Pass {
    /// Whether the file ended with its footer.
    pub complete: bool,
    /// Where and why reading stopped early, if it did.
    pub cut: Option<String>,
    pub messages: u64,
    pub bytes: u64,
}

/// Streams the records of the MCAP file at `path` (chunks opened) to `on_record`, in file
/// order, with the `mcap` crate's sans-I/O reader: memory holds one chunk, whatever the file's
/// length. Chunks are bounded by [`MAX_CHUNK_BYTES`] and checked against their CRC before any
/// of their records is passed on, so a damaged file stops the pass (said in [`Pass::cut`])
/// instead of allocating what it claims; `progress` is told the bytes read so far.
pub fn stream_records(
    path: &Path,
    progress: &mut dyn FnMut(u64),
    on_record: &mut dyn FnMut(mcap::records::Record<'_>),
) -> std::io::Result<Pass> {
    use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
    use std::io::Read as _;
    let mut file = File::open(path)?;
    let limit = usize::try_from(MAX_CHUNK_BYTES).unwrap_or(usize::MAX);
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_end_magic(false)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(limit),
    );
    let mut out = Pass::default();
    let mut last_progress = 0;
    while let Some(event) = reader.next_event() {
        let event = match event {
            Ok(e) => e,
            Err(e) => {
                out.cut = Some(format!(
                    "reading stopped after {} messages ({} bytes): {e}",
                    out.messages, out.bytes
                ));
                break;
            }
        };
        match event {
            LinearReadEvent::ReadRequest(need) => {
                let n = file.read(reader.insert(need))?;
                reader.notify_read(n);
                out.bytes += n as u64;
                if out.bytes - last_progress > 16 << 20 {
                    last_progress = out.bytes;
                    progress(out.bytes);
                }
            }
            LinearReadEvent::Record { opcode, data } => {
                let Ok(record) = mcap::parse_record(opcode, data) else {
                    continue;
                };
                match &record {
                    mcap::records::Record::Message { .. } => out.messages += 1,
                    mcap::records::Record::Footer(_) => out.complete = true,
                    _ => {}
                }
                on_record(record);
            }
        }
    }
    progress(out.bytes);
    Ok(out)
}

/// The listing line of `path` at a bounded cost per call: the summary when the file has one;
/// for a file a running recorder holds, only its name and size (it is growing, reading it would
/// cost its whole length on every call); for any other unfinished file, one full read, whose
/// result is kept while the file's size and modification time stay the same.
pub fn read_info_bounded(path: &Path) -> Result<RecordingInfo, RecordingError> {
    use std::collections::HashMap;
    use std::sync::Mutex;
    type Key = (u64, Option<std::time::SystemTime>);
    static CACHE: Mutex<Option<HashMap<PathBuf, (Key, RecordingInfo)>>> = Mutex::new(None);
    if let Some(info) = info_from_summary(path).map_err(|e| RecordingError::io(path, e))? {
        return Ok(info);
    }
    let file = File::open(path).map_err(|e| RecordingError::io(path, e))?;
    let meta = file.metadata().map_err(|e| RecordingError::io(path, e))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    if file.try_lock_shared().is_err() {
        // Being written: by this process, whose recorder posts its figures so far, or by
        // another, which the listing does not wait for.
        if let Some(info) = super::sink::in_progress(path) {
            return Ok(RecordingInfo {
                size_bytes: meta.len(),
                ..info
            });
        }
        return Ok(RecordingInfo {
            name,
            size_bytes: meta.len(),
            duration_s: 0.0,
            distance_m: 0.0,
            scenario: String::new(),
            start_utc: String::new(),
            complete: false,
        });
    }
    let key: Key = (meta.len(), meta.modified().ok());
    if let Ok(cache) = CACHE.lock()
        && let Some((k, info)) = cache.as_ref().and_then(|c| c.get(path))
        && *k == key
    {
        return Ok(info.clone());
    }
    let info = Recording::open(path)?.info();
    if let Ok(mut cache) = CACHE.lock() {
        cache
            .get_or_insert_with(HashMap::new)
            .insert(path.to_path_buf(), (key, info.clone()));
    }
    Ok(info)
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
        match read_info_bounded(&path) {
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

#[cfg(test)]
mod chunk_tests {
    use super::*;

    /// An MCAP record: opcode, length, body.
    fn record(op: u8, body: &[u8]) -> Vec<u8> {
        let mut r = vec![op];
        r.extend((body.len() as u64).to_le_bytes());
        r.extend_from_slice(body);
        r
    }

    fn string(s: &str) -> Vec<u8> {
        let mut b = (s.len() as u32).to_le_bytes().to_vec();
        b.extend(s.as_bytes());
        b
    }

    /// A chunk record: times, sizes, CRC 0 (unchecked), compression and the records.
    fn chunk(uncompressed_size: u64, compression: &str, records: &[u8]) -> Vec<u8> {
        let mut b = Vec::new();
        b.extend(0_u64.to_le_bytes());
        b.extend(0_u64.to_le_bytes());
        b.extend(uncompressed_size.to_le_bytes());
        b.extend(0_u32.to_le_bytes());
        b.extend(string(compression));
        b.extend((records.len() as u64).to_le_bytes());
        b.extend_from_slice(records);
        record(0x06, &b)
    }

    /// An unfinished file (no footer): one good chunk with a channel and a message, then the
    /// chunk the recovery property found (870 GB declared, four bytes of zstd junk).
    fn unrepaired_file_with_the_terabyte_chunk() -> Vec<u8> {
        let mut channel = Vec::new();
        channel.extend(1_u16.to_le_bytes());
        channel.extend(0_u16.to_le_bytes());
        channel.extend(string("/raw/gnss"));
        channel.extend(string("json"));
        channel.extend(0_u32.to_le_bytes());
        let mut message = Vec::new();
        message.extend(1_u16.to_le_bytes());
        message.extend(0_u32.to_le_bytes());
        message.extend(5_u64.to_le_bytes());
        message.extend(5_u64.to_le_bytes());
        message.extend(b"{}");
        let mut inner = record(0x04, &channel);
        inner.extend(record(0x05, &message));
        let mut f = mcap::MAGIC.to_vec();
        let mut header = string("");
        header.extend(string("test"));
        f.extend(record(0x01, &header));
        f.extend(chunk(inner.len() as u64, "", &inner));
        f.extend(chunk(870_400_000_267, "zstd", b"junk"));
        f
    }

    /// The listing's scan of a leftover unfinished file and the labeller read unrepaired files
    /// through `messages`: the terabyte chunk ends the reading, it does not abort the process.
    #[test]
    fn an_unrepaired_file_with_the_terabyte_chunk_is_read_up_to_it() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("left-over.mcap");
        std::fs::write(&path, unrepaired_file_with_the_terabyte_chunk()).expect("write");
        let rec = Recording::open(&path).expect("open");
        let got: Vec<_> = rec
            .messages()
            .map(|m| (m.channel.topic.clone(), m.log_time))
            .collect();
        assert_eq!(got, vec![("/raw/gnss".to_owned(), 5)]);
        // The labeller's read.
        assert_eq!(rec.messages_in_time_order(&["/raw/gnss"]).len(), 1);
        // The listing's scan.
        let info = rec.info();
        assert!(!info.complete);
        assert_eq!(rec.scan().0.messages, 1);
        assert!(read_info(&path).is_ok_and(|i| !i.complete));
    }

    /// The case the recovery property found: a damaged chunk whose records claimed 870 GB made
    /// the mcap crate's chunk reader abort the process on allocation.
    #[test]
    fn a_chunk_that_claims_terabytes_is_refused_not_allocated() {
        let header = mcap::records::ChunkHeader {
            message_start_time: 0,
            message_end_time: 0,
            uncompressed_size: 870_400_000_267,
            uncompressed_crc: 0,
            compression: "zstd".into(),
            compressed_size: 4,
        };
        let e = chunk_records(&header, b"junk").expect_err("refused");
        assert!(e.contains("more than"), "{e}");
        // A record inside an uncompressed chunk that claims more than the chunk holds.
        let mut body = vec![0x05_u8];
        body.extend_from_slice(&u64::MAX.to_le_bytes());
        let header = mcap::records::ChunkHeader {
            uncompressed_size: body.len() as u64,
            compression: String::new(),
            compressed_size: body.len() as u64,
            ..header
        };
        assert!(chunk_records(&header, &body).is_err());
        // A chunk that ends inside a record's header.
        assert!(parse_chunk(&[0x05, 1, 0]).is_err_and(|e| e.contains("record header")));
    }

    /// An LZ4-compressed chunk (the other compression the MCAP specification names) opens,
    /// and one that says it holds more than it does is refused.
    #[test]
    fn an_lz4_chunk_opens() {
        let mut file = std::io::Cursor::new(Vec::new());
        {
            let mut w = mcap::WriteOptions::new()
                .compression(Some(mcap::Compression::Lz4))
                .create(&mut file)
                .expect("writer");
            let ch = w
                .add_channel(0, "/raw/gnss", "json", &BTreeMap::new())
                .expect("channel");
            for t in 1..=3_u64 {
                let header = mcap::records::MessageHeader {
                    channel_id: ch,
                    sequence: t as u32,
                    log_time: t,
                    publish_time: t,
                };
                w.write_to_known_channel(&header, b"{}").expect("message");
            }
            w.finish().expect("finish");
        }
        let bytes = file.into_inner();
        let mut found = 0;
        for r in mcap::read::LinearReader::new(&bytes).expect("reads") {
            if let Ok(mcap::records::Record::Chunk { header, data }) = r {
                assert_eq!(header.compression, "lz4");
                let records = chunk_records(&header, &data).expect("opens");
                found += records
                    .iter()
                    .filter(|r| matches!(r, mcap::records::Record::Message { .. }))
                    .count();
                let lying = mcap::records::ChunkHeader {
                    uncompressed_size: header.uncompressed_size - 1,
                    ..header
                };
                assert!(chunk_records(&lying, &data).is_err());
            }
        }
        assert_eq!(found, 3);
    }

    /// The importer's borrowed parse gives the records the mcap crate's own iterator gives.
    #[test]
    fn a_chunk_parses_as_the_mcap_crate_reads_it() {
        let mut inner = record(0x05, &[0; 22]);
        inner.extend(record(0x05, &[1; 30]));
        let ours: Vec<_> = parse_chunk(&inner)
            .expect("parses")
            .into_iter()
            .map(mcap::records::Record::into_owned)
            .collect();
        let theirs: Vec<_> = mcap::read::LinearReader::sans_magic(&inner)
            .collect::<Result<_, _>>()
            .expect("mcap reads it");
        assert_eq!(ours.len(), 2);
        assert_eq!(format!("{ours:?}"), format!("{theirs:?}"));
    }
}
