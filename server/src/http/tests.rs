//! The app tested without a socket: each request goes through [`app`] with `oneshot`.

use std::path::Path;

use axum::body::Body;
use axum::http::{Method, Request};
use serde_json::Value;

use super::*;
use crate::inbox::{Handle, Lease};
use crate::recording::{Recorder, RecorderConfig, SessionInfo};
use crate::sinks::Registry;

const TOKEN: &str = "t0ken";

/// A session's app over `recordings` and `web`, with its pipeline handle (nothing answers it).
fn app_over(recordings: &Path, web: &Path) -> (Router, Handle) {
    let (handle, rx) = Handle::new();
    // Nothing answers the pipeline's requests here; the receiver lives as long as the test.
    std::mem::forget(rx);
    let hub = Hub::new(Registry::default(), handle.clone(), json!({"mode": "live"}));
    let state = AppState {
        hub,
        token: TOKEN.into(),
        web_dir: web.to_path_buf(),
        recordings: recordings.to_path_buf(),
        mode: "live",
        started: Instant::now(),
    };
    (app(state, None), handle)
}

/// Sends one request; returns the status and the body.
async fn check(
    app: &Router,
    method: Method,
    uri: &str,
    headers: &[(&str, &str)],
) -> (u16, Vec<u8>) {
    request(app, method, uri, headers, Body::empty()).await
}

/// Sends one request with a body; returns the status and the body of the answer.
pub(super) async fn request(
    app: &Router,
    method: Method,
    uri: &str,
    headers: &[(&str, &str)],
    body: Body,
) -> (u16, Vec<u8>) {
    let mut req = Request::builder().method(method).uri(uri);
    for (k, v) in headers {
        req = req.header(*k, *v);
    }
    let req = req.body(body).unwrap_or_default();
    let Ok(resp) = app.clone().oneshot(req).await;
    let status = resp.status().as_u16();
    let body = axum::body::to_bytes(resp.into_body(), 1 << 26)
        .await
        .map(|b| b.to_vec())
        .unwrap_or_default();
    (status, body)
}

pub(super) fn json_of(body: &[u8]) -> Value {
    serde_json::from_slice(body).unwrap_or(Value::Null)
}

