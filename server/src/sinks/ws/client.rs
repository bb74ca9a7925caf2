//! One WebSocket connection: a reader that parses the client's ops (bad input gets a `status`
//! error and changes nothing) and a writer that drains the client's latest-value slots in
//! priority order, adapting camera quality to what the link carries and giving the maps in the
//! form the client asked for (`map_detail`).

use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};
use std::time::{Duration, Instant};

use axum::extract::ws::{CloseFrame, Message as WsMsg, WebSocket};
use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio::sync::mpsc;

use super::frames::{self, ClientBinary};
use super::pacing::{InFlight, PlanPacer};
use super::{ClientShared, Hub};
use crate::sinks::{Message, Priority};
use protocol::map_detail::MapDetail;
use protocol::{Op, Reply};

/// Largest client frame we accept.
pub const MAX_CLIENT_FRAME: usize = protocol::limits::MAX_CLIENT_FRAME_BYTES;

/// Serves one upgraded connection until it closes.
pub async fn serve(hub: Arc<Hub>, socket: WebSocket, name: Option<String>) {
    let (tx, rx) = socket.split();
    serve_split(hub, tx, rx, name).await;
}

/// Serves a connection given as its two halves (a socket's, or a test's channels).
pub(super) async fn serve_split<T, R>(hub: Arc<Hub>, tx: T, mut rx: R, name: Option<String>)
where
    T: futures_util::Sink<WsMsg> + Unpin + Send + 'static,
    R: futures_util::Stream<Item = Result<WsMsg, axum::Error>> + Unpin,
{
    let (shared, ctrl_rx, membership) = hub.join();
    let id = shared.id;
    let name = name
        .filter(|n| !n.is_empty() && n.chars().count() <= protocol::limits::MAX_NAME_CHARS)
        .unwrap_or_else(|| format!("client-{id}"));
    hub.handle.tell(id, Op::Connected(name.clone()));
    let quality = Arc::new(AtomicU8::new(hub.camera_quality));
    let detail = Arc::new(AtomicU8::new(MapDetail::Full as u8));
    let ctrl = shared.ctrl.clone();
    let view = hub.view();
    let _ = ctrl.try_send(WsMsg::text(frames::server_info(
        &view.metadata,
        &hub.session_id,
    )));
    let _ = ctrl.try_send(WsMsg::text(frames::advertise(&view.registry)));
    drop(view);
    let _ = ctrl.try_send(WsMsg::text(frames::advertise_services()));
    let mut writer = tokio::spawn(write_loop(
        hub.clone(),
        shared.clone(),
        tx,
        ctrl_rx,
        quality.clone(),
        detail.clone(),
        name.clone(),
    ));
    let mut reader = Reader {
        hub: hub.clone(),
        shared: shared.clone(),
        quality,
        detail,
        client_channels: std::collections::HashMap::new(),
        last_activity: Instant::now() - Duration::from_secs(1),
    };
    loop {
        // A writer that ended (its link failed, or it panicked) ends the connection too.
        let read_timeout = Duration::from_millis(protocol::limits::READ_TIMEOUT_MS);
        let frame = tokio::select! {
            f = tokio::time::timeout(read_timeout, rx.next()) => f,
            _ = &mut writer => break,
        };
        let Ok(frame) = frame else {
            // Nothing from the client for the read timeout, but our frames still leave: its TCP
            // takes them, so the link is slow, not dead (a pong can wait behind megabytes in
            // its receive buffer). A half-open link takes nothing once the send buffer is full
            // (64 KiB), and the kernel's user timeout closes the socket too.
            if shared.wrote_within(read_timeout) {
                continue;
            }
            // Nothing at all (not even a pong to our pings) and nothing taken: a half-open
            // link. Closing it drops the client's lease, so no ghost keeps control.
            let _ = ctrl.try_send(WsMsg::Close(Some(CloseFrame {
                code: 1001,
                reason: "no frame from the client within the read timeout".into(),
            })));
            break;
        };
        let Some(frame) = frame else { break };
        // Pings and pongs prove the socket, not the operator: only ops count for the deadman.
        if matches!(frame, Ok(WsMsg::Text(_) | WsMsg::Binary(_))) {
            reader.activity();
        }
        match frame {
            Ok(WsMsg::Text(t)) => reader.on_text(t.as_str()).await,
            Ok(WsMsg::Binary(b)) => reader.on_binary(&b).await,
            Ok(WsMsg::Close(_)) => break,
            Ok(WsMsg::Pong(p)) => shared.pong(&p),
            Ok(_) => {}
            Err(e) => {
                let text = e.to_string();
                let too_big = text.contains("Space limit") || text.contains("too long");
                if too_big {
                    let _ = ctrl
                        .send(WsMsg::Close(Some(CloseFrame {
                            code: 1009,
                            reason: "client frame over 1 MiB".into(),
                        })))
                        .await;
                }
                break;
            }
        }
    }
    drop(membership);
    // Give the writer a moment to flush a close frame, then stop it.
    if !writer.is_finished()
        && tokio::time::timeout(Duration::from_millis(500), &mut writer)
            .await
            .is_err()
    {
        // A writer stuck on a dead link would hold the socket until the kernel gave up.
        writer.abort();
    }
}

