//! HTTP: the one [`app`] of a session (live or replay). `/ws` (the WebSocket upgrade) and every
//! `/api` route except `/api/health` are behind one token layer ([`auth::require_token`]); the
//! built console is served from `web/dist` by tower-http (or a page saying how to build it).
//! Every refusal is an [`ApiError`].

pub mod auth;
mod error;
pub mod models;
mod recordings;
pub mod switch;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use axum::extract::ws::WebSocketUpgrade;
use axum::extract::{Query, Request, State};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use serde_json::{Value, json};
use tower::ServiceExt as _;
use tower_http::services::{ServeDir, ServeFile};

pub use error::ApiError;

use crate::sinks::ws::{Hub, client, frames};

/// What the HTTP handlers share.
#[derive(Debug, Clone)]
pub struct AppState {
    /// The WebSocket hub (registry, metadata and the pipeline's handle).
    pub hub: Arc<Hub>,
    /// The access token.
    pub token: Arc<str>,
    /// Where the built console lives.
    pub web_dir: PathBuf,
    /// The recordings folder (listing, download, delete).
    pub recordings: PathBuf,
    /// `live` or `replay`.
    pub mode: &'static str,
    /// Server start.
    pub started: Instant,
}

/// The web console's folder: `WAYFASTER_WEB_DIR`, else the repository's `web/dist`.
pub fn web_dir() -> PathBuf {
    std::env::var_os("WAYFASTER_WEB_DIR").map_or_else(
        || Path::new(env!("CARGO_MANIFEST_DIR")).join("../web/dist"),
        PathBuf::from,
    )
}

/// The router of a session; `switcher` adds `POST /api/replay` and `POST /api/live` (live
/// sessions only).
pub fn app(state: AppState, switcher: Option<Arc<switch::Switcher>>) -> Router {
    app_with(state, switcher, None)
}

/// [`app`] with the model store's routes (`/api/models…`) when `models` is given.
pub fn app_with(
    state: AppState,
    switcher: Option<Arc<switch::Switcher>>,
    models: Option<Arc<models::Desk>>,
) -> Router {
    let mut guarded = Router::new()
        .route("/ws", get(ws_upgrade))
        .route("/api/recordings", get(recordings::list))
        .route(
            "/api/recordings/{name}",
            get(recordings::download).delete(recordings::remove),
        )
        .route("/api/recordings/{name}/story", get(recordings::story))
        .route("/api/recordings/{name}/report", get(recordings::report))
        .route("/api/recordings/{name}/clip", get(recordings::clip))
        .route("/api/recordings/{name}/rerun", get(recordings::rerun))
        .route("/api/compare", get(recordings::compare));
    if let Some(s) = switcher {
        guarded = guarded.merge(switch::routes(s));
    }
    if let Some(d) = models {
        guarded = guarded.merge(models::routes(d));
    }
    let guarded = guarded.route_layer(axum::middleware::from_fn_with_state(
        state.clone(),
        auth::require_token,
    ));
    Router::new()
        .route("/api/health", get(health))
        .merge(guarded)
        .fallback(static_files)
        .with_state(state)
}

#[derive(Debug, serde::Deserialize)]
struct WsQuery {
    name: Option<String>,
}

async fn ws_upgrade(
    State(state): State<AppState>,
    Query(q): Query<WsQuery>,
    headers: axum::http::HeaderMap,
    ws: Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>,
) -> Response {
    let header = |name: axum::http::HeaderName| headers.get(name).and_then(|v| v.to_str().ok());
    let origin = header(axum::http::header::ORIGIN);
    if !auth::origin_allowed(
        origin,
        header(axum::http::header::HOST),
        auth::allowed_origins(),
    ) {
        return ApiError::Forbidden(format!(
            "the WebSocket is not open to pages of {}: only the server's own console, or an \
             origin listed in WAYFASTER_ALLOWED_ORIGINS",
            origin.unwrap_or_default()
        ))
        .into_response();
    }
    if state.hub.client_count() >= protocol::limits::MAX_CLIENTS {
        return ApiError::Unavailable(format!(
            "{} clients are connected, the most this server takes; try again later",
            protocol::limits::MAX_CLIENTS
        ))
        .into_response();
    }
    let ws = match ws {
        Ok(ws) => ws,
        Err(e) => return e.into_response(),
    };
    let hub = state.hub.clone();
    ws.protocols(frames::SUBPROTOCOLS)
        .max_message_size(client::MAX_CLIENT_FRAME)
        .max_frame_size(client::MAX_CLIENT_FRAME)
        .on_upgrade(move |socket| client::serve(hub, socket, q.name))
}

