//! Replay: streams a recording's messages to the sinks (the WebSocket clients) on the
//! recording's own clock, with the protocol's playbackControl: play, pause, seek and speed.
//!
//! The [`Player`] reads the file chunk by chunk through its summary (a file left unfinished is
//! repaired first), so memory holds the compressed file and one open chunk, not every message.
//! It knows nothing of sockets: commands come in on a channel ([`PlaybackCommand`], parsed from
//! the client's JSON by [`PlaybackCommand::parse`]) and every state change goes out through a
//! callback as a [`PlaybackState`], whose wire form is [`PlaybackState::frame`].

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use bytes::Bytes;

use protocol::ops::PLAYBACK_SERVICE;
use protocol::topics::priority_of;
use protocol::{Op, PlaybackCommand, Reply};

use crate::inbox::Request;
use crate::recording::{self, Recording};
use crate::sinks::{Message, Registry, Sink};

/// Binary opcode of PlaybackState (server → client).
pub const OP_PLAYBACK_STATE: u8 = 0x05;

/// Playback status on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    Playing = 0,
    Paused = 1,
    Buffering = 2,
    Ended = 3,
}

/// Where playback stands.
#[derive(Debug, Clone, PartialEq)]
pub struct PlaybackState {
    pub status: Status,
    pub current_time_ns: u64,
    pub speed: f64,
    pub did_seek: bool,
    pub request_id: String,
}

impl PlaybackState {
    /// The binary frame: `u8 0x05 | u8 status | u64 current_time_ns | f32 speed | u8 didSeek |
    /// u32 requestIdLength | requestId`.
    pub fn frame(&self) -> Bytes {
        let id = self.request_id.as_bytes();
        let mut b = Vec::with_capacity(19 + id.len());
        b.push(OP_PLAYBACK_STATE);
        b.push(self.status as u8);
        b.extend_from_slice(&self.current_time_ns.to_le_bytes());
        b.extend_from_slice(&(self.speed as f32).to_le_bytes());
        b.push(u8::from(self.did_seek));
        b.extend_from_slice(&(id.len() as u32).to_le_bytes());
        b.extend_from_slice(id);
        Bytes::from(b)
    }
}

/// A replay's answer to one client request: playbackControl goes to the player, parameters
/// and services are refused, since a recording cannot be changed.
pub fn answer(op: Op, player: &std::sync::mpsc::Sender<PlaybackCommand>) -> Reply {
    match op {
        Op::Service(name, v) if name == PLAYBACK_SERVICE => match PlaybackCommand::parse(&v) {
            Ok(cmd) => {
                let _ = player.send(cmd);
                Reply::Done
            }
            Err(e) => Reply::Error(e.to_string()),
        },
        Op::Service(name, _) => Reply::Service(Err(format!(
            "{name}: this session replays a recording; services are not available"
        ))),
        Op::GetParameters(_) => Reply::Parameters(Vec::new()),
        Op::SetParameters(_) => {
            Reply::Error("setParameters: this session replays a recording; it is read-only".into())
        }
        Op::Replay(_) | Op::Live | Op::UseModel { .. } => {
            Reply::Error("this server replays a single recording; it has no live session".into())
        }
        Op::Connected(_) | Op::Disconnected | Op::Activity | Op::Seen(_) => Reply::Done,
    }
}

/// Answers the requests a replay session's clients make (the WebSocket hub sends them to a
/// handle with no pipeline behind it) with [`answer`]. Returns when every sender is gone.
pub fn answer_requests(
    requests: &Receiver<Request>,
    player: &std::sync::mpsc::Sender<PlaybackCommand>,
) {
    for r in requests {
        let reply = answer(r.op, player);
        if let Some(tx) = r.reply {
            let _ = tx.send(reply);
        }
    }
}

/// A recording ready to play.
#[derive(Debug)]
pub struct Player {
    rec: Recording,
    summary: mcap::Summary,
    registry: Registry,
    /// MCAP channel id → registry channel id.
    ids: HashMap<u16, u32>,
    /// Chunks with messages, by start time.
    chunks: Vec<mcap::records::ChunkIndex>,
    start_ns: u64,
    end_ns: u64,
    scenario: String,
}