#[tokio::test]
async fn every_guarded_route_refuses_without_the_token_with_one_body() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (app, _h) = app_over(dir.path(), dir.path());
    let routes = [
        (Method::GET, "/ws"),
        (Method::GET, "/api/recordings"),
        (Method::GET, "/api/recordings/a.mcap"),
        (Method::DELETE, "/api/recordings/a.mcap"),
    ];
    let mut bodies = Vec::new();
    for (m, uri) in routes {
        let (code, body) = check(&app, m.clone(), uri, &[]).await;
        assert_eq!(code, 401, "{m} {uri}");
        bodies.push(json_of(&body));
        let wrong = format!("{uri}?token=nope");
        let (code, body) = check(&app, m, &wrong, &[]).await;
        assert_eq!(code, 401, "{wrong}");
        assert_eq!(json_of(&body)["error"], "wrong token");
    }
    assert!(bodies.windows(2).all(|w| w[0] == w[1]), "{bodies:?}");
    assert_eq!(bodies[0]["ok"], false);
    // Health needs no token; a WebSocket route with the token but no upgrade is not a 401.
    let (code, body) = check(&app, Method::GET, "/api/health", &[]).await;
    assert_eq!(
        (code, json_of(&body)["ok"].clone()),
        (200, Value::Bool(true))
    );
    let bearer = format!("Bearer {TOKEN}");
    let (code, _) = check(&app, Method::GET, "/ws", &[("authorization", &bearer)]).await;
    assert_ne!(code, 401);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn recordings_list_download_delete_and_no_traversal() {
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
    std::fs::write(dir.path().join("secret.mcap"), b"secret").expect("write");
    let size = std::fs::metadata(&path).expect("meta").len() as usize;
    let (app, handle) = app_over(&rec_dir, dir.path());
    let t = format!("token={TOKEN}");

    let (code, body) = check(&app, Method::GET, &format!("/api/recordings?{t}"), &[]).await;
    assert_eq!(code, 200);
    let v = json_of(&body);
    assert_eq!(v[0]["name"], "a-belltower.mcap");
    assert_eq!(v[0]["scenario"], "belltower");

    let uri = format!("/api/recordings/a-belltower.mcap?{t}");
    let (code, body) = check(&app, Method::GET, &uri, &[]).await;
    assert_eq!((code, body.len()), (200, size));
    assert!(body.starts_with(mcap::MAGIC));
    for bad in [
        "/api/recordings/..%2Fsecret.mcap",
        "/api/recordings/%2E%2E%2Fsecret.mcap",
        "/api/recordings/..",
        "/api/recordings/a.txt",
    ] {
        let (code, _) = check(&app, Method::GET, &format!("{bad}?{t}"), &[]).await;
        assert_eq!(code, 400, "{bad}");
    }
    let none = format!("/api/recordings/none.mcap?{t}");
    assert_eq!(check(&app, Method::GET, &none, &[]).await.0, 404);

    // Deleting needs the controller's lease token.
    let (code, body) = check(&app, Method::DELETE, &uri, &[]).await;
    assert_eq!(code, 403);
    assert!(
        json_of(&body)["error"]
            .as_str()
            .is_some_and(|e| e.starts_with("not the controller:"))
    );
    handle.publish_lease(Some(Lease {
        name: "ann".into(),
        token: "L".into(),
    }));
    let lease = [("x-lease-token", "L")];
    let bad = format!("/api/recordings/..%2Fsecret.mcap?{t}");
    assert_eq!(check(&app, Method::DELETE, &bad, &lease).await.0, 400);
    assert_eq!(
        check(&app, Method::DELETE, &uri, &[("x-lease-token", "M")])
            .await
            .0,
        403
    );
    assert!(path.exists());
    assert_eq!(check(&app, Method::DELETE, &uri, &lease).await.0, 200);
    assert!(!path.exists());
    assert!(dir.path().join("secret.mcap").exists());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recording_in_progress_is_not_deleted() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("live.mcap");
    let _rec = Recorder::create(&path, &SessionInfo::default(), RecorderConfig::default())
        .expect("create");
    let (app, handle) = app_over(dir.path(), dir.path());
    handle.publish_lease(Some(Lease {
        name: "ann".into(),
        token: "L".into(),
    }));
    let uri = format!("/api/recordings/live.mcap?token={TOKEN}&lease=L");
    assert_eq!(check(&app, Method::DELETE, &uri, &[]).await.0, 409);
    assert!(path.exists());
}

#[tokio::test]
async fn the_console_is_served_without_leaving_its_folder() {
    let dir = tempfile::tempdir().expect("tempdir");
    let web = dir.path().join("web");
    let (app, _h) = app_over(dir.path(), &web);
    let (code, body) = check(&app, Method::GET, "/", &[]).await;
    assert_eq!(code, 200);
    assert!(String::from_utf8_lossy(&body).contains("not built"));

    std::fs::create_dir_all(web.join("assets")).expect("mkdir");
    std::fs::write(web.join("index.html"), "<p>console</p>").expect("write");
    std::fs::write(web.join("assets/app.js"), "let x = 1;").expect("write");
    std::fs::write(dir.path().join("secret.txt"), "secret").expect("write");
    let (code, body) = check(&app, Method::GET, "/", &[]).await;
    assert_eq!((code, body), (200, b"<p>console</p>".to_vec()));
    let (code, body) = check(&app, Method::GET, "/assets/app.js", &[]).await;
    assert_eq!((code, body), (200, b"let x = 1;".to_vec()));
    // A route of the single-page app gets the index; a missing asset does not.
    assert_eq!(check(&app, Method::GET, "/review/today", &[]).await.0, 200);
    assert_eq!(
        check(&app, Method::GET, "/assets/none.js", &[]).await.0,
        404
    );
    for bad in [
        "/../secret.txt",
        "/assets/../../secret.txt",
        "/%2e%2e/secret.txt",
    ] {
        let (code, body) = check(&app, Method::GET, bad, &[]).await;
        assert_ne!(body, b"secret".to_vec(), "{bad}: {code}");
    }
}

