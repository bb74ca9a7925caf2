//! The Foxglove WebSocket sink: the pipeline pushes each message into every subscribed
//! client's latest-value slot for that channel (never a queue), and one writer task per client
//! sends the slots in priority order (state, then maps, then images) at whatever pace that
//! client's link allows. A slow client only loses its own stale values.

pub mod client;
#[cfg(test)]
mod detail_tests;
pub mod frames;
#[cfg(test)]
mod fuzz;
mod pacing;

use std::collections::{BTreeMap, HashMap};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock};

use serde_json::Value;

use super::{Message, Note, Priority, Registry, Sink};
use crate::inbox::Handle;

/// One client's slots and subscriptions, shared by the pipeline side and its writer task.
#[derive(Debug)]
pub struct ClientShared {
    /// Client id (also the pipeline's `ClientId`).
    pub id: u64,
    /// Channel id → subscription id.
    subs: Mutex<HashMap<u32, u32>>,
    /// Latest value per (priority, channel).
    slots: Mutex<BTreeMap<(Priority, u32), Message>>,
    /// Values overwritten before they were sent, per channel.
    dropped: Mutex<HashMap<u32, u64>>,
    /// Wakes the writer.
    notify: tokio::sync::Notify,
    closed: AtomicBool,
    /// Text/control frames for this client (status, replies), sent ahead of data.
    ctrl: tokio::sync::mpsc::Sender<axum::extract::ws::Message>,
    /// Parameter names this client wants updates of.
    param_subs: Mutex<std::collections::HashSet<String>>,
    /// The newest server stamp its heartbeat echoed (0: none yet).
    seen_ns: AtomicU64,
    /// The highest sequence number of our pings that its pongs returned (0: none yet).
    ponged: AtomicU64,
    /// When its last op frame came.
    heard: Mutex<std::time::Instant>,
    /// When a frame to it was last handed to the socket: the peer's TCP is taking our data, so
    /// it is alive even when it sends nothing (tokio's clock, for the paused-clock tests).
    wrote: Mutex<tokio::time::Instant>,
}

impl ClientShared {
    fn new(id: u64, ctrl: tokio::sync::mpsc::Sender<axum::extract::ws::Message>) -> Self {
        Self {
            id,
            ctrl,
            param_subs: Mutex::new(std::collections::HashSet::new()),
            subs: Mutex::new(HashMap::new()),
            slots: Mutex::new(BTreeMap::new()),
            dropped: Mutex::new(HashMap::new()),
            notify: tokio::sync::Notify::new(),
            closed: AtomicBool::new(false),
            seen_ns: AtomicU64::new(0),
            ponged: AtomicU64::new(0),
            heard: Mutex::new(std::time::Instant::now()),
            wrote: Mutex::new(tokio::time::Instant::now()),
        }
    }

    fn mark_wrote(&self) {
        if let Ok(mut w) = self.wrote.lock() {
            *w = tokio::time::Instant::now();
        }
    }

    /// Whether a frame to this client left within `window`.
    fn wrote_within(&self, window: std::time::Duration) -> bool {
        self.wrote.lock().is_ok_and(|w| w.elapsed() < window)
    }

    fn mark_heard(&self) {
        if let Ok(mut h) = self.heard.lock() {
            *h = std::time::Instant::now();
        }
    }

    fn heard_ago_ms(&self) -> Option<f64> {
        self.heard
            .lock()
            .ok()
            .map(|h| h.elapsed().as_secs_f64() * 1e3)
    }

    fn offer(&self, priority: Priority, msg: &Message) {
        let subscribed = self.subs.lock().is_ok_and(|s| s.contains_key(&msg.channel));
        if !subscribed {
            return;
        }
        let replaced = self
            .slots
            .lock()
            .map(|mut s| s.insert((priority, msg.channel), msg.clone()).is_some())
            .unwrap_or(false);
        if replaced && let Ok(mut d) = self.dropped.lock() {
            *d.entry(msg.channel).or_default() += 1;
        }
        self.notify.notify_one();
    }

