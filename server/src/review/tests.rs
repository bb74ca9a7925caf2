use bytes::Bytes;
use serde_json::json;

use super::*;
use crate::recording::SessionInfo;
use crate::recording::sink::RecorderSink;
use crate::recording::writer::RecorderConfig;
use crate::sinks::{Message, Note, Priority, Registry, Sink};

#[test]
#[allow(clippy::float_cmp)]
fn a_long_series_comes_as_one_min_max_pair_per_bucket() {
    // Two hours at 100 Hz: a sawtooth of period 1 s between 0 and 1.
    let n = 720_000;
    let s = Series {
        t_s: (0..n).map(|i| i as f64 * 0.01).collect(),
        v: (0..n).map(|i| (i % 100) as f64 / 99.0).collect(),
    };
    let d = s.decimated(0.0, 7200.0, 600);
    assert_eq!(d.t_s.len(), 600);
    assert!(d.min.iter().all(|v| *v == 0.0) && d.max.iter().all(|v| *v == 1.0));
    assert!(
        (d.t_s[0] - 6.0).abs() < 1e-9,
        "bucket centres: {}",
        d.t_s[0]
    );
    // A window shows only its own samples; an empty one has no buckets.
    let w = s.decimated(100.0, 100.5, 10);
    assert_eq!(w.t_s.len(), 10);
    assert!(s.decimated(8000.0, 9000.0, 10).t_s.is_empty());
}

/// Writes a recording of a short mission: two waypoints, the first reached at 10 s, an e-stop
/// at 12 s (released at 15 s), a collision at 14 s, `clearance_k` 3 → 5 at 8 s, and the second
/// waypoint never reached. With `mission` false, no `/mission/state` is written.
pub(crate) fn mission_recording(dir: &Path, mission: bool) -> std::path::PathBuf {
    let path = dir.join(if mission {
        "mission.mcap"
    } else {
        "no-mission.mcap"
    });
    let session = SessionInfo {
        scenario: "open-field".into(),
        robot: "terrasentia".into(),
        seed: Some(1),
        mode: "live".into(),
    };
    let mut sink = RecorderSink::create(&path, &session, RecorderConfig::default()).expect("sink");
    let mut reg = Registry::default();
    let mut add = |topic: &str| {
        reg.add(
            topic,
            "wayfaster.Test",
            "jsonschema",
            Bytes::from_static(b"{}"),
            "json",
            Priority::State,
        )
    };
    let (state, plan, rhe, ms) = (
        add("/robot/state"),
        add("/mppi/plan"),
        add("/rhe/estimate"),
        add("/mission/state"),
    );
    sink.open(&reg).expect("open");
    sink.note(&Note::Parameter {
        t_ns: 0,
        name: "clearance_k".into(),
        value: json!(3),
    });
    let push = |sink: &mut RecorderSink, channel: u32, t_ns: u64, v: Value| {
        sink.push(&Message {
            channel,
            log_time_ns: t_ns,
            data: Bytes::from(v.to_string()),
            variants: None,
        });
    };
    for i in 0..=200_u64 {
        let t_s = i as f64 * 0.1;
        let t_ns = i * 100_000_000;
        if i == 80 {
            sink.note(&Note::Parameter {
                t_ns,
                name: "clearance_k".into(),
                value: json!(5),
            });
        }
        if i == 90 {
            sink.note(&Note::ModelSwitch {
                t_ns,
                from: "lite".into(),
                to: "field-1".into(),
            });
        }
        let estop = (120..150).contains(&i);
        // 0.5 m/s east, standing during the e-stop.
        let x = 0.5 * t_s.min(12.0) + 0.5 * (t_s - 15.0).max(0.0);
        let speed = if estop { 0.0 } else { 0.5 };
        push(
            &mut sink,
            state,
            t_ns,
            json!({"t_ns": t_ns, "pose": {"x_m": x, "y_m": 0.0, "yaw_rad": 0.0},
                "speed_mps": speed, "command": {"v_mps": speed, "omega_radps": 0.0},
                "collisions": u32::from(i >= 140), "perception_mode": "geometric"}),
        );
        push(
            &mut sink,
            rhe,
            t_ns,
            json!({"t_ns": t_ns, "mu": 0.8, "nu": 0.7, "dtheta_rad": 0.01, "quality": 0.9}),
        );
        push(
            &mut sink,
            plan,
            t_ns,
            json!({"t_ns": t_ns, "effective_samples": 100.0,
                "stop_reason": if estop { Some("e-stop") } else { None }}),
        );
        if mission {
            push(
                &mut sink,
                ms,
                t_ns,
                json!({"t_ns": t_ns, "state": if estop { "paused" } else { "running" },
                    "reason": if estop { Some("e-stop") } else { None },
                    "waypoints": [
                        {"x_m": 5.0, "y_m": 0.0, "reached": i >= 100, "lat_deg": 0.0, "lon_deg": 0.0},
                        {"x_m": 50.0, "y_m": 0.0, "reached": false, "lat_deg": 0.0, "lon_deg": 0.0}],
                    "active_index": usize::from(i >= 100), "controller": "operator", "estop": estop}),
            );
        }
    }
    sink.close().expect("close");
    path
}

