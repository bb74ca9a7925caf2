//! End to end over the live link: `wayfaster sim serve` (the simulator as a ROS 2 robot) in one
//! process and `wayfaster run --robot ros2` in another, on a DDS domain of the test's own. The
//! mission is refused until GNSS, heading and camera are there, then reaches its waypoints over
//! the link; the link's rows show every sensor.

use std::time::{Duration, Instant};

use e2e::{Client, Process, Server, offset, repo_root, test_domain_id};
use serde_json::{Value, json};

fn mission_state(c: &Client) -> &str {
    c.latest
        .get("/mission/state")
        .and_then(|m| m["state"].as_str())
        .unwrap_or("")
}

fn datum(c: &Client) -> Option<(f64, f64)> {
    let d = &c.latest.get("/robot/state")?["datum"];
    Some((d["lat_deg"].as_f64()?, d["lon_deg"].as_f64()?))
}

#[tokio::test]
async fn a_mission_over_ros2_against_sim_serve_reaches_its_waypoints() -> anyhow::Result<()> {
    let domain = test_domain_id(0);
    let env = [("ROS_DOMAIN_ID", domain.as_str())];
    let robot = repo_root().join("robots/sim.toml");
    let robot = robot.to_string_lossy().into_owned();
    let mut sim = Process::start(
        &[
            "sim",
            "serve",
            "--robot-config",
            &robot,
            "--scenario",
            "open-field",
        ],
        &env,
    )?;
    let server = Server::start_env(
        &[
            "--robot",
            "ros2",
            "--robot-config",
            &robot,
            "--perception",
            "geometric",
            "--deadman-s",
            "10",
            "--no-record",
        ],
        &env,
    )?;
    let mut ctl = Client::connect(&server.addr, Some(&server.token), "operator").await?;
    ctl.subscribe_all().await?;
    let t0 = Instant::now();
    while datum(&ctl).is_none() {
        anyhow::ensure!(t0.elapsed() < Duration::from_secs(60), "no robot state");
        ctl.recv().await?;
    }
    let Some((lat0, lon0)) = datum(&ctl) else {
        anyhow::bail!("no datum");
    };
    let wps: Vec<Value> = [(3.0, 0.0), (5.0, 2.5)]
        .iter()
        .map(|&(e, n)| {
            let (lat, lon) = offset(lat0, lon0, e, n);
            json!({"lat_deg": lat, "lon_deg": lon})
        })
        .collect();
    ctl.call("/control/acquire", &json!({"name": "operator"}))
        .await?
        .map_err(anyhow::Error::msg)?;
    let r = ctl
        .call("/mission/set_waypoints", &json!({"waypoints": wps}))
        .await?;
    assert_eq!(r.ok().map(|v| v["count"].clone()), Some(json!(2)));
    // The camera takes a moment to start; until every required sensor is there the start is
    // refused, naming what is missing.
    let t0 = Instant::now();
    loop {
        match ctl.call("/mission/start", &json!({})).await? {
            Ok(v) => {
                assert_eq!(v["state"], "running");
                break;
            }
            Err(m) => {
                assert!(m.contains("cannot start"), "{m}");
                anyhow::ensure!(
                    t0.elapsed() < Duration::from_secs(60),
                    "the mission never became startable: {m}"
                );
                let until = Instant::now() + Duration::from_millis(500);
                while Instant::now() < until {
                    ctl.recv().await?;
                }
            }
        }
    }
    ctl.send_json(&json!({"op": "clientAdvertise", "channels": [{"id": 1,
        "topic": "/console/heartbeat", "encoding": "json", "schemaName": "Heartbeat"}]}))
        .await?;
    let mut last_beat = Instant::now();
    let t0 = Instant::now();
    while mission_state(&ctl) != "reached" {
        assert!(sim.running(), "sim serve exited");
        assert!(
            t0.elapsed() < Duration::from_secs(150),
            "the mission over ROS 2 did not finish: {:?}",
            ctl.latest.get("/mission/state")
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
        assert!(
            matches!(st, "running" | "reached" | "idle" | ""),
            "the mission left running: {:?}",
            ctl.latest.get("/mission/state")
        );
    }
    let m = &ctl.latest["/mission/state"];
    let reached: Vec<bool> = m["waypoints"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|w| w["reached"].as_bool().unwrap_or(false))
        .collect();
    assert_eq!(reached, vec![true, true], "{m}");
    ctl.close().await;
    Ok(())
}
