//! The recording side of an import: each reading's raw channels (`pipeline::raw_messages`) and
//! the channels the live pipeline derives from it ([`super::derive`]) into the recorder. It runs
//! on a thread of its own behind a bounded queue, and the recorder (compression and the file)
//! on another, so that reading and decoding the bag, the estimator and viewer images, and
//! compression overlap; or all inline, on the caller's thread (`bench import --inline`
//! measures the difference).

use std::collections::BTreeMap;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;
use std::time::Instant;

use anyhow::{Context, anyhow};
use bytes::Bytes;

use super::META_IMPORT;
use super::derive::{Derive, Out};
use crate::recording::{ChannelSpec, Recorder, RecorderStats, RecordingError};
use crate::schemas::Channels;
use crate::sinks::Registry;
use crate::sources::Sensor;
use crate::sources::ros2::RobotConfig;

/// Readings the queue holds at most: a 640×480 frame is about 2 MB as a reading, so the queue
/// stays under about 64 MB.
const QUEUE_READINGS: usize = 32;

/// Which parts of writing run on threads of their own.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Threads {
    /// Everything on the reading thread.
    Inline,
    /// The estimator, the viewer images and the recorder on one writer thread (the import
    /// before the recorder had a thread of its own).
    Writer,
    /// The writer thread, and the recorder on another: the default.
    WriterAndRecorder,
}

impl Threads {
    /// The name `bench import` reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::Inline => "inline",
            Self::Writer => "writer thread",
            Self::WriterAndRecorder => "writer and recorder threads",
        }
    }
}

/// What writing made, once finished.
#[derive(Debug, Clone)]
pub struct Written {
    pub stats: RecorderStats,
    /// Estimates the estimator solved.
    pub estimates: u64,
    /// Why readings were refused by the estimator → count.
    pub refused: BTreeMap<String, u64>,
}

/// The channels an imported drive has, in the protocol's spelling: the raw channels a
/// recording of a live run has, and those the live pipeline derives from them.
fn channel_specs() -> (Channels, Vec<(u32, ChannelSpec)>) {
    let mut registry = Registry::default();
    let ch = Channels::register(&mut registry);
    let ids = [
        ch.raw_color,
        ch.raw_depth,
        ch.raw_calibration,
        ch.raw_extrinsic,
        ch.raw_gnss,
        ch.raw_imu,
        ch.raw_command,
        ch.gnss_fix,
        ch.rhe_estimate,
        ch.robot_pose,
        ch.tf,
        ch.robot_state,
        ch.camera_color,
        ch.camera_depth,
    ];
    let specs = ids
        .iter()
        .filter_map(|id| {
            registry
                .get(*id)
                .map(|c| (*id, crate::recording::sink::spec_of(c)))
        })
        .collect();
    (ch, specs)
}

/// Messages handed to the recorder's thread in one go (one reading's worth).
type Batch = Vec<(u16, u64, Bytes)>;

/// Batches the queue to the recorder's thread holds at most.
const QUEUE_BATCHES: usize = 32;

/// Where encoded messages go: the recorder itself, or a thread of its own that compresses
/// and writes them (a tenth of an import's time), so that the estimator and the viewer images
/// do not wait for zstd.
#[derive(Debug)]
enum Sink {
    Inline(Box<Recorder>),
    Thread {
        tx: SyncSender<Batch>,
        thread: JoinHandle<Result<Recorder, RecordingError>>,
    },
}

impl Sink {
    fn threaded(rec: Recorder) -> anyhow::Result<Self> {
        let (tx, rx) = sync_channel::<Batch>(QUEUE_BATCHES);
        let thread = std::thread::Builder::new()
            .name("import-recorder".into())
            .spawn(move || {
                let mut rec = rec;
                while let Ok(batch) = rx.recv() {
                    for (id, t_ns, data) in batch {
                        rec.write(id, t_ns, &data, Instant::now())?;
                    }
                }
                Ok(rec)
            })
            .context("starting the import's recorder thread")?;
        Ok(Self::Thread { tx, thread })
    }

