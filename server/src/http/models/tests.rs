//! The model routes tested without a socket: each request goes through the app with
//! `oneshot`, over a temporary store holding the committed tiny model under two names and a
//! model whose parts break the contract. A thread stands in for the pipeline's inbox and
//! answers a switch as the pipeline does: refused while `mission` is set.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use axum::Router;
use axum::body::Body;
use axum::http::{Method, Request};
use serde_json::{Value, json};
use tower::ServiceExt as _;

use super::Desk;
use crate::http::tests::{json_of, request};
use crate::http::{AppState, app_with};
use crate::inbox::{Handle, Lease};
use crate::sinks::Registry;
use crate::sinks::ws::Hub;
use crate::store::{Lineage, Store, part_path};

const TOKEN: &str = "t0ken";
const LEASE: &str = "l3ase";

fn tiny() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/fixtures/tiny/tiny.onnx")
}

/// A store with `tiny` (current), `tiny-b` (with a card, its JSON and a curve) and `bad`
/// (the image and fusion parts swapped, so that the contract check refuses it).
fn store(dir: &Path) -> Store {
    let store = Store::at(dir.join("store"));
    let lineage = Lineage {
        source: "test".into(),
        stored_utc: "2026-12-21T00:00:00Z".into(),
        ..Lineage::default()
    };
    store
        .import(&tiny(), "tiny", &lineage)
        .expect("import tiny");
    store
        .import(&tiny(), "tiny-b", &lineage)
        .expect("import tiny-b");
    let b = dir.join("store/tiny-b");
    std::fs::write(b.join("card.md"), "# tiny-b\n\nbetter\n").expect("card");
    let card = json!({"name": "tiny-b", "config": "tiny", "from": "tiny", "verdict": "better",
        "difference": {"diff": -0.012, "lo": -0.018, "hi": -0.006},
        "new": {"mae_mu": 0.05, "mae_nu": 0.09, "mae": 0.07, "mae_vs_truth": 0.08}});
    std::fs::write(b.join("card.json"), card.to_string()).expect("card.json");
    std::fs::write(b.join("curve.png"), b"\x89PNG\r\n\x1a\nnot really").expect("curve");
    let bad = dir.join("bad");
    std::fs::create_dir_all(&bad).expect("dir");
    let model = bad.join("bad.onnx");
    for (from, to) in [
        (tiny(), model.clone()),
        (part_path(&tiny(), "fusion"), part_path(&model, "image")),
        (
            part_path(&tiny(), "compress"),
            part_path(&model, "compress"),
        ),
        (part_path(&tiny(), "image"), part_path(&model, "fusion")),
    ] {
        std::fs::copy(from, to).expect("copy");
    }
    store.import(&model, "bad", &lineage).expect("import bad");
    store
}

/// The app over a store, with the lease held by `LEASE` and a pipeline stand-in.
fn app(dir: &Path, mission: Arc<AtomicBool>) -> Router {
    let (handle, rx) = Handle::new();
    std::thread::spawn(move || {
        for r in rx {
            let reply = match r.op {
                protocol::Op::UseModel { .. } if mission.load(Ordering::SeqCst) => {
                    protocol::Reply::Error("a mission is running: pause it".into())
                }
                _ => protocol::Reply::Done,
            };
            if let Some(tx) = r.reply {
                let _ = tx.send(reply);
            }
        }
    });
    handle.publish_lease(Some(Lease {
        name: "ann".into(),
        token: LEASE.into(),
    }));
    let hub = Hub::new(Registry::default(), handle.clone(), json!({"mode": "live"}));
    let state = AppState {
        hub,
        token: TOKEN.into(),
        web_dir: dir.to_path_buf(),
        recordings: dir.to_path_buf(),
        mode: "live",
        started: Instant::now(),
    };
    let desk = Desk::new(store(dir), handle, Some("tiny".into()));
    app_with(state, None, Some(desk))
}

async fn send(app: &Router, method: Method, uri: &str, lease: bool, body: &str) -> (u16, Vec<u8>) {
    let auth = format!("Bearer {TOKEN}");
    let mut headers = vec![("authorization", auth.as_str())];
    if lease {
        headers.push(("x-lease-token", LEASE));
    }
    request(app, method, uri, &headers, Body::from(body.to_owned())).await
}

/// Asks to switch to `name`: the status and the error's text (empty on success).
async fn switch(app: &Router, lease: bool, name: Option<&str>) -> (u16, String) {
    let body = name.map_or_else(|| "{}".to_owned(), |n| json!({"name": n}).to_string());
    let (code, body) = send(app, Method::POST, "/api/models/switch", lease, &body).await;
    let error = json_of(&body)["error"]
        .as_str()
        .unwrap_or_default()
        .to_owned();
    (code, error)
}

async fn listing(app: &Router) -> Value {
    let (code, body) = send(app, Method::GET, "/api/models", false, "").await;
    assert_eq!(code, 200);
    json_of(&body)
}

