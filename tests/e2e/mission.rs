//! End to end: the real `wayfaster run` on the simulator, driven over the Foxglove WebSocket
//! protocol: a mission to three waypoints, the lease, the token, the deadman, and bad input.

use std::time::{Duration, Instant};

use e2e::{Client, Got, Server, offset};
use serde_json::{Value, json};

/// Waits (reading frames) until `pred` holds, for at most `wall` of wall time.
async fn until(
    c: &mut Client,
    wall: Duration,
    what: &str,
    mut pred: impl FnMut(&Client) -> bool,
) -> anyhow::Result<()> {
    let t0 = Instant::now();
    while !pred(c) {
        if t0.elapsed() > wall {
            anyhow::bail!("timed out waiting for {what}");
        }
        c.recv().await?;
    }
    Ok(())
}

fn datum(c: &Client) -> Option<(f64, f64)> {
    let d = &c.latest.get("/robot/state")?["datum"];
    Some((d["lat_deg"].as_f64()?, d["lon_deg"].as_f64()?))
}

/// The robot's speed in its latest state, 0 before the first.
fn speed(c: &Client) -> f64 {
    c.latest
        .get("/robot/state")
        .and_then(|s| s["speed_mps"].as_f64())
        .unwrap_or(0.0)
}

/// The sim time of the robot's latest state.
fn t_ns(c: &Client) -> u64 {
    c.latest
        .get("/robot/state")
        .and_then(|s| s["t_ns"].as_u64())
        .unwrap_or(0)
}

fn mission_state(c: &Client) -> &str {
    c.latest
        .get("/mission/state")
        .and_then(|m| m["state"].as_str())
        .unwrap_or("")
}

#[tokio::test]
async fn a_mission_reaches_three_waypoints_and_only_the_controller_commands() -> anyhow::Result<()>
{
    // A long deadman: this test checks the lease, not the link (a loaded CI machine may pause
    // between frames); the link test is the next one.
    let server = Server::start(&[
        "--scenario",
        "open-field",
        "--speed",
        "4",
        "--deadman-s",
        "10",
    ])?;

    // Without the token the upgrade is refused.
    let refused = Client::connect(&server.addr, None, "nobody").await;
    let msg = refused.err().map(|e| e.to_string()).unwrap_or_default();
    assert!(msg.contains("401"), "no token: {msg}");
    let refused = Client::connect(&server.addr, Some("wrong"), "nobody").await;
    assert!(refused.is_err(), "a wrong token is refused");

    let mut ctl = Client::connect(&server.addr, Some(&server.token), "operator").await?;
    assert_eq!(ctl.protocol.as_deref(), Some("foxglove.websocket.v1"));
    ctl.subscribe_all().await?;
    let mut viewer = Client::connect(&server.addr, Some(&server.token), "viewer").await?;
    viewer.subscribe(&["/mission/state"]).await?;

    until(&mut ctl, Duration::from_secs(30), "the datum", |c| {
        datum(c).is_some()
    })
    .await?;
    let Some((lat0, lon0)) = datum(&ctl) else {
        anyhow::bail!("no datum");
    };
    let wps: Vec<Value> = [(3.0, 0.0), (5.0, 2.5), (3.0, 4.0)]
        .iter()
        .map(|&(e, n)| {
            let (lat, lon) = offset(lat0, lon0, e, n);
            json!({"lat_deg": lat, "lon_deg": lon})
        })
        .collect();

    // A viewer cannot command before anyone holds the lease, nor after.
    let r = viewer
        .call("/mission/set_waypoints", &json!({"waypoints": wps}))
        .await?;
    assert!(
        r.as_ref()
            .is_err_and(|m| m.starts_with("not the controller:")),
        "{r:?}"
    );

    let r = ctl
        .call("/control/acquire", &json!({"name": "operator"}))
        .await?;
    assert_eq!(r.ok().map(|v| v["ok"].clone()), Some(json!(true)));
    let r = viewer.call("/control/acquire", &json!({})).await?;
    assert!(r.as_ref().is_err_and(|m| m.contains("operator")), "{r:?}");
    let r = ctl
        .call("/mission/set_waypoints", &json!({"waypoints": wps}))
        .await?;
    assert_eq!(r.ok().map(|v| v["count"].clone()), Some(json!(3)));
    let r = ctl.call("/mission/start", &json!({})).await?;
    assert_eq!(r.ok().map(|v| v["state"].clone()), Some(json!("running")));
    for svc in ["/mission/pause", "/mission/abort", "/control/release"] {
        let r = viewer.call(svc, &json!({})).await?;
        assert!(
            r.as_ref()
                .is_err_and(|m| m.starts_with("not the controller:")),
            "{svc}: {r:?}"
        );
    }
    viewer
        .send_json(&json!({"op": "setParameters", "parameters": [{"name": "w_mu", "value": 3.0}]}))
        .await?;
    let s = viewer.next_status(10_000).await?;
    assert!(
        s["message"]
            .as_str()
            .is_some_and(|m| m.starts_with("not the controller:")),
        "{s}"
    );
    viewer.close().await;

    // The heartbeat keeps the deadman quiet while we wait for the goal.
    ctl.send_json(&json!({"op": "clientAdvertise", "channels": [{"id": 1,
        "topic": "/console/heartbeat", "encoding": "json", "schemaName": "Heartbeat"}]}))
        .await?;
    let mut last_beat = Instant::now();
    let mut seen_running = false;
    let t0 = Instant::now();
    while mission_state(&ctl) != "reached" {
        assert!(
            t0.elapsed() < Duration::from_secs(180),
            "mission did not finish"
        );
        if last_beat.elapsed() > Duration::from_millis(200) {
            last_beat = Instant::now();
            let mut f = vec![1_u8];
            f.extend(1_u32.to_le_bytes());
            f.extend(br#"{"t_ms":0}"#);
            ctl.send_binary(f).await?;
        }
        ctl.recv().await?;
        let st = mission_state(&ctl);
        // The start reply may overtake a mission state published just before it (replies go
        // ahead of data): an idle state counts only until the first running one.
        seen_running |= st == "running";
        assert!(
            st == "running" || st == "reached" || st.is_empty() || (!seen_running && st == "idle"),
            "mission left running: {:?}",
            ctl.latest.get("/mission/state")
        );
    }
    let m = &ctl.latest["/mission/state"];
    let reached: Vec<bool> = m["waypoints"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|w| w["reached"] == json!(true))
        .collect();
    assert_eq!(reached, vec![true, true, true], "{m}");
    if let Some(d) = ctl.latest.get("/diagnostics") {
        println!("diagnostics at the goal: {d}");
    }
    // Let every channel speak at least once (1 Hz ones included).
    let t1 = Instant::now();
    while t1.elapsed() < Duration::from_secs(2) {
        ctl.recv().await?;
    }
    let mut silent: Vec<&String> = ctl
        .topics
        .values()
        .filter(|t| ctl.counts.get(*t).copied().unwrap_or(0) == 0)
        .collect();
    silent.sort();
    assert!(silent.is_empty(), "channels that sent nothing: {silent:?}");
    Ok(())
}

/// Connects a controller and a watcher, sends the robot on a 20 m mission south and waits
/// (keeping the controller's link alive with pings) until it moves.
async fn moving(server: &Server) -> anyhow::Result<(Client, Client)> {
    let mut ctl = Client::connect(&server.addr, Some(&server.token), "operator").await?;
    let mut watch = Client::connect(&server.addr, Some(&server.token), "watcher").await?;
    watch.subscribe(&["/robot/state", "/mission/state"]).await?;
    until(&mut watch, Duration::from_secs(30), "the datum", |c| {
        datum(c).is_some()
    })
    .await?;
    let Some((lat0, lon0)) = datum(&watch) else {
        anyhow::bail!("no datum");
    };
    let (lat, lon) = offset(lat0, lon0, 0.0, -20.0);
    ctl.start_mission_to(lat, lon).await?;
    let t0 = Instant::now();
    while speed(&watch) < 0.2 {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the robot never moved"
        );
        ctl.ping().await?;
        for _ in 0..5 {
            watch.recv().await?;
        }
    }
    Ok((ctl, watch))
}

