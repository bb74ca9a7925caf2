//! The fault specs, the boundary filter, and one headless run per fault kind: each ends in its
//! documented safe behaviour with the reason in `/diagnostics`, and drives on once it ends.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use nav::model::Command;
use protocol::PerceptionMode;

use super::*;
use crate::pipeline::{Config, Pipeline};
use crate::sinks::{Message, Note, Registry, Sink};
use crate::sources::sim::{Camera, SimSource};

const S: u64 = 1_000_000_000;

#[test]
fn specs_parse_and_bad_ones_say_why() {
    let f: Fault = "gnss-dropout@30s+10s"
        .parse()
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(
        f,
        Fault {
            kind: FaultKind::GnssDropout,
            start_ns: 30 * S,
            duration_ns: 10 * S
        }
    );
    let f: Fault = "link-drop@1.5+500ms"
        .parse()
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!((f.start_ns, f.duration_ns), (1_500_000_000, 500_000_000));
    assert_eq!(f.to_string(), "link-drop@1.5s+0.5s");
    for k in FaultKind::ALL {
        let f: Result<Fault, _> = format!("{}@0s+1s", k.name()).parse();
        assert_eq!(f.map(|f| f.kind), Ok(k));
    }
    for (bad, why) in [
        ("gnss-dropout", "no '@'"),
        ("gnss-dropout@30s", "no '+'"),
        ("gps-dropout@1s+1s", "unknown kind \"gps-dropout\""),
        ("imu-nan@-1s+1s", "between 0 and 24 h"),
        ("imu-nan@1s+0s", "more than 0"),
        ("imu-nan@1s+NaNs", "between 0 and 24 h"),
        ("imu-nan@soon+1s", "\"soon\" is not a time"),
        ("imu-nan@1h+1s", "is not a time"),
    ] {
        let e = bad.parse::<Fault>().err().map(|e| e.to_string());
        let e = e.unwrap_or_else(|| panic!("{bad} parsed"));
        assert!(e.contains(why), "{bad}: {e}");
        assert!(
            e.contains("KIND@START+DURATION") && e.contains("camera-freeze"),
            "{e}"
        );
    }
}

fn frame(t_ns: u64, fill: f32) -> Sensor {
    Sensor::Camera(Box::new(crate::sources::Frame {
        t_ns,
        width: 2,
        height: 1,
        rgb: vec![1; 6].into(),
        depth_m: vec![fill; 2],
        intrinsics: [1.0; 4],
        base_from_camera: ([0.0; 3], [0.0, 0.0, 0.0, 1.0]),
    }))
}

#[test]
fn the_boundary_withholds_alters_or_repeats_the_data() {
    let spec = |s: &str| s.parse::<Fault>().unwrap_or_else(|e| panic!("{e}"));
    let mut plan = FaultPlan::new(vec![
        spec("gnss-dropout@1s+1s"),
        spec("imu-nan@1s+1s"),
        spec("camera-freeze@1s+1s"),
        spec("link-drop@3s+1s"),
    ]);
    plan.start_at(10 * S);
    let gnss = |t_ns| Sensor::Gnss {
        t_ns,
        fix: nav::geo::LatLonAlt::new(40.0, -88.0, 200.0).unwrap_or_else(|e| panic!("{e}")),
        covariance_m2: [0.0; 9],
    };
    let imu = |t_ns| Sensor::Imu {
        t_ns,
        roll_rad: 0.0,
        pitch_rad: 0.0,
        yaw_rad: 1.0,
    };
    let cmd = |t_ns| Sensor::Applied {
        t_ns,
        command: Command::STOP,
    };
    // Before the faults everything passes.
    let out = plan.apply(10 * S, vec![gnss(10 * S), imu(10 * S), frame(10 * S, 1.0)]);
    assert_eq!(out.len(), 3);
    // In the window: no GNSS, NaN attitude, the old picture with the new stamp.
    let t = 11 * S;
    let out = plan.apply(t, vec![gnss(t), imu(t), frame(t, 2.0), cmd(t)]);
    assert_eq!(out.len(), 3);
    assert!(matches!(out[0], Sensor::Imu { yaw_rad, .. } if yaw_rad.is_nan()));
    match &out[1] {
        Sensor::Camera(f) => assert_eq!((f.t_ns, f.depth_m[0].to_bits()), (t, 1.0_f32.to_bits())),
        other => panic!("{other:?}"),
    }
    assert!(matches!(out[2], Sensor::Applied { .. }));
    assert!(
        plan.describe(t)
            .is_some_and(|(level, d)| level == 1 && d.contains("imu-nan"))
    );
    // After the window: the new picture again.
    let t = 12 * S;
    let out = plan.apply(t, vec![frame(t, 3.0)]);
    assert!(matches!(&out[0], Sensor::Camera(f) if f.depth_m[0].to_bits() == 3.0_f32.to_bits()));
    // A link drop withholds everything the robot sends.
    let t = 13 * S;
    let out = plan.apply(t, vec![gnss(t), imu(t), frame(t, 4.0), cmd(t)]);
    assert!(out.is_empty());
    assert!(
        plan.describe(t)
            .is_some_and(|(_, d)| d.contains("link-drop"))
    );
    assert!(plan.describe(15 * S).is_some_and(|(level, _)| level == 0));
}

