//! The live Rerun sink of `wayfaster run --rerun save:FILE.rrd | serve[:HOST:PORT]`.
//!
//! [`RerunSink::push`] hands each message (its bytes are shared, not copied) to a bounded
//! queue and returns; a thread of its own converts and logs them. When the queue is full (a
//! slow disk, a slow viewer) the message is dropped and counted, and `/diagnostics` shows the
//! count like any sink's: the pipeline never waits for Rerun.

use std::net::IpAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};

use anyhow::Context as _;
use bytes::Bytes;

use super::{APPLICATION_ID, Converter, layout};
use crate::sinks::{Message, Note, Registry, Sink};

/// Messages the queue holds before it drops: about two seconds of a run (every channel).
pub const QUEUE_MESSAGES: usize = 1024;

/// The gRPC port of `--rerun serve` (the SDK's default); the web viewer takes the next one.
pub const DEFAULT_GRPC_PORT: u16 = 9876;

/// Where the live run goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Target {
    /// An `.rrd` file, written as the run goes.
    Save(PathBuf),
    /// The SDK's gRPC server on `host:grpc_port` and the web viewer on `grpc_port + 1`.
    Serve { host: IpAddr, grpc_port: u16 },
}

impl std::str::FromStr for Target {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if let Some(path) = s.strip_prefix("save:") {
            if path.is_empty() {
                return Err("save: needs a file, e.g. save:run.rrd".into());
            }
            return Ok(Self::Save(PathBuf::from(path)));
        }
        if s == "serve" {
            return Ok(Self::Serve {
                host: IpAddr::from([127, 0, 0, 1]),
                grpc_port: DEFAULT_GRPC_PORT,
            });
        }
        if let Some(addr) = s.strip_prefix("serve:") {
            let addr: std::net::SocketAddr = addr
                .parse()
                .map_err(|e| format!("serve:{addr}: not HOST:PORT ({e})"))?;
            if addr.port() == u16::MAX {
                return Err(format!("serve:{addr}: the web viewer needs the next port"));
            }
            return Ok(Self::Serve {
                host: addr.ip(),
                grpc_port: addr.port(),
            });
        }
        Err(format!(
            "{s:?}: give save:FILE.rrd, serve (127.0.0.1:{DEFAULT_GRPC_PORT}) or serve:HOST:PORT"
        ))
    }
}

enum Item {
    Message(u32, u64, Bytes),
    Parameter(u64, String, String),
}

/// The live sink. Made by [`RerunSink::start`], which also says where to look.
pub struct RerunSink {
    tx: Option<SyncSender<Item>>,
    worker: Option<std::thread::JoinHandle<()>>,
    topics: Option<SyncSender<Arc<Vec<String>>>>,
    dropped: Arc<AtomicU64>,
    /// Keeps the web viewer's HTTP server up while the sink lives (the SDK does not name its
    /// type outside the crate).
    _web: Option<Box<dyn std::any::Any + Send>>,
}

impl std::fmt::Debug for RerunSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RerunSink")
            .field("dropped", &self.dropped.load(Ordering::Relaxed))
            .finish_non_exhaustive()
    }
}

impl RerunSink {
    /// Opens the target (creates the file, or binds the servers) and starts the converter
    /// thread. Returns the sink and a line for the terminal (the file, or the viewer's URL).
    pub fn start(target: &Target, recording_name: &str) -> anyhow::Result<(Self, String)> {
        let builder = rerun::RecordingStreamBuilder::new(APPLICATION_ID)
            .recording_name(recording_name)
            .with_blueprint(layout::blueprint());
        let (rec, web, line) = match target {
            Target::Save(path) => {
                let rec = builder
                    .save(path)
                    .with_context(|| format!("creating {}", path.display()))?;
                (rec, None, format!("rerun:     {}", path.display()))
            }
            Target::Serve { host, grpc_port } => {
                let rec = builder
                    .serve_grpc_opts(
                        host.to_string(),
                        *grpc_port,
                        rerun::ServerOptions {
                            // The server keeps history for late viewers; bounded, oldest first out.
                            memory_limit: rerun::MemoryLimit::from_bytes(512 << 20),
                            ..Default::default()
                        },
                    )
                    .with_context(|| format!("serving Rerun's gRPC on {host}:{grpc_port}"))?;
                let shown = if host.is_unspecified() {
                    "localhost".to_owned()
                } else {
                    host.to_string()
                };
                let grpc_url = format!("rerun+http://{shown}:{grpc_port}/proxy");
                let web = rerun::serve_web_viewer(rerun::web_viewer::WebViewerConfig {
                    bind_ip: host.to_string(),
                    web_port: (grpc_port + 1).into(),
                    connect_to: vec![grpc_url.clone()],
                    open_browser: false,
                    ..Default::default()
                })
                .with_context(|| {
                    format!("serving Rerun's web viewer on {host}:{}", grpc_port + 1)
                })?;
                let url = format!(
                    "http://{shown}:{}/?url={}",
                    grpc_port + 1,
                    grpc_url.replace('+', "%2B")
                );
                let web: Box<dyn std::any::Any + Send> = Box::new(web);
                (
                    rec,
                    Some(web),
                    format!("rerun:     {url} (or `rerun --connect {grpc_url}`)"),
                )
            }
        };
        let (tx, rx) = sync_channel::<Item>(QUEUE_MESSAGES);
        let (topics_tx, topics_rx) = sync_channel::<Arc<Vec<String>>>(1);
        let worker = std::thread::Builder::new()
            .name("rerun".into())
            .spawn(move || run(Converter::new(rec), &topics_rx, &rx))
            .context("starting the Rerun thread")?;
        Ok((
            Self {
                tx: Some(tx),
                worker: Some(worker),
                topics: Some(topics_tx),
                dropped: Arc::new(AtomicU64::new(0)),
                _web: web,
            },
            line,
        ))
    }