#[tokio::test]
async fn closing_the_controller_mid_mission_stops_the_robot() -> anyhow::Result<()> {
    let server = Server::start(&["--scenario", "open-field", "--speed", "1"])?;
    let (ctl, mut watch) = moving(&server).await?;
    let closed_at_ns = t_ns(&watch);
    ctl.close().await;
    until(
        &mut watch,
        Duration::from_secs(10),
        "the robot to stop",
        |c| speed(c) < 0.01,
    )
    .await?;
    let stopped_after_s = t_ns(&watch).saturating_sub(closed_at_ns) as f64 * 1e-9;
    println!("stopped {stopped_after_s:.2} s (sim) after the controller closed");
    // Sim time runs at wall time here (speed 1); the bound is the requirement.
    assert!(stopped_after_s <= 1.5, "stopped after {stopped_after_s} s");
    until(
        &mut watch,
        Duration::from_secs(5),
        "a paused mission",
        |c| mission_state(c) == "paused",
    )
    .await?;
    let reason = watch.latest["/mission/state"]["reason"].to_string();
    assert!(reason.contains("disconnected"), "{reason}");
    Ok(())
}

#[tokio::test]
async fn a_silent_controller_link_stops_the_robot() -> anyhow::Result<()> {
    // The controller stays connected but stops sending: the 1 s deadman must stop the robot.
    let server = Server::start(&[
        "--scenario",
        "open-field",
        "--speed",
        "1",
        "--deadman-s",
        "1",
    ])?;
    let (mut ctl, mut watch) = moving(&server).await?;
    // The last frame the controller sends; from here on its link is silent but open.
    ctl.ping().await?;
    let silent_from_ns = t_ns(&watch);
    until(
        &mut watch,
        Duration::from_secs(10),
        "the robot to stop",
        |c| speed(c) < 0.01,
    )
    .await?;
    let stopped_after_s = t_ns(&watch).saturating_sub(silent_from_ns) as f64 * 1e-9;
    println!("stopped {stopped_after_s:.2} s (sim) after the controller fell silent");
    // From half the deadman on, a quiet link slows the robot down to a stop at the deadman
    // (1 s), braking within its acceleration limit; the watcher sees /robot/state a little
    // late. The requirement is 1.5 s.
    assert!(stopped_after_s <= 1.5, "stopped after {stopped_after_s} s");
    until(
        &mut watch,
        Duration::from_secs(5),
        "a paused mission",
        |c| mission_state(c) == "paused",
    )
    .await?;
    let reason = watch.latest["/mission/state"]["reason"].to_string();
    assert!(reason.contains("deadman"), "{reason}");
    // The link itself is still up, and the controller still holds the lease: it may resume.
    ctl.ping().await?;
    let r = ctl.call("/mission/resume", &json!({})).await?;
    assert!(r.is_ok(), "resume after the deadman: {r:?}");
    Ok(())
}