#[tokio::test]
async fn the_store_is_listed_with_its_cards() {
    let dir = tempfile::tempdir().expect("tempdir");
    let app = app(dir.path(), Arc::new(AtomicBool::new(false)));
    let v = listing(&app).await;
    let names: Vec<&str> = v["models"]
        .as_array()
        .map(|m| m.iter().filter_map(|m| m["name"].as_str()).collect())
        .unwrap_or_default();
    assert_eq!(names, ["bad", "tiny", "tiny-b"]);
    assert_eq!(
        (v["current"].as_str(), v["running"].as_str()),
        (Some("tiny"), Some("tiny"))
    );
    let b = &v["models"][2];
    assert_eq!(b["verdict"], "better");
    assert_eq!(b["config"], "tiny");
    assert_eq!(b["created"], "2026-12-21T00:00:00Z");
    assert_eq!(b["has_curve"], true);
    assert_eq!(
        b["summary"],
        "better than tiny: MAE 0.070, difference -0.012 [-0.018, -0.006]"
    );
    assert_eq!(
        (b["current"].as_bool(), b["running"].as_bool()),
        (Some(false), Some(false))
    );
    assert_eq!(v["models"][1]["running"], true);
    assert!(v["models"][1]["verdict"].is_null());

    let (code, body) = send(&app, Method::GET, "/api/models/tiny-b/card", false, "").await;
    assert_eq!(code, 200);
    assert_eq!(String::from_utf8_lossy(&body), "# tiny-b\n\nbetter\n");
    let (code, body) = send(&app, Method::GET, "/api/models/tiny-b/curve.png", false, "").await;
    assert_eq!(code, 200);
    assert!(body.starts_with(b"\x89PNG"));
    let (code, _) = send(&app, Method::GET, "/api/models/tiny/card", false, "").await;
    assert_eq!(code, 404, "tiny has no card");
    let (code, _) = send(&app, Method::GET, "/api/models/nope/card", false, "").await;
    assert_eq!(code, 404);
    // Names that would leave the store are refused before any file is read.
    for uri in ["/api/models/..%2Fx/card", "/api/models/.hidden/card"] {
        let (code, _) = send(&app, Method::GET, uri, false, "").await;
        assert_eq!(code, 400, "{uri}");
    }
    // Without the session's token nothing is listed.
    let req = Request::builder()
        .uri("/api/models")
        .body(Body::empty())
        .unwrap_or_default();
    let Ok(resp) = app.clone().oneshot(req).await;
    assert_eq!(resp.status().as_u16(), 401);
}

#[tokio::test]
async fn a_switch_needs_the_lease_and_a_paused_mission_and_moves_the_pointer() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mission = Arc::new(AtomicBool::new(true));
    let app = app(dir.path(), mission.clone());
    let (code, e) = switch(&app, false, Some("tiny-b")).await;
    assert_eq!(code, 403);
    assert!(e.contains("ann holds control"), "{e}");
    assert_eq!(switch(&app, true, None).await.0, 400);
    assert_eq!(switch(&app, true, Some("nope")).await.0, 404);
    // A mission runs: refused with the reason, nothing moves.
    let (code, e) = switch(&app, true, Some("tiny-b")).await;
    assert_eq!(code, 409);
    assert!(e.contains("mission"), "{e}");
    let v = listing(&app).await;
    assert_eq!(
        (v["current"].as_str(), v["running"].as_str()),
        (Some("tiny"), Some("tiny"))
    );
    // A model that breaks the contract is refused at load; the running one stays.
    mission.store(false, Ordering::SeqCst);
    let (code, e) = switch(&app, true, Some("bad")).await;
    assert_eq!(code, 422);
    assert!(
        e.contains("models/CONTRACT.md") && e.contains("the running model stays"),
        "{e}"
    );
    let v = listing(&app).await;
    assert_eq!(
        (v["current"].as_str(), v["running"].as_str()),
        (Some("tiny"), Some("tiny"))
    );
    // A damaged model (a file that does not match its manifest) is refused too.
    std::fs::write(dir.path().join("store/tiny/tiny.fusion.onnx"), b"x").expect("damage");
    let (code, e) = switch(&app, true, Some("tiny")).await;
    assert_eq!(code, 422, "{e}");
    // With the lease and no running mission the switch is taken.
    let body = json!({"name": "tiny-b"}).to_string();
    let (code, body) = send(&app, Method::POST, "/api/models/switch", true, &body).await;
    assert_eq!(code, 200, "{}", String::from_utf8_lossy(&body));
    let v = json_of(&body);
    assert_eq!(
        (v["running"].as_str(), v["previous"].as_str()),
        (Some("tiny-b"), Some("tiny"))
    );
    let v = listing(&app).await;
    assert_eq!(
        (v["current"].as_str(), v["running"].as_str()),
        (Some("tiny-b"), Some("tiny-b"))
    );
    assert_eq!(
        Store::at(dir.path().join("store")).current().as_deref(),
        Some("tiny-b")
    );
}

#[test]
fn a_cards_summary_names_the_model_it_was_scored_against() {
    let card = json!({
        "verdict": "better", "from": "/s/lite/lite.onnx", "current": "/s/field-1/field-1.onnx",
        "new": {"mae": 0.0443}, "difference": {"diff": -0.0275, "lo": -0.0381, "hi": -0.0176},
    });
    assert_eq!(
        super::summary(&card).as_deref(),
        Some("better than field-1: MAE 0.044, difference -0.028 [-0.038, -0.018]")
    );
    assert_eq!(super::summary(&json!({"new": {"mae": 0.1}})), None);
}