    /// A pong came with this payload: a sequence number of ours acknowledges what was sent
    /// before that ping (an empty or foreign payload is ignored), and wakes the writer.
    fn pong(&self, payload: &[u8]) {
        if let Ok(seq) = <[u8; 8]>::try_from(payload) {
            self.ponged
                .fetch_max(u64::from_le_bytes(seq), Ordering::SeqCst);
            self.notify.notify_one();
        }
    }

    /// Takes the most urgent pending message with its subscription id.
    fn take_next(&self) -> Option<(u32, Message)> {
        loop {
            let (key, msg) = {
                let mut slots = self.slots.lock().ok()?;
                let key = *slots.keys().next()?;
                let msg = slots.remove(&key)?;
                (key, msg)
            };
            let sub = self.subs.lock().ok()?.get(&key.1).copied();
            if let Some(sub) = sub {
                return Some((sub, msg));
            }
            // Unsubscribed meanwhile: skip it.
        }
    }

    /// Subscribes `sub` to `channel`; false when this client already holds
    /// [`protocol::limits::MAX_SUBSCRIPTIONS`] subscriptions.
    fn subscribe(&self, sub: u32, channel: u32) -> bool {
        let Ok(mut s) = self.subs.lock() else {
            return false;
        };
        if s.len() >= protocol::limits::MAX_SUBSCRIPTIONS && !s.contains_key(&channel) {
            return false;
        }
        s.insert(channel, sub);
        true
    }

    /// Removes a subscription id; returns whether it existed.
    fn unsubscribe(&self, sub: u32) -> bool {
        let Ok(mut s) = self.subs.lock() else {
            return false;
        };
        let before = s.len();
        s.retain(|_, v| *v != sub);
        before != s.len()
    }

    /// Forgets every subscription and pending value (the channels changed under the client).
    fn reset(&self) {
        if let Ok(mut s) = self.subs.lock() {
            s.clear();
        }
        if let Ok(mut s) = self.slots.lock() {
            s.clear();
        }
        if let Ok(mut d) = self.dropped.lock() {
            d.clear();
        }
    }

    fn dropped_by_channel(&self) -> HashMap<u32, u64> {
        self.dropped.lock().map(|d| d.clone()).unwrap_or_default()
    }
}

/// What the clients are shown: the channels and the `serverInfo` metadata. A live session and a
/// replay each have one; [`Hub::switch`] moves every connected client from one to the other.
#[derive(Debug)]
pub struct View {
    /// The channels.
    pub registry: Registry,
    /// `serverInfo` metadata (`mode` is `live` or `replay`).
    pub metadata: Value,
    /// Channel id of the per-client `/link` stats, `u32::MAX` when there is none.
    pub link_channel: u32,
}

impl View {
    fn new(registry: Registry, metadata: Value) -> Arc<Self> {
        let link_channel = registry.by_topic("/link").map_or(u32::MAX, |c| c.id);
        Arc::new(Self {
            registry,
            metadata,
            link_channel,
        })
    }

    /// Whether this view replays a recording.
    pub fn is_replay(&self) -> bool {
        self.metadata.get("mode").and_then(Value::as_str) == Some("replay")
    }
}

/// The shared state of the WebSocket side: the current view, the clients, the pipeline handle.
#[derive(Debug)]
pub struct Hub {
    /// The pipeline.
    pub handle: Handle,
    /// Session id.
    pub session_id: String,
    /// Default camera quality ceiling for new clients.
    pub camera_quality: u8,
    view: RwLock<Arc<View>>,
    clients: Mutex<Vec<Arc<ClientShared>>>,
    next_id: AtomicU64,
    latest_time_ns: AtomicU64,
    dropped_total: AtomicU64,
}

impl Hub {
    /// A hub over a registry.
    pub fn new(registry: Registry, handle: Handle, metadata: Value) -> Arc<Self> {
        let session_id = format!("{:016x}", rand::random::<u64>());
        Arc::new(Self {
            handle,
            session_id,
            camera_quality: 70,
            view: RwLock::new(View::new(registry, metadata)),
            clients: Mutex::new(Vec::new()),
            next_id: AtomicU64::new(1),
            latest_time_ns: AtomicU64::new(0),
            dropped_total: AtomicU64::new(0),
        })
    }