#[test]
fn a_mission_tells_its_events_legs_and_summary() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = mission_recording(dir.path(), true);
    let s = Story::read(&path).expect("story");
    let kinds: Vec<(&str, &str)> = s.events.iter().map(|e| (e.kind, e.text.as_str())).collect();
    for want in [
        ("lease", "control: nobody → operator"),
        ("mission", "2 waypoints set"),
        ("mission", "started"),
        ("parameter", "clearance_k: 3 → 5"),
        ("model", "model switched: lite → field-1"),
        ("waypoint", "waypoint 1 reached"),
        ("estop", "e-stop pressed"),
        ("stop", "paused: e-stop"),
        ("stop", "controller stop: e-stop"),
        ("collision", "collision (1 so far)"),
        ("estop", "e-stop released"),
        ("mission", "resumed"),
    ] {
        assert!(kinds.contains(&want), "{want:?} not in {kinds:?}");
    }
    let reached = s
        .events
        .iter()
        .find(|e| e.kind == "waypoint")
        .expect("reached");
    assert!((reached.t_s - 10.0).abs() < 1e-6);
    assert!(
        (reached.x_m.unwrap_or(0.0) - 5.0).abs() < 1e-6,
        "placed: {reached:?}"
    );
    let m = &s.summary;
    assert!((m.duration_s - 20.0).abs() < 1e-6, "{m:?}");
    assert!((m.distance_m - 8.5).abs() < 1e-6, "{m:?}");
    assert!((m.stopped_s - 3.0).abs() < 0.15, "{m:?}");
    assert!(m.stopped_by_reason_s.contains_key("e-stop"), "{m:?}");
    assert_eq!((m.waypoints_reached, m.waypoints_total), (1, 2));
    assert_eq!(m.collisions, 1);
    assert_eq!(m.interventions, 2, "an e-stop and the pause it made: {m:?}");
    assert!(!m.success);
    assert_eq!(s.legs.len(), 2);
    assert!(s.legs[0].reached && !s.legs[1].reached);
    assert!((s.legs[0].distance_m - 5.0).abs() < 0.06, "{:?}", s.legs[0]);
    assert_eq!(
        s.initial_parameters.get("clearance_k").map(String::as_str),
        Some("3")
    );
    assert_eq!(
        s.session.get("scenario").map(String::as_str),
        Some("open-field")
    );
    assert!(
        s.missing.iter().any(|m| m.starts_with("no labels")),
        "{:?}",
        s.missing
    );
    assert!(
        s.missing.iter().any(|m| m.starts_with("no camera")),
        "{:?}",
        s.missing
    );
    // The console's form: series decimated, the track whole (it is short).
    let v = s.to_json(50);
    assert_eq!(v["series"]["mu"]["samples"], json!(201));
    assert!(
        v["series"]["mu"]["t_s"]
            .as_array()
            .is_some_and(|a| a.len() <= 50)
    );
    assert_eq!(v["track"].as_array().map(Vec::len), Some(201));
    // The report names the same figures.
    let html = report::html(&s);
    assert!(html.contains("clearance_k") && html.contains("waypoint 1 reached"));
    assert!(!html.contains("<script"), "the report needs no script");
    assert_eq!(report::json(&s)["summary"]["waypoints_reached"], json!(1));
    let both = report::compare_html(&s, &s);
    assert!(both.contains("B − A") && both.matches("<polyline").count() >= 2);
}

