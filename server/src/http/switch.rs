//! In-process replay: `POST /api/replay {name}` and `POST /api/live` switch the running
//! session between the live pipeline and a recording of the recordings folder, without a
//! restart. Every WebSocket client keeps its connection: the hub moves it to the recording's
//! channels (with playbackControl) and back ([`Hub::switch`]); the pipeline freezes its live
//! source meanwhile and passes playbackControl to the [`Player`] ([`Op::Replay`]).

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Receiver;

use axum::extract::State;
use axum::http::{HeaderMap, Uri};
use axum::routing::post;
use axum::{Json, Router};
use bytes::Bytes;
use protocol::{Op, PlaybackCommand, Reply};
use serde_json::{Value, json};

use super::ApiError;
use crate::inbox::Handle;
use crate::recording::{self, RecordingError};
use crate::sinks::ws::{Hub, View, WsSink};
use crate::sinks::{Message, Note, Registry, Sink};
use crate::sources::replay::{PlaybackState, Player};

/// The `serverInfo` metadata of a replay of `name`.
pub fn replay_metadata(player: &Player, name: &str) -> Value {
    let (start_ns, end_ns) = player.span_ns();
    json!({"mode": "replay", "scenario": player.scenario(), "recording": name,
        "start_ns": start_ns.to_string(), "end_ns": end_ns.to_string()})
}

/// Plays `player` to the hub's clients until `stop` is set or `commands` closes: every
/// playback state moves the hub's clock and goes to every client as a binary PlaybackState.
/// With `close_clients` the clients are closed at the end (a `wayfaster replay` server
/// stopping); without, they stay connected (the session goes back to live).
pub fn play(
    player: &Player,
    hub: &Arc<Hub>,
    commands: &Receiver<PlaybackCommand>,
    stop: &AtomicBool,
    speed: f64,
    close_clients: bool,
) -> anyhow::Result<()> {
    let mut sink = HubSink {
        ws: WsSink::new(hub.clone()),
        close_clients,
    };
    let mut on_state = |s: &PlaybackState| {
        hub.set_time_ns(s.current_time_ns);
        hub.broadcast_binary(&s.frame());
    };
    player.run(&mut sink, commands, &mut on_state, stop, speed)
}

/// The WebSocket sink, optionally leaving the clients open when the replay ends.
#[derive(Debug)]
struct HubSink {
    ws: WsSink,
    close_clients: bool,
}

impl Sink for HubSink {
    fn name(&self) -> &str {
        self.ws.name()
    }
    fn open(&mut self, registry: &Registry) -> anyhow::Result<()> {
        self.ws.open(registry)
    }
    fn push(&mut self, msg: &Message) {
        self.ws.push(msg);
    }
    fn note(&mut self, note: &Note) {
        self.ws.note(note);
    }
    fn dropped(&self) -> u64 {
        self.ws.dropped()
    }
    fn close(&mut self) -> anyhow::Result<()> {
        if self.close_clients {
            self.ws.close()
        } else {
            Ok(())
        }
    }
}

/// A replay in progress.
#[derive(Debug)]
struct Playing {
    name: String,
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<anyhow::Result<()>>,
}

impl Playing {
    /// Stops the player thread and waits for it (it checks `stop` at least every 100 ms).
    async fn finish(self) {
        self.stop.store(true, Ordering::SeqCst);
        let name = self.name;
        match tokio::task::spawn_blocking(move || self.thread.join()).await {
            Ok(Ok(Ok(()))) => {}
            Ok(Ok(Err(e))) => eprintln!("warning: replay of {name} ended with an error: {e:#}"),
            _ => eprintln!("warning: the replay thread of {name} panicked"),
        }
    }
}

/// What the two routes share.
#[derive(Debug)]
pub struct Switcher {
    hub: Arc<Hub>,
    handle: Handle,
    dir: PathBuf,
    /// The live session's channels and metadata, to go back to.
    live: Arc<View>,
    /// The replay in progress; the lock also serializes switches.
    playing: tokio::sync::Mutex<Option<Playing>>,
}

impl Switcher {
    /// A switcher over a live session's hub (its current view is the live one) and pipeline,
    /// replaying from `dir`.
    pub fn new(hub: Arc<Hub>, handle: Handle, dir: PathBuf) -> Arc<Self> {
        let live = hub.view();
        Arc::new(Self {
            hub,
            handle,
            dir,
            live,
            playing: tokio::sync::Mutex::new(None),
        })
    }
}

/// `POST /api/replay` and `POST /api/live`, for merging into the app (behind its token layer).
pub fn routes<S: Clone + Send + Sync + 'static>(switcher: Arc<Switcher>) -> Router<S> {
    Router::new()
        .route("/api/replay", post(replay))
        .route("/api/live", post(live))
        .with_state(switcher)
}

