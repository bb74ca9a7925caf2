//! The ROS 2 source against an in-process DDS robot on a test domain: conversions, bad input
//! named by topic, and a camera whose CameraInfo comes late.

use super::*;
use crate::sources::ros2::msgs::{NavSatStatus, Quaternion, Time};
use crate::sources::ros2::{open_node_on, publisher, subscription};
use nav::perceive::camera::rigid_from_xyzw;

fn fix(status: i8, lat: f64) -> NavSatFix {
    NavSatFix {
        status: NavSatStatus { status, service: 1 },
        latitude: lat,
        longitude: -88.2,
        altitude: 200.0,
        position_covariance: [0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.04],
        position_covariance_type: msgs::COVARIANCE_TYPE_KNOWN,
        ..NavSatFix::default()
    }
}

#[test]
fn no_fix_and_a_nan_fix_are_refused_and_unknown_covariance_takes_the_default() {
    assert!(gnss_from(&fix(-1, 40.0), 1.0).is_err_and(|e| e.contains("no fix")));
    assert!(gnss_from(&fix(0, f64::NAN), 1.0).is_err_and(|e| e.contains("non-finite")));
    let Ok((_, cov)) = gnss_from(&fix(2, 40.0), 1.0) else {
        panic!("a good fix was refused");
    };
    assert!((cov[0] - 0.01).abs() < 1e-12);
    let mut unknown = fix(0, 40.0);
    unknown.position_covariance_type = msgs::COVARIANCE_TYPE_UNKNOWN;
    let Ok((_, cov)) = gnss_from(&unknown, 2.0) else {
        panic!("a fix of unknown covariance was refused");
    };
    assert!((cov[0] - 4.0).abs() < 1e-12 && (cov[8] - 16.0).abs() < 1e-12);
}

fn image(encoding: &str, w: u32, h: u32, bpp: u32, data: Vec<u8>) -> Image {
    Image {
        height: h,
        width: w,
        encoding: encoding.into(),
        step: w * bpp,
        data: serde_bytes::ByteBuf::from(data),
        ..Image::default()
    }
}

#[test]
fn colour_and_depth_encodings_convert_and_others_are_refused_by_name() {
    let mut bgr = image("bgr8", 2, 1, 3, vec![1, 2, 3, 4, 5, 6]);
    assert_eq!(
        rgb_from_image(&mut bgr).map(|r| r.2),
        Ok(vec![3, 2, 1, 6, 5, 4])
    );
    let mut mono = image("mono8", 2, 1, 1, vec![1, 2]);
    assert!(rgb_from_image(&mut mono).is_err_and(|e| e.contains("`mono8`")));
    let mut short = image("rgb8", 2, 2, 3, vec![0; 6]);
    assert!(rgb_from_image(&mut short).is_err_and(|e| e.contains("bytes")));
    let mm = image(
        "16UC1",
        2,
        1,
        2,
        [1500_u16, 0].iter().flat_map(|v| v.to_le_bytes()).collect(),
    );
    assert_eq!(depth_from_image(&mm), Ok(vec![1.5, 0.0]));
    let m = image(
        "32FC1",
        2,
        1,
        4,
        [2.5_f32, f32::NAN]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect(),
    );
    assert_eq!(depth_from_image(&m), Ok(vec![2.5, 0.0]));
    let bad = image("8UC3", 1, 1, 3, vec![0; 3]);
    assert!(depth_from_image(&bad).is_err_and(|e| e.contains("`8UC3`")));
    let png = CompressedImage {
        format: "png".into(),
        ..CompressedImage::default()
    };
    assert!(rgb_from_compressed(&png).is_err_and(|e| e.contains("`png`")));
}

#[test]
fn a_jpeg_decodes_to_rgb() {
    let (w, h) = (16_u16, 8_u16);
    let rgb: Vec<u8> = (0..u32::from(w) * u32::from(h))
        .flat_map(|_| [200, 40, 40])
        .collect();
    let mut jpeg = Vec::new();
    let enc = jpeg_encoder::Encoder::new(&mut jpeg, 95);
    assert!(enc.encode(&rgb, w, h, jpeg_encoder::ColorType::Rgb).is_ok());
    let m = CompressedImage {
        format: "rgb8; jpeg compressed bgr8".into(),
        data: serde_bytes::ByteBuf::from(jpeg),
        ..CompressedImage::default()
    };
    let Ok((dw, dh, px)) = rgb_from_compressed(&m) else {
        panic!("a JPEG did not decode");
    };
    assert_eq!((dw, dh, px.len()), (16, 8, 16 * 8 * 3));
    assert!(px[0] > 150 && px[1] < 90, "{:?}", &px[..3]);
}