    fn write(&mut self, batch: Batch) -> anyhow::Result<()> {
        match self {
            Self::Inline(rec) => {
                for (id, t_ns, data) in batch {
                    rec.write(id, t_ns, &data, Instant::now())?;
                }
                Ok(())
            }
            Self::Thread { tx, .. } => tx
                .send(batch)
                .map_err(|_| anyhow!("the recorder's thread stopped (its error follows)")),
        }
    }

    /// The recorder, once every batch is written (its error, if writing failed).
    fn into_recorder(self) -> anyhow::Result<Recorder> {
        match self {
            Self::Inline(rec) => Ok(*rec),
            Self::Thread { tx, thread } => {
                drop(tx);
                Ok(thread
                    .join()
                    .map_err(|_| anyhow!("the import's recorder thread panicked"))??)
            }
        }
    }
}

/// The recorder with the drive's channels and the estimator.
#[derive(Debug)]
pub struct DriveWriter {
    sink: Option<Sink>,
    ch: Channels,
    ids: BTreeMap<u32, u16>,
    derive: Derive,
    out: Vec<Out>,
    last_ns: Option<u64>,
}

impl DriveWriter {
    fn new(cfg: &RobotConfig, mut rec: Recorder, recorder_thread: bool) -> anyhow::Result<Self> {
        let (ch, specs) = channel_specs();
        let mut ids = BTreeMap::new();
        for (id, spec) in specs {
            ids.insert(id, rec.add_channel(&spec)?);
        }
        let sink = if recorder_thread {
            Sink::threaded(rec)?
        } else {
            Sink::Inline(Box::new(rec))
        };
        Ok(Self {
            sink: Some(sink),
            ch,
            ids,
            derive: Derive::new(ch, cfg)?,
            out: Vec::new(),
            last_ns: None,
        })
    }

    fn write(&mut self, s: &Sensor) -> anyhow::Result<()> {
        let mut out = std::mem::take(&mut self.out);
        out.extend(crate::pipeline::raw_messages(&self.ch, s));
        if let Some(&(_, t, _)) = out.first() {
            self.last_ns = Some(self.last_ns.map_or(t, |l| l.max(t)));
        }
        self.derive.push(s, &mut out)?;
        let written = self.flush(&mut out);
        self.out = out;
        written
    }

    fn flush(&mut self, out: &mut Vec<Out>) -> anyhow::Result<()> {
        let batch: Batch = out
            .drain(..)
            .filter_map(|(channel, t_ns, data)| Some((*self.ids.get(&channel)?, t_ns, data)))
            .collect();
        let Some(sink) = self.sink.as_mut() else {
            return Err(anyhow!("the recording is already finished"));
        };
        let Err(e) = sink.write(batch) else {
            return Ok(());
        };
        // The recorder's thread stopped: its own error says why.
        Err(match self.sink.take().map(Sink::into_recorder) {
            Some(Err(cause)) => cause,
            _ => e,
        })
    }

    /// The estimator's last ticks, the import record (with what the estimator did) and the
    /// summary.
    fn finish(mut self, mut meta: BTreeMap<String, String>) -> anyhow::Result<Written> {
        if let Some(last) = self.last_ns {
            let mut out = std::mem::take(&mut self.out);
            self.derive.finish(last, &mut out);
            self.flush(&mut out)?;
        }
        meta.insert("estimates".into(), self.derive.estimates.to_string());
        for (why, n) in &self.derive.refused {
            meta.insert(format!("estimator refused {why}"), n.to_string());
        }
        let mut rec = self
            .sink
            .take()
            .context("the recording is already finished")?
            .into_recorder()?;
        rec.metadata(META_IMPORT, meta)?;
        Ok(Written {
            stats: rec.finish()?,
            estimates: self.derive.estimates,
            refused: self.derive.refused,
        })
    }
}

/// What the writer thread is sent.
#[derive(Debug)]
pub enum Item {
    Reading(Sensor),
    Finish(BTreeMap<String, String>),
}

