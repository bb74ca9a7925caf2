//! The soak: the real `wayfaster run` at `--speed 4` with ten viewers and one throttled client
//! (1 Mbit/s), a controller that drives mission after mission and drops its connection without
//! closing it now and then. It checks what a long run must not do: grow its resident memory
//! (more than 5 % after the warm-up), fall behind its clock by its own work (no late pipeline
//! step in `/diagnostics` but those the machine caused: a wake-up the kernel delivered late, or
//! a CPU the hypervisor paused under the running thread, which the kernel's account of the
//! thread tells apart; the machine's own are printed with the steal time the kernel counted over
//! the run), or leave a lease or a client behind once everyone has gone.
//!
//! `WAYFASTER_SOAK_S` sets the length (default 40 s, the CI version; the reliability suite's
//! `--long` row runs 1800 s at speed 4 on the release binary, `WAYFASTER_BIN`);
//! `WAYFASTER_SOAK_SPEED` the speed (default 1: the CI version runs the test profile's binary,
//! which does not keep up at 4 on a shared 2-core machine).
//!
//! The clients stand for laptops and phones, which do not share the robot's cores. Here they
//! do, so once the server runs this process lowers its own threads to [`CLIENT_NICE`]: they
//! take the CPU the robot leaves, as they would on a machine of their own. At equal priority
//! they would take some 70 % of one of this machine's two cores from the robot.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use e2e::{Client, Got, Server, http, offset};
use serde_json::{Value, json};

const VIEWERS: usize = 10;
/// The nice value of this process's threads once the server runs.
const CLIENT_NICE: i32 = 10;

/// Lowers every thread of this process to [`CLIENT_NICE`] (on Linux a nice value is a thread's
/// own); the server, started before, keeps its own.
fn lower_the_clients() -> anyhow::Result<()> {
    for entry in std::fs::read_dir("/proc/self/task")? {
        let tid: i32 = entry?.file_name().to_string_lossy().parse()?;
        if let Some(pid) = rustix::process::Pid::from_raw(tid) {
            // A thread that ended since the listing is no matter.
            let _ = rustix::process::setpriority_process(Some(pid), CLIENT_NICE);
        }
    }
    Ok(())
}
/// The throttled client's bandwidth, bytes per second (1 Mbit/s).
const THROTTLE_BYTES_PER_S: f64 = 125_000.0;

fn env_f64(name: &str, default: f64) -> f64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// The time the hypervisor took from this machine's CPUs since boot (`steal` in `/proc/stat`),
/// in seconds; `None` where the kernel does not say.
fn steal_s() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let cpu = stat.lines().next()?.strip_prefix("cpu ")?;
    let ticks: f64 = cpu.split_whitespace().nth(7)?.parse().ok()?;
    // The kernel counts in USER_HZ ticks, 100 a second on Linux.
    Some(ticks / 100.0)
}

/// The resident set of a process, in KiB.
fn rss_kib(pid: u32) -> anyhow::Result<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status"))?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .ok_or_else(|| anyhow::anyhow!("no VmRSS for {pid}"))
}

/// Subscribes to what the console shows (every channel but `/raw/…` and `/truth/…`).
async fn subscribe_console(c: &mut Client) -> anyhow::Result<()> {
    let topics: Vec<String> = c
        .topics
        .values()
        .filter(|t| !t.starts_with("/raw/") && !t.starts_with("/truth/"))
        .cloned()
        .collect();
    let refs: Vec<&str> = topics.iter().map(String::as_str).collect();
    c.subscribe(&refs).await
}

/// A viewer reads until `stop`; a throttled one sleeps after each frame as a 1 Mbit/s link
/// would. Returns the frames it read.
async fn viewer(
    addr: String,
    token: String,
    i: usize,
    throttled: bool,
    stop: Arc<AtomicBool>,
) -> anyhow::Result<u64> {
    let mut c = Client::connect(&addr, Some(&token), &format!("viewer-{i}")).await?;
    subscribe_console(&mut c).await?;
    // Like the console, a viewer sends a heartbeat now and then. (One that sent nothing would
    // stay too: its pongs wait behind its backlog, but the frames its link keeps taking count
    // as life; see sinks::ws::limits_tests.)
    c.send_json(&json!({"op": "clientAdvertise", "channels": [{"id": 1,
        "topic": "/console/heartbeat", "encoding": "json", "schemaName": "Heartbeat"}]}))
        .await?;
    let mut beat = Instant::now();
    let mut frames = 0;
    while !stop.load(Ordering::Relaxed) {
        if beat.elapsed() > Duration::from_secs(1) {
            beat = Instant::now();
            c.send_binary(heartbeat()).await?;
        }
        match c.recv().await? {
            Got::Closed(why) => anyhow::bail!("viewer {i} closed by the server: {why:?}"),
            _ => frames += 1,
        }
        if throttled {
            let secs = c.last_len as f64 / THROTTLE_BYTES_PER_S;
            tokio::time::sleep(Duration::from_secs_f64(secs)).await;
        }
    }
    c.close().await;
    Ok(frames)
}