#[test]
fn no_mission_and_a_cut_tail_are_named_and_the_rest_is_reported() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = mission_recording(dir.path(), false);
    let s = Story::read(&path).expect("story");
    assert!(
        s.missing.iter().any(|m| m.starts_with("no mission")),
        "{:?}",
        s.missing
    );
    assert!(s.summary.distance_m > 8.0 && s.legs.is_empty());
    assert_eq!(s.summary.final_state, "none");

    let whole = std::fs::read(mission_recording(dir.path(), true)).expect("read");
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &whole[..whole.len() * 6 / 10]).expect("write");
    let s = Story::read(&cut).expect("a cut file still tells its story");
    assert!(!s.complete);
    assert!(
        s.missing
            .iter()
            .any(|m| m.contains("cut short") || m.contains("without its summary")),
        "{:?}",
        s.missing
    );
    assert!(
        s.summary.duration_s > 1.0 && s.summary.duration_s < 20.0,
        "{:?}",
        s.summary
    );

    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"not a recording").expect("write");
    assert!(Story::read(&junk).is_err());
}

#[test]
fn the_maps_error_is_measured_where_the_robot_later_drove() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("labelled.mcap");
    let mut sink = RecorderSink::create(&path, &SessionInfo::default(), RecorderConfig::default())
        .expect("sink");
    let mut reg = Registry::default();
    let grid_ch = reg.add(
        "/bev/grid",
        "foxglove.Grid",
        "protobuf",
        Bytes::new(),
        "protobuf",
        Priority::Map,
    );
    let mut json_ch = |topic: &str| {
        reg.add(
            topic,
            "wayfaster.Test",
            "jsonschema",
            Bytes::from_static(b"{}"),
            "json",
            Priority::State,
        )
    };
    let (state, labels) = (json_ch("/robot/state"), json_ch("/labels/traction"));
    sink.open(&reg).expect("open");
    // One map at t = 0: 10 m × 10 m from world (0, −5), μ 0.3 for x < 5 m and 0.9 beyond.
    let g = nav::map::BevGrid::PAPER;
    let (nx, ny) = (g.nx(), g.ny());
    let mu: Vec<f32> = (0..nx * ny)
        .map(|i| {
            if ((i % nx) as f64) * g.x.cell_m < 5.0 {
                0.3
            } else {
                0.9
            }
        })
        .collect();
    let nu = vec![0.5_f32; nx * ny];
    let grid = crate::schemas::float_grid(
        0,
        "world",
        crate::schemas::pose(0.0, -5.0, 0.0),
        &g,
        &[("mu", &mu), ("nu", &nu)],
    );
    sink.push(&Message {
        channel: grid_ch,
        log_time_ns: 0,
        data: crate::schemas::encode_proto(&grid),
        variants: None,
    });
    // The robot drives along y = 0 at 1 m/s; the labels say μ 0.8, ν 0.5 everywhere.
    for i in 0..=100_u64 {
        let t_ns = i * 100_000_000;
        let x = i as f64 * 0.1;
        let body = json!({"pose": {"x_m": x, "y_m": 0.0}, "speed_mps": 1.0});
        sink.push(&Message {
            channel: state,
            log_time_ns: t_ns,
            data: Bytes::from(body.to_string()),
            variants: None,
        });
        let label = json!({"t_ns": t_ns, "pose": {"x_m": x, "y_m": 0.0, "yaw_rad": 0.0},
            "mu": 0.8, "nu": 0.5, "dtheta_rad": 0.0, "ok": true});
        sink.push(&Message {
            channel: labels,
            log_time_ns: t_ns,
            data: Bytes::from(label.to_string()),
            variants: None,
        });
    }
    sink.close().expect("close");
    let s = Story::read(&path).expect("story");
    let Some(m) = &s.map_errors else {
        panic!("no map error: {:?}", s.missing);
    };
    // Labels from 1 s on (the map is at least 1 s older) up to 8 s (the horizon) and within
    // the map (x < 10 m): t = 1.0 … 8.0 s, 71 labels.
    assert_eq!((m.labels, m.matched), (101, 71), "{m:?}");
    let near = m.points.iter().filter(|p| p.x_m < 4.95).count() as f64;
    let far = m.matched as f64 - near;
    let want = (near * 0.5 + far * 0.1) / m.matched as f64;
    assert!(
        (m.mae_mu - want).abs() < 1e-6,
        "{} against {want}",
        m.mae_mu
    );
    assert!(m.mae_nu.abs() < 1e-6);
    assert_eq!(m.histogram_mu.iter().sum::<usize>(), 71);
    assert!(m.true_mae_mu.is_none(), "no truth in this recording");
    assert!(report::html(&s).contains("Where the map was wrong"));
}