/// Where the converter's readings go.
pub enum Output {
    Inline(Box<DriveWriter>),
    Thread {
        tx: SyncSender<Item>,
        thread: JoinHandle<anyhow::Result<Written>>,
    },
}

impl std::fmt::Debug for Output {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Inline(_) => "Output::Inline",
            Self::Thread { .. } => "Output::Thread",
        })
    }
}

fn writer_loop(mut w: DriveWriter, rx: &Receiver<Item>) -> anyhow::Result<Written> {
    while let Ok(item) = rx.recv() {
        match item {
            Item::Reading(s) => w.write(&s)?,
            Item::Finish(meta) => return w.finish(meta),
        }
    }
    Err(anyhow!(
        "the import stopped before the recording was finished"
    ))
}

impl Output {
    /// Writes into `rec` (already created), on the threads `threads` names.
    pub fn new(cfg: &RobotConfig, rec: Recorder, threads: Threads) -> anyhow::Result<Self> {
        let w = DriveWriter::new(cfg, rec, threads == Threads::WriterAndRecorder)?;
        if threads == Threads::Inline {
            return Ok(Self::Inline(Box::new(w)));
        }
        let (tx, rx) = sync_channel(QUEUE_READINGS);
        let thread = std::thread::Builder::new()
            .name("import-writer".into())
            .spawn(move || writer_loop(w, &rx))
            .context("starting the import's writer thread")?;
        Ok(Self::Thread { tx, thread })
    }

    /// Writes a reading (queues it, on a thread).
    pub fn write(&mut self, s: Sensor) -> anyhow::Result<()> {
        match self {
            Self::Inline(w) => w.write(&s),
            Self::Thread { tx, .. } => {
                if tx.send(Item::Reading(s)).is_ok() {
                    return Ok(());
                }
                // The writer stopped: its error is in the thread's result, which `finish`
                // returns; say so here so the reading stops.
                Err(anyhow!(
                    "the recording's writer stopped (its error follows)"
                ))
            }
        }
    }

    /// Writes the import record `meta` and closes the recording.
    pub fn finish(self, meta: BTreeMap<String, String>) -> anyhow::Result<Written> {
        match self {
            Self::Inline(w) => w.finish(meta),
            Self::Thread { tx, thread } => {
                let _ = tx.send(Item::Finish(meta));
                drop(tx);
                thread
                    .join()
                    .map_err(|_| anyhow!("the import's writer thread panicked"))?
            }
        }
    }

    /// After an error on the reading side: stops the writer and returns its own error, if it
    /// had one (the cause of a failed send).
    pub fn abandon(self) -> Option<anyhow::Error> {
        match self {
            Self::Inline(_) => None,
            Self::Thread { tx, thread } => {
                drop(tx);
                match thread.join() {
                    Ok(Err(e)) if !e.to_string().starts_with("the import stopped") => Some(e),
                    _ => None,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recording::{RecorderConfig, SessionInfo};

    #[test]
    fn a_failure_on_the_recorders_thread_is_reported_with_its_own_cause() {
        let dir = tempfile::tempdir().unwrap();
        let session = SessionInfo {
            scenario: "test".into(),
            robot: "terrasentia".into(),
            seed: None,
            mode: "import".into(),
        };
        let path = dir.path().join("out.mcap");
        let rec = Recorder::create(&path, &session, RecorderConfig::default()).unwrap();
        let cfg = crate::cli::import::robot_config(None).unwrap();
        let mut w = DriveWriter::new(&cfg, rec, true).unwrap();
        // A channel the recording does not have: the recorder's thread stops on it.
        w.ids.insert(7, 999);
        let mut err = None;
        for _ in 0..100 {
            let mut out = vec![(7, 1, Bytes::from_static(b"{}"))];
            if let Err(e) = w.flush(&mut out) {
                err = Some(e);
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        let e = err.expect("the writer saw the recorder stop");
        assert!(e.to_string().contains("channel 999"), "{e}");
    }
}
