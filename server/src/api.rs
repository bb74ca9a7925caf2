//! HTTP: the WebSocket upgrade at `/ws` (token required), the health endpoint, and the built
//! console from `web/dist` (or a page saying how to build it), with no path traversal.

use std::net::SocketAddr;
use std::path::{Component, Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use axum::Router;
use axum::extract::ws::WebSocketUpgrade;
use axum::extract::{Query, State};
use axum::http::{HeaderMap, StatusCode, Uri, header};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use serde_json::json;

use crate::sinks::ws::{Hub, client, protocol};

/// What the HTTP handlers share.
#[derive(Debug, Clone)]
pub struct AppState {
    /// The WebSocket hub (token, registry, pipeline handle).
    pub hub: Arc<Hub>,
    /// Where the built console lives.
    pub web_dir: PathBuf,
    /// `live` or `replay`.
    pub mode: String,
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

/// The token of a request: `?token=` or `Authorization: Bearer`.
pub fn request_token(query: Option<&str>, headers: &HeaderMap) -> Option<String> {
    let from_query = query.and_then(|q| {
        q.split('&').find_map(|kv| {
            let (k, v) = kv.split_once('=')?;
            (k == "token").then(|| v.to_owned())
        })
    });
    from_query.or_else(|| {
        headers
            .get(header::AUTHORIZATION)
            .and_then(|h| h.to_str().ok())
            .and_then(|h| h.strip_prefix("Bearer "))
            .map(|t| t.trim().to_owned())
    })
}

/// Refuses a request without the session's token.
pub fn authorize(state: &AppState, uri: &Uri, headers: &HeaderMap) -> Result<(), Response> {
    match request_token(uri.query(), headers) {
        Some(t) if state.hub.token_ok(&t) => Ok(()),
        Some(_) => Err((StatusCode::UNAUTHORIZED, "wrong token\n").into_response()),
        None => Err((
            StatusCode::UNAUTHORIZED,
            "token required: add ?token=TOKEN or an Authorization: Bearer header\n",
        )
            .into_response()),
    }
}

/// The router. `extra` is merged in (other API routes, e.g. recordings).
pub fn router(state: AppState, extra: Router<AppState>) -> Router {
    Router::new()
        .route("/ws", get(ws_upgrade))
        .route("/api/health", get(health))
        .merge(extra)
        .fallback(get(static_file))
        .with_state(state)
}

#[derive(Debug, serde::Deserialize)]
struct WsQuery {
    name: Option<String>,
}

async fn ws_upgrade(
    State(state): State<AppState>,
    uri: Uri,
    headers: HeaderMap,
    Query(q): Query<WsQuery>,
    ws: Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>,
) -> Response {
    if let Err(r) = authorize(&state, &uri, &headers) {
        return r;
    }
    let ws = match ws {
        Ok(ws) => ws,
        Err(e) => return e.into_response(),
    };
    let hub = state.hub.clone();
    ws.protocols(protocol::SUBPROTOCOLS)
        .max_message_size(client::MAX_CLIENT_FRAME)
        .max_frame_size(client::MAX_CLIENT_FRAME)
        .on_upgrade(move |socket| client::serve(hub, socket, q.name))
}

async fn health(State(state): State<AppState>) -> Response {
    axum::Json(json!({
        "ok": true,
        "version": env!("CARGO_PKG_VERSION"),
        "mode": state.hub.view().metadata.get("mode").cloned().unwrap_or_else(|| json!(state.mode)),
        "uptime_s": state.started.elapsed().as_secs_f64(),
        "clients": state.hub.client_count(),
    }))
    .into_response()
}

/// A safe relative path under the web folder, or `None` for anything that could leave it.
pub fn safe_relative(path: &str) -> Option<PathBuf> {
    let path = path.trim_start_matches('/');
    let mut out = PathBuf::new();
    for c in Path::new(path).components() {
        match c {
            Component::Normal(s) => {
                let s = s.to_str()?;
                if s.starts_with('.') || s.contains('\\') {
                    return None;
                }
                out.push(s);
            }
            Component::CurDir => {}
            _ => return None,
        }
    }
    if out.as_os_str().is_empty() {
        out.push("index.html");
    }
    Some(out)
}

fn content_type(p: &Path) -> &'static str {
    match p.extension().and_then(|e| e.to_str()).unwrap_or("") {
        "html" => "text/html; charset=utf-8",
        "js" | "mjs" => "text/javascript; charset=utf-8",
        "css" => "text/css; charset=utf-8",
        "json" | "map" => "application/json",
        "svg" => "image/svg+xml",
        "png" => "image/png",
        "ico" => "image/x-icon",
        "wasm" => "application/wasm",
        "woff2" => "font/woff2",
        _ => "application/octet-stream",
    }
}

async fn static_file(State(state): State<AppState>, uri: Uri) -> Response {
    if uri.path().contains("..") || uri.path().contains('%') && uri.path().contains("%2e") {
        return (StatusCode::BAD_REQUEST, "bad path\n").into_response();
    }
    let Some(rel) = safe_relative(uri.path()) else {
        return (StatusCode::BAD_REQUEST, "bad path\n").into_response();
    };
    if !state.web_dir.join("index.html").is_file() {
        return Html(format!(
            "<!doctype html><title>WayFASTER console</title><h1>WayFASTER</h1>\
             <p>The server runs, but the web console is not built: no <code>{}</code>.</p>\
             <p>Build it with <code>cd web &amp;&amp; npm install &amp;&amp; npm run build</code>, \
             or point <code>WAYFASTER_WEB_DIR</code> at a built console. Foxglove or Lichtblick \
             can connect meanwhile to <code>ws://HOST:PORT/ws?token=TOKEN</code>.</p>",
            state.web_dir.join("index.html").display()
        ))
        .into_response();
    }
    let mut path = state.web_dir.join(&rel);
    if !path.is_file() {
        // Single-page app: unknown paths without an extension get the index.
        if rel.extension().is_some() {
            return (StatusCode::NOT_FOUND, "not found\n").into_response();
        }
        path = state.web_dir.join("index.html");
    }
    match tokio::fs::read(&path).await {
        Ok(bytes) => ([(header::CONTENT_TYPE, content_type(&path))], bytes).into_response(),
        Err(_) => (StatusCode::NOT_FOUND, "not found\n").into_response(),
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

/// Sets the per-connection socket options: no Nagle delay, a bounded send queue.
fn tune_socket(tcp: &mut tokio::net::TcpStream) {
    let _ = tcp.set_nodelay(true);
    let bytes = sndbuf_bytes();
    if bytes == 0 {
        return;
    }
    let s = socket2::SockRef::from(&*tcp);
    let _ = s.set_send_buffer_size(bytes);
    #[cfg(target_os = "linux")]
    let _ = s.set_tcp_notsent_lowat(NOTSENT_LOWAT_BYTES);
}

/// Serves `router` on `addr` until `shutdown` resolves.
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
mod tests {
    use super::*;

    fn check(path: &str) -> Option<String> {
        safe_relative(path).map(|p| p.to_string_lossy().into_owned())
    }

    #[test]
    fn no_path_traversal() {
        assert_eq!(check("/"), Some("index.html".into()));
        assert_eq!(check("/assets/app.js"), Some("assets/app.js".into()));
        assert_eq!(check("/../etc/passwd"), None);
        assert_eq!(check("/assets/../../x"), None);
        assert_eq!(check("/.git/config"), None);
        assert_eq!(check("//etc/passwd"), Some("etc/passwd".into()));
    }

    #[test]
    fn token_from_query_or_header() {
        let mut h = HeaderMap::new();
        assert_eq!(request_token(Some("a=1&token=xyz"), &h), Some("xyz".into()));
        assert_eq!(request_token(None, &h), None);
        h.insert(
            header::AUTHORIZATION,
            axum::http::HeaderValue::from_static("Bearer abc"),
        );
        assert_eq!(request_token(None, &h), Some("abc".into()));
    }
}
