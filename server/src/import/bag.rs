//! Reading ROS 2 bags message by message, never whole: the MCAP storage (through the `mcap`
//! crate's streaming reader) and the older SQLite `.db3` storage (through `rusqlite`), with the
//! `metadata.yaml` of a bag folder checked against what the files hold.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};

use anyhow::{Context, anyhow, bail};
use serde::Deserialize;

use crate::recording::reader::{MAX_CHUNK_BYTES, open_chunk, parse_chunk};

/// One message of a bag: its topic, its ROS type (`sensor_msgs/msg/NavSatFix`), its
/// serialisation (`cdr`), the time the recorder received it and its bytes.
#[derive(Debug, Clone, Copy)]
pub struct BagMessage<'a> {
    pub topic: &'a str,
    pub type_name: &'a str,
    pub encoding: &'a str,
    pub log_time_ns: u64,
    pub data: &'a [u8],
}

/// The storage of one bag file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Storage {
    Mcap,
    Sqlite3,
}

impl Storage {
    pub fn name(self) -> &'static str {
        match self {
            Self::Mcap => "mcap",
            Self::Sqlite3 => "sqlite3",
        }
    }
}

const SQLITE_MAGIC: &[u8] = b"SQLite format 3\0";

/// The storage of a file by its first bytes, or why it is none we read.
pub fn sniff(path: &Path) -> anyhow::Result<Storage> {
    let mut head = [0u8; 16];
    let mut f = File::open(path).with_context(|| format!("{}: cannot open", path.display()))?;
    let n = read_up_to(&mut f, &mut head).with_context(|| format!("{}", path.display()))?;
    let head = &head[..n];
    if head.starts_with(mcap::MAGIC) {
        Ok(Storage::Mcap)
    } else if head.starts_with(SQLITE_MAGIC) {
        Ok(Storage::Sqlite3)
    } else {
        bail!(
            "{}: unknown storage format (neither MCAP nor SQLite 3: the file starts with {:02x?}); \
             a ROS 2 bag is a folder with metadata.yaml and .mcap or .db3 files",
            path.display(),
            head
        )
    }
}

