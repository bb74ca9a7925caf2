//! The recordings routes: list, download and delete (controller only), mounted behind the
//! token layer of [`super::app`].
//!
//! Names are plain file names (`[A-Za-z0-9._-]+\.mcap`); anything else is 400 before any path
//! is built, so no request can reach outside the recordings folder.

use std::io::Read as _;

use axum::Json;
use axum::body::Body;
use axum::extract::{Path as UrlPath, State};
use axum::http::{HeaderMap, HeaderValue, Uri, header};
use axum::response::{IntoResponse, Response};
use bytes::Bytes;
use serde_json::{Value, json};

use super::{ApiError, AppState, auth};
use crate::recording::{RecordingInfo, is_valid_name, list_recordings, resolve_name};

fn bad_name(name: &str) -> ApiError {
    ApiError::BadRequest(format!(
        "bad recording name {name:?}: expected [A-Za-z0-9._-]+.mcap"
    ))
}

/// `GET /api/recordings`.
pub async fn list(State(s): State<AppState>) -> Result<Json<Vec<RecordingInfo>>, ApiError> {
    let dir = s.recordings.clone();
    let list = tokio::task::spawn_blocking(move || list_recordings(&dir)).await?;
    list.map(Json)
        .map_err(|e| ApiError::Internal(e.to_string()))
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

/// `GET /api/recordings/{name}`: the file, streamed.
pub async fn download(
    State(s): State<AppState>,
    UrlPath(name): UrlPath<String>,
) -> Result<Response, ApiError> {
    let path = resolve_name(&s.recordings, &name).map_err(|_| bad_name(&name))?;
    let file = match std::fs::File::open(&path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(ApiError::NotFound(format!("no recording {name}")));
        }
        Err(e) => return Err(ApiError::Internal(e.to_string())),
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
    Ok((headers, file_body(file)).into_response())
}

/// `DELETE /api/recordings/{name}`: needs the controller's lease token.
pub async fn remove(
    State(s): State<AppState>,
    UrlPath(name): UrlPath<String>,
    headers: HeaderMap,
    uri: Uri,
) -> Result<Json<Value>, ApiError> {
    if !is_valid_name(&name) {
        return Err(bad_name(&name));
    }
    if let Err(why) = s
        .hub
        .handle
        .check_lease(auth::lease_token(&uri, &headers).as_deref())
    {
        return Err(ApiError::Forbidden(format!(
            "{why}: deleting a recording needs the control lease"
        )));
    }
    let path = resolve_name(&s.recordings, &name).map_err(|_| bad_name(&name))?;
    let result = tokio::task::spawn_blocking(move || {
        let f = std::fs::File::open(&path)?;
        if f.try_lock().is_err() {
            return Ok(false);
        }
        std::fs::remove_file(&path)?;
        Ok::<_, std::io::Error>(true)
    })
    .await?;
    match result {
        Ok(true) => Ok(Json(json!({"ok": true, "deleted": name}))),
        Ok(false) => Err(ApiError::Conflict(format!(
            "{name} is being recorded; stop the recording first"
        ))),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            Err(ApiError::NotFound(format!("no recording {name}")))
        }
        Err(e) => Err(ApiError::Internal(e.to_string())),
    }
}

/// Stories already told, by file (path, size, modification time): the timeline and the report
/// of the same recording read it once.
type StoryKey = (std::path::PathBuf, u64, Option<std::time::SystemTime>);
static STORIES: std::sync::Mutex<Vec<(StoryKey, std::sync::Arc<crate::review::Story>)>> =
    std::sync::Mutex::new(Vec::new());
/// How many stories are kept.
const STORIES_KEPT: usize = 4;

