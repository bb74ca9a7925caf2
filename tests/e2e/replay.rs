//! End to end: in-process replay (`POST /api/replay`, `POST /api/live`) on a running
//! `wayfaster run`, with the WebSocket client kept connected through both switches, and the
//! deletion of a recording by the lease holder only.

use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::{Context, ensure};
use e2e::{Client, Got, Server, binary, check_recording, http, http_bytes, offset};
use serde_json::{Value, json};

/// Reads frames until a `serverInfo` of `mode` arrives, then until the `advertise` after it.
async fn until_mode(c: &mut Client, mode: &str) -> anyhow::Result<Value> {
    let t0 = Instant::now();
    let info = loop {
        ensure!(
            t0.elapsed() < Duration::from_secs(20),
            "no serverInfo {mode}"
        );
        if let Got::Text(v) = c.recv().await?
            && v["op"] == "serverInfo"
            && v["metadata"]["mode"] == mode
        {
            break v;
        }
    };
    loop {
        ensure!(t0.elapsed() < Duration::from_secs(20), "no advertise");
        if let Got::Text(v) = c.recv().await?
            && v["op"] == "advertise"
        {
            return Ok(info);
        }
    }
}

/// Reads frames until `pred` holds (at most 20 s).
async fn until(
    c: &mut Client,
    what: &str,
    mut pred: impl FnMut(&Client) -> bool,
) -> anyhow::Result<()> {
    let t0 = Instant::now();
    while !pred(c) {
        ensure!(
            t0.elapsed() < Duration::from_secs(20),
            "timed out waiting for {what}"
        );
        c.recv().await?;
    }
    Ok(())
}

fn robot_t_ns(c: &Client) -> Option<u64> {
    c.latest.get("/robot/state")?["t_ns"].as_u64()
}