pub(super) struct Reader {
    pub(super) hub: Arc<Hub>,
    pub(super) shared: Arc<ClientShared>,
    pub(super) quality: Arc<AtomicU8>,
    /// This client's `map_detail`, as a [`MapDetail`] discriminant.
    pub(super) detail: Arc<AtomicU8>,
    /// The client's advertised channels: id → topic.
    pub(super) client_channels: std::collections::HashMap<u64, String>,
    pub(super) last_activity: Instant,
}

impl Reader {
    fn activity(&mut self) {
        self.shared.mark_heard();
        if self.last_activity.elapsed() > Duration::from_millis(100) {
            self.last_activity = Instant::now();
            self.hub.handle.tell(self.shared.id, Op::Activity);
        }
    }

    fn send(&self, text: String) {
        let _ = self.shared.ctrl.try_send(WsMsg::text(text));
    }

    /// Sends an answer the client waits for (a service reply, parameter values): it waits for
    /// room in a full control queue, and past [`protocol::limits::REPLY_WAIT_MS`] closes the
    /// connection instead of dropping the answer silently.
    async fn answer(&self, frame: WsMsg) {
        deliver(&self.shared, frame).await;
    }

    fn error(&self, message: &str) {
        self.send(frames::status(2, message));
    }

    pub(super) async fn on_text(&mut self, text: &str) {
        let v: Value = match serde_json::from_str(text) {
            Ok(v) => v,
            Err(e) => return self.error(&format!("malformed JSON: {e}")),
        };
        let Some(op) = v.get("op").and_then(Value::as_str) else {
            return self.error("a text frame must be a JSON object with a string `op`");
        };
        match op {
            "subscribe" => self.subscribe(&v),
            "unsubscribe" => {
                let ids = v.get("subscriptionIds").and_then(Value::as_array);
                let Some(ids) = ids else {
                    return self.error("unsubscribe: expected `subscriptionIds`: [ids]");
                };
                for id in ids {
                    let ok = id
                        .as_u64()
                        .and_then(|i| u32::try_from(i).ok())
                        .is_some_and(|i| self.shared.unsubscribe(i));
                    if !ok {
                        self.send(frames::status(
                            1,
                            &format!("unsubscribe: no subscription {id}"),
                        ));
                    }
                }
            }
            "getParameters" => {
                let names = string_list(v.get("parameterNames"));
                let reply = self
                    .hub
                    .handle
                    .ask(self.shared.id, Op::GetParameters(names))
                    .await;
                match reply {
                    Reply::Parameters(mut ps) => {
                        for (n, val) in &mut ps {
                            if n == "camera_quality" {
                                *val = json!(self.quality.load(Ordering::Relaxed));
                            }
                            if n == "map_detail" {
                                *val = json!(detail_of(&self.detail).as_str());
                            }
                        }
                        self.answer(WsMsg::text(frames::parameter_values(&ps, v.get("id"))))
                            .await;
                    }
                    other => self.error(&reply_error(&other)),
                }
            }
            "setParameters" => self.set_parameters(&v).await,
            "subscribeParameterUpdates" | "unsubscribeParameterUpdates" => {
                let mut names = string_list(v.get("parameterNames"));
                if names.is_empty() {
                    names = protocol::PARAMETERS
                        .iter()
                        .map(|p| p.name.to_owned())
                        .collect();
                }
                // Only the table's names are kept, so the set stays bounded by the table.
                let unknown: Vec<String> = names
                    .iter()
                    .filter(|n| protocol::params::spec(n).is_err())
                    .cloned()
                    .collect();
                if let Ok(mut s) = self.shared.param_subs.lock() {
                    for n in names {
                        if op == "subscribeParameterUpdates" {
                            if protocol::params::spec(&n).is_ok() {
                                s.insert(n);
                            }
                        } else {
                            s.remove(&n);
                        }
                    }
                }
                if !unknown.is_empty() {
                    self.error(&format!("{op}: unknown parameters {unknown:?}"));
                }
            }
            // The spec names the client's op `advertise`; older consoles sent `clientAdvertise`.
            "advertise" | "clientAdvertise" => {
                let chans = v.get("channels").and_then(Value::as_array);
                let Some(chans) = chans else {
                    return self.error("clientAdvertise: expected `channels`: [...]");
                };
                for c in chans {
                    match c.get("id").and_then(Value::as_u64) {
                        Some(id)
                            if self.client_channels.len()
                                >= protocol::limits::MAX_CLIENT_CHANNELS
                                && !self.client_channels.contains_key(&id) =>
                        {
                            return self.error(&format!(
                                "advertise: at most {} client channels per connection",
                                protocol::limits::MAX_CLIENT_CHANNELS
                            ));
                        }
                        Some(id) => {
                            let topic = c.get("topic").and_then(Value::as_str).unwrap_or("");
                            self.client_channels.insert(id, topic.to_owned());
                        }
                        None => self.error("clientAdvertise: a channel needs a numeric `id`"),
                    }
                }
            }
            "clientUnadvertise" => {
                for id in v
                    .get("channelIds")
                    .and_then(Value::as_array)
                    .into_iter()
                    .flatten()
                {
                    if let Some(id) = id.as_u64() {
                        self.client_channels.remove(&id);
                    }
                }
            }
            "ping" => self.send(json!({"op": "pong", "t": v.get("t")}).to_string()),
            "playbackControl" if self.hub.is_replay() => {
                let op = Op::Service(protocol::ops::PLAYBACK_SERVICE.into(), v);
                if let Reply::Error(e) = self.hub.handle.ask(self.shared.id, op).await {
                    self.error(&e);
                }
            }
            "playbackControl" => {
                self.error("playbackControl: this session is live, not a replay");
            }
            other => self.error(&format!("unknown op {other:?}")),
        }
    }