#[test]
fn the_static_transforms_chain_from_the_camera_to_the_base() {
    let mut tf = BTreeMap::new();
    tf.insert(
        "camera_link".to_owned(),
        (
            "base_link".to_owned(),
            rigid_from_xyzw([0.2, 0.0, 0.3], [0.0, 0.0, 0.0, 1.0]),
        ),
    );
    tf.insert(
        "optical".to_owned(),
        (
            "camera_link".to_owned(),
            rigid_from_xyzw([0.0, 0.05, 0.0], [-0.5, 0.5, -0.5, 0.5]),
        ),
    );
    let Some(t) = chain(&tf, "base_link", "optical") else {
        panic!("no chain");
    };
    let v = t.translation.vector;
    assert!((v.x - 0.2).abs() < 1e-12 && (v.y - 0.05).abs() < 1e-12 && (v.z - 0.3).abs() < 1e-12);
    // The optical z axis looks along the base's x axis.
    let z = t.rotation * nalgebra::Vector3::z();
    assert!((z.x - 1.0).abs() < 1e-9, "{z:?}");
    assert!(chain(&tf, "base_link", "nowhere").is_none());
}

/// A best-effort writer of `M` on `topic`, as a sensor driver has.
fn test_publisher<M: RosType>(node: &mut Node, topic: &str) -> Publisher<M> {
    match publisher::<M>(node, topic, sensor_qos(5)) {
        Ok(p) => p,
        Err(e) => panic!("{e}"),
    }
}

/// The robot's side of the bad-input test: publishers on the test's own domain.
struct Robot {
    _ctx: Context,
    _node: Node,
    gnss: Publisher<NavSatFix>,
    /// An `Imu` on the colour topic: the wrong type.
    wrong: Publisher<Imu>,
    imu: Publisher<Imu>,
    depth: Publisher<Image>,
    /// `/tf_static` offered best effort and volatile: a QoS our reader cannot take.
    tf: Publisher<TfMessage>,
    commands: Subscription<Twist>,
    /// A second command subscriber asking for transient local: a QoS our volatile command
    /// writer cannot serve.
    _latched: Subscription<Twist>,
}

fn robot(domain: u16, cfg: &RobotConfig) -> Robot {
    let Ok((ctx, mut node)) = open_node_on("test_robot", domain) else {
        panic!("no DDS participant");
    };
    let t = &cfg.topics;
    let gnss = test_publisher::<NavSatFix>(&mut node, &t.gnss);
    let wrong = test_publisher::<Imu>(&mut node, &t.color);
    let imu = test_publisher::<Imu>(&mut node, &t.imu);
    let depth = test_publisher::<Image>(&mut node, &t.depth);
    let tf = test_publisher::<TfMessage>(&mut node, &t.tf_static);
    let Ok(commands) = subscription::<Twist>(&mut node, &t.command, command_qos()) else {
        panic!("subscription")
    };
    let latched_qos = command_qos().durability(ros2_client::qos::Durability::TransientLocal);
    let Ok(latched) = subscription::<Twist>(&mut node, &t.command, latched_qos) else {
        panic!("subscription")
    };
    Robot {
        _ctx: ctx,
        _node: node,
        gnss,
        wrong,
        imu,
        depth,
        tf,
        commands,
        _latched: latched,
    }
}

fn header_at(t_ns: u64) -> Header {
    Header {
        stamp: Time::from_ns(t_ns),
        frame_id: "x".into(),
    }
}

