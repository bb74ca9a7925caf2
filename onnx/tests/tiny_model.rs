//! The ONNX Runtime backend on the committed tiny model (`models/fixtures/tiny`): parity with
//! PyTorch's outputs, the contract checks on real files, and the learned mode end to end. These
//! tests need ONNX Runtime (`ORT_DYLIB_PATH`; `source scripts/setup.sh`).

use std::path::Path;
use std::sync::OnceLock;

use nav::model::Pose2;
use nav::perceive::PerceiveError;
use nav::perceive::camera::{DepthImage, Intrinsics, forward_camera, rigid_from_rows};
use nav::perceive::frames::BodyPose;
use nav::perceive::learned::{Learned, LearnedModels, RgbdFrame};
use nav::perceive::network::{NetModel, Part};
use nav::perceive::splat::{SplatScratch, splat};
use wayfaster_onnx::OrtRuntime;

const FRAME: &[u8] = include_bytes!("../../models/fixtures/tiny/tiny.frame.onnx");
const IMAGE: &[u8] = include_bytes!("../../models/fixtures/tiny/tiny.image.onnx");
const COMPRESS: &[u8] = include_bytes!("../../models/fixtures/tiny/tiny.compress.onnx");
const MODELS: LearnedModels<'static> = LearnedModels {
    image: IMAGE,
    compress: COMPRESS,
    fusion: FUSION,
};
const FUSION: &[u8] = include_bytes!("../../models/fixtures/tiny/tiny.fusion.onnx");
const FULL: &[u8] = include_bytes!("../../models/fixtures/tiny/tiny.onnx");
const TOL: f32 = 1e-4;

fn runtime() -> &'static OrtRuntime {
    static RT: OnceLock<OrtRuntime> = OnceLock::new();
    RT.get_or_init(|| match OrtRuntime::from_env() {
        Ok(rt) => rt,
        Err(e) => panic!("this test needs ONNX Runtime: {e}"),
    })
}

fn fixture(name: &str) -> Vec<f32> {
    let path = format!(
        "{}/../models/fixtures/tiny/{name}.bin",
        env!("CARGO_MANIFEST_DIR")
    );
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

/// The largest absolute difference, asserted within the parity tolerance.
fn check(what: &str, got: &[f32], want: &[f32]) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let err = got
        .iter()
        .zip(want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0_f32, f32::max);
    assert!(err <= TOL, "{what}: ort differs from PyTorch by {err:e}");
}

#[test]
fn ort_matches_pytorch_on_the_fixture() {
    let rt = runtime();
    let mut full = NetModel::load(rt, FULL, Part::Full, 1).unwrap();
    let keys = [
        "images",
        "occupancy",
        "intrinsics",
        "ego_from_camera",
        "ego_from_frame",
    ];
    let inputs: Vec<Vec<f32>> = keys.iter().map(|k| fixture(k)).collect();
    let refs: Vec<&[f32]> = inputs.iter().map(Vec::as_slice).collect();
    let out = full.run(&refs).unwrap();
    check("full mu_nu", &out[0], &fixture("mu_nu"));
    check("full depth_logits", &out[1], &fixture("depth_logits"));

    // The two parts: each frame through the frame model, then the fusion model.
    let mut frame = NetModel::load(rt, FRAME, Part::Frame, 1).unwrap();
    let mut fusion = NetModel::load(rt, FUSION, Part::Fusion, 1).unwrap();
    let t = frame.config().frames;
    let mut feats = Vec::new();
    for i in 0..t {
        let per: Vec<&[f32]> = inputs[..4]
            .iter()
            .map(|x| {
                let n = x.len() / t;
                &x[i * n..(i + 1) * n]
            })
            .collect();
        feats.extend(frame.run(&per).unwrap().swap_remove(0));
    }
    check("frame_features", &feats, &fixture("frame_features"));

    // The image part, the Rust splat and the compression part, frame by frame.
    let mut image = NetModel::load(rt, IMAGE, Part::Image, 1).unwrap();
    let mut compress = NetModel::load(rt, COMPRESS, Part::Compress, 1).unwrap();
    let cfg = image.config().clone();
    let grid = cfg.voxel_grid().unwrap();
    let (want_ctx, want_vox) = (fixture("context"), fixture("voxels"));
    let mut scratch = SplatScratch::default();
    let (mut ctx_all, mut vox_all, mut feats2) = (vec![], vec![], vec![]);
    for i in 0..t {
        let slice = |x: &Vec<f32>| {
            let n = x.len() / t;
            x[i * n..(i + 1) * n].to_vec()
        };
        let (img, occ, k, e) = (
            slice(&inputs[0]),
            slice(&inputs[1]),
            slice(&inputs[2]),
            slice(&inputs[3]),
        );
        let out = image.run(&[&img]).unwrap();
        let k = Intrinsics {
            fx: k[0].into(),
            fy: k[1].into(),
            cx: k[2].into(),
            cy: k[3].into(),
        };
        let mut m = [[0.0; 4]; 4];
        for (j, v) in e.iter().enumerate() {
            m[j / 4][j % 4] = f64::from(*v);
        }
        let e = rigid_from_rows(&m).unwrap();
        let mut vox = vec![];
        splat(
            &cfg.frustum(),
            &grid,
            &out[0],
            &out[1],
            &k,
            &e,
            &mut scratch,
            &mut vox,
        );
        feats2.extend(compress.run(&[&vox, &occ]).unwrap().swap_remove(0));
        ctx_all.extend_from_slice(&out[1]);
        vox_all.extend(vox);
    }
    check("context", &ctx_all, &want_ctx);
    assert!(want_vox.iter().filter(|v| v.abs() > 1e-3).count() > want_vox.len() / 20);
    check("rust splat voxels", &vox_all, &want_vox);
    check(
        "frame_features via the rust splat",
        &feats2,
        &fixture("frame_features"),
    );
    let out = fusion.run(&[&feats, &inputs[4]]).unwrap();
    check("fusion mu_nu", &out[0], &fixture("mu_nu"));
}