    fn subscribe(&self, v: &Value) {
        let subs = v.get("subscriptions").and_then(Value::as_array);
        let Some(subs) = subs else {
            return self.error("subscribe: expected `subscriptions`: [{id, channelId}]");
        };
        for s in subs {
            let id = s
                .get("id")
                .and_then(Value::as_u64)
                .and_then(|i| u32::try_from(i).ok());
            let ch = s
                .get("channelId")
                .and_then(Value::as_u64)
                .and_then(|i| u32::try_from(i).ok());
            match (id, ch) {
                (Some(id), Some(ch)) if self.hub.view().registry.get(ch).is_some() => {
                    if !self.shared.subscribe(id, ch) {
                        return self.error(&format!(
                            "subscribe: at most {} subscriptions per connection",
                            protocol::limits::MAX_SUBSCRIPTIONS
                        ));
                    }
                }
                (Some(_), Some(ch)) => {
                    self.error(&format!("subscribe: unknown channel {ch}"));
                }
                _ => self.error(&format!(
                    "subscribe: each subscription needs numeric `id` and `channelId`, got {s}"
                )),
            }
        }
    }

    async fn set_parameters(&self, v: &Value) {
        let Some(list) = v.get("parameters").and_then(Value::as_array) else {
            return self.error("setParameters: expected `parameters`: [{name, value}]");
        };
        let mut shared_params = Vec::new();
        let mut quality = None;
        let mut detail = None;
        for p in list {
            let Some(name) = p.get("name").and_then(Value::as_str) else {
                return self.error("setParameters: each parameter needs a string `name`");
            };
            let value = p.get("value").cloned().unwrap_or(Value::Null);
            // The per-client parameters are this connection's own; the pipeline never sees them.
            if name == "camera_quality" || name == "map_detail" {
                match protocol::params::spec(name).and_then(|s| s.validate(&value)) {
                    Ok(protocol::ParamValue::Integer(q)) => quality = u8::try_from(q).ok(),
                    Ok(protocol::ParamValue::Text(d)) => detail = Some(MapDetail::parse(d)),
                    Ok(_) => {}
                    Err(e) => return self.error(&e.to_string()),
                }
            } else {
                shared_params.push((name.to_owned(), value));
            }
        }
        let mut accepted = Vec::new();
        if !shared_params.is_empty() {
            match self
                .hub
                .handle
                .ask(self.shared.id, Op::SetParameters(shared_params))
                .await
            {
                Reply::Parameters(ps) => accepted = ps,
                other => return self.error(&reply_error(&other)),
            }
        }
        if let Some(q) = quality {
            self.quality.store(q, Ordering::Relaxed);
            accepted.push(("camera_quality".into(), json!(q)));
        }
        if let Some(d) = detail {
            self.detail.store(d as u8, Ordering::Relaxed);
            accepted.push(("map_detail".into(), json!(d.as_str())));
        }
        self.answer(WsMsg::text(frames::parameter_values(
            &accepted,
            v.get("id"),
        )))
        .await;
        let others: Vec<(String, Value)> = accepted
            .into_iter()
            .filter(|(n, _)| n != "camera_quality" && n != "map_detail")
            .collect();
        if !others.is_empty() {
            self.hub.broadcast_parameters(&others);
        }
    }

