//! The recorder as a pipeline [`Sink`]: messages go through a queue bounded in bytes to a
//! writer thread that owns the [`Recorder`], so compression and disk never slow the pipeline.
//! When the queue is over its budget, new messages are dropped and counted; notes (session,
//! parameters, mission plans) are never dropped.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime};

use anyhow::Context as _;

use super::stats::RecorderStats;
use super::writer::{Recorder, RecorderConfig};
use super::{ChannelSpec, META_SESSION, SessionInfo, recording_file_name};
use crate::sinks::{Message, Note, Registry, Sink};

/// Bytes of message payload the queue holds at most before it drops new messages.
pub const QUEUE_BUDGET_BYTES: u64 = 64 * 1024 * 1024;

enum Item {
    Open(Vec<ChannelSpec>),
    Message(Message),
    Note(Note),
}

/// The recorder sink. Create it with [`RecorderSink::create`] (or [`RecorderSink::in_dir`]),
/// register it with the pipeline, and [`Sink::close`] it at the end.
#[derive(Debug)]
pub struct RecorderSink {
    path: PathBuf,
    tx: Option<Sender<Item>>,
    queued_bytes: Arc<AtomicU64>,
    dropped: Arc<AtomicU64>,
    failed: Arc<AtomicBool>,
    thread: Option<JoinHandle<Result<RecorderStats, String>>>,
    stats: Arc<Mutex<Option<RecorderStats>>>,
    /// Why recording stopped before the end of the run, if it did.
    problem: Arc<Mutex<Option<String>>>,
}

impl RecorderSink {
    /// Starts recording to `path` (which must not exist).
    pub fn create(
        path: &Path,
        session: &SessionInfo,
        config: RecorderConfig,
    ) -> anyhow::Result<Self> {
        let min_free_bytes = config.min_free_bytes;
        let recorder = Recorder::create(path, session, config)
            .with_context(|| format!("starting the recording {}", path.display()))?;
        let (tx, rx) = channel();
        let queued_bytes = Arc::new(AtomicU64::new(0));
        let failed = Arc::new(AtomicBool::new(false));
        let problem = Arc::new(Mutex::new(None));
        let thread = {
            let shared = Shared {
                queued_bytes: Arc::clone(&queued_bytes),
                failed: Arc::clone(&failed),
                problem: Arc::clone(&problem),
                min_free_bytes,
                scenario: session.scenario.clone(),
                start_utc: humantime::format_rfc3339_seconds(SystemTime::now()).to_string(),
            };
            std::thread::Builder::new()
                .name("recorder".into())
                .spawn(move || writer_loop(recorder, &rx, &shared))
                .context("spawning the recorder thread")?
        };
        Ok(Self {
            path: path.to_path_buf(),
            tx: Some(tx),
            queued_bytes,
            dropped: Arc::new(AtomicU64::new(0)),
            failed,
            thread: Some(thread),
            stats: Arc::new(Mutex::new(None)),
            problem,
        })
    }

    /// Starts a new recording `<dir>/<UTC time>-<scenario>.mcap` with the default config.
    pub fn in_dir(dir: &Path, session: &SessionInfo) -> anyhow::Result<Self> {
        Self::in_dir_with(dir, session, RecorderConfig::default())
    }

