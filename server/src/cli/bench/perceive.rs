//! `wayfaster bench perceive`: one learned map update (encode the newest frame, fuse the last T)
//! through ONNX Runtime, against PyTorch eager inference of the same weights in the same run.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use crate::cli::python::{package_dir, venv_python};
use anyhow::{Context, bail};
use nav::model::Pose2;
use nav::perceive::camera::forward_camera;
use nav::perceive::learned::{FrameInputs, Learned, LearnedModels, RgbdFrame};
use nav::perceive::network::{NetModel, Part};
use nav::perceive::splat::{SplatScratch, splat};
use nav::perceive::{BodyPose, DepthImage, Intrinsics};
use wayfaster_onnx::OrtRuntime;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Network config: `paper` or `lite` (uses models/<config>{,.frame,.fusion}.onnx).
    #[arg(long, default_value = "paper")]
    config: String,
    /// Timed map updates through ONNX Runtime.
    #[arg(long, default_value_t = 20)]
    iterations: usize,
    /// Timed runs of the whole network (ONNX Runtime full model, and PyTorch).
    #[arg(long, default_value_t = 3)]
    full_iterations: usize,
    /// Intra-op threads for ONNX Runtime and PyTorch.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Folder of the model files.
    #[arg(long, default_value = "models")]
    models: PathBuf,
    /// Skip the PyTorch measurement.
    #[arg(long)]
    no_pytorch: bool,
}

/// The whole network, then the parts the learned mode runs: image, compress, fusion.
fn model_paths(dir: &Path, config: &str) -> [PathBuf; 4] {
    ["", ".image", ".compress", ".fusion"].map(|part| dir.join(format!("{config}{part}.onnx")))
}

/// Exports the model files with random weights through the Python package.
fn export(dir: &Path, config: &str) -> anyhow::Result<()> {
    let py = venv_python()
        .context("no Python venv to export the model with; run `source scripts/setup.sh`")?;
    println!(
        "{} missing: exporting `{config}` with random weights (python -m wayfaster_train.export)",
        dir.join(format!("{config}.onnx")).display()
    );
    let status = Command::new(&py)
        .env("PYTHONPATH", package_dir(dir))
        .args(["-m", "wayfaster_train.export", "--config", config, "--out"])
        .arg(dir)
        .status()
        .with_context(|| format!("running {}", py.display()))?;
    if !status.success() {
        bail!("exporting {config} failed ({status})");
    }
    Ok(())
}

/// A synthetic 320×180 RGB-D frame: a textured image, a floor and a box ahead.
fn synthetic_frame(stamp_ns: u64, k: usize) -> RgbdFrame {
    let (w, h) = (320, 180);
    let intrinsics = Intrinsics {
        fx: 160.0,
        fy: 160.0,
        cx: 159.5,
        cy: 89.5,
    };
    let cam_h_m = 0.5_f32;
    let depth = (0..w * h)
        .map(|i| {
            let (u, v) = ((i % w) as f32, (i / w) as f32);
            let ray_down = (v - 89.5) / 160.0;
            let floor = if ray_down > 0.0 {
                cam_h_m / ray_down
            } else {
                0.0
            };
            let boxed = (140.0..200.0).contains(&u) && (60.0..120.0).contains(&v);
            let d = if boxed { 3.0 } else { floor };
            if d > 0.0 && d < 10.0 { d } else { 0.0 }
        })
        .collect();
    let rgb = (0..w * h * 3)
        .map(|i| ((i * 31 + k * 17) % 256) as u8)
        .collect();
    RgbdFrame {
        stamp_ns,
        rgb,
        depth: DepthImage {
            width: w,
            height: h,
            depth_m: depth,
        },
        intrinsics,
        base_from_camera: forward_camera([0.17, 0.06, 0.5]),
    }
}

fn pose(k: usize) -> BodyPose {
    BodyPose {
        world_from_body: Pose2::new(0.25 * k as f64, 0.02 * k as f64, 0.05 * k as f64),
        roll_rad: 0.01,
        pitch_rad: -0.02,
    }
}