    pub(super) async fn on_binary(&mut self, b: &[u8]) {
        match frames::parse_client_binary(b) {
            Err(e) => self.error(&e),
            Ok(ClientBinary::Message(ch, payload)) => {
                match self.client_channels.get(&u64::from(ch)) {
                    None => self.error(&format!(
                        "ClientMessageData on channel {ch}, which this client has not advertised"
                    )),
                    Some(topic) if topic == HEARTBEAT_TOPIC => {
                        if let Some(t_ns) = heartbeat_seen_ns(payload) {
                            self.shared.seen_ns.store(t_ns, Ordering::Relaxed);
                            self.hub.handle.tell(self.shared.id, Op::Seen(t_ns));
                        }
                    }
                    Some(_) => {}
                }
            }
            Ok(ClientBinary::ServiceCall(sid, cid, enc, payload)) => {
                let fail = |m: &str| WsMsg::text(frames::service_failure(sid, cid, m));
                let answer = match service_request(sid, enc, payload) {
                    Err(m) => fail(&m),
                    Ok((name, req)) => {
                        let reply = self
                            .hub
                            .handle
                            .ask(self.shared.id, Op::Service(name.to_owned(), req))
                            .await;
                        match reply {
                            Reply::Service(Ok(resp)) => {
                                WsMsg::Binary(frames::service_response(sid, cid, &resp))
                            }
                            Reply::Service(Err(m)) => fail(&m),
                            other => fail(&reply_error(&other)),
                        }
                    }
                };
                self.answer(answer).await;
            }
        }
    }
}

/// The console's heartbeat topic: JSON `{t_ms, seen_ns?}`.
pub const HEARTBEAT_TOPIC: &str = "/console/heartbeat";

/// The `seen_ns` of a heartbeat (a number or a decimal string): the newest server stamp the
/// console has shown.
fn heartbeat_seen_ns(payload: &[u8]) -> Option<u64> {
    let v: Value = serde_json::from_slice(payload).ok()?;
    let seen = v.get("seen_ns")?;
    seen.as_u64()
        .or_else(|| seen.as_str().and_then(|s| s.parse().ok()))
        .or_else(|| {
            seen.as_f64()
                .filter(|x| x.is_finite() && *x >= 0.0)
                .map(|x| x as u64)
        })
}