impl Player {
    /// Opens `path`, repairing it first when it was left unfinished.
    pub fn open(path: &Path) -> anyhow::Result<Self> {
        let mut rec = Recording::open(path)?;
        if !rec.is_complete() {
            let report = recording::recover_file(path, None)
                .with_context(|| format!("repairing {} before replay", path.display()))?;
            eprintln!("replay: {report}");
            rec = Recording::open(path)?;
        }
        let summary = mcap::Summary::read(rec.bytes())
            .with_context(|| format!("reading the summary of {}", path.display()))?
            .with_context(|| format!("{} has no summary section", path.display()))?;
        let mut registry = Registry::default();
        let mut ids = HashMap::new();
        let mut channels: Vec<_> = summary.channels.values().cloned().collect();
        channels.sort_by_key(|c| c.id);
        for c in channels {
            let (name, encoding, data) = c.schema.as_ref().map_or_else(
                || (String::new(), String::new(), Bytes::new()),
                |s| {
                    (
                        s.name.clone(),
                        s.encoding.clone(),
                        Bytes::from(s.data.to_vec()),
                    )
                },
            );
            let id = registry.add(
                &c.topic,
                &name,
                &encoding,
                data,
                &c.message_encoding,
                priority_of(&c.topic),
            );
            ids.insert(c.id, id);
        }
        let mut chunks: Vec<_> = summary
            .chunk_indexes
            .iter()
            .filter(|c| !c.message_index_offsets.is_empty())
            .cloned()
            .collect();
        chunks.sort_by_key(|c| (c.message_start_time, c.chunk_start_offset));
        let (start_ns, end_ns) = summary.stats.as_ref().map_or_else(
            || {
                let s = chunks.iter().map(|c| c.message_start_time).min();
                let e = chunks.iter().map(|c| c.message_end_time).max();
                (s.unwrap_or(0), e.unwrap_or(0))
            },
            |s| (s.message_start_time, s.message_end_time),
        );
        let scenario = rec.info().scenario;
        Ok(Self {
            rec,
            summary,
            registry,
            ids,
            chunks,
            start_ns,
            end_ns,
            scenario,
        })
    }

    /// The recording's channels, as the sinks and the WebSocket advertise them.
    pub fn registry(&self) -> &Registry {
        &self.registry
    }

    /// First and last log time, in nanoseconds.
    pub fn span_ns(&self) -> (u64, u64) {
        (self.start_ns, self.end_ns)
    }

    pub fn scenario(&self) -> &str {
        &self.scenario
    }

    /// The messages of chunk `i` at or after `from_ns`, in log-time order.
    fn chunk_messages(&self, i: usize, from_ns: u64) -> Vec<Message> {
        let Some(idx) = self.chunks.get(i) else {
            return Vec::new();
        };
        let Ok(stream) = self.summary.stream_chunk(self.rec.bytes(), idx) else {
            return Vec::new();
        };
        let mut out: Vec<Message> = stream
            .map_while(Result::ok)
            .filter(|m| m.log_time >= from_ns)
            .filter_map(|m| {
                let data = Bytes::from(m.data.into_owned());
                // A replayed map has its light forms too, as a live one does.
                let low_factor = match m.channel.topic.as_str() {
                    "/bev/grid" => Some(protocol::map_detail::LOW_CELL_FACTOR),
                    "/world/grid" => Some(1),
                    _ => None,
                };
                let variants = low_factor.map(|f| {
                    Arc::new(crate::schemas::compact::GridVariants::new(data.clone(), f))
                        as Arc<dyn crate::sinks::Reencode>
                });
                Some(Message {
                    channel: *self.ids.get(&m.channel.id)?,
                    log_time_ns: m.log_time,
                    data,
                    variants,
                })
            })
            .collect();
        out.sort_by_key(|m| m.log_time_ns);
        out
    }

    /// The first chunk that may hold messages at or after `t_ns`.
    fn chunk_at(&self, t_ns: u64) -> usize {
        self.chunks
            .iter()
            .position(|c| c.message_end_time >= t_ns)
            .unwrap_or(self.chunks.len())
    }