#[test]
fn mismatched_models_are_refused_with_a_reason() {
    let rt = runtime();
    let e = NetModel::load(rt, FRAME, Part::Fusion, 1).unwrap_err();
    assert!(e.to_string().contains("expected the fusion model"), "{e}");
    let swapped = LearnedModels {
        image: COMPRESS,
        compress: IMAGE,
        fusion: FUSION,
    };
    let e = Learned::new(rt, swapped, 1).unwrap_err();
    assert!(matches!(e, PerceiveError::Contract { .. }), "{e}");
    let e = NetModel::load(rt, b"not a model", Part::Frame, 1).unwrap_err();
    assert!(matches!(e, PerceiveError::Onnx { .. }), "{e}");
    let e = OrtRuntime::load(Path::new("/nonexistent/libonnxruntime.so")).unwrap_err();
    assert!(e.to_string().contains("scripts/setup.sh"), "{e}");
}

fn frame(stamp_ns: u64, w: usize, h: usize) -> RgbdFrame {
    // A wall 3 m ahead across the lower half of the image, floor-less above it.
    let depth: Vec<f32> = (0..w * h)
        .map(|i| if i / w > h / 2 { 3.0 } else { 0.0 })
        .collect();
    RgbdFrame {
        stamp_ns,
        rgb: (0..w * h * 3).map(|i| (i * 7 % 251) as u8).collect(),
        depth: DepthImage::new(w, h, depth).expect("the depth image is w × h"),
        intrinsics: Intrinsics {
            fx: w as f64 / 2.0,
            fy: w as f64 / 2.0,
            cx: (w as f64 - 1.0) / 2.0,
            cy: (h as f64 - 1.0) / 2.0,
        },
        base_from_camera: forward_camera([0.1, 0.0, 0.5]),
    }
}

#[test]
fn learned_updates_cache_frames_and_refuse_bad_ones() {
    let mut l = Learned::new(runtime(), MODELS, 1).unwrap();
    assert_eq!(l.map().unwrap_err(), PerceiveError::NoFrames);
    let t = l.config().frames;
    for k in 0..t + 2 {
        let pose = BodyPose {
            world_from_body: Pose2::new(0.3 * k as f64, 0.0, 0.1 * k as f64),
            ..BodyPose::default()
        };
        // The camera gives twice the model's resolution; the box filter halves it.
        let m = l.update(&frame(1_000 + k as u64, 128, 72), &pose).unwrap();
        assert_eq!(m.grid(), &l.bev_grid());
        assert!(m.mu().iter().chain(m.nu()).all(|v| (0.0..=1.0).contains(v)));
        assert_eq!(l.cached_frames(), (k + 1).min(t));
    }
    let e = l
        .push(&frame(5, 128, 72), &BodyPose::default())
        .unwrap_err();
    assert!(matches!(e, PerceiveError::OutOfOrder { .. }), "{e}");
    let nan = BodyPose {
        pitch_rad: f64::NAN,
        ..BodyPose::default()
    };
    let e = l.push(&frame(9_999, 128, 72), &nan).unwrap_err();
    assert!(matches!(e, PerceiveError::NonFinitePose { .. }), "{e}");
    assert_eq!(l.cached_frames(), t);
    let mut bad = frame(10_000, 128, 72);
    bad.rgb.pop();
    assert!(matches!(
        l.push(&bad, &BodyPose::default()),
        Err(PerceiveError::ImageSize { .. })
    ));
}

#[test]
fn spaced_frames_come_from_a_longer_cache() {
    let mut l = Learned::new(runtime(), MODELS, 1).unwrap();
    l.set_frame_spacing_ns(500);
    let t = l.config().frames;
    // Frames 200 ns apart: the cache holds the last T·500 ns of them.
    for k in 0..4 * t as u64 {
        let pose = BodyPose {
            world_from_body: Pose2::new(0.1 * k as f64, 0.0, 0.0),
            ..BodyPose::default()
        };
        let m = l.update(&frame(200 * k, 128, 72), &pose).unwrap();
        assert!(m.mu().iter().all(|v| (0.0..=1.0).contains(v)));
        assert_eq!(l.newest().map(|(s, _)| s), Some(200 * k));
    }
    assert_eq!(l.cached_frames(), (t * 500 / 200) + 1);
}
