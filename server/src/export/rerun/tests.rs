use std::path::{Path, PathBuf};

use bytes::Bytes;
use serde_json::json;

use super::*;
use crate::recording::SessionInfo;
use crate::recording::sink::RecorderSink;
use crate::recording::writer::RecorderConfig;
use crate::schemas::{encode_proto, fg, pose, stamp};
use crate::sinks::{Message, Priority, Registry, Sink};

/// Seconds of the test drive; the camera runs at 5 Hz, the estimator at 10 Hz.
const SECONDS: u64 = 6;

/// Writes a drive of [`SECONDS`] s: the pose, the estimate and a plan at 10 Hz, the camera
/// (calibration, mounting, 8×6 colour and depth) at 5 Hz when `camera`, a BEV map at 2.5 Hz.
fn drive(dir: &Path, name: &str, camera: bool) -> PathBuf {
    let path = dir.join(name);
    let session = SessionInfo {
        scenario: "open-field".into(),
        robot: "terrasentia".into(),
        seed: Some(1),
        mode: "live".into(),
    };
    let mut sink = RecorderSink::create(&path, &session, RecorderConfig::default()).expect("sink");
    let mut reg = Registry::default();
    let mut add = |topic: &str, encoding: &str| {
        reg.add(
            topic,
            "wayfaster.Test",
            if encoding == "json" {
                "jsonschema"
            } else {
                "protobuf"
            },
            Bytes::from_static(b"{}"),
            encoding,
            Priority::State,
        )
    };
    let tf = add("/tf", "protobuf");
    let rhe = add("/rhe/estimate", "json");
    let plan = add("/mppi/plan", "json");
    let mission = add("/mission/state", "json");
    let grid = add("/bev/grid", "protobuf");
    let cams = camera.then(|| {
        (
            add("/raw/camera/calibration", "protobuf"),
            add("/raw/camera/extrinsic", "protobuf"),
            add("/raw/camera/color", "protobuf"),
            add("/raw/camera/depth", "protobuf"),
        )
    });
    sink.open(&reg).expect("open");
    let mut push = |channel: u32, t_ns: u64, data: Bytes| {
        sink.push(&Message {
            channel,
            log_time_ns: t_ns,
            data,
            variants: None,
        });
    };
    let (w, h) = (8_u32, 6_u32);
    for i in 0..SECONDS * 10 {
        let t_ns = i * 100_000_000;
        let x = i as f64 * 0.1;
        push(
            tf,
            t_ns,
            encode_proto(&fg::FrameTransform {
                timestamp: Some(stamp(t_ns)),
                parent_frame_id: "world".into(),
                child_frame_id: "base_link".into(),
                translation: pose(x, 0.0, 0.0).position,
                rotation: pose(x, 0.0, 0.0).orientation,
            }),
        );
        let est = json!({"t_ns": t_ns, "mu": 0.5 + 0.001 * i as f64, "nu": 0.9,
            "dtheta_rad": 0.01, "quality": 0.9, "solve_ms": 0.2, "ok": true});
        push(rhe, t_ns, Bytes::from(est.to_string()));
        let p = json!({"t_ns": t_ns, "best": [[x, 0.0], [x + 1.0, 0.0]],
            "rollouts": [{"w": 0.7, "xy": [[x, 0.0], [x + 1.0, 0.1]]},
                         {"w": 0.3, "xy": [[x, 0.0], [x + 1.0, -0.1]]}],
            "effective_samples": 12.0, "timing_ms": 30.0,
            "stop_reason": if i == 30 { json!("estop") } else { json!(null) }});
        push(plan, t_ns, Bytes::from(p.to_string()));
        let m = json!({"t_ns": t_ns, "state": if i < 10 { "idle" } else { "running" },
            "reason": null, "estop": false,
            "waypoints": [{"x_m": 5.0, "y_m": 0.0, "reached": i > 50}]});
        push(mission, t_ns, Bytes::from(m.to_string()));
        if i % 4 == 0 {
            let g = nav::map::BevGrid::PAPER;
            let cells = g.nx() * g.ny();
            let map = crate::schemas::float_grid(
                t_ns,
                "world",
                pose(x - 2.0, -5.0, 0.0),
                &g,
                &[("mu", &vec![0.4; cells]), ("nu", &vec![0.8; cells])],
            );
            push(grid, t_ns, encode_proto(&map));
        }
        if let Some((cal, ext, colour, depth)) = cams
            && i % 2 == 0
        {
            // The recorder's order: colour, depth, then the calibration and the mounting.
            let rgb: Vec<u8> = (0..w * h * 3).map(|k| (k * 5 + i as u32) as u8).collect();
            push(
                colour,
                t_ns,
                encode_proto(&fg::RawImage {
                    timestamp: Some(stamp(t_ns)),
                    frame_id: "camera".into(),
                    width: w,
                    height: h,
                    encoding: "rgb8".into(),
                    step: w * 3,
                    data: Bytes::from(rgb),
                }),
            );
            let mm: Vec<u8> = (0..w * h)
                .flat_map(|k| (1000 + 10 * k as u16).to_le_bytes())
                .collect();
            push(
                depth,
                t_ns,
                encode_proto(&fg::RawImage {
                    timestamp: Some(stamp(t_ns)),
                    frame_id: "camera".into(),
                    width: w,
                    height: h,
                    encoding: "16UC1".into(),
                    step: w * 2,
                    data: Bytes::from(mm),
                }),
            );
            push(
                cal,
                t_ns,
                encode_proto(&fg::CameraCalibration {
                    timestamp: Some(stamp(t_ns)),
                    frame_id: "camera".into(),
                    width: w,
                    height: h,
                    distortion_model: String::new(),
                    d: Vec::new(),
                    k: vec![10.0, 0.0, 4.0, 0.0, 10.0, 3.0, 0.0, 0.0, 1.0],
                    r: Vec::new(),
                    p: Vec::new(),
                }),
            );
            push(
                ext,
                t_ns,
                encode_proto(&fg::FrameTransform {
                    timestamp: Some(stamp(t_ns)),
                    parent_frame_id: "base_link".into(),
                    child_frame_id: "camera".into(),
                    translation: Some(fg::Vector3 {
                        x: 0.17,
                        y: 0.06,
                        z: 0.3,
                    }),
                    rotation: pose(0.0, 0.0, 0.0).orientation,
                }),
            );
        }
    }
    sink.close().expect("close");
    path
}