    /// Plays into `sink` until `stop` is set or the command channel closes. Starts playing at
    /// `speed` from the start; reports every state change (and at least every 200 ms while
    /// playing) through `on_state`. At the end it waits for a seek.
    pub fn run(
        &self,
        sink: &mut dyn Sink,
        commands: &Receiver<PlaybackCommand>,
        on_state: &mut dyn FnMut(&PlaybackState),
        stop: &AtomicBool,
        speed: f64,
    ) -> anyhow::Result<()> {
        sink.open(&self.registry)?;
        let mut cursor = Cursor::new(self, self.start_ns);
        let mut state = PlaybackState {
            status: Status::Playing,
            current_time_ns: self.start_ns,
            speed: speed.clamp(1e-3, 100.0),
            did_seek: false,
            request_id: String::new(),
        };
        // Wall clock and log time of the last (re)anchoring, for pacing.
        let mut anchor = (Instant::now(), self.start_ns);
        let mut last_report = Instant::now();
        on_state(&state);
        while !stop.load(Ordering::Relaxed) {
            let next = if state.status == Status::Playing {
                cursor.peek(self)
            } else {
                None
            };
            let wait = match next {
                Some(t) => {
                    let ahead_ns = t.saturating_sub(anchor.1) as f64 / state.speed;
                    let due = anchor.0 + Duration::from_nanos(ahead_ns as u64);
                    due.saturating_duration_since(Instant::now())
                }
                None => {
                    if state.status == Status::Playing {
                        state.status = Status::Ended;
                        state.current_time_ns = self.end_ns;
                        on_state(&state);
                    }
                    Duration::from_millis(200)
                }
            };
            let cmd = if wait > Duration::ZERO {
                match commands.recv_timeout(wait.min(Duration::from_millis(100))) {
                    Ok(cmd) => Some(cmd),
                    Err(RecvTimeoutError::Timeout) => None,
                    Err(RecvTimeoutError::Disconnected) => break,
                }
            } else {
                // A backlog of due messages must not starve the commands.
                commands.try_recv().ok()
            };
            if let Some(cmd) = cmd {
                state.did_seek = false;
                if let Some(t) = cmd.seek_ns {
                    let t = t.clamp(self.start_ns, self.end_ns.max(self.start_ns));
                    // The newest message of each channel at the new time, so that every view
                    // (map, camera, BEV, plots) shows that moment even while paused.
                    for m in self.snapshot_at(t) {
                        sink.push(&m);
                    }
                    cursor = Cursor::new(self, t);
                    state.current_time_ns = t;
                    state.did_seek = true;
                }
                state.speed = cmd.speed;
                state.status = if !cmd.play {
                    Status::Paused
                } else if cursor.peek(self).is_some() {
                    Status::Playing
                } else {
                    Status::Ended
                };
                state.request_id = cmd.request_id;
                anchor = (Instant::now(), state.current_time_ns);
                on_state(&state);
                state.did_seek = false;
                continue;
            }
            if wait == Duration::ZERO
                && let Some(m) = cursor.take(self)
            {
                state.current_time_ns = m.log_time_ns;
                sink.push(&m);
            }
            if state.status == Status::Playing
                && last_report.elapsed() >= Duration::from_millis(200)
            {
                last_report = Instant::now();
                on_state(&state);
            }
        }
        sink.close()
    }
}

/// How far before a seek's time the player looks for each channel's newest message.
const SNAPSHOT_WINDOW_NS: u64 = 2_000_000_000;

impl Player {
    /// The newest message of each channel in the [`SNAPSHOT_WINDOW_NS`] up to `t_ns`, in time
    /// order (a channel silent that long shows nothing).
    fn snapshot_at(&self, t_ns: u64) -> Vec<Message> {
        let mut cursor = Cursor::new(self, t_ns.saturating_sub(SNAPSHOT_WINDOW_NS));
        let mut newest: std::collections::BTreeMap<u32, Message> = Default::default();
        while cursor.peek(self).is_some_and(|t| t < t_ns) {
            if let Some(m) = cursor.take(self) {
                newest.insert(m.channel, m);
            }
        }
        let mut out: Vec<Message> = newest.into_values().collect();
        out.sort_by_key(|m| m.log_time_ns);
        out
    }
}