#[tokio::test]
async fn bad_input_gets_a_status_and_the_connection_stays_usable() -> anyhow::Result<()> {
    let server = Server::start(&["--scenario", "open-field", "--speed", "1"])?;
    let mut c = Client::connect(&server.addr, Some(&server.token), "fuzzer").await?;
    c.call("/control/acquire", &json!({}))
        .await?
        .map_err(anyhow::Error::msg)?;
    let bad_ops = [
        "{not json",
        r#"{"op": "fly"}"#,
        r#"[1, 2]"#,
        r#"{"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 9999}]}"#,
        r#"{"op": "setParameters", "parameters": [{"name": "clearance_k", "value": 4}]}"#,
        r#"{"op": "setParameters", "parameters": [{"name": "clearance_k", "value": 99}]}"#,
        r#"{"op": "setParameters", "parameters": [{"name": "w_mu", "value": "NaN"}]}"#,
        r#"{"op": "setParameters", "parameters": [{"name": "lambda", "value": -1}]}"#,
        r#"{"op": "setParameters", "parameters": [{"name": "camera_quality", "value": 500}]}"#,
    ];
    for text in bad_ops {
        c.send_text(text).await?;
        let s = c.next_status(10_000).await?;
        assert_eq!(s["level"], json!(2), "{text} → {s}");
        c.ping().await?;
    }
    for req in [
        json!({"waypoints": [{"lat_deg": 123.0, "lon_deg": 0.0}]}),
        json!({"waypoints": []}),
        json!({"waypoints": "here"}),
        json!({"type": "Polygon", "coordinates": []}),
    ] {
        let r = c.call("/mission/set_waypoints", &req).await?;
        assert!(r.is_err(), "{req} accepted: {r:?}");
    }
    // Nothing changed.
    c.send_json(
        &json!({"op": "getParameters", "parameterNames": ["clearance_k", "w_mu"], "id": "q"}),
    )
    .await?;
    let values = loop {
        if let Got::Text(v) = c.recv().await?
            && v["op"] == "parameterValues"
        {
            break v;
        }
    };
    assert_eq!(values["id"], json!("q"));
    assert_eq!(values["parameters"][0]["value"], json!(3), "{values}");
    // A good value is accepted.
    c.send_json(&json!({"op": "setParameters", "id": 7,
        "parameters": [{"name": "clearance_k", "value": 5}]}))
        .await?;
    let values = loop {
        if let Got::Text(v) = c.recv().await?
            && v["op"] == "parameterValues"
        {
            break v;
        }
    };
    assert_eq!(values["parameters"][0]["value"], json!(5), "{values}");
    // Any authenticated client may engage the e-stop; releasing it needs the lease.
    let mut other = Client::connect(&server.addr, Some(&server.token), "bystander").await?;
    let r = other.call("/estop", &json!({"engaged": true})).await?;
    assert_eq!(r.ok().map(|v| v["estop"].clone()), Some(json!(true)));
    let r = other.call("/estop", &json!({"engaged": false})).await?;
    assert!(
        r.as_ref()
            .is_err_and(|m| m.starts_with("not the controller:")),
        "{r:?}"
    );
    let r = c.call("/mission/start", &json!({})).await?;
    assert!(r.as_ref().is_err_and(|m| m.contains("e-stop")), "{r:?}");
    let r = c.call("/estop", &json!({"engaged": false})).await?;
    assert_eq!(r.ok().map(|v| v["estop"].clone()), Some(json!(false)));
    other.close().await;
    // A frame over 1 MiB closes the connection with a reason.
    // The server may close while the frame is still being written (a broken pipe here): the
    // close frame it sent first is still read below.
    if let Err(e) = c.send_binary(vec![1_u8; (1 << 20) + 16]).await {
        println!("sending the big frame: {e}");
    }
    let closed = loop {
        match c.recv().await {
            Ok(Got::Closed(f)) => break f,
            Ok(_) => {}
            Err(e) => anyhow::bail!("expected a close frame, got error {e}"),
        }
    };
    let (code, reason) = closed.unwrap_or((0, String::new()));
    assert_eq!(code, 1009, "{reason}");
    assert!(reason.contains("1 MiB"), "{reason}");
    Ok(())
}