#[tokio::test]
async fn listing_never_reads_the_file_being_recorded() {
    use crate::recording::ChannelSpec;
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("live.mcap");
    let mut rec = Recorder::create(&path, &SessionInfo::default(), RecorderConfig::default())
        .expect("create");
    let ch = rec
        .add_channel(&ChannelSpec::json("/robot/state", "x", "{}"))
        .expect("channel");
    let t0 = Instant::now();
    for i in 0..200_u64 {
        rec.write(ch, i * 100_000_000, b"{}", t0).expect("write");
    }
    let (app, _h) = app_over(dir.path(), dir.path());
    let uri = format!("/api/recordings?token={TOKEN}");
    let (code, body) = check(&app, Method::GET, &uri, &[]).await;
    assert_eq!(code, 200);
    let list: serde_json::Value = serde_json::from_slice(&body).expect("json");
    // The recorder holds the file: its name and size are listed, its messages are not scanned
    // (a scan would find 20 s of them on every call while it grows).
    assert_eq!(list[0]["name"], "live.mcap");
    assert_eq!(list[0]["complete"], false);
    assert_eq!(list[0]["duration_s"].as_f64(), Some(0.0));
    drop(rec);
    // Left unfinished (the recorder gone), it is read once and its duration shown.
    let (_, body) = check(&app, Method::GET, &uri, &[]).await;
    let list: serde_json::Value = serde_json::from_slice(&body).expect("json");
    assert!(
        list[0]["duration_s"].as_f64().is_some_and(|d| d > 19.0),
        "{list}"
    );
}

#[tokio::test]
async fn a_page_of_another_site_cannot_open_the_socket() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (app, _h) = app_over(dir.path(), dir.path());
    let uri = format!("/ws?token={TOKEN}");
    let evil = [("Origin", "http://evil.example"), ("Host", "robot:8080")];
    let (code, body) = check(&app, Method::GET, &uri, &evil).await;
    assert_eq!(code, 403, "{}", String::from_utf8_lossy(&body));
    // The server's own page passes the origin check (and fails only as no real upgrade).
    let own = [("Origin", "http://robot:8080"), ("Host", "robot:8080")];
    assert_ne!(check(&app, Method::GET, &uri, &own).await.0, 403);
}