/// The read position: the open chunk's remaining messages and the next chunk to open.
#[derive(Debug)]
struct Cursor {
    buffered: std::collections::VecDeque<Message>,
    next_chunk: usize,
    from_ns: u64,
}

impl Cursor {
    fn new(p: &Player, from_ns: u64) -> Self {
        Self {
            buffered: Default::default(),
            next_chunk: p.chunk_at(from_ns),
            from_ns,
        }
    }

    fn fill(&mut self, p: &Player) {
        while self.buffered.is_empty() && self.next_chunk < p.chunks.len() {
            self.buffered = p.chunk_messages(self.next_chunk, self.from_ns).into();
            self.next_chunk += 1;
        }
    }

    fn peek(&mut self, p: &Player) -> Option<u64> {
        self.fill(p);
        self.buffered.front().map(|m| m.log_time_ns)
    }

    fn take(&mut self, p: &Player) -> Option<Message> {
        self.fill(p);
        self.buffered.pop_front()
    }
}

#[cfg(test)]
mod tests {
    use std::sync::mpsc::channel;
    use std::sync::{Arc, Mutex};

    use serde_json::json;

    use super::*;
    use crate::recording::{ChannelSpec, Recorder, RecorderConfig, SessionInfo};
    use crate::sinks::Note;

    #[derive(Debug, Default, Clone)]
    struct Collect(Arc<Mutex<Vec<(String, u64)>>>, Arc<Mutex<Registry>>);

    impl Sink for Collect {
        fn name(&self) -> &str {
            "collect"
        }
        fn open(&mut self, registry: &Registry) -> anyhow::Result<()> {
            *self.1.lock().expect("lock") = registry.clone();
            Ok(())
        }
        fn push(&mut self, msg: &Message) {
            let topic = self
                .1
                .lock()
                .expect("lock")
                .get(msg.channel)
                .map(|c| c.topic.clone())
                .unwrap_or_default();
            self.0.lock().expect("lock").push((topic, msg.log_time_ns));
        }
        fn note(&mut self, _: &Note) {}
        fn dropped(&self) -> u64 {
            0
        }
        fn close(&mut self) -> anyhow::Result<()> {
            Ok(())
        }
    }

    /// Records 10 s of two channels at 10 Hz (in small chunks), then plays it with the given
    /// commands sent up front; returns the messages played and the states reported.
    fn check(
        commands: Vec<PlaybackCommand>,
        stop_after: usize,
    ) -> (Vec<(String, u64)>, Vec<PlaybackState>) {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("r.mcap");
        let config = RecorderConfig {
            max_chunk_bytes: 2048,
            sync_on_flush: false,
            ..RecorderConfig::default()
        };
        let mut rec = Recorder::create(&path, &SessionInfo::default(), config).expect("create");
        let a = rec
            .add_channel(&ChannelSpec::json("/robot/state", "s", "{}"))
            .expect("a");
        let b = rec
            .add_channel(&ChannelSpec::json("/camera/color", "c", "{}"))
            .expect("b");
        let t0 = Instant::now();
        for i in 0..100u64 {
            let t = 1_000_000_000 + i * 100_000_000;
            rec.write(a, t, b"{}", t0).expect("w");
            rec.write(b, t, b"{}", t0).expect("w");
        }
        rec.finish().expect("finish");
        let player = Player::open(&path).expect("player");
        assert_eq!(player.span_ns(), (1_000_000_000, 10_900_000_000));
        assert_eq!(player.registry().channels().len(), 2);
        let (tx, rx) = channel();
        for c in commands {
            tx.send(c).expect("send");
        }
        let sink = Collect::default();
        let mut out = sink.clone();
        let stop = AtomicBool::new(false);
        let mut states = Vec::new();
        let got = sink.0.clone();
        let mut on_state = |s: &PlaybackState| {
            states.push(s.clone());
            let n = got.lock().expect("lock").len();
            if matches!(s.status, Status::Ended | Status::Paused) || n >= stop_after {
                stop.store(true, Ordering::Relaxed);
            }
        };
        player
            .run(&mut out, &rx, &mut on_state, &stop, 100.0)
            .expect("run");
        let played = sink.0.lock().expect("lock").clone();
        (played, states)
    }