/// Each part of a map update timed alone on the same inputs (median ms): building the frame's
/// inputs (resize, occupancy voxels), the image model, the Rust splat, the compression model and
/// the fusion model (warp + temporal fusion + BEV encoder–decoder).
fn parts_ms(
    rt: &OrtRuntime,
    models: LearnedModels<'_>,
    threads: usize,
    frames: &[RgbdFrame],
) -> anyhow::Result<serde_json::Value> {
    let mut image = NetModel::load(rt, models.image, Part::Image, threads)?;
    let mut compress = NetModel::load(rt, models.compress, Part::Compress, threads)?;
    let mut fusion = NetModel::load(rt, models.fusion, Part::Fusion, threads)?;
    let cfg = image.config().clone();
    let grid = cfg.voxel_grid()?;
    let mut inputs = FrameInputs::default();
    let mut scratch = SplatScratch::default();
    let (mut voxels, mut features) = (Vec::new(), Vec::new());
    let mut times: [Vec<f64>; 5] = Default::default();
    let ms = |t0: Instant| t0.elapsed().as_secs_f64() * 1e3;
    for (k, f) in frames.iter().enumerate() {
        let t0 = Instant::now();
        FrameInputs::build(&cfg, &grid, f, &pose(k), &mut inputs)?;
        times[0].push(ms(t0));
        let t0 = Instant::now();
        let out = image.run(&[&inputs.image])?;
        times[1].push(ms(t0));
        let [fx, fy, cx, cy] = inputs.intrinsics.map(f64::from);
        let e = pose(k).ego_from_camera(&f.base_from_camera);
        let t0 = Instant::now();
        splat(
            &cfg.frustum(),
            &grid,
            &out[0],
            &out[1],
            &Intrinsics { fx, fy, cx, cy },
            &e,
            &mut scratch,
            &mut voxels,
        );
        times[2].push(ms(t0));
        let t0 = Instant::now();
        let feats = compress.run(&[&voxels, &inputs.occupancy])?.swap_remove(0);
        times[3].push(ms(t0));
        if features.is_empty() {
            features = feats.repeat(cfg.frames);
        }
        let poses: Vec<f32> = (0..cfg.frames)
            .flat_map(|i| [-0.25 * (cfg.frames - 1 - i) as f32, 0.0, 0.0])
            .collect();
        let t0 = Instant::now();
        std::hint::black_box(fusion.run(&[&features, &poses])?);
        times[4].push(ms(t0));
    }
    let names = ["inputs", "image", "splat", "compress", "fusion"];
    let mut out = serde_json::Map::new();
    for (name, t) in names.iter().zip(&mut times) {
        out.insert((*name).into(), super::median_p99(t).0.into());
    }
    Ok(out.into())
}

