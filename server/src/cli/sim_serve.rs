//! `wayfaster sim serve`: the built-in simulator as a ROS 2 robot. It steps the sim on the wall
//! clock and publishes its sensors on the topics of a robot file (NavSatFix, Imu, the colour
//! image as rgb8 `Image` or, with `topics.color_compressed`, a JPEG `CompressedImage`, the depth
//! `Image` as 32FC1 in metres or 16UC1 in millimetres (`--depth-encoding`), CameraInfo, Odometry
//! of the true pose, and `/tf_static`), and drives the
//! sim from the command topic. Like a robot's base driver it stops when commands stop coming
//! for `--command-timeout-ms`. So `wayfaster run --robot ros2` can drive it in another process.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use nav::model::Command;
use ros2_client::{Publisher, Subscription};

use crate::sources::Sensor;
use crate::sources::Source;
use crate::sources::ros2::config::{CommandType, RobotConfig};
use crate::sources::ros2::msgs::{
    self, CameraInfo, CompressedImage, Header, Image, Imu, NavSatFix, NavSatStatus, Odometry,
    TfMessage, TransformStamped, Twist, TwistStamped,
};
use crate::sources::ros2::{
    command_qos, open_node, publisher, sensor_qos, subscription, tf_static_qos,
};
use crate::sources::sim::{Camera, SimSource};

#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// The robot file whose topics and frames are served (e.g. robots/sim.toml).
    #[arg(long)]
    pub robot_config: PathBuf,
    /// A built-in scenario (belltower, forest-loop, open-field, wet-meadow) or a scenario file.
    #[arg(long, default_value = "belltower")]
    pub scenario: String,
    /// Noise seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// No camera (no wgpu adapter needed; no image topics).
    #[arg(long)]
    pub no_camera: bool,
    /// Commands older than this stop the simulated robot, as a base driver's watchdog does.
    #[arg(long, default_value_t = 500)]
    pub command_timeout_ms: u64,
    /// Stop after this many seconds (default: until Ctrl-C or SIGTERM).
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// The depth image's encoding: 32FC1 (metres) or 16UC1 (millimetres, as RealSense sends).
    #[arg(long, value_enum, default_value_t = DepthEncoding::Float32M)]
    pub depth_encoding: DepthEncoding,
    /// JPEG quality (10–95) of the colour image when the robot file asks for compressed images.
    #[arg(long, default_value_t = 90)]
    pub jpeg_quality: u8,
}

/// The depth encodings sim serve can publish.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DepthEncoding {
    /// `32FC1`: metres as 32-bit floats.
    #[value(name = "32FC1")]
    Float32M,
    /// `16UC1`: millimetres as 16-bit integers (0 where there is no depth or beyond 65.535 m).
    #[value(name = "16UC1")]
    U16Mm,
}

impl DepthEncoding {
    /// The ROS encoding name, the bytes per pixel and the little-endian payload of `depth_m`.
    fn encode(self, depth_m: &[f32]) -> (&'static str, u32, Vec<u8>) {
        match self {
            Self::Float32M => (
                "32FC1",
                4,
                depth_m.iter().flat_map(|d| d.to_le_bytes()).collect(),
            ),
            Self::U16Mm => (
                "16UC1",
                2,
                depth_m
                    .iter()
                    .flat_map(|&d| {
                        let mm = f64::from(d) * 1e3;
                        let mm = if mm.is_finite() && mm > 0.0 && mm < 65535.5 {
                            mm.round() as u16
                        } else {
                            0
                        };
                        mm.to_le_bytes()
                    })
                    .collect(),
            ),
        }
    }
}

/// The colour image as the robot file asks for it.
enum ColorPub {
    Raw(Publisher<Image>),
    Jpeg(Publisher<CompressedImage>, u8),
}

/// The sim's step on the wall clock.
const STEP: Duration = Duration::from_millis(10);

enum CommandSub {
    Twist(Subscription<Twist>),
    Stamped(Subscription<TwistStamped>),
}

struct Pubs {
    gnss: Publisher<NavSatFix>,
    imu: Publisher<Imu>,
    color: ColorPub,
    info: Publisher<CameraInfo>,
    depth: Publisher<Image>,
    depth_encoding: DepthEncoding,
    odometry: Option<Publisher<Odometry>>,
    tf_static: Publisher<TfMessage>,
}