    fn cmd(play: bool, speed: f64, seek_ns: Option<u64>, id: &str) -> PlaybackCommand {
        PlaybackCommand {
            play,
            speed,
            seek_ns,
            request_id: id.into(),
        }
    }

    #[test]
    fn plays_everything_in_time_order() {
        let (played, states) = check(vec![], usize::MAX);
        assert_eq!(played.len(), 200);
        assert!(played.windows(2).all(|w| w[0].1 <= w[1].1));
        assert_eq!(states.last().map(|s| s.status), Some(Status::Ended));
    }

    #[test]
    fn seek_jumps_and_reports() {
        let (played, states) = check(vec![cmd(true, 100.0, Some(8_000_000_000), "s1")], 1000);
        let seek = states.iter().find(|s| s.did_seek).expect("a seek state");
        assert_eq!(seek.request_id, "s1");
        assert_eq!(seek.current_time_ns, 8_000_000_000);
        // Messages played before the seek took effect come first; after it, only t ≥ 8 s.
        let first_after = played
            .iter()
            .position(|(_, t)| *t >= 8_000_000_000)
            .expect("played after the seek");
        assert!(
            played[first_after..]
                .iter()
                .all(|(_, t)| *t >= 8_000_000_000)
        );
        assert_eq!(played.len() - first_after, 2 * 30);
    }

    #[test]
    fn a_seek_while_paused_shows_each_channels_newest_message_there() {
        let (played, _) = check(vec![cmd(false, 1.0, Some(5_000_000_000), "s")], usize::MAX);
        let shown: Vec<&(String, u64)> =
            played.iter().filter(|(_, t)| *t >= 3_000_000_000).collect();
        assert_eq!(
            shown,
            [
                &("/robot/state".to_owned(), 4_900_000_000),
                &("/camera/color".to_owned(), 4_900_000_000)
            ],
            "{played:?}"
        );
    }

    #[test]
    fn pause_stops_the_stream() {
        let (tx_cmds, states_after) = {
            let (played, states) = check(vec![cmd(false, 1.0, None, "p")], usize::MAX);
            (played, states)
        };
        // Paused at once: at most the messages that were due before the command was read.
        assert!(tx_cmds.len() < 200, "{} played", tx_cmds.len());
        assert!(states_after.iter().any(|s| s.status == Status::Paused));
    }

    #[test]
    fn parse_and_frame() {
        let v = json!({"op": "playbackControl", "playbackCommand": 0, "playbackSpeed": 2.0,
            "seekTime": 5, "requestId": "r"});
        assert_eq!(PlaybackCommand::parse(&v), Ok(cmd(true, 2.0, Some(5), "r")));
        for bad in [
            json!({"playbackCommand": 2}),
            json!({"playbackCommand": 0, "playbackSpeed": -1}),
            json!({"playbackCommand": 0, "playbackSpeed": "fast"}),
            json!({"playbackCommand": 1, "seekTime": -5}),
        ] {
            assert!(PlaybackCommand::parse(&bad).is_err(), "{bad}");
        }
        let f = PlaybackState {
            status: Status::Paused,
            current_time_ns: 7,
            speed: 0.5,
            did_seek: true,
            request_id: "ab".into(),
        }
        .frame();
        assert_eq!(f.len(), 1 + 1 + 8 + 4 + 1 + 4 + 2);
        assert_eq!(f[0], 0x05);
        assert_eq!(f[1], 1);
        assert_eq!(&f[2..10], &7u64.to_le_bytes());
        assert_eq!(&f[10..14], &0.5f32.to_le_bytes());
        assert_eq!(f[14], 1);
        assert_eq!(&f[19..], b"ab");
    }
}