#[test]
fn bad_input_is_named_by_topic_and_the_robot_stays_stopped() {
    let text = r#"
        [robot]
        name = "bad"
        profile = "terrasentia"
        [topics]
        gnss = "/bad/fix"
        imu = "/bad/imu"
        color = "/bad/color"
        camera_info = "/bad/nobody_publishes_this"
        depth = "/bad/depth"
        command = "/bad/cmd_vel"
        [camera]
        translation_m = [0.0, 0.0, 0.3]
        rotation_xyzw = [-0.5, 0.5, -0.5, 0.5]
        [datum]
        lat_deg = 40.0
        lon_deg = -88.0
    "#;
    let Ok(cfg) = RobotConfig::from_str(Path::new("bad.toml"), text) else {
        panic!("config refused");
    };
    let domain = 200 + (std::process::id() % 30) as u16;
    let r = robot(domain, &cfg);
    let Ok(mut src) = Ros2Source::on_domain(cfg, domain) else {
        panic!("no source");
    };
    let mut sensors = Vec::new();
    let mut commands = Vec::new();
    let started = Instant::now();
    let mut i = 0_u64;
    while started.elapsed() < Duration::from_secs(4) {
        let now = wall_ns();
        // A NaN fix, then fixes stamped 5 s in the future.
        let mut f = fix(2, f64::NAN);
        f.header = header_at(now);
        let _ = r.gnss.publish(f);
        let mut f = fix(2, 40.0);
        f.header = header_at(now + 5_000_000_000);
        let _ = r.gnss.publish(f);
        // A good IMU, an Imu on the colour topic, and depth in an encoding we do not take.
        let _ = r.imu.publish(Imu {
            header: header_at(now),
            orientation: Quaternion::default(),
            ..Imu::default()
        });
        let _ = r.wrong.publish(Imu::default());
        let mut d = image("8UC3", 1, 1, 3, vec![0; 3]);
        d.header = header_at(now);
        let _ = r.depth.publish(d);
        let _ = r.tf.publish(TfMessage::default());
        // The pipeline asks for motion all along: the source must not send it.
        sensors.extend(src.step(
            Command {
                v_mps: 0.5,
                omega_radps: 0.1,
            },
            10_000_000,
        ));
        while let Ok(Some((c, _))) = r.commands.take() {
            commands.push(c);
        }
        i += 1;
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(i > 100);
    let Err(why) = src.ready() else {
        panic!("ready with bad input");
    };
    assert!(why.contains("GNSS missing (/bad/fix"), "{why}");
    assert!(why.contains("camera missing"), "{why}");
    let Some(link) = src.link(wall_ns()) else {
        panic!("no link figures");
    };
    let row = |topic: &str| {
        link.topics
            .iter()
            .find(|t| t.topic == topic)
            .cloned()
            .unwrap_or_else(|| panic!("no row for {topic}"))
    };
    let gnss = row("/bad/fix");
    assert!(gnss.refused > 0, "{gnss:?}");
    let p = gnss.problem.clone().unwrap_or_default();
    assert!(p.contains("future") || p.contains("non-finite"), "{p}");
    let imu = row("/bad/imu");
    assert_eq!(imu.status, "ok", "{imu:?}");
    let color = row("/bad/color");
    assert_eq!(color.status, "error", "{color:?}");
    assert!(
        color
            .problem
            .as_deref()
            .is_some_and(|p| p.contains("wrong message type") && p.contains("Imu_")),
        "{color:?}"
    );
    let depth = row("/bad/depth");
    assert!(
        depth
            .problem
            .as_deref()
            .is_some_and(|p| p.contains("`8UC3`")),
        "{depth:?}"
    );
    let tf = row("/tf_static");
    assert!(
        tf.problem
            .as_deref()
            .is_some_and(|p| p.contains("QoS mismatch on Durability")
                && p.contains("a publisher offers best effort, volatile")),
        "{tf:?}"
    );
    let cmd = row("/bad/cmd_vel");
    assert!(
        cmd.problem.as_deref().is_some_and(|p| {
            p.contains("QoS mismatch on Durability")
                && p.contains("a subscriber asks for reliable, transient local")
        }),
        "{cmd:?}"
    );
    let info = row("/bad/nobody_publishes_this");
    assert_eq!(info.status, "silent", "{info:?}");
    assert!(
        info.problem
            .as_deref()
            .is_some_and(|p| p.contains("no publisher")),
        "{info:?}"
    );
    assert!(
        why.contains("/bad/nobody_publishes_this") || why.contains("/bad/color"),
        "{why}"
    );
    // Nothing usable from the GNSS, the colour or the depth reached the pipeline.
    assert!(
        sensors
            .iter()
            .all(|s| matches!(s, Sensor::Imu { .. } | Sensor::Applied { .. })),
        "bad data passed"
    );
    assert!(!commands.is_empty(), "the robot heard no command at all");
    assert!(
        commands
            .iter()
            .all(|c| c.linear.x == 0.0 && c.angular.z == 0.0),
        "a motion command was sent with bad input"
    );
}

#[test]
fn a_camera_without_camera_info_gives_no_frames_until_its_info_comes() {
    let text = r#"
        [robot]
        name = "cam"
        profile = "terrasentia"
        [topics]
        gnss = "/cam/fix"
        imu = "/cam/imu"
        color = "/cam/color"
        camera_info = "/cam/info"
        depth = "/cam/depth"
        command = "/cam/cmd_vel"
        [camera]
        translation_m = [0.1, 0.0, 0.3]
        rotation_xyzw = [-0.5, 0.5, -0.5, 0.5]
        [datum]
        lat_deg = 40.0
        lon_deg = -88.0
    "#;
    let Ok(cfg) = RobotConfig::from_str(Path::new("cam.toml"), text) else {
        panic!("config refused");
    };
    let domain = 170 + (std::process::id() % 10) as u16;
    let Ok((_ctx, mut node)) = open_node_on("test_camera", domain) else {
        panic!("no DDS participant");
    };
    let color = test_publisher::<Image>(&mut node, "/cam/color");
    let depth = test_publisher::<Image>(&mut node, "/cam/depth");
    let info = test_publisher::<CameraInfo>(&mut node, "/cam/info");
    let Ok(mut src) = Ros2Source::on_domain(cfg, domain) else {
        panic!("no source");
    };
    let (w, h) = (8_u32, 4_u32);
    let mut frames = Vec::new();
    let started = Instant::now();
    let mut with_info = false;
    let mut problem_before_info = None;
    // Images without CameraInfo until the source names the problem (discovery may take
    // seconds on a busy machine), then with it until a frame comes.
    while started.elapsed() < Duration::from_secs(30) && frames.is_empty() {
        if !with_info {
            problem_before_info = src
                .snapshot()
                .into_iter()
                .find(|t| t.topic == "/cam/color")
                .and_then(|t| t.problem)
                .filter(|p| p.contains("camera without CameraInfo"));
            with_info = problem_before_info.is_some() || started.elapsed().as_secs() >= 15;
        }
        let stamp = header_at(wall_ns());
        let mut c = image("rgb8", w, h, 3, vec![100; (w * h * 3) as usize]);
        c.header = stamp.clone();
        let mut d = image(
            "16UC1",
            w,
            h,
            2,
            [2000_u16]
                .repeat((w * h) as usize)
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect(),
        );
        d.header = stamp.clone();
        if with_info {
            let _ = info.publish(CameraInfo {
                header: stamp,
                width: w,
                height: h,
                k: [5.0, 0.0, 3.5, 0.0, 5.0, 1.5, 0.0, 0.0, 1.0],
                ..CameraInfo::default()
            });
        }
        let _ = color.publish(c);
        let _ = depth.publish(d);
        for s in src.step(Command::STOP, 10_000_000) {
            if let Sensor::Camera(f) = s {
                assert!(with_info, "a frame came without CameraInfo");
                frames.push(f);
            }
        }
        std::thread::sleep(Duration::from_millis(30));
    }
    assert!(
        problem_before_info
            .as_deref()
            .is_some_and(|p| p.contains("camera without CameraInfo") && p.contains("/cam/info")),
        "{problem_before_info:?}"
    );
    let Some(f) = frames.first() else {
        panic!("no frame once the CameraInfo came");
    };
    assert_eq!((f.width, f.height), (w, h));
    let k = [5.0, 5.0, 3.5, 1.5];
    assert!(
        f.intrinsics
            .iter()
            .zip(k)
            .all(|(a, b)| (a - b).abs() < 1e-12),
        "{:?}",
        f.intrinsics
    );
    assert!(f.depth_m.iter().all(|d| (d - 2.0).abs() < 1e-6));
    assert!(
        (f.base_from_camera.0[0] - 0.1).abs() < 1e-12,
        "the file's extrinsics"
    );
}