/// The story of recording `name`, from the cache or read now (on the blocking pool).
async fn story_of(
    s: &AppState,
    name: &str,
) -> Result<std::sync::Arc<crate::review::Story>, ApiError> {
    let path = resolve_name(&s.recordings, name).map_err(|_| bad_name(name))?;
    let meta = match std::fs::metadata(&path) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(ApiError::NotFound(format!("no recording {name}")));
        }
        Err(e) => return Err(ApiError::Internal(e.to_string())),
    };
    let key: StoryKey = (path.clone(), meta.len(), meta.modified().ok());
    if let Ok(cache) = STORIES.lock()
        && let Some((_, story)) = cache.iter().find(|(k, _)| *k == key)
    {
        return Ok(story.clone());
    }
    let story = tokio::task::spawn_blocking(move || crate::review::Story::read(&path))
        .await?
        .map_err(|e| ApiError::BadRequest(e.to_string()))?;
    let story = std::sync::Arc::new(story);
    if let Ok(mut cache) = STORIES.lock() {
        cache.retain(|(k, _)| k.0 != key.0);
        cache.push((key, story.clone()));
        if cache.len() > STORIES_KEPT {
            cache.remove(0);
        }
    }
    Ok(story)
}

#[derive(Debug, serde::Deserialize)]
pub struct StoryQuery {
    /// Buckets per series (the plot's width in pixels); 50 to 4000, 800 by default.
    buckets: Option<usize>,
}

/// `GET /api/recordings/{name}/story?buckets=N`: the mission's story for the console's
/// timeline, its series decimated to `N` min–max buckets.
pub async fn story(
    State(s): State<AppState>,
    UrlPath(name): UrlPath<String>,
    axum::extract::Query(q): axum::extract::Query<StoryQuery>,
) -> Result<Json<Value>, ApiError> {
    let buckets = q.buckets.unwrap_or(800);
    if !(50..=4000).contains(&buckets) {
        return Err(ApiError::BadRequest(format!(
            "buckets={buckets}: must be 50 to 4000"
        )));
    }
    let story = story_of(&s, &name).await?;
    Ok(Json(story.to_json(buckets)))
}

/// `GET /api/recordings/{name}/report`: the mission report, a self-contained HTML page, as a
/// download (`?json` for the JSON of `wayfaster report --json`).
pub async fn report(
    State(s): State<AppState>,
    UrlPath(name): UrlPath<String>,
    uri: Uri,
) -> Result<Response, ApiError> {
    let story = story_of(&s, &name).await?;
    let as_json = uri
        .query()
        .is_some_and(|q| q.split('&').any(|p| p == "json"));
    if as_json {
        return Ok(Json(crate::review::report::json(&story)).into_response());
    }
    let html = crate::review::report::html(&story);
    let mut headers = HeaderMap::new();
    headers.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("text/html; charset=utf-8"),
    );
    let file = format!("{}.html", name.trim_end_matches(".mcap"));
    if let Ok(v) = HeaderValue::from_str(&format!("attachment; filename=\"{file}\"")) {
        headers.insert(header::CONTENT_DISPOSITION, v);
    }
    Ok((headers, html).into_response())
}

#[derive(Debug, serde::Deserialize)]
pub struct CompareQuery {
    a: String,
    b: String,
}

/// `GET /api/compare?a=NAME&b=NAME`: two recordings side by side (both tracks on one map, the
/// summaries with B − A, the plots on one time axis), a self-contained HTML page.
pub async fn compare(
    State(s): State<AppState>,
    axum::extract::Query(q): axum::extract::Query<CompareQuery>,
) -> Result<Response, ApiError> {
    let a = story_of(&s, &q.a).await?;
    let b = story_of(&s, &q.b).await?;
    let html = crate::review::report::compare_html(&a, &b);
    let mut headers = HeaderMap::new();
    headers.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("text/html; charset=utf-8"),
    );
    Ok((headers, html).into_response())
}

#[derive(Debug, serde::Deserialize)]
pub struct ClipQuery {
    /// The range's start and end, log time in ns (the story's `t0_ns` + seconds).
    from_ns: u64,
    to_ns: u64,
}