/// The service name and JSON request of a ServiceCallRequest, or why it is refused.
fn service_request(sid: u32, enc: &str, payload: &[u8]) -> Result<(&'static str, Value), String> {
    let Some(name) = frames::service_name(sid) else {
        return Err(format!("unknown service id {sid}"));
    };
    if enc != "json" {
        return Err(format!(
            "{name}: request encoding must be json, got {enc:?}"
        ));
    }
    if payload.iter().all(u8::is_ascii_whitespace) {
        return Ok((name, json!({})));
    }
    serde_json::from_slice(payload)
        .map(|v| (name, v))
        .map_err(|e| format!("{name}: malformed JSON request: {e}"))
}

/// Queues an answer the client waits for, waiting up to [`protocol::limits::REPLY_WAIT_MS`]
/// for room; a client whose queue stays full that long is closed, so its answer is never lost
/// without a trace. Returns whether the answer was queued.
async fn deliver(shared: &ClientShared, frame: WsMsg) -> bool {
    let wait = Duration::from_millis(protocol::limits::REPLY_WAIT_MS);
    let queued = matches!(
        tokio::time::timeout(wait, shared.ctrl.send(frame)).await,
        Ok(Ok(()))
    );
    if !queued {
        shared.closed.store(true, Ordering::SeqCst);
        shared.notify.notify_one();
    }
    queued
}

fn string_list(v: Option<&Value>) -> Vec<String> {
    v.and_then(Value::as_array)
        .map(|a| {
            a.iter()
                .filter_map(|s| s.as_str().map(str::to_owned))
                .collect()
        })
        .unwrap_or_default()
}

fn reply_error(r: &Reply) -> String {
    match r {
        Reply::Error(e) => e.clone(),
        Reply::Service(Err(e)) => e.clone(),
        other => format!("unexpected reply {other:?}"),
    }
}

/// Per-client link statistics and camera adaptation state.
struct LinkStats {
    window_start: Instant,
    bytes: u64,
    images: u32,
    image_drops_seen: u64,
    quality: u8,
    sent_bytes_per_s: f64,
    camera_fps: f64,
}

/// Sends one frame; whether it went (a frame that went marks the client's link as alive).
async fn send<T: futures_util::Sink<WsMsg> + Unpin>(
    tx: &mut T,
    shared: &ClientShared,
    m: WsMsg,
) -> bool {
    let sent = tx.send(m).await.is_ok();
    if sent {
        shared.mark_wrote();
    }
    sent
}

