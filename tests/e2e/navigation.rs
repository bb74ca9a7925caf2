//! The paper's navigation finding on the simulator: on `belltower`, the shipped learned model
//! drives straight through the tall grass on the way to the first waypoint, while the
//! geometric (LiDAR-style) map treats the grass as an obstacle and goes round it, as the
//! paper's LiDAR baseline did.
//!
//! The patch is 16 m deep and 22 m wide, beyond the 8 m MPPI sees; the world memory keeps what
//! the camera saw of it and the route planner finds the way round, so geometric reaches the
//! waypoint too, later and without entering the grass.
//!
//! It runs `models/scripts/nav_compare.py` (two `wayfaster sim record` drives, same seed and
//! sun) and checks its JSON line. It needs the venv (`WAYFASTER_VENV`), ONNX Runtime
//! (`ORT_DYLIB_PATH`) and the shipped `models/lite.onnx`.

use std::path::Path;
use std::process::Command;

use anyhow::{Context, ensure};
use e2e::{binary, python};
use serde_json::Value;

/// Runs the comparison for `duration_s` of sim time and returns its JSON summary.
fn check(duration_s: f64) -> anyhow::Result<Value> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = std::env::temp_dir().join(format!("wayfaster-nav-{}.png", std::process::id()));
    let run = Command::new(python())
        .arg(root.join("models/scripts/nav_compare.py"))
        .arg("--bin")
        .arg(binary()?)
        .arg("--model")
        .arg(root.join("models/lite.onnx"))
        .args(["--duration-s", &duration_s.to_string()])
        .arg("--out")
        .arg(&out)
        .output()
        .with_context(|| format!("running {} (set WAYFASTER_VENV)", python().display()))?;
    let stdout = String::from_utf8_lossy(&run.stdout);
    let stderr = String::from_utf8_lossy(&run.stderr);
    ensure!(run.status.success(), "nav_compare.py failed:\n{stderr}");
    let line = stdout.lines().last().unwrap_or_default();
    let v: Value = serde_json::from_str(line)
        .with_context(|| format!("nav_compare.py printed {stdout:?}\n{stderr}"))?;
    let _ = std::fs::remove_file(&out);
    eprintln!("{stderr}");
    Ok(v)
}

#[test]
fn learned_crosses_the_tall_grass_where_geometric_goes_round() -> anyhow::Result<()> {
    let v = check(150.0)?;
    let learned = &v["modes"]["learned"];
    let geometric = &v["modes"]["geometric"];
    let grass = |m: &Value| m["tall_grass_s"].as_f64().unwrap_or(f64::NAN);
    eprintln!("learned {learned}, geometric {geometric}");
    ensure!(
        learned["reached_waypoint_1"] == true,
        "learned did not reach waypoint 1: {learned}"
    );
    ensure!(
        grass(learned) >= 10.0,
        "learned spent only {} s in the tall grass: {learned}",
        grass(learned)
    );
    ensure!(
        geometric["reached_waypoint_1"] == true,
        "geometric did not reach waypoint 1 (it did not find the way round): {geometric}"
    );
    ensure!(
        grass(geometric) < 2.0,
        "geometric spent {} s in the tall grass it sees as an obstacle: {geometric}",
        grass(geometric)
    );
    let at = |m: &Value| m["reached_at_s"].as_f64().unwrap_or(f64::NAN);
    ensure!(
        at(learned) < at(geometric),
        "learned ({} s) was not quicker to waypoint 1 than geometric ({} s)",
        at(learned),
        at(geometric)
    );
    Ok(())
}