#[tokio::test]
async fn a_recordings_story_and_report_come_from_one_reading() {
    let dir = tempfile::tempdir().expect("tempdir");
    let rec_dir = dir.path().join("recordings");
    std::fs::create_dir_all(&rec_dir).expect("mkdir");
    crate::review::tests::mission_recording(&rec_dir, true);
    let (app, _handle) = app_over(&rec_dir, dir.path());
    let t = format!("token={TOKEN}");
    let (code, body) = check(
        &app,
        Method::GET,
        &format!("/api/recordings/mission.mcap/story?buckets=100&{t}"),
        &[],
    )
    .await;
    assert_eq!(code, 200, "{}", String::from_utf8_lossy(&body));
    let v = json_of(&body);
    assert_eq!(v["summary"]["waypoints_reached"], json!(1));
    assert!(
        v["series"]["speed_mps"]["t_s"]
            .as_array()
            .is_some_and(|a| a.len() <= 100)
    );
    assert!(v["events"].as_array().is_some_and(|e| e.len() >= 8));
    let (code, body) = check(
        &app,
        Method::GET,
        &format!("/api/recordings/mission.mcap/report?{t}"),
        &[],
    )
    .await;
    assert_eq!(code, 200);
    assert!(String::from_utf8_lossy(&body).starts_with("<!doctype html>"));
    let (_, body) = check(
        &app,
        Method::GET,
        &format!("/api/recordings/mission.mcap/report?json&{t}"),
        &[],
    )
    .await;
    assert_eq!(json_of(&body)["summary"], v["summary"]);
    let (code, body) = check(
        &app,
        Method::GET,
        &format!("/api/compare?a=mission.mcap&b=mission.mcap&{t}"),
        &[],
    )
    .await;
    assert_eq!(code, 200);
    assert!(String::from_utf8_lossy(&body).contains("B − A"));
    // A clip of 5–10 s is a recording of its own with the session kept.
    let (code, body) = check(
        &app,
        Method::GET,
        &format!("/api/recordings/mission.mcap/clip?from_ns=5000000000&to_ns=10000000000&{t}"),
        &[],
    )
    .await;
    assert_eq!(code, 200);
    let clip = dir.path().join("clip.mcap");
    std::fs::write(&clip, &body).expect("write");
    let story = crate::review::Story::read(&clip).expect("the clip reads");
    assert!(
        (story.summary.duration_s - 5.0).abs() < 1e-6,
        "{:?}",
        story.summary
    );
    assert_eq!(
        story.session.get("scenario").map(String::as_str),
        Some("open-field")
    );
    // The Rerun export is an .rrd (its stream header, "RRF2"), named after the recording.
    let (code, body) = check(
        &app,
        Method::GET,
        &format!("/api/recordings/mission.mcap/rerun?{t}"),
        &[],
    )
    .await;
    assert_eq!(code, 200);
    assert!(
        body.starts_with(b"RRF2"),
        "{:?}",
        &body[..body.len().min(8)]
    );
    for (uri, want) in [
        ("/api/recordings/mission.mcap/clip?from_ns=5&to_ns=5", 400),
        ("/api/recordings/none.mcap/clip?from_ns=5&to_ns=6", 404),
        ("/api/recordings/none.mcap/rerun", 404),
        ("/api/recordings/..%2Fx.mcap/rerun", 400),
        ("/api/compare?a=mission.mcap&b=none.mcap", 404),
        ("/api/compare?a=mission.mcap", 400),
        ("/api/recordings/mission.mcap/story?buckets=5", 400),
        ("/api/recordings/none.mcap/story", 404),
        ("/api/recordings/..%2Fx.mcap/report", 400),
    ] {
        let (code, _) = check(
            &app,
            Method::GET,
            &format!("{uri}{}{t}", if uri.contains('?') { "&" } else { "?" }),
            &[],
        )
        .await;
        assert_eq!(code, want, "{uri}");
    }
}

#[tokio::test]
async fn the_33rd_client_is_refused_until_one_leaves() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (handle, rx) = Handle::new();
    std::mem::forget(rx);
    let hub = Hub::new(Registry::default(), handle, json!({"mode": "live"}));
    let state = AppState {
        hub: hub.clone(),
        token: TOKEN.into(),
        web_dir: dir.path().to_path_buf(),
        recordings: dir.path().to_path_buf(),
        mode: "live",
        started: Instant::now(),
    };
    let app = app(state, None);
    let mut members: Vec<_> = (0..protocol::limits::MAX_CLIENTS)
        .map(|_| hub.join())
        .collect();
    let uri = format!("/ws?token={TOKEN}");
    let upgrade = [
        ("Connection", "upgrade"),
        ("Upgrade", "websocket"),
        ("Sec-WebSocket-Version", "13"),
        ("Sec-WebSocket-Key", "dGhlIHNhbXBsZSBub25jZQ=="),
    ];
    let (code, body) = check(&app, Method::GET, &uri, &upgrade).await;
    assert_eq!(code, 503, "{}", String::from_utf8_lossy(&body));
    let message = json_of(&body).to_string();
    assert!(message.contains("32 clients are connected"), "{message}");
    // One leaves: the next one gets past the limit (and fails only as no real upgrade).
    members.pop();
    assert_ne!(check(&app, Method::GET, &uri, &upgrade).await.0, 503);
}