async fn write_loop<T: futures_util::Sink<WsMsg> + Unpin>(
    hub: Arc<Hub>,
    shared: Arc<ClientShared>,
    mut tx: T,
    mut ctrl: mpsc::Receiver<WsMsg>,
    ceiling: Arc<AtomicU8>,
    detail: Arc<AtomicU8>,
    name: String,
) {
    let mut stats = LinkStats {
        window_start: Instant::now(),
        bytes: 0,
        images: 0,
        image_drops_seen: 0,
        quality: ceiling.load(Ordering::Relaxed),
        sent_bytes_per_s: 0.0,
        camera_fps: 0.0,
    };
    let mut last_time_sent = 0_u64;
    let mut plans = PlanPacer::default();
    let mut in_flight = InFlight::default();
    let mut ticks = 0_u64;
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        // Control frames (replies, status) always go first.
        while let Ok(m) = ctrl.try_recv() {
            let is_close = matches!(m, WsMsg::Close(_));
            if !send(&mut tx, &shared, m).await || is_close {
                return;
            }
        }
        if shared.closed.load(Ordering::SeqCst) {
            let _ = tx.close().await;
            return;
        }
        let detail_now = detail_of(&detail);
        // A link that has not acknowledged IN_FLIGHT_BYTES gets nothing more until it does:
        // the slots keep each channel's newest value, and state goes first when room opens.
        let full = in_flight.full(shared.ponged.load(Ordering::SeqCst));
        let next = loop {
            if full {
                break None;
            }
            if let Some(plan) = plans.take_due() {
                break Some(plan);
            }
            match shared.take_next() {
                Some((sub, msg))
                    if detail_now != MapDetail::Full && is_topic(&hub, &msg, "/mppi/plan") =>
                {
                    // A light client gets the newest plan at most every PLAN_MIN_INTERVAL_MS;
                    // one that comes sooner waits (replaced by a newer one), never dropped.
                    plans.held = Some((sub, msg));
                }
                other => break other,
            }
        };
        if let Some((sub, msg)) = next {
            // A Time frame ahead of data every 100 ms of log time, and at once when the clock
            // went back (a replay's seek, a switch between live and replay).
            if msg.log_time_ns >= last_time_sent + 100_000_000 || msg.log_time_ns < last_time_sent {
                last_time_sent = msg.log_time_ns;
                if !send(
                    &mut tx,
                    &shared,
                    WsMsg::Binary(frames::time(msg.log_time_ns)),
                )
                .await
                {
                    return;
                }
            }
            let frame = encode_for_client(&hub, &msg, sub, &mut stats, &ceiling, detail_now).await;
            stats.bytes += frame.len() as u64;
            let ping = in_flight.sent(frame.len());
            if !send(&mut tx, &shared, WsMsg::Binary(frame)).await {
                return;
            }
            if let Some(ping) = ping
                && !send(&mut tx, &shared, WsMsg::Ping(ping)).await
            {
                return;
            }
            if stats.window_start.elapsed() >= Duration::from_secs(1) {
                adapt(&hub, &shared, &mut stats, &ceiling);
            }
            continue;
        }
        // A full link waits for a pong (which wakes it), not for the held plan's time: a timer
        // already due would spin the loop.
        let plan_due = if full {
            None
        } else {
            plans.due_at(tokio::time::Instant::now())
        };
        tokio::select! {
            () = shared.notify.notified() => {}
            () = tokio::time::sleep_until(plan_due.unwrap_or_else(tokio::time::Instant::now)),
                if plan_due.is_some() => {}
            m = ctrl.recv() => match m {
                None => return,
                Some(m) => {
                    let is_close = matches!(m, WsMsg::Close(_));
                    if !send(&mut tx, &shared, m).await || is_close {
                        return;
                    }
                }
            },
            _ = tick.tick() => {
                ticks += 1;
                // A ping every third of the read timeout: a live browser answers with a pong
                // (which keeps the reader's timeout from firing); a half-open link does not.
                let ping_every = (protocol::limits::READ_TIMEOUT_MS / 3000).max(1);
                if ticks.is_multiple_of(ping_every)
                    && !send(&mut tx, &shared, WsMsg::Ping(bytes::Bytes::new())).await
                {
                    return;
                }
                adapt(&hub, &shared, &mut stats, &ceiling);
                let link_channel = hub.view().link_channel;
                let subscribed = shared.subs.lock().ok()
                    .and_then(|s| s.get(&link_channel).copied());
                if let Some(sub) = subscribed {
                    let v = link_json(&hub, &shared, &stats, &name);
                    let t = hub.latest_time_ns.load(Ordering::Relaxed);
                    let data = frames::message_data(sub, t, v.to_string().as_bytes());
                    if !send(&mut tx, &shared, WsMsg::Binary(data)).await {
                        return;
                    }
                }
            }
        }
    }
}

fn detail_of(a: &AtomicU8) -> MapDetail {
    match a.load(Ordering::Relaxed) {
        x if x == MapDetail::Compact as u8 => MapDetail::Compact,
        x if x == MapDetail::Low as u8 => MapDetail::Low,
        _ => MapDetail::Full,
    }
}

fn is_topic(hub: &Hub, msg: &Message, topic: &str) -> bool {
    hub.view()
        .registry
        .get(msg.channel)
        .is_some_and(|c| c.topic == topic)
}

