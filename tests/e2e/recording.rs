//! Crash test of the recorder: `kill -9` the real binary while it records, then
//! `wayfaster recover` must yield a valid file that loses at most the last 2 s, and the official
//! Python `mcap` reader must open it and decode every message of every channel.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail, ensure};
use e2e::{Server, binary, check_recording as python_check};
use serde_json::Value;

/// Starts a real-time headless recording, kills it with SIGKILL once it has recorded `kill_at_s`
/// of sim time, repairs the file and returns (sim time at the kill, the check's JSON).
fn check(dir: &Path, kill_at_s: f64) -> anyhow::Result<(f64, Value)> {
    let out = dir.join("crash.mcap");
    let mut child = Command::new(binary()?)
        .args([
            "sim-record",
            "--duration-s",
            "600",
            "--speed",
            "1",
            "--plain-progress",
        ])
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .context("starting wayfaster sim-record")?;
    let stderr = child.stderr.take().context("no stderr")?;
    let started = Instant::now();
    let mut t_kill = None;
    for line in BufReader::new(stderr).lines() {
        let line = line?;
        let t = line
            .strip_prefix("progress t_s=")
            .and_then(|r| r.split_whitespace().next())
            .and_then(|t| t.parse::<f64>().ok());
        if let Some(t) = t
            && t >= kill_at_s
        {
            // Child::kill is SIGKILL on Unix: no destructor, no flush, no finish.
            child.kill()?;
            t_kill = Some(t);
            break;
        }
        if started.elapsed() > Duration::from_secs(120) {
            let _ = child.kill();
            bail!("no progress past {kill_at_s} s within 120 s");
        }
    }
    let _ = child.wait();
    let t_kill = t_kill.context("the recorder ended before it was killed")?;
    let before = std::fs::metadata(&out)?.len();
    let status = Command::new(binary()?)
        .arg("recover")
        .arg(&out)
        .status()
        .context("running wayfaster recover")?;
    ensure!(status.success(), "wayfaster recover failed");
    let after = std::fs::metadata(&out)?.len();
    eprintln!("killed at {t_kill:.2} s sim; {before} bytes before recovery, {after} after");
    Ok((t_kill, python_check(&out)?))
}

#[test]
fn kill_9_while_recording_then_recover_loses_at_most_2_s() -> anyhow::Result<()> {
    let dir = std::env::temp_dir().join(format!("wayfaster-crash-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let (t_kill, v) = check(&dir, 6.0)?;
    eprintln!("{v}");
    let last = v["last_log_s"].as_f64().context("no messages survived")?;
    let lost = t_kill - last;
    eprintln!("recovery lost {lost:.3} s of the last {t_kill:.2} s");
    ensure!(
        lost <= 2.0,
        "lost {lost:.3} s (> 2 s): last message at {last} s, killed at {t_kill} s"
    );
    // Every channel of the session is in the file, and the ones the robot publishes by itself
    // carry messages (the per-client /link exists only with WebSocket clients).
    let channels = v["channels"].as_object().context("no channels")?;
    for topic in [
        "/gnss/fix",
        "/robot/pose",
        "/tf",
        "/robot/state",
        "/raw/gnss",
        "/raw/imu",
        "/raw/command",
        "/raw/camera/color",
        "/raw/camera/depth",
        "/raw/camera/calibration",
        "/truth/state",
    ] {
        let n = channels.get(topic).and_then(Value::as_u64).unwrap_or(0);
        ensure!(n > 0, "{topic}: {n} messages in {v}");
    }
    ensure!(
        channels.len() >= 20,
        "only {} channels: {v}",
        channels.len()
    );
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

/// `docker stop` sends SIGTERM: the server must stop as it does on Ctrl-C, finishing its
/// recording (summary written, nothing left for recovery), and exit with success.
#[test]
fn sigterm_finishes_the_recording() -> anyhow::Result<()> {
    let mut server = Server::start(&["--scenario", "open-field", "--speed", "2"])?;
    let dir = server.recordings.clone();
    let started = Instant::now();
    let file = loop {
        let found = std::fs::read_dir(&dir)
            .ok()
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| e.path())
            .find(|p| p.extension().is_some_and(|x| x == "mcap"));
        if let Some(f) = found
            && std::fs::metadata(&f).is_ok_and(|m| m.len() > 100_000)
        {
            break f;
        }
        ensure!(
            started.elapsed() < Duration::from_secs(60),
            "no recording grew in {}",
            dir.display()
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    ensure!(
        server.terminate(Duration::from_secs(20))?,
        "the server did not exit with success on SIGTERM"
    );
    // The official reader finds the summary a finished recording has (and decodes every
    // message against its schema).
    let v = python_check(&file)?;
    ensure!(v["messages"].as_u64().is_some_and(|n| n > 0), "{v}");
    ensure!(
        v["metadata"]
            .as_array()
            .is_some_and(|m| m.iter().any(|n| n == "wayfaster.summary")),
        "no summary record: {v}"
    );
    Ok(())
}

/// The reliability suite's row: `WAYFASTER_KILLS=N` kills N recordings at spread-out moments
/// (1–6 s of sim time, a golden-ratio sequence) and checks that each recovers with at most 2 s
/// lost. Without the variable it does nothing (the single kill above runs in CI).
#[test]
fn repeated_kill_9_each_recovers() -> anyhow::Result<()> {
    let n: u32 = std::env::var("WAYFASTER_KILLS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    let base = std::env::temp_dir().join(format!("wayfaster-kills-{}", std::process::id()));
    let mut worst = 0.0_f64;
    for i in 0..n {
        let dir = base.join(i.to_string());
        std::fs::create_dir_all(&dir)?;
        let at = 1.0 + (f64::from(i) * 0.618_033_988_7).fract() * 5.0;
        let (t_kill, v) = check(&dir, at)?;
        let last = v["last_log_s"].as_f64().context("no messages survived")?;
        let lost = t_kill - last;
        worst = worst.max(lost);
        ensure!(lost <= 2.0, "kill {i} at {t_kill:.2} s lost {lost:.3} s");
    }
    eprintln!("kills recovered: {n} of {n}, worst loss {worst:.3} s");
    let _ = std::fs::remove_dir_all(&base);
    Ok(())
}
