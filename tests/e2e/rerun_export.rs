//! The Rerun export, read back by readers we did not write: `wayfaster sim record` makes a
//! short drive, `wayfaster export rerun` turns it into an `.rrd`, and scripts/check_rrd.py
//! (Rerun's own Python SDK, `rerun-sdk` 0.36, for the `.rrd`; the official `mcap` reader for
//! the recording) checks the entity paths, the rows per entity and the `rhe/mu` series against
//! the recording. A live run with `--rerun save:FILE.rrd` is checked the same way against the
//! recording the same run wrote.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, bail};
use e2e::{binary, python, repo_root};
use serde_json::Value;

fn scratch(name: &str) -> anyhow::Result<PathBuf> {
    let dir = std::env::temp_dir().join(format!("wayfaster-rerun-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    Ok(dir)
}

/// Runs scripts/check_rrd.py on `rrd` against `recording` and returns its JSON line.
fn check_rrd(rrd: &Path, recording: &Path, extra: &[&str]) -> anyhow::Result<Value> {
    let out = Command::new(python())
        .arg(repo_root().join("scripts/check_rrd.py"))
        .arg(rrd)
        .arg(recording)
        .args(extra)
        .output()
        .with_context(|| format!("running {} (set WAYFASTER_VENV)", python().display()))?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    if stderr.contains("No module named") {
        bail!(
            "{} lacks rerun-sdk or mcap: `source scripts/setup.sh` installs models/requirements.txt \
             ({stderr})",
            python().display()
        );
    }
    let v: Value = serde_json::from_str(stdout.trim())
        .with_context(|| format!("check_rrd.py said: {stdout}{stderr}"))?;
    let failed: Vec<&Value> = v["checks"]
        .as_array()
        .into_iter()
        .flatten()
        .filter(|c| c["ok"] != Value::Bool(true))
        .collect();
    anyhow::ensure!(
        out.status.success() && failed.is_empty(),
        "check_rrd.py: failed {failed:?}; entities {}",
        v["entities"]
    );
    Ok(v)
}

fn run(cmd: &mut Command) -> anyhow::Result<String> {
    let out = cmd.output().context("running wayfaster")?;
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    anyhow::ensure!(out.status.success(), "{cmd:?} failed: {text}");
    Ok(text)
}

#[test]
fn a_sim_recording_exports_to_an_rrd_that_rerun_reads_back() -> anyhow::Result<()> {
    let dir = scratch("export")?;
    let mcap = dir.join("drive.mcap");
    run(Command::new(binary()?)
        .args([
            "sim",
            "record",
            "--duration-s",
            "6",
            "--seed",
            "3",
            "--lighting",
            "fixed",
            "--out",
        ])
        .arg(&mcap))?;
    let rrd = dir.join("drive.rrd");
    let said = run(Command::new(binary()?)
        .args(["export", "rerun"])
        .arg(&mcap)
        .arg("--out")
        .arg(&rrd))?;
    assert!(said.contains("wrote"), "{said}");
    assert!(
        said.contains("no labels"),
        "the drive has no labels: {said}"
    );
    let v = check_rrd(&rrd, &mcap, &[])?;
    let entities = v["entities"].as_object().context("entities")?;
    for path in [
        "/world/body",
        "/world/body/camera",
        "/world/body/camera/image",
        "/world/body/camera/image/depth",
        "/world/body/camera/points",
        "/world/bev/mu",
        "/world/bev/nu",
        "/world/mppi/rollouts",
        "/world/mppi/chosen",
        "/world/truth/position",
        "/world/truth/bev/mu",
        "/rhe/mu",
        "/rhe/nu",
        "/rhe/dtheta_deg",
        "/rhe/solve_ms",
        "/rhe/quality",
        "/command/v_mps",
        "/robot/speed_mps",
        "/mppi/critics/path_position",
        "/truth/mu",
        "/events",
    ] {
        assert!(entities.contains_key(path), "{path} missing: {entities:?}");
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

#[test]
fn a_live_run_saves_an_rrd_of_what_it_recorded() -> anyhow::Result<()> {
    let dir = scratch("live")?;
    let rrd = dir.join("live.rrd");
    let target = format!("save:{}", rrd.display());
    let said = run(Command::new(binary()?)
        .env("WAYFASTER_MODEL_STORE", e2e::model_store())
        .args([
            "run",
            "--bind",
            "127.0.0.1:0",
            "--token",
            "e2e",
            "--duration-s",
            "4",
            "--speed",
            "2",
            "--recordings",
        ])
        .arg(&dir)
        .args(["--rerun", &target])
        .env("WAYFASTER_WEB_DIR", "/nonexistent"))?;
    assert!(
        said.contains(&format!("rerun:     {}", rrd.display())),
        "{said}"
    );
    let mcap = std::fs::read_dir(&dir)?
        .flatten()
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .context("the run's recording")?;
    // The live sink may drop when it falls behind (never the case in a short run on an idle
    // machine, but a loaded one may): rows are checked to be there and at most the recording's.
    let v = check_rrd(&rrd, &mcap, &["--at-most"])?;
    assert!(
        v["entities"]["/world/body"].as_u64().unwrap_or(0) > 10,
        "{v}"
    );
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

/// A free loopback port whose next one is free too (the web viewer's).
fn free_port_pair() -> anyhow::Result<u16> {
    for _ in 0..50 {
        let a = std::net::TcpListener::bind("127.0.0.1:0")?;
        let port = a.local_addr()?.port();
        if port < u16::MAX && std::net::TcpListener::bind(("127.0.0.1", port + 1)).is_ok() {
            return Ok(port);
        }
    }
    bail!("no free pair of loopback ports")
}

#[test]
fn a_live_run_serves_the_web_viewer_on_loopback_and_prints_its_address() -> anyhow::Result<()> {
    use std::io::{BufRead, BufReader, Read, Write};
    let port = free_port_pair()?;
    let target = format!("serve:127.0.0.1:{port}");
    let mut child = Command::new(binary()?)
        .env("WAYFASTER_MODEL_STORE", e2e::model_store())
        .args([
            "run",
            "--bind",
            "127.0.0.1:0",
            "--token",
            "e2e",
            "--no-record",
            "--duration-s",
            "30",
            "--rerun",
            &target,
        ])
        .env("WAYFASTER_WEB_DIR", "/nonexistent")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .context("starting wayfaster run")?;
    let stdout = child.stdout.take().context("stdout")?;
    let mut line_of_rerun = None;
    for line in BufReader::new(stdout).lines() {
        let line = line?;
        if line.starts_with("rerun:") {
            line_of_rerun = Some(line);
            break;
        }
    }
    let line = line_of_rerun.context("no rerun: line")?;
    let want = format!(
        "http://127.0.0.1:{}/?url=rerun%2Bhttp://127.0.0.1:{port}/proxy",
        port + 1
    );
    assert!(line.contains(&want), "{line}");
    // The web viewer's page is served on loopback.
    let mut s = std::net::TcpStream::connect(("127.0.0.1", port + 1))?;
    s.set_read_timeout(Some(std::time::Duration::from_secs(10)))?;
    s.write_all(b"GET / HTTP/1.0\r\nHost: localhost\r\n\r\n")?;
    let mut page = String::new();
    let _ = s.read_to_string(&mut page);
    let _ = child.kill();
    let _ = child.wait();
    assert!(
        page.starts_with("HTTP/1.") && page.contains(" 200"),
        "{}",
        &page[..page.len().min(200)]
    );
    assert!(
        page.to_lowercase().contains("<html"),
        "{}",
        &page[..page.len().min(400)]
    );
    Ok(())
}
