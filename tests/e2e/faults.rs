//! Fault injection through the command line: `wayfaster run --fault link-drop@…` stops the
//! robot with the reason in `/diagnostics` while the link is down and drives on after; a bad
//! spec is refused before anything starts. (Each kind's behaviour is tested headless in
//! `server::pipeline::faults`.)

use std::time::{Duration, Instant};

use e2e::{Client, Server, offset};
use serde_json::json;

fn speed(c: &Client) -> f64 {
    c.latest
        .get("/robot/state")
        .and_then(|s| s["speed_mps"].as_f64())
        .unwrap_or(0.0)
}

#[test]
fn a_bad_fault_spec_is_refused_with_the_form() -> anyhow::Result<()> {
    let out = std::process::Command::new(e2e::binary()?)
        .args([
            "run",
            "--bind",
            "127.0.0.1:0",
            "--fault",
            "gps-dropout@1s+2s",
        ])
        .env("WAYFASTER_MODEL_STORE", e2e::model_store())
        .output()?;
    let err = String::from_utf8_lossy(&out.stderr);
    anyhow::ensure!(!out.status.success(), "started: {err}");
    anyhow::ensure!(
        err.contains("unknown kind \"gps-dropout\"") && err.contains("KIND@START+DURATION"),
        "{err}"
    );
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_link_drop_from_the_command_line_stops_and_recovers() -> anyhow::Result<()> {
    let server = Server::start(&[
        "--scenario",
        "open-field",
        "--perception",
        "oracle",
        "--deadman-s",
        "5",
        "--no-record",
        "--fault",
        "link-drop@8s+4s",
    ])?;
    let mut c = Client::connect(&server.addr, Some(&server.token), "operator").await?;
    c.subscribe(&["/robot/state", "/diagnostics"]).await?;
    c.send_json(&json!({"op": "clientAdvertise", "channels": [{"id": 1,
        "topic": "/console/heartbeat", "encoding": "json", "schemaName": "Heartbeat"}]}))
        .await?;
    while !c.latest.contains_key("/robot/state") {
        c.recv().await?;
    }
    let d = c.latest["/robot/state"]["datum"].clone();
    let (lat, lon) = offset(
        d["lat_deg"].as_f64().unwrap_or_default(),
        d["lon_deg"].as_f64().unwrap_or_default(),
        80.0,
        0.0,
    );
    c.start_mission_to(lat, lon).await?;
    let t_s = |c: &Client| {
        c.latest
            .get("/robot/state")
            .and_then(|s| s["t_ns"].as_u64())
            .unwrap_or(0) as f64
            * 1e-9
    };
    let (mut before, mut during, mut after) = (0.0_f64, 0.0_f64, 0.0_f64);
    let mut reason = String::new();
    let mut beat = Instant::now();
    let t0 = Instant::now();
    while t_s(&c) < 18.0 {
        anyhow::ensure!(
            t0.elapsed() < Duration::from_secs(120),
            "the run is too slow"
        );
        if beat.elapsed() > Duration::from_millis(200) {
            beat = Instant::now();
            let mut f = vec![1_u8];
            f.extend(1_u32.to_le_bytes());
            f.extend(br#"{"t_ms":0}"#);
            c.send_binary(f).await?;
        }
        c.recv().await?;
        let (t, v) = (t_s(&c), speed(&c));
        match t {
            t if (5.0..8.0).contains(&t) => before = before.max(v),
            t if (9.5..12.0).contains(&t) => during = during.max(v),
            t if t >= 14.0 => after = after.max(v),
            _ => {}
        }
        if let Some(d) = c.latest.get("/diagnostics")
            && (8.0..12.5).contains(&t)
        {
            let text = d.to_string();
            if text.contains("robot link silent") && text.contains("link-drop") {
                reason = text;
            }
        }
    }
    println!(
        "link drop from the command line: {before:.2} m/s before, {during:.2} during, {after:.2} after"
    );
    anyhow::ensure!(before > 0.4, "did not drive before the fault: {before:.2}");
    anyhow::ensure!(during < 0.05, "drove during the fault: {during:.2}");
    anyhow::ensure!(!reason.is_empty(), "no reason in /diagnostics");
    anyhow::ensure!(after > 0.4, "did not drive on after the fault: {after:.2}");
    Ok(())
}
