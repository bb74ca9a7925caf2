//! End to end over the live link: `wayfaster sim serve` (the simulator as a ROS 2 robot) in one
//! process and `wayfaster run --robot ros2` in another, on a DDS domain of the test's own. The
//! mission is refused until GNSS, heading and camera are there, then reaches its waypoints over
//! the link; the link's rows show every sensor, and the run's recording has the raw sensor
//! channels a simulated run has. On `belltower` with the learned model the robot reaches the
//! first waypoint through the tall grass over the link, as the embedded sim does.

use std::time::{Duration, Instant};

use e2e::{Client, Process, Server, check_recording, offset, repo_root, test_domain_id};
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
    // The shipped quadruped file, as a RealSense robot sends it: JPEG colour on a
    // CompressedImage topic, 16UC1 depth in millimetres and the camera on /tf_static. (The
    // belltower test below takes raw rgb8 and 32FC1 through robots/sim.toml.)
    let robot = repo_root().join("robots/go1.toml");
    let robot = robot.to_string_lossy().into_owned();
    let mut sim = Process::start(
        &[
            "sim",
            "serve",
            "--robot-config",
            &robot,
            "--scenario",
            "open-field",
            "--depth-encoding",
            "16UC1",
        ],
        &env,
    )?;
    let mut server = Server::start_env(
        &[
            "--robot",
            "ros2",
            "--robot-config",
            &robot,
            "--perception",
            "geometric",
            "--deadman-s",
            "10",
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
    // The link panel's rows: every sensor of the robot file, each fresh.
    let t1 = Instant::now();
    while t1.elapsed() < Duration::from_millis(1500) {
        ctl.recv().await?;
    }
    let link = ctl
        .latest
        .get("/robot/link")
        .cloned()
        .unwrap_or(Value::Null);
    assert_eq!(link["ready"], json!(true), "{link}");
    let rows = link["topics"].as_array().cloned().unwrap_or_default();
    for role in [
        "gnss",
        "imu",
        "color",
        "camera_info",
        "depth",
        "odometry",
        "tf_static",
        "command",
    ] {
        let Some(r) = rows.iter().find(|r| r["role"] == role) else {
            panic!("no {role} row in {link}");
        };
        assert_eq!(r["status"], "ok", "{r}");
        // Static transforms come once (sim serve repeats them each second); they keep no rate.
        if role != "tf_static" {
            assert!(r["rate_hz"].as_f64().is_some_and(|hz| hz > 0.5), "{r}");
        }
    }
    ctl.close().await;
    // A live run records what a simulated one does, raw sensors included.
    anyhow::ensure!(
        server.terminate(Duration::from_secs(20))?,
        "the server did not exit with success on SIGTERM"
    );
    let file = std::fs::read_dir(&server.recordings)?
        .flatten()
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .ok_or_else(|| anyhow::anyhow!("no recording in {}", server.recordings.display()))?;
    let v = check_recording(&file)?;
    for topic in [
        "/gnss/fix",
        "/robot/pose",
        "/robot/state",
        "/bev/grid",
        "/raw/gnss",
        "/raw/imu",
        "/raw/command",
        "/raw/camera/color",
        "/raw/camera/depth",
        "/raw/camera/calibration",
        "/robot/link",
    ] {
        let n = v["channels"][topic].as_u64().unwrap_or(0);
        assert!(n > 0, "{topic}: {n} messages in {v}");
    }
    let _ = std::fs::remove_dir_all(&server.recordings);
    Ok(())
}

#[tokio::test]
async fn on_belltower_the_learned_model_reaches_waypoint_1_over_ros2() -> anyhow::Result<()> {
    // The geometric map stops at the tall grass (see navigation.rs), so without ONNX Runtime
    // this test could only time out: say why instead.
    anyhow::ensure!(
        std::env::var_os("ORT_DYLIB_PATH").is_some(),
        "this test drives with the learned model: set ORT_DYLIB_PATH (source scripts/setup.sh)"
    );
    let domain = test_domain_id(1);
    let env = [("ROS_DOMAIN_ID", domain.as_str())];
    let robot = repo_root().join("robots/sim.toml");
    let robot = robot.to_string_lossy().into_owned();
    let (_sim, waypoints) = Process::start_until(
        &[
            "sim",
            "serve",
            "--robot-config",
            &robot,
            "--scenario",
            "belltower",
        ],
        &env,
        "waypoints: ",
    )?;
    let waypoints: Vec<Value> = serde_json::from_str(&waypoints)?;
    anyhow::ensure!(
        waypoints.len() == 4,
        "belltower has 4 waypoints: {waypoints:?}"
    );
    let server = Server::start_env(
        &[
            "--robot",
            "ros2",
            "--robot-config",
            &robot,
            "--perception",
            "learned",
            "--deadman-s",
            "30",
            "--no-record",
        ],
        &env,
    )?;
    let mut ctl = Client::connect(&server.addr, Some(&server.token), "operator").await?;
    ctl.subscribe(&["/mission/state", "/robot/state"]).await?;
    ctl.call("/control/acquire", &json!({"name": "operator"}))
        .await?
        .map_err(anyhow::Error::msg)?;
    // The whole mission takes minutes of wall time; by default the test drives to the first
    // waypoint, through the grass, and WAYFASTER_BELLTOWER_ALL=1 asks for all four.
    let all = std::env::var_os("WAYFASTER_BELLTOWER_ALL").is_some();
    let route: Vec<Value> = if all {
        waypoints.clone()
    } else {
        waypoints[..1].to_vec()
    };
    let limit = Duration::from_secs(180 * route.len() as u64);
    ctl.call("/mission/set_waypoints", &json!({"waypoints": route}))
        .await?
        .map_err(anyhow::Error::msg)?;
    let t0 = Instant::now();
    loop {
        match ctl.call("/mission/start", &json!({})).await? {
            Ok(_) => break,
            Err(m) => {
                anyhow::ensure!(
                    t0.elapsed() < Duration::from_secs(60),
                    "never startable: {m}"
                );
                tokio::time::sleep(Duration::from_millis(500)).await;
            }
        }
    }
    ctl.send_json(&json!({"op": "clientAdvertise", "channels": [{"id": 1,
        "topic": "/console/heartbeat", "encoding": "json", "schemaName": "Heartbeat"}]}))
        .await?;
    let mut last_beat = Instant::now();
    let t0 = Instant::now();
    while mission_state(&ctl) != "reached" {
        assert!(
            t0.elapsed() < limit,
            "belltower not reached over ROS 2 in {limit:?}: {:?}",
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
    println!(
        "belltower over ROS 2: {} waypoint(s) reached in {:.1} s",
        route.len(),
        t0.elapsed().as_secs_f64()
    );
    ctl.close().await;
    Ok(())
}