fn count(s: &Summary, path: &str) -> u64 {
    s.entities.get(path).copied().unwrap_or(0)
}

#[test]
fn a_drive_exports_every_part_on_its_entity() {
    let dir = tempfile::tempdir().expect("dir");
    let input = drive(dir.path(), "drive.mcap", true);
    let out = dir.path().join("drive.rrd");
    let s = export_file(&input, &out, &mut |_| {}).expect("export");
    assert!(s.complete && s.cut.is_none(), "{s:?}");
    assert!(s.rrd_bytes > 1000 && out.exists(), "{s:?}");
    assert!(!dir.path().join("drive.rrd.part").exists());
    let frames = SECONDS * 5;
    assert_eq!(s.frames, frames as i64);
    assert_eq!(count(&s, layout::BODY), SECONDS * 10);
    assert_eq!(count(&s, layout::CAMERA_DEPTH), frames);
    assert_eq!(count(&s, layout::CAMERA_POINTS), frames);
    // The colour frames, and the pinhole once (it never changed), share the image entity.
    assert_eq!(count(&s, layout::CAMERA_IMAGE), frames + 1);
    assert_eq!(count(&s, layout::CAMERA), 1, "the mounting once");
    assert_eq!(count(&s, layout::BEV_MU), SECONDS * 10 / 4);
    assert_eq!(count(&s, "rhe/mu"), SECONDS * 10);
    assert_eq!(count(&s, layout::ROLLOUTS), SECONDS * 10);
    // Waypoints when they change: at the start and when the first is reached.
    assert_eq!(count(&s, layout::WAYPOINTS), 2);
    // Events: start → idle, idle → running, the e-stop stop and moving again, and the
    // recorder's one parameter-free session has none.
    assert_eq!(count(&s, layout::EVENTS), 4, "{:?}", s.entities);
}

#[test]
fn a_drive_without_camera_or_labels_exports_what_it_has() {
    let dir = tempfile::tempdir().expect("dir");
    let input = drive(dir.path(), "nocam.mcap", false);
    let out = dir.path().join("nocam.rrd");
    let s = export_file(&input, &out, &mut |_| {}).expect("export");
    assert_eq!(s.frames, 0);
    assert!(s.entities.keys().all(|k| !k.contains("camera")), "{s:?}");
    assert!(s.entities.keys().all(|k| !k.starts_with("labels")));
    assert_eq!(count(&s, "rhe/mu"), SECONDS * 10);
    assert_eq!(count(&s, layout::BEV_NU), SECONDS * 10 / 4);
}

#[test]
fn a_truncated_recording_exports_up_to_its_last_complete_chunk() {
    let dir = tempfile::tempdir().expect("dir");
    let input = drive(dir.path(), "full.mcap", true);
    let bytes = std::fs::read(&input).expect("read");
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 3 / 5]).expect("write");
    let full = export_file(&input, &dir.path().join("full.rrd"), &mut |_| {}).expect("full");
    let s = export_file(&cut, &dir.path().join("cut.rrd"), &mut |_| {}).expect("cut");
    assert!(!s.complete && s.cut.is_some(), "{s:?}");
    assert!(
        s.messages > 0 && s.messages < full.messages,
        "{} of {}",
        s.messages,
        full.messages
    );
    assert!(count(&s, "rhe/mu") > 0 && count(&s, "rhe/mu") < count(&full, "rhe/mu"));
    assert!(dir.path().join("cut.rrd").exists());
}

#[test]
fn a_missing_input_is_an_error_and_writes_nothing() {
    let dir = tempfile::tempdir().expect("dir");
    let out = dir.path().join("x.rrd");
    let e = export_file(&dir.path().join("absent.mcap"), &out, &mut |_| {});
    assert!(e.is_err());
    assert!(!out.exists() && !dir.path().join("x.rrd.part").exists());
}