fn read_up_to(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

/// `metadata.yaml` of a rosbag2 folder (the fields the importer checks).
#[derive(Debug, Clone, Deserialize)]
pub struct BagMetadata {
    pub rosbag2_bagfile_information: BagInfo,
}

#[derive(Debug, Clone, Deserialize)]
pub struct BagInfo {
    #[serde(default)]
    pub version: u32,
    pub storage_identifier: String,
    #[serde(default)]
    pub relative_file_paths: Vec<String>,
    #[serde(default)]
    pub message_count: u64,
    #[serde(default)]
    pub topics_with_message_count: Vec<TopicCount>,
    #[serde(default)]
    pub compression_format: String,
    #[serde(default)]
    pub compression_mode: String,
}

#[derive(Debug, Clone, Deserialize)]
pub struct TopicCount {
    pub topic_metadata: TopicMetadata,
    pub message_count: u64,
}

#[derive(Debug, Clone, Deserialize)]
pub struct TopicMetadata {
    pub name: String,
    #[serde(rename = "type")]
    pub type_name: String,
    #[serde(default)]
    pub serialization_format: String,
}

/// A bag: its files in order and what its metadata says (none for a lone file).
#[derive(Debug, Clone)]
pub struct Bag {
    pub files: Vec<(PathBuf, Storage)>,
    pub metadata: Option<(PathBuf, BagInfo)>,
}

impl Bag {
    /// A rosbag2 folder (with `metadata.yaml`) or a lone `.mcap` / `.db3` file.
    pub fn open(src: &Path) -> anyhow::Result<Self> {
        if src.is_file() {
            let storage = sniff(src)?;
            return Ok(Self {
                files: vec![(src.to_path_buf(), storage)],
                metadata: None,
            });
        }
        let meta_path = src.join("metadata.yaml");
        let text = std::fs::read_to_string(&meta_path)
            .with_context(|| format!("{}: cannot read", meta_path.display()))?;
        let meta: BagMetadata = serde_yaml_ng::from_str(&text)
            .map_err(|e| anyhow!("{}: not a rosbag2 metadata file: {e}", meta_path.display()))?;
        let info = meta.rosbag2_bagfile_information;
        let declared = match info.storage_identifier.as_str() {
            "mcap" => Storage::Mcap,
            "sqlite3" => Storage::Sqlite3,
            other => bail!(
                "{}: unknown storage format `{other}` (mcap and sqlite3 are read)",
                meta_path.display()
            ),
        };
        if !info.compression_mode.is_empty() && info.compression_mode.to_lowercase() != "none" {
            bail!(
                "{}: the bag is compressed ({} {}); decompress it with `ros2 bag convert` first",
                meta_path.display(),
                info.compression_mode,
                info.compression_format
            );
        }
        if info.relative_file_paths.is_empty() {
            bail!("{}: lists no bag files", meta_path.display());
        }
        let mut files = Vec::new();
        for rel in &info.relative_file_paths {
            let p = src.join(rel);
            if !p.is_file() {
                bail!(
                    "{}: lists {rel}, which is not in {} (the metadata does not match the folder)",
                    meta_path.display(),
                    src.display()
                );
            }
            let found = sniff(&p)?;
            if found != declared {
                bail!(
                    "{}: says the storage is {}, but {rel} is {}",
                    meta_path.display(),
                    declared.name(),
                    found.name()
                );
            }
            files.push((p, found));
        }
        Ok(Self {
            files,
            metadata: Some((meta_path, info)),
        })
    }

    /// Total bytes of the bag's files (for progress and throughput).
    pub fn bytes(&self) -> u64 {
        self.files
            .iter()
            .filter_map(|(p, _)| std::fs::metadata(p).ok())
            .map(|m| m.len())
            .sum()
    }

    /// The storage of the first file.
    pub fn storage(&self) -> Storage {
        self.files.first().map_or(Storage::Mcap, |f| f.1)
    }

    /// Calls `f` for each message of every file in order. `progress` gets the bytes read so far.
    /// A file cut short is read up to its last complete chunk; the result says which files were
    /// (and then the metadata's counts are not held against the files).
    pub fn for_each(
        &self,
        mut f: impl FnMut(&BagMessage<'_>) -> anyhow::Result<()>,
        mut progress: impl FnMut(u64),
    ) -> anyhow::Result<ReadOutcome> {
        let mut out = ReadOutcome::default();
        let mut done = 0u64;
        for (path, storage) in &self.files {
            let counts = &mut out.counts;
            let mut each = |m: &BagMessage<'_>| {
                let e = counts
                    .entry(m.topic.to_owned())
                    .or_insert_with(|| (m.type_name.to_owned(), 0));
                e.1 += 1;
                f(m)
            };
            let read = match storage {
                Storage::Mcap => read_mcap(path, &mut each, &mut |n| progress(done + n)),
                Storage::Sqlite3 => read_db3(path, &mut each, &mut |n| progress(done + n)),
            };
            if let Some(cut) = read? {
                out.cut.push(cut);
            }
            done += std::fs::metadata(path).map_or(0, |m| m.len());
        }
        if let Some((meta_path, info)) = &self.metadata
            && out.cut.is_empty()
        {
            check_counts(meta_path, info, &out.counts)?;
        }
        Ok(out)
    }
}

/// What reading a bag found.
#[derive(Debug, Clone, Default)]
pub struct ReadOutcome {
    /// Topic → (type, messages read).
    pub counts: BTreeMap<String, (String, u64)>,
    /// For each file cut short: where it was cut and what was kept.
    pub cut: Vec<String>,
}

/// The per-topic counts and types in `metadata.yaml` against those read.
fn check_counts(
    meta_path: &Path,
    info: &BagInfo,
    read: &BTreeMap<String, (String, u64)>,
) -> anyhow::Result<()> {
    for t in &info.topics_with_message_count {
        let name = &t.topic_metadata.name;
        let (found_type, found) = read.get(name).map_or(("", 0), |(ty, n)| (ty.as_str(), *n));
        if found != t.message_count {
            bail!(
                "{}: says {name} has {} messages, the bag files hold {found} (the metadata lies \
                 or a file is missing or cut short)",
                meta_path.display(),
                t.message_count
            );
        }
        if found > 0 && found_type != t.topic_metadata.type_name {
            bail!(
                "{}: says {name} is {}, the bag files say {found_type}",
                meta_path.display(),
                t.topic_metadata.type_name
            );
        }
    }
    let total: u64 = read.values().map(|(_, n)| n).sum();
    if info.message_count != 0 && info.message_count != total {
        bail!(
            "{}: says the bag has {} messages, its files hold {total}",
            meta_path.display(),
            info.message_count
        );
    }
    Ok(())
}

type Each<'f> = dyn FnMut(&BagMessage<'_>) -> anyhow::Result<()> + 'f;

