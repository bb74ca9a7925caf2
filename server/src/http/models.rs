//! The model store over HTTP, for the console's Models panel: `GET /api/models` (the store's
//! models with their verdicts, which is current and which runs), `GET
//! /api/models/{name}/card` (card.md), `GET /api/models/{name}/curve.png` and `POST
//! /api/models/switch {name}` (with the control lease: the model is checked against its
//! manifest, loaded and checked against models/CONTRACT.md off the loop, then the pipeline
//! swaps to it between two events; the store's `current` pointer follows). Every path comes
//! from a name the store has checked (`[A-Za-z0-9._-]`, not starting with `.`) and a fixed
//! file name, so no request reaches outside a model's folder.

use std::sync::{Arc, Mutex};

use axum::extract::{Path as UrlPath, State};
use axum::http::{HeaderMap, Uri, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use bytes::Bytes;
use protocol::{Op, Reply};
use serde_json::{Value, json};

use super::ApiError;
use crate::inbox::Handle;
use crate::store::{Store, StoreError};

/// What the model routes share: the store, the pipeline, and the model it runs.
#[derive(Debug)]
pub struct Desk {
    store: Store,
    handle: Handle,
    /// The name of the model the pipeline runs (none when none is loaded).
    running: Mutex<Option<String>>,
    /// Held while a switch loads and hands over a model: one switch at a time.
    switching: tokio::sync::Mutex<()>,
}

impl Desk {
    /// A desk over `store` and the pipeline behind `handle`, which runs `running`.
    pub fn new(store: Store, handle: Handle, running: Option<String>) -> Arc<Self> {
        Arc::new(Self {
            store,
            handle,
            running: Mutex::new(running),
            switching: tokio::sync::Mutex::new(()),
        })
    }

    /// The model the pipeline runs.
    pub fn running(&self) -> Option<String> {
        self.running.lock().map(|r| r.clone()).unwrap_or(None)
    }
}

/// The routes, for merging into the app (behind its token layer).
pub fn routes<S: Clone + Send + Sync + 'static>(desk: Arc<Desk>) -> Router<S> {
    Router::new()
        .route("/api/models", get(list))
        .route("/api/models/switch", post(switch))
        .route("/api/models/{name}/card", get(card))
        .route("/api/models/{name}/curve.png", get(curve))
        .with_state(desk)
}

/// A store refusal as the HTTP error it is.
fn store_error(e: &StoreError) -> ApiError {
    match e {
        StoreError::BadName(_) => ApiError::BadRequest(e.to_string()),
        StoreError::NoModel(..) => ApiError::NotFound(e.to_string()),
        StoreError::Damaged(..) | StoreError::NotAModel(..) => {
            ApiError::Unprocessable(e.to_string())
        }
        StoreError::Exists(_) => ApiError::Conflict(e.to_string()),
        StoreError::Io(..) => ApiError::Internal(e.to_string()),
    }
}

/// A number of a card, when it is one.
fn figure(card: &Value, path: &[&str]) -> Option<f64> {
    path.iter()
        .try_fold(card, |v, k| v.get(*k))
        .and_then(Value::as_f64)
}

/// One line of a card: the verdict against the model it was compared with, the new MAE and
/// the interval of the difference.
pub fn summary(card: &Value) -> Option<String> {
    let verdict = card.get("verdict").and_then(Value::as_str)?;
    // The model it was scored against: the card names its file; the store's name is the stem.
    let against = card
        .get("current")
        .or_else(|| card.get("from"))
        .and_then(Value::as_str)
        .map(|p| {
            let stem = std::path::Path::new(p).file_stem().and_then(|s| s.to_str());
            stem.unwrap_or(p).to_owned()
        })
        .unwrap_or_else(|| "the current model".to_owned());
    let mut line = match verdict {
        "not shown" => format!("not shown to be better than {against}"),
        v => format!("{v} than {against}"),
    };
    if let Some(mae) = figure(card, &["new", "mae"]) {
        line.push_str(&format!(": MAE {mae:.3}"));
    }
    if let (Some(d), Some(lo), Some(hi)) = (
        figure(card, &["difference", "diff"]),
        figure(card, &["difference", "lo"]),
        figure(card, &["difference", "hi"]),
    ) {
        line.push_str(&format!(", difference {d:+.3} [{lo:+.3}, {hi:+.3}]"));
    }
    Some(line)
}