    /// The current channels and metadata.
    pub fn view(&self) -> Arc<View> {
        match self.view.read() {
            Ok(v) => v.clone(),
            Err(poisoned) => poisoned.into_inner().clone(),
        }
    }

    /// Moves every client to new channels and metadata: each gets `unadvertise` for the old
    /// channels, a new `serverInfo` and `advertise`, and loses its subscriptions and pending
    /// values (it subscribes again, as after connecting). A client whose control queue is full
    /// is closed rather than left on the old channels; it reconnects into the new view.
    /// The caller makes sure nothing pushes old-view messages after this call.
    pub fn switch(&self, registry: Registry, metadata: Value) {
        let new = View::new(registry, metadata);
        let old = match self.view.write() {
            Ok(mut v) => std::mem::replace(&mut *v, new.clone()),
            Err(poisoned) => std::mem::replace(&mut *poisoned.into_inner(), new.clone()),
        };
        self.latest_time_ns.store(0, Ordering::Relaxed);
        let gone: Vec<u32> = old.registry.channels().iter().map(|c| c.id).collect();
        let frames = [
            frames::unadvertise(&gone),
            frames::server_info(&new.metadata, &self.session_id),
            frames::advertise(&new.registry),
        ];
        let clients = self.clients.lock().map(|c| c.clone()).unwrap_or_default();
        for c in clients {
            c.reset();
            let sent = frames.iter().all(|f| {
                c.ctrl
                    .try_send(axum::extract::ws::Message::text(f.clone()))
                    .is_ok()
            });
            if !sent {
                c.closed.store(true, Ordering::SeqCst);
            }
            c.notify.notify_one();
        }
    }

    /// Adds a client; the returned [`Membership`] removes it again when dropped, however its
    /// connection task ends (a panic included), so no lease is left to a ghost.
    pub(crate) fn join(
        self: &Arc<Self>,
    ) -> (
        Arc<ClientShared>,
        tokio::sync::mpsc::Receiver<axum::extract::ws::Message>,
        Membership,
    ) {
        let id = self.next_id.fetch_add(1, Ordering::SeqCst);
        let (tx, rx) = tokio::sync::mpsc::channel(protocol::limits::CONTROL_QUEUE_FRAMES);
        let c = Arc::new(ClientShared::new(id, tx));
        if let Ok(mut cs) = self.clients.lock() {
            cs.push(c.clone());
        }
        let membership = Membership {
            hub: self.clone(),
            id,
        };
        (c, rx, membership)
    }

    /// Sends `parameterValues` to every client subscribed to one of these parameters.
    fn broadcast_parameters(&self, values: &[(String, Value)]) {
        let clients = self.clients.lock().map(|c| c.clone()).unwrap_or_default();
        for c in clients {
            let mine: Vec<(String, Value)> = c
                .param_subs
                .lock()
                .map(|s| {
                    values
                        .iter()
                        .filter(|(n, _)| s.contains(n))
                        .cloned()
                        .collect()
                })
                .unwrap_or_default();
            if !mine.is_empty() {
                let _ =
                    c.ctrl
                        .try_send(axum::extract::ws::Message::text(frames::parameter_values(
                            &mine, None,
                        )));
            }
        }
    }

    /// Sends a text frame to one client, ahead of its data; false when it is gone or its
    /// control queue is full.
    pub fn tell_client(&self, id: u64, text: String) -> bool {
        let client = self
            .clients
            .lock()
            .ok()
            .and_then(|cs| cs.iter().find(|c| c.id == id).cloned());
        client.is_some_and(|c| {
            c.ctrl
                .try_send(axum::extract::ws::Message::text(text))
                .is_ok()
        })
    }

    fn leave(&self, id: u64) {
        if let Ok(mut cs) = self.clients.lock() {
            if let Some(c) = cs.iter().find(|c| c.id == id) {
                let d: u64 = c.dropped_by_channel().values().sum();
                self.dropped_total.fetch_add(d, Ordering::Relaxed);
                c.closed.store(true, Ordering::SeqCst);
                c.notify.notify_one();
            }
            cs.retain(|c| c.id != id);
        }
    }