fn heartbeat() -> Vec<u8> {
    let mut f = vec![1_u8];
    f.extend(1_u32.to_le_bytes());
    f.extend(br#"{"t_ms":0}"#);
    f
}

/// The controller: takes the lease, drives missions to points around the datum one after
/// another with heartbeats, and every `churn` drops its connection without a close frame and
/// comes back. Returns the missions started and the reconnections.
async fn controller(
    addr: String,
    token: String,
    churn: Duration,
    stop: Arc<AtomicBool>,
    missions: Arc<AtomicU64>,
) -> anyhow::Result<u64> {
    let mut reconnects = 0;
    let mut k = 0_u64;
    while !stop.load(Ordering::Relaxed) {
        let mut c = Client::connect(&addr, Some(&token), "soak-controller").await?;
        c.subscribe(&["/robot/state", "/mission/state"]).await?;
        c.send_json(&json!({"op": "clientAdvertise", "channels": [{"id": 1,
            "topic": "/console/heartbeat", "encoding": "json", "schemaName": "Heartbeat"}]}))
            .await?;
        // The old connection's lease is gone once the server has seen it go; until then a
        // plain acquire is refused, which is what a reconnecting console sees too.
        let t0 = Instant::now();
        loop {
            match c.call("/control/acquire", &json!({})).await? {
                Ok(_) => break,
                Err(e) if t0.elapsed() < Duration::from_secs(30) => {
                    let _ = e;
                    tokio::time::sleep(Duration::from_millis(500)).await;
                }
                Err(e) => anyhow::bail!("the lease was never freed: {e}"),
            }
        }
        let since = Instant::now();
        let mut beat = Instant::now();
        while !stop.load(Ordering::Relaxed) && since.elapsed() < churn {
            if beat.elapsed() > Duration::from_millis(200) {
                beat = Instant::now();
                c.send_binary(heartbeat()).await?;
            }
            let state = c
                .latest
                .get("/mission/state")
                .and_then(|m| m["state"].as_str())
                .unwrap_or("")
                .to_owned();
            // A new mission once the last one's state says it has ended (or paused: the old
            // connection's going pauses it); none until a state has come.
            if !state.is_empty()
                && state != "running"
                && let Some(d) = c.latest.get("/robot/state").map(|s| s["datum"].clone())
                && let (Some(lat), Some(lon)) = (d["lat_deg"].as_f64(), d["lon_deg"].as_f64())
            {
                // Points on a 20 m square about the datum, in turn.
                k += 1;
                let (e, n) = [(20.0, 0.0), (20.0, 20.0), (0.0, 20.0), (0.0, 0.0)][k as usize % 4];
                let (lat, lon) = offset(lat, lon, e, n);
                let set = c
                    .call(
                        "/mission/set_waypoints",
                        &json!({"waypoints": [{"lat_deg": lat, "lon_deg": lon}]}),
                    )
                    .await?;
                if let Err(e) = set {
                    eprintln!("soak: waypoints refused: {e}");
                } else if let Err(e) = c.call("/mission/start", &json!({})).await? {
                    eprintln!("soak: mission start refused: {e}");
                }
                missions.fetch_add(1, Ordering::Relaxed);
                c.latest.remove("/mission/state");
            }
            if let Got::Closed(why) = c.recv().await? {
                anyhow::bail!("the controller was closed by the server: {why:?}");
            }
        }
        if stop.load(Ordering::Relaxed) {
            c.close().await;
        } else {
            // Gone without a word, as a laptop that loses the network is.
            drop(c);
            reconnects += 1;
        }
    }
    Ok(reconnects)
}

/// The `/diagnostics` item named `name`, as a fresh client first sees it.
async fn diagnostics_item(c: &mut Client, name: &str) -> anyhow::Result<String> {
    let t0 = Instant::now();
    loop {
        if let Some(items) = c
            .latest
            .get("/diagnostics")
            .and_then(|d| d["items"].as_array())
            && let Some(m) = items.iter().find(|i| i["name"] == name)
        {
            return Ok(m["message"].as_str().unwrap_or("").to_owned());
        }
        anyhow::ensure!(t0.elapsed() < Duration::from_secs(30), "no {name} item");
        c.recv().await?;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_long_run_keeps_its_memory_its_clock_and_no_lease() -> anyhow::Result<()> {
    let length = Duration::from_secs_f64(env_f64("WAYFASTER_SOAK_S", 40.0));
    let speed = env_f64("WAYFASTER_SOAK_SPEED", 1.0).to_string();
    let server = Server::start(&[
        "--scenario",
        "open-field",
        "--speed",
        &speed,
        "--perception",
        "geometric",
        "--deadman-s",
        "3",
        "--no-record",
    ])?;
    let pid = server.pid();
    lower_the_clients()?;
    let stop = Arc::new(AtomicBool::new(false));
    let missions = Arc::new(AtomicU64::new(0));
    let mut viewers = Vec::new();
    for i in 0..=VIEWERS {
        let (addr, token, stop) = (server.addr.clone(), server.token.clone(), stop.clone());
        viewers.push(tokio::spawn(viewer(addr, token, i, i == VIEWERS, stop)));
    }
    let ctl = tokio::spawn(controller(
        server.addr.clone(),
        server.token.clone(),
        (length / 6).max(Duration::from_secs(10)),
        stop.clone(),
        missions.clone(),
    ));
    // Memory every 5 s (every 1 s in a short run); the first fifth is the warm-up.
    let every = if length > Duration::from_secs(300) {
        Duration::from_secs(5)
    } else {
        Duration::from_secs(1)
    };
    let t0 = Instant::now();
    let steal_at_start = steal_s();
    let mut samples = Vec::new();
    while t0.elapsed() < length {
        tokio::time::sleep(every).await;
        samples.push((t0.elapsed().as_secs_f64(), rss_kib(pid)?));
        anyhow::ensure!(
            !ctl.is_finished(),
            "the controller stopped: {:?}",
            ctl.await
        );
    }
    stop.store(true, Ordering::Relaxed);
    let reconnects = ctl.await??;
    let mut frames = Vec::new();
    for v in viewers {
        frames.push(v.await??);
    }

    // Memory: the mean of the tenth after the warm-up against the mean of the last tenth.
    let n = samples.len();
    let tenth = (n / 10).max(1);
    let warm = n / 5;
    let mean = |s: &[(f64, u64)]| s.iter().map(|x| x.1 as f64).sum::<f64>() / s.len() as f64;
    let after_warmup = mean(&samples[warm..(warm + tenth).min(n)]);
    let last = mean(&samples[n - tenth..]);
    let growth = last / after_warmup - 1.0;
    let peak = samples.iter().map(|s| s.1).max().unwrap_or(0);

    // Everyone gone: no client and no lease left, and no late step in the whole run.
    tokio::time::sleep(Duration::from_secs(2)).await;
    let (code, health) = http(&server.addr, "GET", "/api/health", &[], "")?;
    anyhow::ensure!(code == 200, "health {code}");
    let clients_left = health["clients"].as_u64().unwrap_or(u64::MAX);
    let mut check = Client::connect(&server.addr, Some(&server.token), "soak-check").await?;
    check.subscribe(&["/mission/state", "/diagnostics"]).await?;
    let pacing = diagnostics_item(&mut check, "pacing").await?;
    // It names the control loop's priority (real time where the process may take it).
    let timing = diagnostics_item(&mut check, "timing").await?;
    while !check.latest.contains_key("/mission/state") {
        check.recv().await?;
    }
    let holder = check.latest["/mission/state"]["controller"].clone();
    check.close().await;
    // "N late steps (…), M of them the machine's; …"
    let late: u64 = pacing
        .split_whitespace()
        .next()
        .and_then(|n| n.parse().ok())
        .unwrap_or(u64::MAX);
    let by_the_machine: u64 = pacing
        .split_once("), ")
        .and_then(|(_, rest)| rest.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or(0);
    let own_late = late.saturating_sub(by_the_machine);
    let steal = steal_at_start.zip(steal_s()).map(|(a, b)| b - a);
    let summary = json!({
        "soak_s": length.as_secs_f64(), "speed": speed, "viewers": VIEWERS,
        "throttled_frames": frames.last(), "viewer_frames_min": frames.iter().min(),
        "missions": missions.load(Ordering::Relaxed), "reconnects": reconnects,
        "rss_after_warmup_mib": after_warmup / 1024.0, "rss_last_mib": last / 1024.0,
        "rss_peak_mib": peak as f64 / 1024.0, "rss_growth": growth,
        "pacing": pacing, "late_own": own_late, "late_by_the_machine": by_the_machine,
        "steal_s": steal, "timing": timing, "clients_left": clients_left, "lease_holder": holder,
    });
    println!("soak: {summary}");
    anyhow::ensure!(
        growth < 0.05,
        "resident memory grew {:.1} %: {summary}",
        growth * 100.0
    );
    // Missed ticks are a property of the machine as much as of the code: the short CI version
    // prints them, the long run (the reliability suite's row) requires none of the pipeline's
    // own; the machine's are in the summary, with the steal time.
    anyhow::ensure!(
        own_late == 0 || length < Duration::from_secs(600),
        "late pipeline steps of its own: {pacing}"
    );
    anyhow::ensure!(clients_left == 0, "clients left: {summary}");
    anyhow::ensure!(holder == Value::Null, "a lease was left behind: {summary}");
    Ok(())
}