async fn health(State(state): State<AppState>) -> Json<Value> {
    let mode = state.hub.view().metadata.get("mode").cloned();
    Json(json!({
        "ok": true,
        "version": crate::VERSION,
        "mode": mode.unwrap_or_else(|| json!(state.mode)),
        "uptime_s": state.started.elapsed().as_secs_f64(),
        "clients": state.hub.client_count(),
    }))
}

/// The built console. A path without an extension that names no file gets the index (the
/// console is a single-page app); tower-http refuses paths that leave the folder.
async fn static_files(State(state): State<AppState>, req: Request) -> Response {
    let index = state.web_dir.join("index.html");
    if !index.is_file() {
        return Html(format!(
            "<!doctype html><title>WayFASTER console</title><h1>WayFASTER</h1>\
             <p>The server runs, but the web console is not built: no <code>{}</code>.</p>\
             <p>Build it with <code>cd web &amp;&amp; npm install &amp;&amp; npm run build</code>, \
             or point <code>WAYFASTER_WEB_DIR</code> at a built console. Foxglove or Lichtblick \
             can connect meanwhile to <code>ws://HOST:PORT/ws?token=TOKEN</code>.</p>",
            index.display()
        ))
        .into_response();
    }
    let has_extension = Path::new(req.uri().path()).extension().is_some();
    let served = if has_extension {
        ServeDir::new(&state.web_dir).oneshot(req).await
    } else {
        ServeDir::new(&state.web_dir)
            .fallback(ServeFile::new(index))
            .oneshot(req)
            .await
    };
    match served {
        Ok(r) => r.into_response(),
        Err(e) => ApiError::Internal(e.to_string()).into_response(),
    }
}

/// Unsent bytes a connection's kernel send queue may hold before a write waits. A client that
/// reads slowly then holds up its own writer, whose latest-value slots drop stale values,
/// instead of seconds of old frames piling up in the socket.
#[cfg(target_os = "linux")]
const NOTSENT_LOWAT_BYTES: u32 = 16 * 1024;

/// The kernel send buffer of a connection (sent but unacknowledged bytes plus unsent ones;
/// Linux doubles the value for its bookkeeping): enough for a console's stream over Wi-Fi
/// (about 2.5 Mbit/s at up to 100 ms round trip), small enough that a 1 Mbit/s link's queue
/// stays under a second. `WAYFASTER_SNDBUF_KIB` overrides it (a site with long round trips
/// and large downloads may want more); 0 leaves the kernel's own sizing and queue.
const SNDBUF_BYTES: usize = 64 * 1024;

fn sndbuf_bytes() -> usize {
    static BYTES: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    *BYTES.get_or_init(|| {
        std::env::var("WAYFASTER_SNDBUF_KIB")
            .ok()
            .and_then(|v| v.trim().parse::<usize>().ok())
            .map_or(SNDBUF_BYTES, |k| k * 1024)
    })
}

/// Sets the per-connection socket options: no Nagle delay, a bounded send queue, and data
/// that the peer has not acknowledged for the read timeout closes the socket (a half-open link
/// is found by the kernel even while the server still has room to write).
fn tune_socket(tcp: &mut tokio::net::TcpStream) {
    let _ = tcp.set_nodelay(true);
    #[cfg(target_os = "linux")]
    let _ = socket2::SockRef::from(&*tcp).set_tcp_user_timeout(Some(
        std::time::Duration::from_millis(protocol::limits::READ_TIMEOUT_MS),
    ));
    let bytes = sndbuf_bytes();
    if bytes == 0 {
        return;
    }
    let s = socket2::SockRef::from(&*tcp);
    let _ = s.set_send_buffer_size(bytes);
    #[cfg(target_os = "linux")]
    let _ = s.set_tcp_notsent_lowat(NOTSENT_LOWAT_BYTES);
}

/// Serves `router` on `listener` until `shutdown` resolves.
pub async fn serve(
    listener: tokio::net::TcpListener,
    router: Router,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    use axum::serve::ListenerExt as _;
    axum::serve(
        listener.tap_io(tune_socket),
        router.into_make_service_with_connect_info::<SocketAddr>(),
    )
    .with_graceful_shutdown(shutdown)
    .await?;
    Ok(())
}

#[cfg(test)]
mod tests;
