//! `wayfaster sim …`: simulator tools. `sim snapshot` writes colour | depth | top-down as a PNG;
//! `sim record` records a headless drive to MCAP (see `sim_record`); `sim serve` puts the sim
//! behind the ROS 2 link (see `sim_serve`).

use anyhow::Context;
use sim::picture::{RgbImage, depth_to_rgb, side_by_side, top_down};
use sim::{RobotProfile, Scenario, SensorEvent, Sim, SimOptions};
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    which: Which,
}

#[derive(Debug, clap::Subcommand)]
enum Which {
    /// Render the robot's first camera frame and a top-down view of the world into one PNG.
    Snapshot(SnapshotArgs),
    /// Record the pipeline on the simulator headless, faster than real time (a dataset run).
    Record(super::sim_record::Args),
    /// Serve the simulator as a ROS 2 robot: its sensors on the robot file's topics, driven
    /// from its command topic (run `wayfaster run --robot ros2` against it).
    Serve(super::sim_serve::Args),
}

#[derive(Debug, clap::Args)]
pub struct SnapshotArgs {
    /// A built-in scenario (belltower, forest-loop, open-field, wet-meadow) or a path to a scenario file.
    #[arg(long, default_value = "belltower")]
    scenario: String,
    /// Robot profile (terrasentia, go1).
    #[arg(long, default_value = "terrasentia")]
    robot: String,
    /// Noise seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Drive straight at the cruise speed for this long before the snapshot, seconds.
    #[arg(long, default_value_t = 0.0)]
    drive_s: f64,
    /// Where to write the PNG.
    #[arg(long, default_value = "frame.png")]
    out: PathBuf,
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    match &args.which {
        Which::Snapshot(a) => snapshot(a),
        Which::Record(a) => super::sim_record::main(a),
        Which::Serve(a) => super::sim_serve::main(a),
    }
}

fn snapshot(a: &SnapshotArgs) -> anyhow::Result<()> {
    let scenario = Scenario::by_name_or_path(&a.scenario)?;
    let profile = RobotProfile::from_name(&a.robot)?;
    let mut sim = Sim::new(&scenario, profile, a.seed, SimOptions::default())?;
    if let Some((name, backend)) = sim.adapter() {
        println!("adapter: {name} ({backend})");
    }
    if !(a.drive_s.is_finite() && (0.0..=3600.0).contains(&a.drive_s)) {
        anyhow::bail!("--drive-s {} must be within [0, 3600] s", a.drive_s);
    }
    sim.set_command(nav::model::Command {
        v_mps: profile.cruise_speed_mps,
        omega_radps: 0.0,
    });
    sim.step((a.drive_s * 1e9) as u64)?;
    sim.set_command(nav::model::Command::STOP);
    // The next camera frame comes within one camera period.
    let mut frame = None;
    for _ in 0..100 {
        frame = sim.step(10_000_000)?.into_iter().find_map(|e| match e {
            SensorEvent::Camera(c) => Some(c),
            _ => None,
        });
        if frame.is_some() {
            break;
        }
    }
    let frame = frame.context("the simulator produced no camera frame")?;
    let colour = RgbImage {
        width: frame.width,
        height: frame.height,
        rgb: frame.rgb.to_vec(),
    }
    .scaled(2);
    let depth = depth_to_rgb(frame.width, frame.height, &frame.depth_m, 20.0).scaled(2);
    let map = top_down(
        sim.world(),
        sim.pose(),
        &scenario.waypoints_enu(),
        colour.height,
    );
    let picture = side_by_side(&[colour, depth, map]);
    write_png(&a.out, &picture)?;
    let valid = frame.depth_m.iter().filter(|d| **d > 0.0).count();
    println!(
        "wrote {} ({}×{}): scenario {}, robot at ({:.2}, {:.2}) m, yaw {:.1}°, {} of {} depth pixels valid",
        a.out.display(),
        picture.width,
        picture.height,
        scenario.name(),
        sim.pose().x_m,
        sim.pose().y_m,
        sim.pose().yaw_rad.to_degrees(),
        valid,
        frame.depth_m.len()
    );
    Ok(())
}

/// Writes an RGB8 image as a PNG file.
pub fn write_png(path: &Path, img: &RgbImage) -> anyhow::Result<()> {
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), img.width, img.height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc
        .write_header()
        .with_context(|| format!("writing {}", path.display()))?;
    w.write_image_data(&img.rgb)
        .with_context(|| format!("writing {}", path.display()))?;
    w.finish()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