/// What a headless run showed: the true speed at each truth sample, and each `/diagnostics`.
#[derive(Default)]
struct Seen {
    speed: Vec<(f64, f64)>,
    diagnostics: Vec<(f64, serde_json::Value)>,
}

struct Capture {
    seen: Arc<Mutex<Seen>>,
    truth: Option<u32>,
    diagnostics: Option<u32>,
}

impl Sink for Capture {
    fn name(&self) -> &'static str {
        "capture"
    }
    fn open(&mut self, registry: &Registry) -> anyhow::Result<()> {
        self.truth = registry.by_topic("/truth/state").map(|c| c.id);
        self.diagnostics = registry.by_topic("/diagnostics").map(|c| c.id);
        Ok(())
    }
    fn push(&mut self, msg: &Message) {
        let t_s = msg.log_time_ns as f64 * 1e-9;
        let Ok(v) = serde_json::from_slice::<serde_json::Value>(&msg.data) else {
            return;
        };
        let mut seen = self.seen.lock().unwrap_or_else(|e| e.into_inner());
        if Some(msg.channel) == self.truth {
            seen.speed
                .push((t_s, v["speed_mps"].as_f64().unwrap_or(f64::NAN)));
        } else if Some(msg.channel) == self.diagnostics {
            seen.diagnostics.push((t_s, v));
        }
    }
    fn note(&mut self, _: &Note) {}
    fn dropped(&self) -> u64 {
        0
    }
    fn close(&mut self) -> anyhow::Result<()> {
        Ok(())
    }
}

/// Runs the mission of open-field headless (as fast as possible) with one fault injected.
fn drive(fault: &str, perception: PerceptionMode, secs: u64) -> Seen {
    let camera = if perception == PerceptionMode::Oracle {
        Camera::Off
    } else {
        Camera::InStep
    };
    let source = SimSource::new("open-field", "terrasentia", 3, camera);
    let source = source.unwrap_or_else(|e| panic!("{e:#}"));
    let cfg = Config {
        speed: 0.0,
        perception,
        deadman: Duration::from_secs(30),
        seed: 3,
        duration_ns: Some(secs * S),
    };
    let (mut p, registry, _handle) =
        Pipeline::new(Box::new(source), cfg).unwrap_or_else(|e| panic!("{e:#}"));
    let f = fault.parse::<Fault>().unwrap_or_else(|e| panic!("{e}"));
    p.set_faults(FaultPlan::new(vec![f]));
    p.use_default_waypoints().unwrap_or_else(|e| panic!("{e}"));
    p.start_headless().unwrap_or_else(|e| panic!("{e}"));
    let seen = Arc::new(Mutex::new(Seen::default()));
    p.add_sink(Box::new(Capture {
        seen: Arc::clone(&seen),
        truth: None,
        diagnostics: None,
    }));
    p.run(&registry).unwrap_or_else(|e| panic!("{e:#}"));
    let mut seen = seen.lock().unwrap_or_else(|e| e.into_inner());
    std::mem::take(&mut *seen)
}

/// The fastest true speed in [from_s, to_s).
fn top_speed(seen: &Seen, from_s: f64, to_s: f64) -> f64 {
    seen.speed
        .iter()
        .filter(|(t, _)| (from_s..to_s).contains(t))
        .map(|(_, v)| *v)
        .fold(0.0, f64::max)
}