/// Runs the Python package's PyTorch benchmark; `None` when torch is not installed.
fn pytorch_median_ms(args: &Args, weights: &str) -> anyhow::Result<Option<f64>> {
    let Some(py) = venv_python() else {
        println!("pytorch: no venv found; pytorch_median_ms is null");
        return Ok(None);
    };
    let has_torch = Command::new(&py)
        .args(["-c", "import torch"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !has_torch {
        println!(
            "pytorch: torch is not installed in {}; pytorch_median_ms is null",
            py.display()
        );
        return Ok(None);
    }
    let mut cmd = Command::new(&py);
    cmd.env("PYTHONPATH", package_dir(&args.models));
    cmd.args(["-m", "wayfaster_train.bench", "--config", &args.config]);
    cmd.args(["--iters", &args.full_iterations.to_string()]);
    cmd.args(["--threads", &args.threads.to_string()]);
    if let Some(seed) = weights.strip_prefix("random init, seed ") {
        cmd.args(["--seed", seed]);
    } else if let Some(ckpt) = weights.strip_prefix("checkpoint ") {
        cmd.args(["--weights", ckpt]);
    }
    let out = cmd.output().context("running the PyTorch benchmark")?;
    if !out.status.success() {
        bail!(
            "PyTorch benchmark failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout.lines().last().unwrap_or_default();
    let v: serde_json::Value = serde_json::from_str(line)
        .with_context(|| format!("PyTorch benchmark printed {line:?}"))?;
    Ok(v["pytorch_median_ms"].as_f64())
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    let paths = model_paths(&args.models, &args.config);
    if paths.iter().any(|p| !p.is_file()) {
        export(&args.models, &args.config)?;
    }
    let read = |p: &PathBuf| std::fs::read(p).with_context(|| format!("reading {}", p.display()));
    let full_bytes = read(&paths[0])?;
    let (image, compress, fusion) = (read(&paths[1])?, read(&paths[2])?, read(&paths[3])?);
    let rt = OrtRuntime::from_env()?;
    let models = LearnedModels {
        image: &image,
        compress: &compress,
        fusion: &fusion,
    };
    let mut learned = Learned::new(&rt, models, args.threads)?;
    let cfg = learned.config().clone();
    let t = cfg.frames;
    println!(
        "perceive `{}`: {}×{} input, T = {t}, ONNX Runtime {}, {} threads, weights: {}",
        cfg.name,
        cfg.image_width_px,
        cfg.image_height_px,
        rt.version(),
        args.threads,
        learned.weights()
    );

    // Fill the cache with T frames, then time updates (encode one frame + fuse T).
    let frames: Vec<RgbdFrame> = (0..t + args.iterations + 1)
        .map(|k| synthetic_frame(1_000_000 + k as u64 * 500_000_000, k))
        .collect();
    for (k, f) in frames.iter().take(t).enumerate() {
        learned.update(f, &pose(k))?;
    }
    let (mut update_ms, mut push_ms) = (Vec::new(), Vec::new());
    for (k, f) in frames.iter().enumerate().skip(t) {
        let t0 = Instant::now();
        learned.push(f, &pose(k))?;
        let t1 = Instant::now();
        let map = learned.map()?;
        std::hint::black_box(&map);
        push_ms.push((t1 - t0).as_secs_f64() * 1e3);
        update_ms.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    let (median_ms, p99_ms) = super::median_p99(&mut update_ms);
    let (push_median_ms, _) = super::median_p99(&mut push_ms);
    println!(
        "map update (ort, cached): median {median_ms:.1} ms, p99 {p99_ms:.1} ms; of which the newest frame's encoding {push_median_ms:.1} ms"
    );

    let parts = parts_ms(&rt, models, args.threads, &frames[t..])?;
    println!("parts (median ms, each alone): {parts}");

    // The whole network through ONNX Runtime (every frame re-encoded), for comparison.
    let mut full = NetModel::load(&rt, &full_bytes, Part::Full, args.threads)?;
    let inputs: Vec<Vec<f32>> = full
        .inputs()
        .iter()
        .map(|s| vec![0.1_f32; s.shape.iter().product::<i64>() as usize])
        .collect();
    let refs: Vec<&[f32]> = inputs.iter().map(Vec::as_slice).collect();
    full.run(&refs)?;
    let mut full_ms = Vec::new();
    for _ in 0..args.full_iterations {
        let t0 = Instant::now();
        full.run(&refs)?;
        full_ms.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    let (ort_full_median_ms, _) = super::median_p99(&mut full_ms);
    println!("whole network (ort, all {t} frames re-encoded): median {ort_full_median_ms:.1} ms");

    let pytorch = if args.no_pytorch {
        None
    } else {
        pytorch_median_ms(args, learned.weights())?
    };
    if let Some(p) = pytorch {
        println!(
            "whole network (PyTorch eager, {} threads): median {p:.1} ms; cached ort update is {:.1}× faster",
            args.threads,
            p / median_ms
        );
    }
    // Other work on the machine slows every figure; the load average says how busy it was.
    let loadavg_1m = std::fs::read_to_string("/proc/loadavg").ok().and_then(|s| {
        s.split_whitespace()
            .next()
            .and_then(|v| v.parse::<f64>().ok())
    });
    super::print_summary(&serde_json::json!({
        "bench": "perceive",
        "config": cfg.name,
        "median_ms": median_ms,
        "p99_ms": p99_ms,
        "frame_encode_median_ms": push_median_ms,
        "parts_median_ms": parts,
        "ort_full_median_ms": ort_full_median_ms,
        "threads": args.threads,
        "ort_version": rt.version(),
        "pytorch_median_ms": pytorch,
        "loadavg_1m": loadavg_1m,
    }));
    Ok(())
}