    fn send(&self, item: Item) {
        let Some(tx) = &self.tx else { return };
        match tx.try_send(item) {
            Ok(()) => {}
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

/// The converter thread: waits for the channel list, then converts until the sink closes.
fn run(mut conv: Converter, topics: &Receiver<Arc<Vec<String>>>, rx: &Receiver<Item>) {
    let Ok(topics) = topics.recv() else { return };
    for t in topics.iter() {
        conv.channel(t);
    }
    while let Ok(item) = rx.recv() {
        match item {
            Item::Message(channel, t_ns, data) => {
                if let Some(topic) = topics.get(channel as usize) {
                    conv.message(topic, t_ns, &data);
                }
            }
            Item::Parameter(t_ns, name, value) => {
                let map = [("t_ns".to_owned(), t_ns.to_string()), (name, value)]
                    .into_iter()
                    .collect();
                conv.metadata(crate::recording::META_PARAMETERS, &map);
            }
        }
    }
    let _ = conv.stream().flush_blocking();
}

impl Sink for RerunSink {
    fn name(&self) -> &str {
        "rerun"
    }

    fn open(&mut self, registry: &Registry) -> anyhow::Result<()> {
        let topics: Vec<String> = registry
            .channels()
            .iter()
            .map(|c| c.topic.clone())
            .collect();
        if let Some(tx) = self.topics.take() {
            tx.send(Arc::new(topics))
                .map_err(|_| anyhow::anyhow!("the Rerun thread stopped"))?;
        }
        Ok(())
    }

    fn push(&mut self, msg: &Message) {
        self.send(Item::Message(
            msg.channel,
            msg.log_time_ns,
            msg.data.clone(),
        ));
    }

    fn note(&mut self, note: &Note) {
        if let Note::Parameter { t_ns, name, value } = note {
            self.send(Item::Parameter(*t_ns, name.clone(), value.to_string()));
        }
    }

    fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    fn close(&mut self) -> anyhow::Result<()> {
        // Closing the queue ends the thread once it has logged what was queued.
        self.topics = None;
        self.tx = None;
        if let Some(w) = self.worker.take() {
            w.join()
                .map_err(|_| anyhow::anyhow!("the Rerun thread panicked"))?;
        }
        Ok(())
    }
}

impl Drop for RerunSink {
    fn drop(&mut self) {
        let _ = self.close();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn targets_parse_and_bad_ones_say_what_to_give() {
        assert_eq!(
            "save:a.rrd".parse::<Target>(),
            Ok(Target::Save(PathBuf::from("a.rrd")))
        );
        assert_eq!(
            "serve".parse::<Target>(),
            Ok(Target::Serve {
                host: IpAddr::from([127, 0, 0, 1]),
                grpc_port: DEFAULT_GRPC_PORT
            })
        );
        assert_eq!(
            "serve:0.0.0.0:7000".parse::<Target>(),
            Ok(Target::Serve {
                host: IpAddr::from([0, 0, 0, 0]),
                grpc_port: 7000
            })
        );
        for bad in ["", "save:", "serve:nowhere", "spawn"] {
            let e = bad.parse::<Target>();
            assert!(e.is_err(), "{bad}");
        }
    }
}