/// Every stop reason and diagnostics message published in [from_s, to_s), one string.
fn reasons(seen: &Seen, from_s: f64, to_s: f64) -> String {
    seen.diagnostics
        .iter()
        .filter(|(t, _)| (from_s..to_s).contains(t))
        .map(|(_, d)| d.to_string())
        .collect::<Vec<_>>()
        .join("\n")
}

/// The checks every fault shares: full speed before, `during` (max speed) from `settle_s` after
/// the start to the end of the fault, the reason shown, and full speed again after.
fn check(fault: &str, perception: PerceptionMode, settle_s: f64, during_mps: f64, why: &str) {
    // Every fault runs from 6 s for 6 s; the mission of open-field is longer than 22 s.
    let seen = drive(fault, perception, 22);
    let before = top_speed(&seen, 3.0, 6.0);
    assert!(
        before > 0.5,
        "{fault}: drove {before:.2} m/s before the fault"
    );
    let during = top_speed(&seen, 6.0 + settle_s, 12.0);
    assert!(
        during <= during_mps,
        "{fault}: {during:.2} m/s from {:.1} s, at most {during_mps} allowed",
        6.0 + settle_s
    );
    let shown = reasons(&seen, 6.0, 12.5);
    assert!(shown.contains(why), "{fault}: {why:?} not in {shown}");
    assert!(
        shown.contains(fault.split('@').next().unwrap_or_default()),
        "{shown}"
    );
    let after = top_speed(&seen, 15.0, 22.0);
    assert!(after > 0.5, "{fault}: {after:.2} m/s after the fault");
    // The figures, for `--nocapture`: when the robot first stood still, and when it drove on.
    let first = |from_s: f64, pred: &dyn Fn(f64) -> bool| {
        seen.speed
            .iter()
            .find(|(t, v)| *t >= from_s && pred(*v))
            .map_or(f64::NAN, |(t, _)| *t)
    };
    let stood = first(6.0, &|v| v < 0.05);
    let drove = first(12.0, &|v| v > 0.5);
    println!(
        "{fault}: {before:.2} m/s before; at most {during:.2} m/s from {:.1} s; still at \
         {stood:.2} s; above 0.5 m/s again at {drove:.2} s (fault 6–12 s)",
        6.0 + settle_s
    );
}

#[test]
fn gnss_dropout_dead_reckons_slower_then_stops_and_recovers() {
    let fault = "gnss-dropout@6s+6s";
    // 0.5 s after the 1 s grace the command is halved; past 5 s the robot stops.
    check(
        fault,
        PerceptionMode::Oracle,
        1.8,
        0.4,
        "dead reckoning at 50 % speed",
    );
    let seen = drive(fault, PerceptionMode::Oracle, 14);
    assert!(
        top_speed(&seen, 11.8, 12.0) < 0.05,
        "stopped past the dead-reckoning limit"
    );
    assert!(reasons(&seen, 11.0, 12.5).contains("past the dead-reckoning limit"));
}

#[test]
fn imu_nan_is_refused_and_dead_reckons_then_stops() {
    check(
        "imu-nan@6s+6s",
        PerceptionMode::Oracle,
        1.8,
        0.4,
        "IMU heading",
    );
}

#[test]
fn link_drop_stops_at_once_and_recovers() {
    check(
        "link-drop@6s+6s",
        PerceptionMode::Oracle,
        1.5,
        0.05,
        "robot link silent",
    );
}

#[test]
fn model_fail_stops_on_the_stale_map() {
    check(
        "model-fail@6s+6s",
        PerceptionMode::Oracle,
        1.5,
        0.05,
        "the perception model failed (injected fault)",
    );
}

#[test]
fn map_stale_stops_on_the_map_age() {
    check(
        "map-stale@6s+6s",
        PerceptionMode::Oracle,
        1.5,
        0.05,
        "map is stale",
    );
}

#[test]
fn camera_freeze_is_seen_and_stops_the_geometric_map() {
    check(
        "camera-freeze@6s+6s",
        PerceptionMode::Geometric,
        1.5,
        0.05,
        "the camera stopped or froze",
    );
}
