//! `wayfaster import SRC --robot-config robot.toml --out drive.mcap`: a ROS 2 bag (MCAP or
//! SQLite `.db3` storage) or a folder of the original WayFASTER layout into a recording with
//! the raw channels a live run records, ready for `wayfaster label`, replay and training.

use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::import;
use crate::sources::ros2::RobotConfig;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The drive: a rosbag2 folder (metadata.yaml with .mcap or .db3 files), one .mcap or .db3
    /// bag file, or a WayFASTER layout folder (states.csv, images.csv).
    pub src: PathBuf,
    /// The robot file naming the bag's topics and frames (robots/*.toml); without it, the
    /// standard topic names (/fix, /imu/data, /camera/color/image_raw, /cmd_vel, …).
    #[arg(long = "robot-config")]
    pub robot_config: Option<PathBuf>,
    /// The recording to write; it must not exist. Written to a temporary file beside it and
    /// renamed when complete.
    #[arg(long)]
    pub out: PathBuf,
}

/// The robot file used without `--robot-config`: the topic names most ROS 2 drivers publish.
pub const DEFAULT_ROBOT: &str = r#"
[robot]
name = "imported"
profile = "terrasentia"

[topics]
gnss = "/fix"
imu = "/imu/data"
color = "/camera/color/image_raw"
camera_info = "/camera/color/camera_info"
depth = "/camera/aligned_depth_to_color/image_raw"
odometry = "/odom"
command = "/cmd_vel"
"#;

/// The robot file of the arguments, or the built-in default.
pub fn robot_config(path: Option<&Path>) -> anyhow::Result<RobotConfig> {
    match path {
        Some(p) => Ok(RobotConfig::from_path(p)?),
        None => Ok(RobotConfig::from_str(
            Path::new("<built-in default robot>"),
            DEFAULT_ROBOT,
        )?),
    }
}

/// A progress bar on stderr (hidden when stderr is not a terminal).
pub fn progress_bar() -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(0);
    bar.set_draw_target(indicatif::ProgressDrawTarget::stderr_with_hz(5));
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{spinner} importing [{bar:40}] {bytes}/{total_bytes} ({bytes_per_sec}, {eta} left)",
    ) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    let cfg = robot_config(args.robot_config.as_deref())?;
    let bar = progress_bar();
    let report = import::import(&args.src, &cfg, &args.out, &mut |done, total| {
        bar.set_length(total);
        bar.set_position(done);
    });
    bar.finish_and_clear();
    let report = report.with_context(|| {
        format!(
            "import of {} failed; nothing was written to {}",
            args.src.display(),
            args.out.display()
        )
    })?;
    for w in &report.warnings {
        eprintln!("warning: {w}");
    }
    println!("{}", report.summary());
    Ok(())
}