/// The listing of the store, read off the async runtime.
fn listing(store: &Store, running: Option<&str>) -> Result<Value, StoreError> {
    let mut models = Vec::new();
    for m in store.list()? {
        // A card.json that does not parse leaves the row without its figures.
        let card = store.card_json(&m.name).unwrap_or(None);
        let card_field = |k: &str| card.as_ref().and_then(|c| c.get(k)).cloned();
        let config = card_field("config")
            .or_else(|| m.lineage.recipe.get("config").map(|c| json!(c)))
            .unwrap_or(Value::Null);
        let has_curve = store
            .root()
            .join(&m.name)
            .join(crate::store::CURVE)
            .is_file();
        models.push(json!({
            "name": m.name,
            "config": config,
            "created": m.lineage.stored_utc,
            "from": m.lineage.from,
            "size_bytes": m.size_bytes,
            "has_card": m.has_card,
            "has_curve": has_curve,
            "verdict": card_field("verdict"),
            "summary": card.as_ref().and_then(summary),
            "figures": {
                "mae": card.as_ref().and_then(|c| figure(c, &["new", "mae"])),
                "mae_vs_truth": card.as_ref().and_then(|c| figure(c, &["new", "mae_vs_truth"])),
                "diff": card.as_ref().and_then(|c| figure(c, &["difference", "diff"])),
                "lo": card.as_ref().and_then(|c| figure(c, &["difference", "lo"])),
                "hi": card.as_ref().and_then(|c| figure(c, &["difference", "hi"])),
            },
            "current": m.current,
            "running": running == Some(m.name.as_str()),
        }));
    }
    Ok(json!({
        "ok": true,
        "store": store.root().display().to_string(),
        "current": store.current(),
        "running": running,
        "models": models,
    }))
}

async fn list(State(d): State<Arc<Desk>>) -> Result<Json<Value>, ApiError> {
    let store = d.store.clone();
    let running = d.running();
    let v = tokio::task::spawn_blocking(move || listing(&store, running.as_deref()))
        .await?
        .map_err(|e| store_error(&e))?;
    Ok(Json(v))
}

async fn card(
    State(d): State<Arc<Desk>>,
    UrlPath(name): UrlPath<String>,
) -> Result<Response, ApiError> {
    let store = d.store.clone();
    let n = name.clone();
    let text = tokio::task::spawn_blocking(move || store.card(&n))
        .await?
        .map_err(|e| store_error(&e))?
        .ok_or_else(|| ApiError::NotFound(format!("model {name} has no evaluation card")))?;
    Ok((
        [(header::CONTENT_TYPE, "text/markdown; charset=utf-8")],
        text,
    )
        .into_response())
}

async fn curve(
    State(d): State<Arc<Desk>>,
    UrlPath(name): UrlPath<String>,
) -> Result<Response, ApiError> {
    let store = d.store.clone();
    let n = name.clone();
    let png = tokio::task::spawn_blocking(move || store.curve_png(&n))
        .await?
        .map_err(|e| store_error(&e))?
        .ok_or_else(|| ApiError::NotFound(format!("model {name} has no training curve")))?;
    Ok((
        [
            (header::CONTENT_TYPE, "image/png"),
            (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
        ],
        png,
    )
        .into_response())
}

async fn switch(
    State(d): State<Arc<Desk>>,
    uri: Uri,
    headers: HeaderMap,
    body: Bytes,
) -> Result<Json<Value>, ApiError> {
    d.handle
        .check_lease(super::auth::lease_token(&uri, &headers).as_deref())
        .map_err(|why| {
            ApiError::Forbidden(format!(
                "{why}: switching the model needs the control lease"
            ))
        })?;
    let name = serde_json::from_slice::<Value>(&body)
        .ok()
        .and_then(|v| v.get("name").and_then(Value::as_str).map(str::to_owned))
        .ok_or_else(|| {
            ApiError::BadRequest(
                "expected a JSON body {\"name\": \"MODEL\"} naming a model of GET /api/models"
                    .into(),
            )
        })?;
    let Ok(_one) = d.switching.try_lock() else {
        return Err(ApiError::Conflict(
            "another model switch is in progress; try again".into(),
        ));
    };
    // The files checked against the manifest, then loaded and checked against the contract,
    // off the async runtime (ONNX Runtime builds its sessions here, not on the loop).
    let store = d.store.clone();
    let n = name.clone();
    let loaded = tokio::task::spawn_blocking(move || {
        let path = store.model_path(&n).map_err(|e| store_error(&e))?;
        store.verify(&n).map_err(|e| store_error(&e))?;
        crate::perception::load(&path, crate::perception::LIVE_THREADS).map_err(|why| {
            ApiError::Unprocessable(format!(
                "model {n} was refused at load: {why}; the running model stays"
            ))
        })
    })
    .await??;
    let previous = d.running();
    let op = Op::UseModel {
        name: name.clone(),
        model: Box::new(loaded),
    };
    match d.handle.ask(0, op).await {
        Reply::Done => {}
        Reply::Error(e) => return Err(ApiError::Conflict(e)),
        other => return Err(ApiError::Internal(format!("{other:?}"))),
    }
    if let Ok(mut r) = d.running.lock() {
        *r = Some(name.clone());
    }
    let store = d.store.clone();
    let n = name.clone();
    let pointer = tokio::task::spawn_blocking(move || store.set_current(&n)).await?;
    let mut v = json!({"ok": true, "running": name, "previous": previous, "current": name});
    if let Err(e) = pointer {
        v["current"] = Value::Null;
        v["warning"] = json!(format!(
            "{name} runs, but the store's current pointer was not moved: {e}"
        ));
    }
    Ok(Json(v))
}

#[cfg(test)]
mod tests;