fn header(t0_wall_ns: u64, t_ns: u64, frame_id: &str) -> Header {
    Header {
        stamp: msgs::Time::from_ns(t0_wall_ns + t_ns),
        frame_id: frame_id.to_owned(),
    }
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    let cfg = RobotConfig::from_path(&args.robot_config)?;
    let mut sim = SimSource::new(
        &args.scenario,
        &cfg.robot.profile,
        args.seed,
        // The robot's camera is its own hardware: its frames come when they are ready.
        if args.no_camera {
            Camera::Off
        } else {
            Camera::OnThread
        },
    )
    .with_context(|| format!("starting the simulator on scenario {}", args.scenario))?;
    let (ctx, mut node) = open_node("wayfaster_sim")?;
    let t = &cfg.topics;
    let pubs = Pubs {
        gnss: publisher::<NavSatFix>(&mut node, &t.gnss, sensor_qos(10))?,
        imu: publisher::<Imu>(&mut node, &t.imu, sensor_qos(20))?,
        color: if t.color_compressed {
            ColorPub::Jpeg(
                publisher::<CompressedImage>(&mut node, &t.color, sensor_qos(2))?,
                args.jpeg_quality,
            )
        } else {
            ColorPub::Raw(publisher::<Image>(&mut node, &t.color, sensor_qos(2))?)
        },
        info: publisher::<CameraInfo>(&mut node, &t.camera_info, sensor_qos(2))?,
        depth: publisher::<Image>(&mut node, &t.depth, sensor_qos(2))?,
        depth_encoding: args.depth_encoding,
        odometry: match &t.odometry {
            Some(o) => Some(publisher::<Odometry>(&mut node, o, sensor_qos(10))?),
            None => None,
        },
        tf_static: publisher::<TfMessage>(&mut node, &t.tf_static, tf_static_qos())?,
    };
    let cmd_sub = match cfg.command.kind {
        CommandType::Twist => {
            CommandSub::Twist(subscription(&mut node, &t.command, command_qos())?)
        }
        CommandType::TwistStamped => {
            CommandSub::Stamped(subscription(&mut node, &t.command, command_qos())?)
        }
    };
    let base = cfg.frames.base.clone();
    let camera_frame = cfg
        .frames
        .camera
        .clone()
        .unwrap_or_else(|| "camera_optical_frame".into());
    let rig = ::sim::camera::CameraRig::zed2_like();
    let (tr, q) = nav::perceive::camera::rigid_to_xyzw(&rig.base_from_camera);
    let t0_wall_ns = crate::sources::ros2::source::wall_ns();
    let tf = TfMessage {
        transforms: vec![TransformStamped {
            header: header(t0_wall_ns, 0, &base),
            child_frame_id: camera_frame.clone(),
            transform: msgs::Transform {
                translation: msgs::Vector3 {
                    x: tr[0],
                    y: tr[1],
                    z: tr[2],
                },
                rotation: msgs::Quaternion {
                    x: q[0],
                    y: q[1],
                    z: q[2],
                    w: q[3],
                },
            },
        }],
    };

    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        std::thread::Builder::new()
            .name("signals".into())
            .spawn(move || {
                let Ok(rt) = tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                else {
                    return;
                };
                let which = rt.block_on(super::stop_signal());
                eprintln!("stopping ({which})");
                stop.store(true, Ordering::SeqCst);
            })
            .context("starting the signal thread")?;
    }
    println!(
        "wayfaster sim serve: scenario {}, robot {}, ROS 2 domain {}, commands on {}",
        args.scenario,
        cfg.robot.profile,
        ctx.domain_id(),
        t.command
    );
    println!(
        "publishing: {} {} {} {} {}{} {}",
        t.gnss,
        t.imu,
        t.color,
        t.camera_info,
        t.depth,
        t.odometry
            .as_deref()
            .map(|o| format!(" {o}"))
            .unwrap_or_default(),
        t.tf_static
    );
    // The scenario's own waypoints, for whoever drives the robot (the console or a test).
    let waypoints: Vec<serde_json::Value> = sim
        .default_waypoints()
        .iter()
        .map(|w| serde_json::json!({"lat_deg": w.lat_deg, "lon_deg": w.lon_deg}))
        .collect();
    println!("waypoints: {}", serde_json::Value::Array(waypoints));
    let started = Instant::now();
    let timeout = Duration::from_millis(args.command_timeout_ms);
    let mut command = Command::STOP;
    let mut last_command: Option<Instant> = None;
    let mut last_tf: Option<Instant> = None;
    let mut commands = 0_u64;
    while !stop.load(Ordering::SeqCst) {
        if args
            .duration_s
            .is_some_and(|d| started.elapsed().as_secs_f64() >= d)
        {
            break;
        }
        // Static transforms again every second: cheap, and a late subscriber needs no
        // transient-local history to find them.
        if last_tf.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
            last_tf = Some(Instant::now());
            let _ = pubs.tf_static.publish(tf.clone());
        }
        let mut take = |c: Command| {
            command = c;
            last_command = Some(Instant::now());
            commands += 1;
        };
        match &cmd_sub {
            CommandSub::Twist(s) => {
                while let Ok(Some((m, _))) = s.take() {
                    take(command_of(&m));
                }
            }
            CommandSub::Stamped(s) => {
                while let Ok(Some((m, _))) = s.take() {
                    take(command_of(&m.twist));
                }
            }
        }
        if last_command.is_none_or(|t| t.elapsed() > timeout) {
            command = Command::STOP;
        }
        for s in sim.step(command, STEP.as_nanos() as u64) {
            publish(&pubs, &s, t0_wall_ns, &base, &camera_frame);
        }
        // The sim's clock follows the wall clock.
        let due = Duration::from_nanos(sim.now_ns());
        let elapsed = started.elapsed();
        if due > elapsed {
            std::thread::sleep(due - elapsed);
        }
    }
    eprintln!("sim serve: {commands} commands received");
    drop(pubs);
    drop(node);
    drop(ctx);
    Ok(())
}