/// The largest record outside a chunk the MCAP reader buffers (a chunk is bounded by
/// `recording::reader::MAX_CHUNK_BYTES`, as recovery bounds it).
const MAX_RECORD_BYTES: usize = 64 << 20;

/// The schemas and channels of an MCAP file seen so far.
#[derive(Default)]
struct McapIndex {
    /// Schema id → type name.
    schemas: BTreeMap<u16, String>,
    /// Channel id → (topic, message encoding, schema id).
    channels: BTreeMap<u16, (String, String, u16)>,
}

impl McapIndex {
    /// Takes one record (from the file or from a chunk); a message goes to `f`.
    fn take(
        &mut self,
        record: mcap::records::Record<'_>,
        f: &mut Each<'_>,
        n: &mut u64,
    ) -> anyhow::Result<()> {
        use mcap::records::Record;
        match record {
            Record::Schema { header, .. } => {
                self.schemas.insert(header.id, header.name);
            }
            Record::Channel(c) => {
                self.channels
                    .insert(c.id, (c.topic, c.message_encoding, c.schema_id));
            }
            Record::Message { header, data } => {
                let Some((topic, encoding, schema)) = self.channels.get(&header.channel_id) else {
                    bail!(
                        "message {n} is on channel {}, which no channel record declares",
                        header.channel_id
                    );
                };
                let type_name = self.schemas.get(schema).map_or("", String::as_str);
                f(&BagMessage {
                    topic,
                    type_name,
                    encoding,
                    log_time_ns: header.log_time,
                    data: &data,
                })?;
                *n += 1;
            }
            _ => {}
        }
        Ok(())
    }
}

/// Streams an MCAP bag file: memory holds one chunk at a time. The file's records are read with
/// the `mcap` crate's sans-I/O reader, and each chunk is opened with recovery's bounded chunk
/// reader (`recording::reader::open_chunk`: size bounded, decompressed whole, CRC checked)
/// before its records are parsed, so a damaged chunk is an error, never a huge allocation. A
/// file cut short is read up to its last complete chunk; the reason reading stopped is
/// returned.
fn read_mcap(
    path: &Path,
    f: &mut Each<'_>,
    progress: &mut dyn FnMut(u64),
) -> anyhow::Result<Option<String>> {
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let mut file = File::open(path).with_context(|| format!("{}: cannot open", path.display()))?;
    let options = LinearReaderOptions::default()
        .with_emit_chunks(true)
        .with_skip_end_magic(false)
        .with_record_length_limit(MAX_RECORD_BYTES.max(MAX_CHUNK_BYTES as usize));
    let mut reader = LinearReader::new_with_options(options);
    let mut index = McapIndex::default();
    let (mut n, mut chunks, mut bytes) = (0u64, 0u64, 0u64);
    let cut = |why: String, n: u64, chunks: u64| {
        format!(
            "{}: cut short or damaged after {n} messages in {chunks} complete chunks ({why}); \
             those were imported, the rest could not be read",
            path.display()
        )
    };
    while let Some(event) = reader.next_event() {
        let event = match event {
            Ok(e) => e,
            Err(e) => {
                progress(bytes);
                return Ok(Some(cut(e.to_string(), n, chunks)));
            }
        };
        match event {
            LinearReadEvent::ReadRequest(need) => {
                let buf = reader.insert(need.max(1 << 20));
                let k = read_up_to(&mut file, buf)
                    .with_context(|| format!("{}: cannot read", path.display()))?;
                reader.notify_read(k);
                bytes += k as u64;
            }
            LinearReadEvent::Record { opcode, data } => {
                let record = match mcap::parse_record(opcode, data) {
                    Ok(r) => r,
                    Err(e) => return Ok(Some(cut(e.to_string(), n, chunks))),
                };
                match record {
                    mcap::records::Record::Chunk { header, data } => {
                        let raw = match open_chunk(&header, &data) {
                            Ok(raw) => raw,
                            Err(why) => return Ok(Some(cut(why, n, chunks))),
                        };
                        // The chunk is checked whole before any of it is taken, so a damaged
                        // chunk adds nothing.
                        let records = match parse_chunk(&raw) {
                            Ok(v) => v,
                            Err(why) => return Ok(Some(cut(why, n, chunks))),
                        };
                        for r in records {
                            index
                                .take(r, f, &mut n)
                                .with_context(|| format!("{}", path.display()))?;
                        }
                        chunks += 1;
                        progress(bytes);
                    }
                    mcap::records::Record::DataEnd(_) => break,
                    other => index
                        .take(other, f, &mut n)
                        .with_context(|| format!("{}", path.display()))?,
                }
            }
        }
    }
    progress(bytes);
    Ok(None)
}