    /// Number of connected clients.
    pub fn client_count(&self) -> usize {
        self.clients.lock().map(|c| c.len()).unwrap_or(0)
    }

    fn fanout(&self, msg: &Message) {
        self.latest_time_ns
            .fetch_max(msg.log_time_ns, Ordering::Relaxed);
        let view = self.view();
        let Some(spec) = view.registry.get(msg.channel) else {
            return;
        };
        let clients = self.clients.lock().map(|c| c.clone()).unwrap_or_default();
        for c in clients {
            c.offer(spec.priority, msg);
        }
    }
}

impl Hub {
    /// Whether this session replays a recording now (its `serverInfo` metadata says so).
    pub fn is_replay(&self) -> bool {
        self.view().is_replay()
    }

    /// Sends a binary frame (replay's PlaybackState) to every client, ahead of data.
    pub fn broadcast_binary(&self, frame: &bytes::Bytes) {
        let clients = self.clients.lock().map(|c| c.clone()).unwrap_or_default();
        for c in clients {
            let _ = c
                .ctrl
                .try_send(axum::extract::ws::Message::Binary(frame.clone()));
        }
    }

    /// Sets the session clock (replay moves it backwards on a seek).
    pub fn set_time_ns(&self, t_ns: u64) {
        self.latest_time_ns.store(t_ns, Ordering::Relaxed);
    }
}

/// A client's place in the hub: dropping it (at the end of its connection task, or while a
/// panic unwinds it) removes the client and tells the pipeline it disconnected, which drops
/// its lease and pauses a running mission it controlled.
#[derive(Debug)]
pub struct Membership {
    hub: Arc<Hub>,
    id: u64,
}

impl Drop for Membership {
    fn drop(&mut self) {
        self.hub.leave(self.id);
        self.hub.handle.tell(self.id, protocol::Op::Disconnected);
    }
}

/// The [`Sink`] face of the hub, owned by the pipeline.
#[derive(Debug)]
pub struct WsSink {
    hub: Arc<Hub>,
}

impl WsSink {
    /// A sink feeding the hub's clients.
    pub fn new(hub: Arc<Hub>) -> Self {
        Self { hub }
    }
}

impl Sink for WsSink {
    fn name(&self) -> &str {
        "websocket"
    }

    fn open(&mut self, _registry: &Registry) -> anyhow::Result<()> {
        Ok(())
    }

    fn push(&mut self, msg: &Message) {
        self.hub.fanout(msg);
    }

    fn note(&mut self, note: &Note) {
        if let Note::Takeover {
            from_client, by, ..
        } = note
        {
            let text = format!(
                "control taken over by {by}: you are a viewer now (a running mission was paused)"
            );
            self.hub.tell_client(*from_client, frames::status(1, &text));
        }
    }

    fn dropped(&self) -> u64 {
        let live: u64 = self
            .hub
            .clients
            .lock()
            .map(|cs| {
                cs.iter()
                    .map(|c| c.dropped_by_channel().values().sum::<u64>())
                    .sum()
            })
            .unwrap_or(0);
        live + self.hub.dropped_total.load(Ordering::Relaxed)
    }

    fn close(&mut self) -> anyhow::Result<()> {
        let clients = self
            .hub
            .clients
            .lock()
            .map(|c| c.clone())
            .unwrap_or_default();
        for c in clients {
            c.closed.store(true, Ordering::SeqCst);
            c.notify.notify_one();
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_panicking_connection_task_still_leaves() {
        let (handle, rx) = Handle::new();
        let hub = Hub::new(
            Registry::default(),
            handle,
            serde_json::json!({"mode": "live"}),
        );
        let h = hub.clone();
        let task = tokio::spawn(async move {
            let (_shared, _ctrl, _membership) = h.join();
            assert_eq!(h.client_count(), 1);
            panic!("a bug in a connection task");
        });
        assert!(task.await.is_err_and(|e| e.is_panic()));
        assert_eq!(hub.client_count(), 0);
        let ops: Vec<protocol::Op> = rx.try_iter().map(|r| r.op).collect();
        assert!(
            ops.iter()
                .any(|op| matches!(op, protocol::Op::Disconnected)),
            "{ops:?}"
        );
    }
}