fn command_of(t: &Twist) -> Command {
    let c = Command {
        v_mps: t.linear.x,
        omega_radps: t.angular.z,
    };
    if c.v_mps.is_finite() && c.omega_radps.is_finite() {
        c
    } else {
        Command::STOP
    }
}

fn publish(p: &Pubs, s: &Sensor, t0: u64, base: &str, camera_frame: &str) {
    match s {
        Sensor::Gnss {
            t_ns,
            fix,
            covariance_m2,
        } => {
            let _ = p.gnss.publish(NavSatFix {
                header: header(t0, *t_ns, "gnss"),
                status: NavSatStatus {
                    status: msgs::STATUS_GBAS_FIX,
                    service: 1,
                },
                latitude: fix.lat_deg,
                longitude: fix.lon_deg,
                altitude: fix.alt_m,
                position_covariance: *covariance_m2,
                position_covariance_type: msgs::COVARIANCE_TYPE_KNOWN,
            });
        }
        Sensor::Imu {
            t_ns,
            roll_rad,
            pitch_rad,
            yaw_rad,
        } => {
            let _ = p.imu.publish(Imu {
                header: header(t0, *t_ns, "imu"),
                orientation: msgs::quaternion_from_rpy(*roll_rad, *pitch_rad, *yaw_rad),
                orientation_covariance: [1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-4],
                ..Imu::default()
            });
        }
        Sensor::Camera(f) => {
            let h = header(t0, f.t_ns, camera_frame);
            let [fx, fy, cx, cy] = f.intrinsics;
            let _ = p.info.publish(CameraInfo {
                header: h.clone(),
                height: f.height,
                width: f.width,
                distortion_model: "plumb_bob".into(),
                d: vec![0.0; 5],
                k: [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
                r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                p: [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
                ..CameraInfo::default()
            });
            match &p.color {
                ColorPub::Raw(color) => {
                    let _ = color.publish(Image {
                        header: h.clone(),
                        height: f.height,
                        width: f.width,
                        encoding: "rgb8".into(),
                        is_bigendian: 0,
                        step: f.width * 3,
                        data: serde_bytes::ByteBuf::from(f.rgb.clone()),
                    });
                }
                ColorPub::Jpeg(color, quality) => {
                    let jpeg = crate::schemas::images::jpeg(&f.rgb, f.width, f.height, *quality);
                    let _ = color.publish(CompressedImage {
                        header: h.clone(),
                        format: "jpeg".into(),
                        data: serde_bytes::ByteBuf::from(jpeg),
                    });
                }
            }
            let (encoding, bytes_per_pixel, depth) = p.depth_encoding.encode(&f.depth_m);
            let _ = p.depth.publish(Image {
                header: h,
                height: f.height,
                width: f.width,
                encoding: encoding.into(),
                is_bigendian: 0,
                step: f.width * bytes_per_pixel,
                data: serde_bytes::ByteBuf::from(depth),
            });
        }
        Sensor::Truth(t) => {
            if let Some(o) = &p.odometry {
                let mut m = Odometry {
                    header: header(t0, t.t_ns, "odom"),
                    child_frame_id: base.to_owned(),
                    ..Odometry::default()
                };
                m.pose.pose.position = msgs::Point {
                    x: t.pose.x_m,
                    y: t.pose.y_m,
                    z: 0.0,
                };
                m.pose.pose.orientation = msgs::quaternion_from_rpy(0.0, 0.0, t.pose.yaw_rad);
                m.twist.twist.linear.x = t.speed_mps;
                let _ = o.publish(m);
            }
        }
        // The applied command is the robot's own business.
        Sensor::Applied { .. } => {}
    }
}