/// Whether an error chain says the file is held by a running recorder.
fn is_locked(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        matches!(
            c.downcast_ref::<RecordingError>(),
            Some(RecordingError::Locked { .. })
        )
    })
}

/// Refuses a switch by anyone but the controller while someone controls: a replay or a return
/// to live moves every client, the controller's console too.
fn need_lease(s: &Switcher, uri: &Uri, headers: &HeaderMap, what: &str) -> Result<(), ApiError> {
    s.handle
        .check_lease_if_held(super::auth::lease_token(uri, headers).as_deref())
        .map_err(|why| ApiError::Forbidden(format!("{why}: {what} needs the control lease")))
}

async fn replay(
    State(s): State<Arc<Switcher>>,
    uri: Uri,
    headers: HeaderMap,
    body: Bytes,
) -> Result<Json<Value>, ApiError> {
    need_lease(&s, &uri, &headers, "opening a recording for replay")?;
    let req: Value = serde_json::from_slice(&body).map_err(|e| {
        ApiError::BadRequest(format!(
            "expected a JSON body {{\"name\": \"NAME.mcap\"}}: {e}"
        ))
    })?;
    let Some(name) = req.get("name").and_then(Value::as_str).map(str::to_owned) else {
        return Err(ApiError::BadRequest(
            "expected a JSON body {\"name\": \"NAME.mcap\"} naming a recording of GET \
             /api/recordings"
                .into(),
        ));
    };
    let path = recording::resolve_name(&s.dir, &name).map_err(|_| {
        ApiError::BadRequest(format!(
            "bad recording name {name:?}: expected [A-Za-z0-9._-]+.mcap"
        ))
    })?;
    if !path.is_file() {
        return Err(ApiError::NotFound(format!("no recording {name}")));
    }
    // One switch at a time, taken before the file is read (a replay reads its whole file and
    // may repair it), so concurrent requests cannot each hold a recording in memory.
    let Ok(mut playing) = s.playing.try_lock() else {
        return Err(ApiError::Conflict(
            "another switch between live and replay is in progress; try again".into(),
        ));
    };
    let player = match tokio::task::spawn_blocking(move || Player::open(&path)).await? {
        Ok(p) => p,
        Err(e) if is_locked(&e) => {
            return Err(ApiError::Conflict(format!(
                "{name} is being recorded; it can be replayed once it is finished"
            )));
        }
        Err(e) => {
            return Err(ApiError::Unprocessable(format!(
                "{name} cannot be replayed: {e:#}"
            )));
        }
    };
    // The pipeline first: it refuses while a mission runs, else freezes the live source (and
    // drops the previous player's commands, which ends that player).
    let (tx, rx) = std::sync::mpsc::channel();
    match s.handle.ask(0, Op::Replay(tx)).await {
        Reply::Done => {}
        Reply::Error(e) => return Err(ApiError::Conflict(e)),
        other => return Err(ApiError::Internal(format!("{other:?}"))),
    }
    if let Some(old) = playing.take() {
        old.finish().await;
    }
    let (start_ns, end_ns) = player.span_ns();
    s.hub
        .switch(player.registry().clone(), replay_metadata(&player, &name));
    let stop = Arc::new(AtomicBool::new(false));
    let (hub, flag) = (s.hub.clone(), stop.clone());
    let thread = std::thread::Builder::new()
        .name("replay".into())
        .spawn(move || play(&player, &hub, &rx, &flag, 1.0, false));
    let thread = match thread {
        Ok(t) => t,
        Err(e) => {
            back_to_live(&s).await;
            return Err(ApiError::Internal(format!(
                "starting the replay thread: {e}"
            )));
        }
    };
    *playing = Some(Playing {
        name: name.clone(),
        stop,
        thread,
    });
    Ok(Json(json!({"ok": true, "mode": "replay", "name": name,
        "start_ns": start_ns, "end_ns": end_ns,
        "duration_s": end_ns.saturating_sub(start_ns) as f64 * 1e-9})))
}

/// Moves the clients back to the live channels and unfreezes the pipeline.
async fn back_to_live(s: &Switcher) {
    s.hub
        .switch(s.live.registry.clone(), s.live.metadata.clone());
    let _ = s.handle.ask(0, Op::Live).await;
}

async fn live(
    State(s): State<Arc<Switcher>>,
    uri: Uri,
    headers: HeaderMap,
) -> Result<Json<Value>, ApiError> {
    need_lease(&s, &uri, &headers, "going back to live")?;
    let mut playing = s.playing.lock().await;
    let Some(p) = playing.take() else {
        return Ok(Json(
            json!({"ok": true, "mode": "live", "message": "already live"}),
        ));
    };
    let name = p.name.clone();
    p.finish().await;
    back_to_live(&s).await;
    Ok(Json(json!({"ok": true, "mode": "live", "left": name})))
}
