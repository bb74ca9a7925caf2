//! The recordings part of the HTTP API: list, download and delete (controller only). The
//! server's `api` mounts [`router`] behind its token check.
//!
//! Names are plain file names (`[A-Za-z0-9._-]+\.mcap`); anything else is 400 before any path
//! is built, so no request can reach outside the recordings folder.

use std::io::Read as _;
use std::path::PathBuf;
use std::sync::Arc;

use axum::Router;
use axum::body::Body;
use axum::extract::{Path as UrlPath, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, Uri, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use bytes::Bytes;

use super::{is_valid_name, list_recordings, resolve_name};

/// A check on a request's headers and URI (the token).
pub type RequestCheck = Arc<dyn Fn(&HeaderMap, &Uri) -> bool + Send + Sync>;

/// A check that says why it refuses (the control lease).
pub type LeaseCheck = Arc<dyn Fn(&HeaderMap, &Uri) -> Result<(), String> + Send + Sync>;

/// The lease token of a request: the `X-Lease-Token` header, else `?lease=`.
pub fn lease_token(headers: &HeaderMap, uri: &Uri) -> Option<String> {
    headers
        .get("x-lease-token")
        .and_then(|h| h.to_str().ok())
        .map(|t| t.trim().to_owned())
        .or_else(|| {
            uri.query()?.split('&').find_map(|kv| {
                let (k, v) = kv.split_once('=')?;
                (k == "lease").then(|| v.to_owned())
            })
        })
}

/// What the recordings routes need.
#[derive(Clone)]
pub struct RecordingsApi {
    /// The recordings folder.
    pub dir: PathBuf,
    /// Whether the request carries the session's token (else 401).
    pub is_authorized: RequestCheck,
    /// Whether the request comes from the client that holds the control lease (else 403 on
    /// delete, with the reason).
    pub is_controller: LeaseCheck,
}

impl std::fmt::Debug for RecordingsApi {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RecordingsApi")
            .field("dir", &self.dir)
            .finish_non_exhaustive()
    }
}

/// `GET /api/recordings`, `GET /api/recordings/{name}`, `DELETE /api/recordings/{name}`, for
/// merging into a router of any state.
pub fn router<S: Clone + Send + Sync + 'static>(api: RecordingsApi) -> Router<S> {
    Router::new()
        .route("/api/recordings", get(list))
        .route("/api/recordings/{name}", get(download).delete(remove))
        .route_layer(axum::middleware::from_fn_with_state(
            api.clone(),
            require_token,
        ))
        .with_state(api)
}

async fn require_token(
    State(api): State<RecordingsApi>,
    req: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    if (api.is_authorized)(req.headers(), req.uri()) {
        next.run(req).await
    } else {
        error(
            StatusCode::UNAUTHORIZED,
            "token required: add ?token=TOKEN or an Authorization: Bearer header",
        )
    }
}

fn error(status: StatusCode, message: impl Into<String>) -> Response {
    let body = serde_json::json!({"ok": false, "error": message.into()});
    (status, axum::Json(body)).into_response()
}

async fn list(State(api): State<RecordingsApi>) -> Response {
    let dir = api.dir.clone();
    match tokio::task::spawn_blocking(move || list_recordings(&dir)).await {
        Ok(Ok(list)) => axum::Json(list).into_response(),
        Ok(Err(e)) => error(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()),
        Err(e) => error(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()),
    }
}

fn bad_name(name: &str) -> Response {
    error(
        StatusCode::BAD_REQUEST,
        format!("bad recording name {name:?}: expected [A-Za-z0-9._-]+.mcap"),
    )
}

/// Reads a file as a stream of 256 KiB blocks, each read on the blocking pool.
fn file_body(file: std::fs::File) -> Body {
    let stream = futures_util::stream::unfold(Some(file), |state| async move {
        let mut file = state?;
        let block = tokio::task::spawn_blocking(move || {
            let mut buf = vec![0; 256 * 1024];
            let n = file.read(&mut buf)?;
            buf.truncate(n);
            Ok::<_, std::io::Error>((file, buf))
        })
        .await;
        match block {
            Ok(Ok((_, buf))) if buf.is_empty() => None,
            Ok(Ok((file, buf))) => Some((Ok(Bytes::from(buf)), Some(file))),
            Ok(Err(e)) => Some((Err(e), None)),
            Err(e) => Some((Err(std::io::Error::other(e)), None)),
        }
    });
    Body::from_stream(stream)
}

async fn download(State(api): State<RecordingsApi>, UrlPath(name): UrlPath<String>) -> Response {
    let Ok(path) = resolve_name(&api.dir, &name) else {
        return bad_name(&name);
    };
    let file = match std::fs::File::open(&path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return error(StatusCode::NOT_FOUND, format!("no recording {name}"));
        }
        Err(e) => return error(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()),
    };
    let len = file.metadata().map(|m| m.len()).ok();
    let mut headers = HeaderMap::new();
    headers.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/octet-stream"),
    );
    // The name is checked to be plain ASCII without quotes, so it is a valid header value.
    if let Ok(v) = HeaderValue::from_str(&format!("attachment; filename=\"{name}\"")) {
        headers.insert(header::CONTENT_DISPOSITION, v);
    }
    if let Some(len) = len {
        headers.insert(header::CONTENT_LENGTH, HeaderValue::from(len));
    }
    (headers, file_body(file)).into_response()
}

