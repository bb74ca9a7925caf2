//! A bad network: the controller reaches the real `wayfaster run` through a shaping proxy
//! (300 ms each way, 1 Mbit/s, 5 % loss as 300 ms stalls; see `e2e::shaped`), drives a
//! mission over it, and then its link dies without a word. The deadman must stop the robot
//! within its time plus 0.5 s, as a viewer on a good link sees it.

use std::time::{Duration, Instant};

use e2e::shaped::{Proxy, Shape};
use e2e::{Client, Server, offset};
use serde_json::json;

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