    /// Starts a new recording `<dir>/<UTC time>-<scenario>.mcap` with `config`.
    pub fn in_dir_with(
        dir: &Path,
        session: &SessionInfo,
        config: RecorderConfig,
    ) -> anyhow::Result<Self> {
        let path = dir.join(recording_file_name(SystemTime::now(), &session.scenario));
        Self::create(&path, session, config)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The final figures, once closed.
    pub fn stats(&self) -> Option<RecorderStats> {
        self.stats.lock().ok().and_then(|s| s.clone())
    }

    fn send(&self, item: Item) {
        if let Some(tx) = &self.tx {
            // A send fails only when the writer thread has stopped (after an error, which it
            // reported); the item is then counted as dropped.
            if tx.send(item).is_err() {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

pub(crate) fn spec_of(c: &crate::sinks::ChannelSpec) -> ChannelSpec {
    ChannelSpec {
        topic: c.topic.clone(),
        message_encoding: c.message_encoding.clone(),
        schema_name: c.schema_name.clone(),
        schema_encoding: c.schema_encoding.clone(),
        schema: c.schema.to_vec(),
    }
}

impl Sink for RecorderSink {
    fn name(&self) -> &str {
        "mcap"
    }

    fn open(&mut self, registry: &Registry) -> anyhow::Result<()> {
        let specs = registry.channels().iter().map(|c| spec_of(c)).collect();
        self.send(Item::Open(specs));
        Ok(())
    }

    fn push(&mut self, msg: &Message) {
        let len = msg.data.len() as u64;
        if self.failed.load(Ordering::Relaxed)
            || self.queued_bytes.load(Ordering::Relaxed) + len > QUEUE_BUDGET_BYTES
        {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            return;
        }
        self.queued_bytes.fetch_add(len, Ordering::Relaxed);
        self.send(Item::Message(Message {
            variants: None,
            ..msg.clone()
        }));
    }

    fn note(&mut self, note: &Note) {
        self.send(Item::Note(note.clone()));
    }

    fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    fn problem(&self) -> Option<String> {
        self.problem.lock().ok().and_then(|p| p.clone())
    }

    fn close(&mut self) -> anyhow::Result<()> {
        self.tx = None;
        let Some(thread) = self.thread.take() else {
            return Ok(());
        };
        let stats = thread
            .join()
            .map_err(|_| anyhow::anyhow!("the recorder thread panicked"))?
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| format!("recording {}", self.path.display()))?;
        if let Ok(mut s) = self.stats.lock() {
            *s = Some(stats);
        }
        Ok(())
    }
}

impl Drop for RecorderSink {
    fn drop(&mut self) {
        // Closing finishes the file; an error was already reported by the writer thread.
        let _ = self.close();
    }
}

/// The listing line of each recording this process is writing, by path. The listing never
/// reads a file while it is written (it is locked), so the writer thread posts its figures here
/// about twice a second and takes its entry out when the file is finished.
static IN_PROGRESS: Mutex<BTreeMap<PathBuf, super::RecordingInfo>> = Mutex::new(BTreeMap::new());

/// How often the writer thread posts its figures to [`IN_PROGRESS`].
const POST_EVERY: Duration = Duration::from_millis(500);

/// The figures so far of a recording this process is writing to `path`.
pub fn in_progress(path: &Path) -> Option<super::RecordingInfo> {
    let key = std::fs::canonicalize(path).ok()?;
    IN_PROGRESS.lock().ok()?.get(&key).cloned()
}

/// Posts the figures of the recording being written (or, with `None`, takes them out).
/// `key` is the file's canonical path (the listing may name the folder another way).
fn post(key: &Path, info: Option<super::RecordingInfo>) {
    if let Ok(mut m) = IN_PROGRESS.lock() {
        match info {
            Some(i) => m.insert(key.to_path_buf(), i),
            None => m.remove(key),
        };
    }
}

/// How often the writer thread wakes to close an idle chunk.
const TICK: Duration = Duration::from_millis(100);

/// What the writer thread shares with the sink.
struct Shared {
    queued_bytes: Arc<AtomicU64>,
    failed: Arc<AtomicBool>,
    problem: Arc<Mutex<Option<String>>>,
    min_free_bytes: u64,
    /// The scenario and start time, for the listing line of the recording in progress.
    scenario: String,
    start_utc: String,
}

/// How often the writer thread measures the free space.
const FREE_SPACE_EVERY: Duration = Duration::from_secs(1);

/// Free bytes for unprivileged writers on the file system of `path`.
fn free_bytes(path: &Path) -> std::io::Result<u64> {
    let s = rustix::fs::statvfs(path)?;
    Ok(s.f_bavail.saturating_mul(s.f_frsize))
}

/// Why recording must stop now for lack of space, if it must.
fn below_floor(path: &Path, floor: u64) -> Option<String> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty())?;
    let free = free_bytes(dir).ok()?;
    (free < floor).then(|| {
        format!(
            "recording stopped: {} MiB free on {}, below the floor of {} MiB; the file was \
             finished cleanly and the run goes on",
            free / (1024 * 1024),
            dir.display(),
            floor / (1024 * 1024)
        )
    })
}

fn writer_loop(
    mut rec: Recorder,
    rx: &Receiver<Item>,
    shared: &Shared,
) -> Result<RecorderStats, String> {
    let mut ids: Vec<Option<u16>> = Vec::new();
    let mut next_space_check = Instant::now();
    let mut low_space = None;
    let mut next_post = Instant::now();
    let name = rec
        .path()
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let key = std::fs::canonicalize(rec.path()).unwrap_or_else(|_| rec.path().to_path_buf());
    let result = loop {
        if Instant::now() >= next_post {
            next_post = Instant::now() + POST_EVERY;
            let st = rec.stats();
            post(
                &key,
                Some(super::RecordingInfo {
                    name: name.clone(),
                    size_bytes: st.file_bytes,
                    duration_s: st.duration_s(),
                    distance_m: st.distance_m,
                    scenario: shared.scenario.clone(),
                    start_utc: shared.start_utc.clone(),
                    complete: false,
                }),
            );
        }
        if Instant::now() >= next_space_check {
            next_space_check = Instant::now() + FREE_SPACE_EVERY;
            low_space = below_floor(rec.path(), shared.min_free_bytes);
            if low_space.is_some() {
                break Ok(());
            }
        }
        let item = match rx.recv_timeout(TICK) {
            Ok(item) => item,
            Err(RecvTimeoutError::Timeout) => {
                if let Err(e) = rec.tick(Instant::now()) {
                    break Err(e);
                }
                continue;
            }
            Err(RecvTimeoutError::Disconnected) => break Ok(()),
        };
        let step = match item {
            Item::Open(specs) => open_channels(&mut rec, &specs, &mut ids),
            Item::Message(m) => {
                shared
                    .queued_bytes
                    .fetch_sub(m.data.len() as u64, Ordering::Relaxed);
                match ids.get(m.channel as usize).copied().flatten() {
                    Some(id) => rec.write(id, m.log_time_ns, &m.data, Instant::now()),
                    None => Ok(()),
                }
            }
            Item::Note(n) => write_note(&mut rec, &n),
        };
        if let Err(e) = step {
            break Err(e);
        }
    };
    let path = rec.path().to_path_buf();
    post(&key, None);
    if low_space.is_some() {
        // Nothing more is queued: the sink drops what comes, counted.
        shared.failed.store(true, Ordering::Relaxed);
    }
    let out = match result {
        Ok(()) => rec.finish().map_err(|e| e.to_string()),
        Err(e) => Err(e.to_string()),
    };
    let problem = match &out {
        Err(e) => Some(format!("recording stopped: {e}")),
        Ok(_) => low_space,
    };
    if let Some(why) = problem {
        shared.failed.store(true, Ordering::Relaxed);
        eprintln!("recorder: {}: {why}", path.display());
        if let Ok(mut p) = shared.problem.lock() {
            *p = Some(why);
        }
    }
    out
}

fn open_channels(
    rec: &mut Recorder,
    specs: &[ChannelSpec],
    ids: &mut Vec<Option<u16>>,
) -> Result<(), super::RecordingError> {
    ids.clear();
    for spec in specs {
        ids.push(Some(rec.add_channel(spec)?));
    }
    Ok(())
}

fn write_note(rec: &mut Recorder, note: &Note) -> Result<(), super::RecordingError> {
    match note {
        Note::Session {
            mode,
            scenario,
            robot,
            seed,
            perception,
            model,
        } => {
            let mut m = SessionInfo {
                scenario: scenario.clone(),
                robot: robot.clone(),
                seed: Some(*seed),
                mode: mode.clone(),
            }
            .to_metadata(SystemTime::now());
            m.insert("perception".into(), perception.clone());
            m.insert("model".into(), model.clone());
            rec.metadata(META_SESSION, m)
        }
        Note::Parameter { t_ns, name, value } => {
            rec.parameters(*t_ns, [(name.clone(), value.to_string())])
        }
        Note::MissionPlan { t_ns, geojson } => rec.mission_plan(*t_ns, geojson),
        Note::ModelSwitch { t_ns, from, to } => {
            let m = [
                ("t_ns".to_owned(), t_ns.to_string()),
                ("from".to_owned(), from.clone()),
                ("to".to_owned(), to.clone()),
            ];
            rec.metadata(super::META_MODEL_SWITCH, m.into_iter().collect())
        }
        Note::Takeover { t_ns, from, by, .. } => {
            let m = [
                ("t_ns".to_owned(), t_ns.to_string()),
                ("from".to_owned(), from.clone()),
                ("by".to_owned(), by.clone()),
            ];
            rec.metadata(super::META_TAKEOVER, m.into_iter().collect())
        }
    }
}

#[cfg(test)]
mod tests {
    use bytes::Bytes;

    use super::*;
    use crate::recording::Recording;
    use crate::sinks::Priority;

    fn check(n: u64) -> (PathBuf, tempfile::TempDir) {
        let dir = tempfile::tempdir().expect("tempdir");
        let session = SessionInfo {
            scenario: "belltower".into(),
            robot: "terrasentia".into(),
            seed: Some(1),
            mode: "live".into(),
        };
        let mut sink = RecorderSink::in_dir(dir.path(), &session).expect("sink");
        let mut reg = Registry::default();
        let state = reg.add(
            "/robot/state",
            "wayfaster.RobotState",
            "jsonschema",
            Bytes::from_static(b"{}"),
            "json",
            Priority::State,
        );
        let img = reg.add(
            "/camera/color",
            "foxglove.CompressedImage",
            "protobuf",
            Bytes::from_static(b"\x0a\x00"),
            "protobuf",
            Priority::Image,
        );
        sink.open(&reg).expect("open");
        sink.note(&Note::Parameter {
            t_ns: 5,
            name: "clearance_k".into(),
            value: serde_json::json!(5),
        });
        sink.note(&Note::MissionPlan {
            t_ns: 6,
            geojson: r#"{"type":"FeatureCollection","features":[]}"#.into(),
        });
        for i in 0..n {
            let t = i * 50_000_000;
            let body = serde_json::json!({"pose": {"x_m": i as f64 * 0.1, "y_m": 0.0}});
            sink.push(&Message {
                channel: state,
                log_time_ns: t,
                data: Bytes::from(body.to_string()),
                variants: None,
            });
            sink.push(&Message {
                channel: img,
                log_time_ns: t,
                data: Bytes::from(vec![1u8; 1000]),
                variants: None,
            });
        }
        sink.close().expect("close");
        assert_eq!(sink.dropped(), 0);
        let stats = sink.stats().expect("stats");
        assert_eq!(stats.messages, 2 * n);
        (sink.path().to_path_buf(), dir)
    }

    #[test]
    fn the_sink_records_channels_notes_and_summary() {
        let (path, _dir) = check(200);
        let r = Recording::open(&path).expect("open");
        assert!(r.is_complete());
        assert_eq!(r.channels().len(), 2);
        let info = r.info();
        assert_eq!(
            crate::recording::reader::read_info(&path).expect("cheap info"),
            info
        );
        assert_eq!(info.scenario, "belltower");
        assert!((info.distance_m - 19.9).abs() < 1e-6, "{info:?}");
        assert!((info.duration_s - 9.95).abs() < 1e-6, "{info:?}");
        let meta = r.metadata();
        assert!(
            meta.iter()
                .any(|(n, m)| n == crate::recording::META_PARAMETERS
                    && m.get("clearance_k").map(String::as_str) == Some("5"))
        );
        let att = r.attachments();
        assert_eq!(att.len(), 1);
        assert_eq!(att[0].name, crate::recording::ATTACHMENT_MISSION_PLAN);
    }

    #[test]
    fn the_listing_shows_the_recording_in_progress_as_far_as_it_has_come() {
        let dir = tempfile::tempdir().expect("tempdir");
        let session = SessionInfo {
            scenario: "belltower".into(),
            ..SessionInfo::default()
        };
        let mut sink = RecorderSink::in_dir(dir.path(), &session).expect("sink");
        let mut reg = Registry::default();
        let state = reg.add(
            "/robot/state",
            "wayfaster.RobotState",
            "jsonschema",
            Bytes::from_static(b"{}"),
            "json",
            Priority::State,
        );
        sink.open(&reg).expect("open");
        // 30 s of driving at 0.5 m/s, one state every 0.1 s.
        for i in 0..300_u64 {
            let body = serde_json::json!({"pose": {"x_m": i as f64 * 0.05, "y_m": 0.0}});
            sink.push(&Message {
                channel: state,
                log_time_ns: i * 100_000_000,
                data: Bytes::from(body.to_string()),
                variants: None,
            });
        }
        // The writer posts its figures about twice a second; the folder is named another way
        // (through `.`) to show that the listing finds the file all the same.
        let listed = dir.path().join(".");
        let started = Instant::now();
        let row = loop {
            let list = crate::recording::list_recordings(&listed).expect("list");
            if let Some(r) = list.into_iter().find(|r| r.duration_s > 29.0) {
                break r;
            }
            assert!(started.elapsed() < Duration::from_secs(10), "never listed");
            std::thread::sleep(Duration::from_millis(100));
        };
        assert!(!row.complete, "{row:?}");
        assert_eq!(row.scenario, "belltower");
        assert!((row.distance_m - 14.95).abs() < 1e-6, "{row:?}");
        assert!((row.duration_s - 29.9).abs() < 1e-6, "{row:?}");
        sink.close().expect("close");
        let list = crate::recording::list_recordings(dir.path()).expect("list");
        assert!(list[0].complete, "{list:?}");
        assert!(in_progress(sink.path()).is_none());
    }
}

#[cfg(test)]
mod python_check {
    use bytes::Bytes;

    use super::*;
    use crate::recording::Recording;
    use crate::schemas::Channels;

    /// The Python of the project's venv (`$WAYFASTER_VENV/bin/python`), else `python3`.
    fn python() -> PathBuf {
        std::env::var_os("WAYFASTER_VENV").map_or_else(
            || PathBuf::from("python3"),
            |v| PathBuf::from(v).join("bin/python"),
        )
    }

    /// Records one message on every channel of a session and opens the file with the official
    /// Python reader, decoding every message with its schema. Skips (saying so) where Python has
    /// no `mcap` package; the end-to-end test requires it.
    #[test]
    fn every_channel_opens_in_the_python_reader() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("all.mcap");
        let mut sink =
            RecorderSink::create(&path, &SessionInfo::default(), RecorderConfig::default())
                .expect("sink");
        let mut reg = Registry::default();
        Channels::register(&mut reg);
        sink.open(&reg).expect("open");
        for c in reg.channels() {
            let data = if c.message_encoding == "json" {
                Bytes::from_static(b"{}")
            } else {
                Bytes::new()
            };
            sink.push(&Message {
                channel: c.id,
                log_time_ns: u64::from(c.id) * 1000,
                data,
                variants: None,
            });
        }
        sink.close().expect("close");
        let topics = Recording::open(&path).expect("open").channels();
        assert_eq!(topics.len(), reg.channels().len());

        let py = python();
        let has_mcap = std::process::Command::new(&py)
            .args(["-c", "import mcap, mcap_protobuf"])
            .output()
            .is_ok_and(|o| o.status.success());
        if !has_mcap {
            eprintln!(
                "skipped: {} has no mcap/mcap-protobuf-support",
                py.display()
            );
            return;
        }
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/check_recording.py");
        let mut cmd = std::process::Command::new(&py);
        // The payloads here are placeholders (`{}`), so only decoding is checked, not schemas.
        cmd.arg(&script)
            .arg(&path)
            .arg("--no-schemas")
            .arg("--require");
        for c in reg.channels() {
            cmd.arg(&c.topic);
        }
        let out = cmd.output().expect("run the check");
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_str(stdout.trim()).expect("json line");
        assert_eq!(v["messages"], reg.channels().len());
    }

    #[test]
    fn below_the_free_space_floor_the_recording_is_finished_and_says_why() {
        use crate::sinks::Priority;
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("full.mcap");
        // A floor no disk meets: the writer finds it at once, as on a full disk.
        let config = RecorderConfig {
            min_free_bytes: u64::MAX,
            ..RecorderConfig::default()
        };
        let mut sink = RecorderSink::create(&path, &SessionInfo::default(), config).expect("sink");
        let deadline = Instant::now() + Duration::from_secs(10);
        while sink.problem().is_none() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(20));
        }
        let why = sink.problem().expect("a reason");
        assert!(why.contains("below the floor"), "{why}");
        let mut registry = Registry::default();
        let ch = registry.add(
            "/a",
            "A",
            "jsonschema",
            Bytes::new(),
            "json",
            Priority::State,
        );
        sink.push(&Message {
            channel: ch,
            log_time_ns: 1,
            data: Bytes::from_static(b"{}"),
            variants: None,
        });
        assert_eq!(sink.dropped(), 1);
        assert!(sink.close().is_ok());
        assert!(Recording::open(&path).expect("open").is_complete());
    }
}