async fn encode_for_client(
    hub: &Hub,
    msg: &Message,
    sub: u32,
    stats: &mut LinkStats,
    ceiling: &AtomicU8,
    detail: MapDetail,
) -> bytes::Bytes {
    let is_image = hub
        .view()
        .registry
        .get(msg.channel)
        .is_some_and(|c| c.priority == Priority::Image);
    if is_image {
        stats.images += 1;
    }
    match &msg.variants {
        Some(v) if !is_image => {
            let light = (detail != MapDetail::Full)
                .then(|| v.at_detail(detail))
                .flatten();
            frames::message_data(sub, msg.log_time_ns, light.as_deref().unwrap_or(&msg.data))
        }
        Some(v) => {
            // A JPEG encode takes milliseconds: keep it off the async workers, so that one
            // client's quality step never delays another client's frames.
            let q = stats.quality.min(ceiling.load(Ordering::Relaxed));
            let v = v.clone();
            let payload = tokio::task::spawn_blocking(move || v.at_quality(q))
                .await
                .unwrap_or_else(|_| msg.data.clone());
            frames::message_data(sub, msg.log_time_ns, &payload)
        }
        None => frames::message_data(sub, msg.log_time_ns, &msg.data),
    }
}

/// Once a second: measure the link and adapt the camera quality. Images overwritten before
/// they could be sent mean the link is full: lower the quality (the frame rate already drops
/// with the overwritten slots); a clean second lets it climb back to the ceiling.
fn adapt(hub: &Hub, shared: &ClientShared, stats: &mut LinkStats, ceiling: &AtomicU8) {
    let secs = stats.window_start.elapsed().as_secs_f64().max(1e-3);
    stats.sent_bytes_per_s = stats.bytes as f64 / secs;
    stats.camera_fps = f64::from(stats.images) / secs;
    let view = hub.view();
    let image_drops: u64 = shared
        .dropped_by_channel()
        .iter()
        .filter(|(ch, _)| {
            view.registry
                .get(**ch)
                .is_some_and(|c| c.priority == Priority::Image)
        })
        .map(|(_, n)| n)
        .sum();
    let new_drops = image_drops.saturating_sub(stats.image_drops_seen);
    stats.image_drops_seen = image_drops;
    let top = ceiling.load(Ordering::Relaxed);
    stats.quality = if new_drops > 0 {
        stats.quality.saturating_sub(15).max(10)
    } else {
        stats.quality.saturating_add(5).min(top)
    };
    stats.window_start = Instant::now();
    stats.bytes = 0;
    stats.images = 0;
}

fn link_json(hub: &Hub, shared: &ClientShared, stats: &LinkStats, name: &str) -> Value {
    let dropped: serde_json::Map<String, Value> = shared
        .dropped_by_channel()
        .into_iter()
        .filter_map(|(ch, n)| {
            hub.view()
                .registry
                .get(ch)
                .map(|c| (c.topic.clone(), json!(n)))
        })
        .collect();
    // The link as the robot sees it: how long ago this client's last op came, and how far
    // behind the session's clock the newest stamp it echoed is (source time).
    let seen = shared.seen_ns.load(Ordering::Relaxed);
    let echo_lag_ms = (seen > 0).then(|| {
        hub.latest_time_ns
            .load(Ordering::Relaxed)
            .saturating_sub(seen) as f64
            * 1e-6
    });
    json!({"you": name, "client_id": shared.id, "sent_bytes_per_s": stats.sent_bytes_per_s,
           "dropped": dropped, "camera_quality": stats.quality, "camera_fps": stats.camera_fps,
           "uplink_age_ms": shared.heard_ago_ms(), "echo_lag_ms": echo_lag_ms})
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_heartbeat_echo_is_read_as_a_number_or_a_string() {
        assert_eq!(
            heartbeat_seen_ns(br#"{"t_ms": 1, "seen_ns": "1500000000"}"#),
            Some(1_500_000_000)
        );
        assert_eq!(heartbeat_seen_ns(br#"{"seen_ns": 42}"#), Some(42));
        assert_eq!(heartbeat_seen_ns(br#"{"t_ms": 1}"#), None);
        assert_eq!(heartbeat_seen_ns(br#"{"seen_ns": -1}"#), None);
        assert_eq!(heartbeat_seen_ns(b"not json"), None);
    }
}

#[cfg(test)]
#[path = "limits_tests.rs"]
mod limits_tests;