#[tokio::test]
async fn replay_and_back_to_live_keep_the_connection() -> anyhow::Result<()> {
    let dir = std::env::temp_dir().join(format!("wayfaster-e2e-replay-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    // A short headless recording to open, and a file that is not a recording at all.
    let status = Command::new(binary()?)
        .args([
            "sim-record",
            "--scenario",
            "open-field",
            "--duration-s",
            "4",
        ])
        .arg("--out")
        .arg(dir.join("fixture.mcap"))
        .env(
            "XDG_RUNTIME_DIR",
            std::env::var_os("XDG_RUNTIME_DIR").unwrap_or_else(|| "/tmp".into()),
        )
        .status()
        .context("running wayfaster sim-record")?;
    ensure!(status.success(), "wayfaster sim-record failed");
    std::fs::write(dir.join("corrupt.mcap"), b"this is not an MCAP file")?;

    let server = Server::start_in(&dir, &["--scenario", "open-field", "--speed", "1"])?;
    let addr = server.addr.clone();
    let auth = format!("Bearer {}", server.token);
    let auth = [("Authorization", auth.as_str())];
    let replay = |name: &str| json!({"name": name}).to_string();

    let mut ctl = Client::connect(&addr, Some(&server.token), "operator").await?;
    ctl.subscribe_all().await?;
    until(&mut ctl, "the live robot state", |c| {
        robot_t_ns(c).is_some()
    })
    .await?;

    // Errors are JSON with the right status, and change nothing.
    let (code, _) = http(&addr, "POST", "/api/replay", &[], &replay("fixture.mcap"))?;
    assert_eq!(code, 401);
    let (code, v) = http(&addr, "POST", "/api/replay", &auth, &replay("none.mcap"))?;
    assert_eq!(code, 404, "{v}");
    let (code, v) = http(&addr, "POST", "/api/replay", &auth, &replay("../x.mcap"))?;
    assert_eq!(code, 400, "{v}");
    let (code, v) = http(&addr, "POST", "/api/replay", &auth, &replay("corrupt.mcap"))?;
    assert_eq!(code, 422, "{v}");
    assert!(
        v["error"]
            .as_str()
            .is_some_and(|e| e.contains("corrupt.mcap")),
        "{v}"
    );

    // Not while a mission runs.
    let d = &ctl.latest["/robot/state"]["datum"];
    let (lat0, lon0) = (
        d["lat_deg"].as_f64().context("datum")?,
        d["lon_deg"].as_f64().context("datum")?,
    );
    let (lat, lon) = offset(lat0, lon0, 0.0, -20.0);
    let acquired = ctl.start_mission_to(lat, lon).await?;
    let lease = acquired["lease_token"].as_str().context("lease_token")?;
    let holder = [auth[0], ("X-Lease-Token", lease)];
    // While someone controls, switching everyone to a replay is the controller's alone.
    let (code, v) = http(&addr, "POST", "/api/replay", &auth, &replay("fixture.mcap"))?;
    assert_eq!(code, 403, "{v}");
    assert!(
        v["error"]
            .as_str()
            .is_some_and(|e| e.contains("needs the control lease")),
        "{v}"
    );
    let (code, v) = http(&addr, "POST", "/api/live", &auth, "{}")?;
    assert_eq!(code, 403, "{v}");
    let (code, v) = http(
        &addr,
        "POST",
        "/api/replay",
        &holder,
        &replay("fixture.mcap"),
    )?;
    assert_eq!(code, 409, "{v}");
    assert!(
        v["error"]
            .as_str()
            .is_some_and(|e| e.contains("stop it first")),
        "{v}"
    );
    ctl.call("/mission/pause", &json!({}))
        .await?
        .map_err(anyhow::Error::msg)?;

    // Into the replay: the same connection gets the recording's channels and playback.
    let live_t = robot_t_ns(&ctl).unwrap_or(0);
    let (code, v) = http(
        &addr,
        "POST",
        "/api/replay",
        &holder,
        &replay("fixture.mcap"),
    )?;
    assert_eq!(code, 200, "{v}");
    let end_ns = v["end_ns"].as_u64().context("end_ns")?;
    let info = until_mode(&mut ctl, "replay").await?;
    assert!(
        info["capabilities"]
            .as_array()
            .is_some_and(|c| c.contains(&json!("playbackControl"))),
        "{info}"
    );
    assert_eq!(info["metadata"]["recording"], "fixture.mcap");
    ctl.latest.clear();
    ctl.subscribe_all().await?;
    until(&mut ctl, "replayed robot states", |c| {
        robot_t_ns(c).is_some() && c.playback.is_some()
    })
    .await?;
    let (code, v) = http(&addr, "GET", "/api/health", &[], "")?;
    assert_eq!((code, v["mode"].as_str()), (200, Some("replay")), "{v}");
    // A service other than the lease and the e-stop is refused while replaying.
    let r = ctl.call("/mission/resume", &json!({})).await?;
    assert!(r.as_ref().is_err_and(|m| m.contains("replays")), "{r:?}");
    // A viewer may not move the controller's replay.
    let mut viewer = Client::connect(&addr, Some(&server.token), "viewer").await?;
    viewer
        .send_json(&json!({"op": "playbackControl", "playbackCommand": 1,
            "playbackSpeed": 1.0, "seekTime": 0, "requestId": "viewer-seek"}))
        .await?;
    until(
        &mut viewer,
        "the refusal of a viewer's playbackControl",
        |c| {
            c.statuses.iter().any(|m| {
                m["message"]
                    .as_str()
                    .is_some_and(|m| m.contains("playbackControl: not the controller"))
            })
        },
    )
    .await?;
    drop(viewer);
    // Pause and seek to the middle.
    let mid = end_ns / 2;
    ctl.send_json(&json!({"op": "playbackControl", "playbackCommand": 1,
        "playbackSpeed": 1.0, "seekTime": mid, "requestId": "seek"}))
        .await?;
    until(&mut ctl, "the seek", |c| {
        c.playback
            .is_some_and(|(s, t, seek)| s == 1 && seek && t == mid)
    })
    .await?;

    // Back to live on the same connection; the sim carries on where it stood.
    let (code, v) = http(&addr, "POST", "/api/live", &holder, "{}")?;
    assert_eq!(code, 200, "{v}");
    until_mode(&mut ctl, "live").await?;
    ctl.latest.clear();
    ctl.subscribe_all().await?;
    until(&mut ctl, "live robot states again", |c| {
        robot_t_ns(c).is_some_and(|t| t >= live_t)
    })
    .await?;
    let (code, v) = http(&addr, "GET", "/api/health", &[], "")?;
    assert_eq!((code, v["mode"].as_str()), (200, Some("live")), "{v}");

    review_agrees_with_the_official_reader(&addr, &auth, &dir)?;

    // Deleting needs the lease token the controller's session got.
    let target = "/api/recordings/fixture.mcap";
    let (code, v) = http(&addr, "DELETE", target, &auth, "")?;
    assert_eq!(code, 403, "{v}");
    assert!(
        v["error"].as_str().is_some_and(|e| e.contains("operator")),
        "{v}"
    );
    let wrong = [auth[0], ("X-Lease-Token", "0123")];
    let (code, _) = http(&addr, "DELETE", target, &wrong, "")?;
    assert_eq!(code, 403);
    assert!(dir.join("fixture.mcap").exists());
    let (code, v) = http(&addr, "DELETE", target, &holder, "")?;
    assert_eq!(code, 200, "{v}");
    assert!(!dir.join("fixture.mcap").exists());
    // Once the controller releases, its token no longer deletes anything.
    ctl.call("/control/release", &json!({}))
        .await?
        .map_err(anyhow::Error::msg)?;
    let (code, v) = http(&addr, "DELETE", "/api/recordings/corrupt.mcap", &holder, "")?;
    assert_eq!(code, 403, "{v}");
    drop(server);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

/// The review's figures and its range download, read by the official Python `mcap` reader: the
/// report's duration is the span of the file's log times, and a downloaded range is a valid
/// recording (every message decodes and follows its schema) of that range's length.
fn review_agrees_with_the_official_reader(
    addr: &str,
    auth: &[(&str, &str)],
    dir: &std::path::Path,
) -> anyhow::Result<()> {
    let file = dir.join("fixture.mcap");
    let official = check_recording(&file)?;
    let out = Command::new(binary()?)
        .arg("report")
        .arg(&file)
        .arg("--json")
        .output()
        .context("running wayfaster report")?;
    ensure!(out.status.success(), "wayfaster report failed: {out:?}");
    let report: Value = serde_json::from_slice(&out.stdout)?;
    let ours = report["summary"]["duration_s"].as_f64().unwrap_or(f64::NAN);
    let theirs = official["duration_s"].as_f64().unwrap_or(f64::NAN);
    ensure!(
        (ours - theirs).abs() < 1e-6,
        "the report says {ours} s, the mcap reader {theirs} s"
    );
    let (code, story) = http(addr, "GET", "/api/recordings/fixture.mcap/story", auth, "")?;
    ensure!(code == 200, "story: {code} {story}");
    let t0_ns = story["t0_ns"].as_u64().context("the story's t0_ns")?;
    let (from_ns, to_ns) = (t0_ns + 1_000_000_000, t0_ns + 3_000_000_000);
    let target = format!("/api/recordings/fixture.mcap/clip?from_ns={from_ns}&to_ns={to_ns}");
    let (code, bytes) = http_bytes(addr, "GET", &target, auth, "")?;
    ensure!(
        code == 200,
        "clip: {code} {}",
        String::from_utf8_lossy(&bytes)
    );
    let clip = dir.join("clip.mcap");
    std::fs::write(&clip, &bytes)?;
    let read = check_recording(&clip)?;
    let span = read["duration_s"].as_f64().unwrap_or(f64::NAN);
    ensure!(
        span <= 2.0 + 1e-9 && span > 1.5,
        "the 2 s clip spans {span} s: {read}"
    );
    for (topic, n) in read["channels"].as_object().into_iter().flatten() {
        ensure!(
            official["channels"].get(topic).is_some(),
            "the clip has {topic}, the recording does not"
        );
        ensure!(
            n.as_u64() <= official["channels"][topic].as_u64(),
            "the clip has more {topic} than the recording"
        );
    }
    ensure!(
        read["metadata"] == official["metadata"],
        "the clip's metadata {} is not the recording's {}",
        read["metadata"],
        official["metadata"]
    );
    std::fs::remove_file(&clip)?;
    Ok(())
}
