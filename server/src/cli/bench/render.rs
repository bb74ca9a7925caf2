//! `wayfaster bench render`: colour + depth frames per second of the simulator's camera.

use sim::camera::world_from_base;
use sim::{CameraRig, Renderer, Scenario, World};
use std::time::Instant;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario whose world is rendered.
    #[arg(long, default_value = "belltower")]
    scenario: String,
    /// Number of timed frames.
    #[arg(long, default_value_t = 200)]
    frames: usize,
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    let scenario = Scenario::by_name_or_path(&args.scenario)?;
    let world = World::generate(&scenario)?;
    let rig = CameraRig::zed2_like();
    let t0 = Instant::now();
    let mut renderer = Renderer::new(&rig)?;
    renderer.load_world(&world)?;
    println!(
        "adapter {} ({}), set-up {:.2} s",
        renderer.adapter_name(),
        renderer.adapter_backend(),
        t0.elapsed().as_secs_f64()
    );
    // Drive the camera along the mission's start, turning slowly, so each frame differs.
    let start = scenario.start_pose();
    let pose_at = |i: usize| {
        let s = i as f64 * 0.05;
        let yaw = start.yaw_rad + 0.3 * (s * 0.2).sin();
        let x = start.x_m + s * yaw.cos();
        let y = start.y_m + s * yaw.sin();
        let z = world.height_at(x, y);
        world_from_base(x, y, z, yaw, 0.0, 0.0) * rig.base_from_camera
    };
    for i in 0..5 {
        renderer.render(&pose_at(i))?;
    }
    let mut samples_ms = Vec::with_capacity(args.frames);
    let t0 = Instant::now();
    for i in 0..args.frames {
        let t = Instant::now();
        let f = renderer.render(&pose_at(i))?;
        std::hint::black_box(&f);
        samples_ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let fps = args.frames as f64 / t0.elapsed().as_secs_f64();
    let (median_ms, p99_ms) = super::median_p99(&mut samples_ms);
    println!(
        "render {}×{} colour+depth: {fps:.1} frames/s, median {median_ms:.2} ms, p99 {p99_ms:.2} ms ({} grass clumps, {} trees, {} walls)",
        rig.width,
        rig.height,
        world.grass().len(),
        world.trees().len(),
        world.walls().len()
    );
    // Written by hand so that the keys keep the documented order, "bench" first.
    println!(
        "{{\"bench\":\"render\",\"fps\":{},\"adapter\":{},\"width\":{},\"height\":{}}}",
        serde_json::json!(fps),
        serde_json::json!(renderer.adapter_name()),
        rig.width,
        rig.height
    );
    Ok(())
}
