//! A bad network: the controller reaches the real `wayfaster run` through a shaping proxy
//! (300 ms each way, 1 Mbit/s, 5 % loss as 300 ms stalls; see `e2e::shaped`), drives a
//! mission over it, and then its link dies without a word. The deadman must stop the robot
//! within its time plus 0.5 s, as a viewer on a good link sees it. Meanwhile three viewers on
//! good links measure their latency before and while the far client is on; the change of
//! their p99 is printed (a figure, not asserted: benchmarks are never asserted in tests).

use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};

use e2e::shaped::{Proxy, Shape};
use e2e::{Client, Server, offset};
use serde_json::json;

/// Receipt (wall, ns since the Unix epoch) and log time of each message, by phase (0, 1).
type Stamps = Arc<Mutex<[Vec<(f64, f64)>; 2]>>;

/// A viewer on a good link: every console channel, each message's receipt noted by phase
/// (phase 2 stops it).
async fn good_viewer(
    addr: String,
    token: String,
    phase: Arc<AtomicU8>,
    out: Stamps,
) -> anyhow::Result<()> {
    let mut c = Client::connect(&addr, Some(&token), "near").await?;
    let topics: Vec<String> = c
        .topics
        .values()
        .filter(|t| !t.starts_with("/raw/") && !t.starts_with("/truth/"))
        .cloned()
        .collect();
    let refs: Vec<&str> = topics.iter().map(String::as_str).collect();
    c.subscribe(&refs).await?;
    loop {
        let p = phase.load(Ordering::Relaxed);
        if p >= 2 {
            return Ok(());
        }
        if let e2e::Got::Data(_) = c.recv().await? {
            let wall = SystemTime::now()
                .duration_since(SystemTime::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64() * 1e9);
            if let Ok(mut s) = out.lock() {
                s[usize::from(p)].push((wall, c.last_log_ns as f64));
            }
        }
    }
}

/// The p99 of latencies above the fastest message (receipt minus log time, less its minimum
/// over both phases: the server's clock origin is unknown here, its loopback latency small).
fn p99s(stamps: &[Vec<(f64, f64)>; 2]) -> [f64; 2] {
    let offset = stamps
        .iter()
        .flatten()
        .map(|(w, t)| w - t)
        .fold(f64::INFINITY, f64::min);
    stamps.clone().map(|v| {
        let mut l: Vec<f64> = v.iter().map(|(w, t)| (w - t - offset) * 1e-6).collect();
        l.sort_by(f64::total_cmp);
        l.get(l.len() * 99 / 100).copied().unwrap_or(f64::NAN)
    })
}

fn speed(c: &Client) -> Option<f64> {
    c.latest.get("/robot/state")?["speed_mps"].as_f64()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_deadman_stops_the_robot_of_a_controller_behind_a_bad_link() -> anyhow::Result<()> {
    let deadman_s = 1.0;
    let server = Server::start(&[
        "--scenario",
        "open-field",
        "--perception",
        "oracle",
        "--deadman-s",
        &deadman_s.to_string(),
        "--no-record",
    ])?;
    // Phase 0: three good viewers alone.
    let phase = Arc::new(AtomicU8::new(0));
    let stamps: Stamps = Arc::default();
    let mut near = Vec::new();
    for _ in 0..3 {
        let (a, t) = (server.addr.clone(), server.token.clone());
        near.push(tokio::spawn(good_viewer(
            a,
            t,
            phase.clone(),
            stamps.clone(),
        )));
    }
    tokio::time::sleep(Duration::from_secs(8)).await;
    phase.store(1, Ordering::Relaxed);
    let proxy = Proxy::start(&server.addr, Shape::FIELD).await?;
    let mut viewer = Client::connect(&server.addr, Some(&server.token), "viewer").await?;
    viewer.subscribe(&["/robot/state"]).await?;
    let mut ctl = Client::connect(&proxy.addr, Some(&server.token), "far-away").await?;
    ctl.subscribe(&["/robot/state"]).await?;
    ctl.send_json(&json!({"op": "clientAdvertise", "channels": [{"id": 1,
        "topic": "/console/heartbeat", "encoding": "json", "schemaName": "Heartbeat"}]}))
        .await?;
    while !ctl.latest.contains_key("/robot/state") {
        ctl.recv().await?;
    }
    let d = &ctl.latest["/robot/state"]["datum"];
    let (lat, lon) = offset(
        d["lat_deg"].as_f64().unwrap_or_default(),
        d["lon_deg"].as_f64().unwrap_or_default(),
        60.0,
        0.0,
    );
    ctl.start_mission_to(lat, lon).await?;
    // Then the far client watches what a console shows (the camera too), so its link is full.
    // (Only now, so that its answers above did not wait behind a full 1 Mbit/s downlink.)
    let topics: Vec<String> = ctl
        .topics
        .values()
        .filter(|t| !t.starts_with("/raw/") && !t.starts_with("/truth/"))
        .cloned()
        .collect();
    let refs: Vec<&str> = topics.iter().map(String::as_str).collect();
    ctl.subscribe(&refs).await?;
    // Heartbeats every 200 ms (the console's rate) from a task, so the link carries them
    // while the viewer watches the robot.
    let beats = tokio::spawn(async move {
        let mut f = vec![1_u8];
        f.extend(1_u32.to_le_bytes());
        f.extend(br#"{"t_ms":0}"#);
        loop {
            if ctl.send_binary(f.clone()).await.is_err() {
                return;
            }
            let _ = tokio::time::timeout(Duration::from_millis(200), ctl.recv()).await;
        }
    });
    // The robot drives under the bad link: the deadman does not fire on its delay and stalls.
    let t0 = Instant::now();
    let mut fastest: f64 = 0.0;
    while t0.elapsed() < Duration::from_secs(15) && fastest < 0.5 {
        viewer.recv().await?;
        fastest = fastest.max(speed(&viewer).unwrap_or(0.0));
    }
    anyhow::ensure!(
        fastest >= 0.5,
        "never drove over the shaped link ({fastest:.2} m/s)"
    );
    // Phase 1 has lasted as long as phase 0.
    tokio::time::sleep(Duration::from_secs(8).saturating_sub(t0.elapsed())).await;
    phase.store(2, Ordering::Relaxed);
    for v in near {
        v.await??;
    }
    let measured = stamps.lock().map(|s| s.clone()).unwrap_or_default();
    let [before, during] = p99s(&measured);
    println!(
        "bad network: good viewers' p99 {before:.1} ms alone, {during:.1} ms with the far \
         client on ({:+.0} %)",
        (during / before - 1.0) * 100.0
    );
    // The link dies.
    proxy.cut();
    let cut = Instant::now();
    let limit = Duration::from_secs_f64(deadman_s + 0.5);
    let stopped = loop {
        viewer.recv().await?;
        if speed(&viewer).is_some_and(|v| v < 0.05) {
            break cut.elapsed();
        }
        anyhow::ensure!(
            cut.elapsed() < Duration::from_secs(10),
            "the robot never stopped"
        );
    };
    beats.abort();
    println!(
        "bad network: drove {fastest:.2} m/s through the shaped link; stopped {:.2} s after \
         the cut (deadman {deadman_s} s, limit {:.1} s)",
        stopped.as_secs_f64(),
        limit.as_secs_f64()
    );
    anyhow::ensure!(
        stopped <= limit,
        "stopped {:.2} s after the cut",
        stopped.as_secs_f64()
    );
    Ok(())
}