/// `GET /api/recordings/{name}/clip?from_ns=&to_ns=`: the part of a recording in a time range,
/// as a recording of its own (every channel and metadata record kept), streamed with its
/// length. It is written to a temporary file first, which is gone once the answer ends.
pub async fn clip(
    State(s): State<AppState>,
    UrlPath(name): UrlPath<String>,
    axum::extract::Query(q): axum::extract::Query<ClipQuery>,
) -> Result<Response, ApiError> {
    if q.to_ns <= q.from_ns {
        return Err(ApiError::BadRequest(format!(
            "to_ns {} must be after from_ns {}",
            q.to_ns, q.from_ns
        )));
    }
    let path = resolve_name(&s.recordings, &name).map_err(|_| bad_name(&name))?;
    if !path.is_file() {
        return Err(ApiError::NotFound(format!("no recording {name}")));
    }
    static CLIPS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = CLIPS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let tmp = std::env::temp_dir().join(format!("wayfaster-clip-{}-{n}.mcap", std::process::id()));
    let (from_ns, to_ns) = (q.from_ns, q.to_ns);
    let file = tokio::task::spawn_blocking(move || {
        let done = crate::recording::clip::clip(&path, &tmp, from_ns, to_ns);
        let opened = done.and_then(|_| {
            std::fs::File::open(&tmp).map_err(|e| crate::recording::RecordingError::io(&tmp, e))
        });
        // The open file keeps its data; the name goes at once, so nothing is left behind.
        let _ = std::fs::remove_file(&tmp);
        opened
    })
    .await?
    .map_err(|e| ApiError::Internal(e.to_string()))?;
    let len = file.metadata().map(|m| m.len()).ok();
    let mut headers = HeaderMap::new();
    headers.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/octet-stream"),
    );
    let out = format!(
        "{}-{}s-{}s.mcap",
        name.trim_end_matches(".mcap"),
        from_ns / 1_000_000_000,
        to_ns / 1_000_000_000
    );
    if let Ok(v) = HeaderValue::from_str(&format!("attachment; filename=\"{out}\"")) {
        headers.insert(header::CONTENT_DISPOSITION, v);
    }
    if let Some(len) = len {
        headers.insert(header::CONTENT_LENGTH, HeaderValue::from(len));
    }
    Ok((headers, file_body(file)).into_response())
}

/// Set while a Rerun export runs: one at a time, since a long recording keeps a core busy.
static RERUN_EXPORT: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Clears [`RERUN_EXPORT`] when the export ends, however it ends.
struct ExportSlot;

impl Drop for ExportSlot {
    fn drop(&mut self) {
        RERUN_EXPORT.store(false, std::sync::atomic::Ordering::Release);
    }
}

/// `GET /api/recordings/{name}/rerun`: the recording exported to Rerun's `.rrd` (what
/// `wayfaster export rerun` writes), streamed with its length. It is written to a temporary
/// file first, which is gone once the answer ends. One export runs at a time; a second
/// request meanwhile is 503.
pub async fn rerun(
    State(s): State<AppState>,
    UrlPath(name): UrlPath<String>,
) -> Result<Response, ApiError> {
    let path = resolve_name(&s.recordings, &name).map_err(|_| bad_name(&name))?;
    if !path.is_file() {
        return Err(ApiError::NotFound(format!("no recording {name}")));
    }
    if RERUN_EXPORT.swap(true, std::sync::atomic::Ordering::AcqRel) {
        return Err(ApiError::Unavailable(
            "a Rerun export is already running; try again when it is done".into(),
        ));
    }
    let slot = ExportSlot;
    static EXPORTS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = EXPORTS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let tmp = std::env::temp_dir().join(format!("wayfaster-rerun-{}-{n}.rrd", std::process::id()));
    let file = tokio::task::spawn_blocking(move || {
        let _slot = slot;
        let done = crate::export::rerun::export_file(&path, &tmp, &mut |_| {});
        let opened = done.and_then(|_| Ok(std::fs::File::open(&tmp)?));
        // The open file keeps its data; the name goes at once, so nothing is left behind.
        let _ = std::fs::remove_file(&tmp);
        opened
    })
    .await?
    .map_err(|e| ApiError::Internal(format!("{e:#}")))?;
    let len = file.metadata().map(|m| m.len()).ok();
    let mut headers = HeaderMap::new();
    headers.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/octet-stream"),
    );
    let out = format!("{}.rrd", name.trim_end_matches(".mcap"));
    if let Ok(v) = HeaderValue::from_str(&format!("attachment; filename=\"{out}\"")) {
        headers.insert(header::CONTENT_DISPOSITION, v);
    }
    if let Some(len) = len {
        headers.insert(header::CONTENT_LENGTH, HeaderValue::from(len));
    }
    Ok((headers, file_body(file)).into_response())
}