/// Streams a SQLite bag file in insertion order (rosbag2 inserts as it receives).
fn read_db3(
    path: &Path,
    f: &mut Each<'_>,
    progress: &mut dyn FnMut(u64),
) -> anyhow::Result<Option<String>> {
    use rusqlite::{Connection, OpenFlags};
    let db_err = |e: rusqlite::Error| {
        anyhow!(
            "{}: the SQLite bag is unreadable (cut short or damaged; a .db3 cannot be read \
                 past damage, so nothing was imported): {e}",
            path.display()
        )
    };
    let conn = Connection::open_with_flags(
        path,
        OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )
    .map_err(db_err)?;
    let mut topics: BTreeMap<i64, (String, String, String)> = BTreeMap::new();
    {
        let mut st = conn
            .prepare("SELECT id, name, type, serialization_format FROM topics")
            .map_err(db_err)?;
        let rows = st
            .query_map([], |r| {
                Ok((
                    r.get::<_, i64>(0)?,
                    (
                        r.get::<_, String>(1)?,
                        r.get::<_, String>(2)?,
                        r.get::<_, String>(3)?,
                    ),
                ))
            })
            .map_err(db_err)?;
        for row in rows {
            let (id, t) = row.map_err(db_err)?;
            topics.insert(id, t);
        }
    }
    let mut st = conn
        .prepare("SELECT topic_id, timestamp, data FROM messages ORDER BY id")
        .map_err(db_err)?;
    let mut rows = st.query([]).map_err(db_err)?;
    let mut bytes = 0u64;
    let mut n = 0u64;
    while let Some(row) = rows.next().map_err(db_err)? {
        let topic_id: i64 = row.get(0).map_err(db_err)?;
        let t: i64 = row.get(1).map_err(db_err)?;
        let data = row
            .get_ref(2)
            .map_err(db_err)?
            .as_blob()
            .map_err(|e| anyhow!("{}: message {n}: data is not a blob: {e}", path.display()))?;
        let Some((topic, type_name, encoding)) = topics.get(&topic_id) else {
            bail!(
                "{}: message {n} is on topic id {topic_id}, which the topics table lacks",
                path.display()
            );
        };
        let log_time_ns = u64::try_from(t)
            .map_err(|_| anyhow!("{}: message {n} has a negative time {t}", path.display()))?;
        f(&BagMessage {
            topic,
            type_name,
            encoding,
            log_time_ns,
            data,
        })?;
        bytes += data.len() as u64 + 32;
        n += 1;
        if n.is_multiple_of(256) {
            progress(bytes);
        }
    }
    progress(bytes);
    Ok(None)
}