async fn remove(
    State(api): State<RecordingsApi>,
    UrlPath(name): UrlPath<String>,
    headers: HeaderMap,
    uri: Uri,
) -> Response {
    if !is_valid_name(&name) {
        return bad_name(&name);
    }
    if let Err(why) = (api.is_controller)(&headers, &uri) {
        return error(
            StatusCode::FORBIDDEN,
            format!("{why}: deleting a recording needs the control lease"),
        );
    }
    let Ok(path) = resolve_name(&api.dir, &name) else {
        return bad_name(&name);
    };
    let result = tokio::task::spawn_blocking(move || {
        let f = std::fs::File::open(&path)?;
        if f.try_lock().is_err() {
            return Ok(false);
        }
        std::fs::remove_file(&path)?;
        Ok::<_, std::io::Error>(true)
    })
    .await;
    match result {
        Ok(Ok(true)) => {
            axum::Json(serde_json::json!({"ok": true, "deleted": name})).into_response()
        }
        Ok(Ok(false)) => error(
            StatusCode::CONFLICT,
            format!("{name} is being recorded; stop the recording first"),
        ),
        Ok(Err(e)) if e.kind() == std::io::ErrorKind::NotFound => {
            error(StatusCode::NOT_FOUND, format!("no recording {name}"))
        }
        Ok(Err(e)) => error(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()),
        Err(e) => error(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recording::{Recorder, RecorderConfig, SessionInfo};

    /// Serves the router on a loopback port and sends one raw HTTP/1.1 request; returns the
    /// status code and the body.
    async fn check(api: RecordingsApi, method: &str, target: &str, header: &str) -> (u16, Vec<u8>) {
        use std::io::Write as _;
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind");
        let addr = listener.local_addr().expect("addr");
        let server = tokio::spawn(async move {
            let _ = axum::serve(listener, router::<()>(api)).await;
        });
        let req =
            format!("{method} {target} HTTP/1.1\r\nHost: x\r\n{header}Connection: close\r\n\r\n");
        let resp = tokio::task::spawn_blocking(move || {
            let mut s = std::net::TcpStream::connect(addr).expect("connect");
            s.write_all(req.as_bytes()).expect("write");
            let mut resp = Vec::new();
            s.read_to_end(&mut resp).expect("read");
            resp
        })
        .await
        .expect("client");
        server.abort();
        let text = String::from_utf8_lossy(&resp);
        let status = text
            .split(' ')
            .nth(1)
            .and_then(|c| c.parse().ok())
            .unwrap_or(0);
        let body = resp
            .windows(4)
            .position(|w| w == b"\r\n\r\n")
            .map(|i| resp[i + 4..].to_vec())
            .unwrap_or_default();
        (status, body)
    }

    fn api(dir: &std::path::Path) -> RecordingsApi {
        RecordingsApi {
            dir: dir.to_path_buf(),
            is_authorized: Arc::new(|_: &HeaderMap, u: &Uri| u.query() != Some("token=bad")),
            is_controller: Arc::new(|h: &HeaderMap, _: &Uri| {
                if h.contains_key("x-controller") {
                    Ok(())
                } else {
                    Err("not the controller".into())
                }
            }),
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn list_download_delete_and_traversal() {
        let dir = tempfile::tempdir().expect("tempdir");
        let rec_dir = dir.path().join("recordings");
        let path = rec_dir.join("a-belltower.mcap");
        let session = SessionInfo {
            scenario: "belltower".into(),
            ..SessionInfo::default()
        };
        Recorder::create(&path, &session, RecorderConfig::default())
            .expect("create")
            .finish()
            .expect("finish");
        std::fs::write(dir.path().join("secret.mcap"), b"secret").expect("w");
        let size = std::fs::metadata(&path).expect("meta").len() as usize;
        let a = api(&rec_dir);

        let (code, _) = check(a.clone(), "GET", "/api/recordings?token=bad", "").await;
        assert_eq!(code, 401);
        let (code, body) = check(a.clone(), "GET", "/api/recordings", "").await;
        assert_eq!(code, 200);
        let v: serde_json::Value = serde_json::from_slice(&body).expect("json");
        assert_eq!(v[0]["name"], "a-belltower.mcap");
        assert_eq!(v[0]["scenario"], "belltower");

        let (code, body) = check(a.clone(), "GET", "/api/recordings/a-belltower.mcap", "").await;
        assert_eq!((code, body.len()), (200, size));
        assert!(body.starts_with(mcap::MAGIC));

        for bad in [
            "/api/recordings/..%2Fsecret.mcap",
            "/api/recordings/%2E%2E%2Fsecret.mcap",
            "/api/recordings/..",
            "/api/recordings/a.txt",
        ] {
            let (code, _) = check(a.clone(), "GET", bad, "").await;
            assert_eq!(code, 400, "{bad}");
        }
        let (code, _) = check(a.clone(), "GET", "/api/recordings/../secret.mcap", "").await;
        assert_ne!(code, 200);
        let (code, _) = check(a.clone(), "GET", "/api/recordings/none.mcap", "").await;
        assert_eq!(code, 404);

        let (code, _) = check(a.clone(), "DELETE", "/api/recordings/a-belltower.mcap", "").await;
        assert_eq!(code, 403);
        assert!(path.exists());
        let ctl = "X-Controller: 1\r\n";
        let (code, _) = check(a.clone(), "DELETE", "/api/recordings/..%2Fsecret.mcap", ctl).await;
        assert_eq!(code, 400);
        let (code, _) = check(a.clone(), "DELETE", "/api/recordings/a-belltower.mcap", ctl).await;
        assert_eq!(code, 200);
        assert!(!path.exists());
        assert!(dir.path().join("secret.mcap").exists());
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_recording_in_progress_is_not_deleted() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("live.mcap");
        let _rec = Recorder::create(&path, &SessionInfo::default(), RecorderConfig::default())
            .expect("create");
        let ctl = "X-Controller: 1\r\n";
        let (code, _) = check(api(dir.path()), "DELETE", "/api/recordings/live.mcap", ctl).await;
        assert_eq!(code, 409);
        assert!(path.exists());
    }
}
