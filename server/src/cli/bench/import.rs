//! `wayfaster bench import`: generates a ROS 2 bag of a drive (640×480 colour and depth at
//! 15 Hz with CameraInfo, GNSS at 10 Hz, IMU at 100 Hz, commands at 20 Hz; 2 GB by default) in
//! MCAP storage and its SQLite `.db3` twin, imports each, and reports the bag read rate, the
//! messages per second and the peak resident memory of each import. Everything lives in a
//! temporary folder that is removed at the end.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use byteorder::LittleEndian;
use serde::Serialize;

use crate::import::{self, Storage, Threads};
use crate::sources::ros2::msgs::{
    CameraInfo, Header, Image, Imu, NavSatFix, NavSatStatus, Time, Transform, TransformStamped,
    Twist, Vector3, quaternion_from_rpy,
};
use crate::sources::ros2::msgs::{TfMessage, TwistStamped};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Size of each generated bag, MB.
    #[arg(long, default_value_t = 2000)]
    size_mb: u64,
    /// Image width (height is 3/4 of it).
    #[arg(long, default_value_t = 640)]
    width: u32,
    /// The folder to generate in (a temporary folder inside it, removed at the end).
    #[arg(long)]
    dir: Option<std::path::PathBuf>,
    /// Also import each bag as the import did before: inline, on the reading thread, and with
    /// one writer thread (before the recorder had its own), for before/after figures in one run.
    #[arg(long)]
    inline: bool,
    /// Only the MCAP bag (a large run without its `.db3` twin).
    #[arg(long)]
    mcap_only: bool,
}

const T0_NS: u64 = 1_700_000_000_000_000_000;

/// CDR with the little-endian encapsulation header, as rosbag2 stores it.
fn cdr<T: Serialize>(v: &T) -> anyhow::Result<Vec<u8>> {
    let mut out = vec![0, 1, 0, 0];
    out.extend(cdr_encoding::to_vec::<T, LittleEndian>(v).map_err(|e| anyhow::anyhow!("{e}"))?);
    Ok(out)
}

fn header(t_ns: u64, frame: &str) -> Header {
    Header {
        stamp: Time::from_ns(t_ns),
        frame_id: frame.into(),
    }
}

/// The drive as (topic, type, log time, bytes), in time order, until `bytes` are produced.
fn drive(
    width: u32,
    bytes: u64,
    mut put: impl FnMut(&str, &str, u64, &[u8]) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let height = width * 3 / 4;
    let (w, h) = (width as usize, height as usize);
    // A few different frames, cycled (rendering each one would time the generator).
    let colours: Vec<Vec<u8>> = (0..4)
        .map(|k| {
            (0..w * h)
                .flat_map(|i| {
                    let (x, y) = (i % w, i / w);
                    [(x + 8 * k) as u8, (y + 3 * k) as u8, ((x ^ y) + k) as u8]
                })
                .collect()
        })
        .collect();
    let depths: Vec<Vec<u8>> = (0..4)
        .map(|k| {
            (0..w * h)
                .flat_map(|i| (1000 + ((i / w) * 10 + k * 50) as u16).to_le_bytes())
                .collect()
        })
        .collect();
    let k = [
        0.6 * width as f64,
        0.0,
        width as f64 / 2.0,
        0.0,
        0.6 * width as f64,
        height as f64 / 2.0,
        0.0,
        0.0,
        1.0,
    ];
    let tf = TfMessage {
        transforms: vec![TransformStamped {
            header: header(T0_NS, "base_link"),
            child_frame_id: "camera_color_optical_frame".into(),
            transform: Transform {
                translation: Vector3 {
                    x: 0.2,
                    y: 0.0,
                    z: 0.5,
                },
                rotation: quaternion_from_rpy(
                    -std::f64::consts::FRAC_PI_2,
                    0.0,
                    -std::f64::consts::FRAC_PI_2,
                ),
            },
        }],
    };
    put("/tf_static", "tf2_msgs/msg/TFMessage", T0_NS, &cdr(&tf)?)?;
    let mut produced = 0u64;
    let mut step = 0u64;
    // 100 Hz ticks: IMU each, commands every 5th, GNSS every 10th; frames at 15 Hz between.
    while produced < bytes {
        let t_ns = T0_NS + step * 10_000_000;
        let t_s = step as f64 * 0.01;
        let yaw = 0.3 + 0.1 * t_s.sin();
        let imu = Imu {
            header: header(t_ns, "imu_link"),
            orientation: quaternion_from_rpy(0.0, 0.0, yaw),
            ..Imu::default()
        };
        let b = cdr(&imu)?;
        produced += b.len() as u64;
        put("/imu/data", "sensor_msgs/msg/Imu", t_ns, &b)?;
        if step.is_multiple_of(5) {
            let b = cdr(&TwistStamped {
                header: header(t_ns, "base_link"),
                twist: Twist {
                    linear: Vector3 {
                        x: 1.0,
                        ..Vector3::default()
                    },
                    angular: Vector3 {
                        z: 0.1 * t_s.cos(),
                        ..Vector3::default()
                    },
                },
            })?;
            produced += b.len() as u64;
            put("/cmd_vel", "geometry_msgs/msg/TwistStamped", t_ns, &b)?;
        }
        if step.is_multiple_of(10) {
            let fix = NavSatFix {
                header: header(t_ns, "gnss_link"),
                status: NavSatStatus {
                    status: 2,
                    service: 1,
                },
                latitude: 40.0631 + 1e-5 * t_s,
                longitude: -88.2075 + 1e-5 * t_s,
                altitude: 200.0,
                position_covariance: [0.0025, 0.0, 0.0, 0.0, 0.0025, 0.0, 0.0, 0.0, 0.01],
                position_covariance_type: 2,
            };
            let b = cdr(&fix)?;
            produced += b.len() as u64;
            put("/fix", "sensor_msgs/msg/NavSatFix", t_ns, &b)?;
        }
        // A frame at the tick closest to each 1/15 s.
        let frame = (step * 15) / 100;
        if (step * 15) % 100 < 15 {
            let i = frame as usize % colours.len();
            let cam = "camera_color_optical_frame";
            let colour = Image {
                header: header(t_ns, cam),
                height,
                width,
                encoding: "rgb8".into(),
                is_bigendian: 0,
                step: 3 * width,
                data: serde_bytes::ByteBuf::from(colours[i].clone()),
            };
            let depth = Image {
                header: header(t_ns, cam),
                height,
                width,
                encoding: "16UC1".into(),
                is_bigendian: 0,
                step: 2 * width,
                data: serde_bytes::ByteBuf::from(depths[i].clone()),
            };
            let info = CameraInfo {
                header: header(t_ns, cam),
                height,
                width,
                distortion_model: "plumb_bob".into(),
                d: vec![0.0; 5],
                k,
                ..CameraInfo::default()
            };
            for (topic, ty, m) in [
                (
                    "/camera/color/image_raw",
                    "sensor_msgs/msg/Image",
                    cdr(&colour)?,
                ),
                (
                    "/camera/aligned_depth_to_color/image_raw",
                    "sensor_msgs/msg/Image",
                    cdr(&depth)?,
                ),
                (
                    "/camera/color/camera_info",
                    "sensor_msgs/msg/CameraInfo",
                    cdr(&info)?,
                ),
            ] {
                produced += m.len() as u64;
                put(topic, ty, t_ns, &m)?;
            }
        }
        step += 1;
    }
    Ok(())
}

/// The rosbag2 `metadata.yaml` of a one-file bag.
fn metadata_yaml(storage: &str, file: &str, counts: &BTreeMap<String, (String, u64)>) -> String {
    let total: u64 = counts.values().map(|c| c.1).sum();
    let mut s = format!(
        "rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: {storage}\n  \
         relative_file_paths:\n  - {file}\n  message_count: {total}\n  compression_format: ''\n  \
         compression_mode: ''\n  topics_with_message_count:\n"
    );
    for (topic, (ty, n)) in counts {
        s.push_str(&format!(
            "  - message_count: {n}\n    topic_metadata:\n      name: {topic}\n      type: {ty}\n      \
             serialization_format: cdr\n"
        ));
    }
    s
}

/// The topics of a bag being written: each one's id (from 1, in order of first message) and
/// type, and its message count.
#[derive(Default)]
struct Topics {
    ids: BTreeMap<String, u16>,
    counts: BTreeMap<String, (String, u64)>,
}

impl Topics {
    /// Counts a message; returns its topic's id and whether the topic is new.
    fn count(&mut self, topic: &str, ty: &str) -> (u16, bool) {
        let next = self.ids.len() as u16 + 1;
        let id = *self.ids.entry(topic.to_owned()).or_insert(next);
        self.counts
            .entry(topic.to_owned())
            .or_insert_with(|| (ty.to_owned(), 0))
            .1 += 1;
        (id, id == next)
    }
}

/// Writes the generated drive (`width` pixels wide, `bytes` of messages) as a one-file rosbag2
/// folder in `storage`, with its `metadata.yaml`. The storages share all but the lines that put
/// a topic and a message in the file. MCAP chunks are 4 MB, or an eighth of a small bag, so a
/// test bag has several.
pub(crate) fn write_bag(
    dir: &Path,
    storage: Storage,
    width: u32,
    bytes: u64,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)?;
    let file = format!(
        "bag_0.{}",
        if storage == Storage::Mcap {
            "mcap"
        } else {
            "db3"
        }
    );
    let path = dir.join(&file);
    let mut topics = Topics::default();
    match storage {
        Storage::Mcap => {
            let mut w = mcap::WriteOptions::new()
                .compression(None)
                .chunk_size(Some((4 << 20).min(bytes / 8).max(4096)))
                .profile("ros2")
                .create(BufWriter::with_capacity(1 << 20, File::create(&path)?))?;
            let mut seq = 0u32;
            drive(width, bytes, |topic, ty, t_ns, data| {
                let (id, new) = topics.count(topic, ty);
                if new {
                    let schema = w.add_schema(ty, "ros2msg", b"")?;
                    w.add_channel_with_id(id, schema, topic, "cdr", &BTreeMap::new())?;
                }
                seq += 1;
                let header = mcap::records::MessageHeader {
                    channel_id: id,
                    sequence: seq,
                    log_time: t_ns,
                    publish_time: t_ns,
                };
                w.write_to_known_channel(&header, data)?;
                Ok(())
            })?;
            w.finish()?;
        }
        Storage::Sqlite3 => {
            let mut conn = rusqlite::Connection::open(&path)?;
            conn.execute_batch(
                "PRAGMA journal_mode = OFF; PRAGMA synchronous = OFF;
                 CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT \
                 NULL, serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL);
                 CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL,
                   timestamp INTEGER NOT NULL, data BLOB NOT NULL);
                 CREATE INDEX timestamp_idx ON messages (timestamp ASC);",
            )?;
            let tx = conn.transaction()?;
            {
                let mut add_topic = tx.prepare(
                    "INSERT INTO topics(id, name, type, serialization_format, \
                     offered_qos_profiles) VALUES (?1, ?2, ?3, 'cdr', '')",
                )?;
                let mut add = tx.prepare(
                    "INSERT INTO messages(topic_id, timestamp, data) VALUES (?1, ?2, ?3)",
                )?;
                drive(width, bytes, |topic, ty, t_ns, data| {
                    let (id, new) = topics.count(topic, ty);
                    if new {
                        add_topic.execute(rusqlite::params![id, topic, ty])?;
                    }
                    add.execute(rusqlite::params![id, t_ns as i64, data])?;
                    Ok(())
                })?;
            }
            tx.commit()?;
        }
    }
    std::fs::write(
        dir.join("metadata.yaml"),
        metadata_yaml(storage.name(), &file, &topics.counts),
    )?;
    Ok(())
}

/// Peak resident memory of this process so far, MB (`VmHWM`).
pub(crate) fn peak_rss_mb() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// CPU time this process has run, all threads, s (`/proc/self/stat` utime + stime, in the
/// kernel's 100 Hz ticks).
pub(crate) fn process_cpu_s() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/stat").ok()?;
    // The fields after the command name (which is in parentheses and may hold spaces).
    let rest = s.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let utime: f64 = f.get(11)?.parse().ok()?;
    let stime: f64 = f.get(12)?.parse().ok()?;
    Some((utime + stime) / 100.0)
}

/// Resets the peak resident memory to the current one (Linux: `5` to `clear_refs`).
fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

/// One import's figures: a line for people and the JSON of the summary.
struct Run {
    line: String,
    json: serde_json::Value,
}

fn import_once(
    bag: &Path,
    cfg: &crate::sources::ros2::RobotConfig,
    out: &Path,
    threads: Threads,
) -> anyhow::Result<Run> {
    let reset = reset_peak_rss();
    let before_mb = peak_rss_mb().unwrap_or(f64::NAN);
    let cpu0 = process_cpu_s().unwrap_or(f64::NAN);
    let report = import::import_with(bag, cfg, out, threads, &mut |_, _| {})?;
    let cpu_s = process_cpu_s().unwrap_or(f64::NAN) - cpu0;
    let peak_mb = peak_rss_mb().unwrap_or(f64::NAN);
    let cpu_mbps = report.source_bytes as f64 / 1e6 / cpu_s;
    let messages: u64 = report.tallies.values().map(|t| t.messages).sum();
    let msgs_per_s = messages as f64 / report.elapsed_s;
    let line = format!(
        "imported {messages} messages ({} frames, {:.0} s of drive) in {:.1} s: {:.0} MB/s of \
         bag read, {msgs_per_s:.0} messages/s ({cpu_s:.1} CPU-s in all threads: {cpu_mbps:.0} MB \
         per CPU-second); peak RSS {peak_mb:.0} MB{} (output {:.0} MB)",
        report.frames,
        report.duration_s,
        report.elapsed_s,
        report.read_mbps(),
        if reset {
            format!(" (reset to {before_mb:.0} MB before the import)")
        } else {
            " (since start: the peak could not be reset)".into()
        },
        report.out_bytes as f64 / 1e6,
    );
    let json = serde_json::json!({
        "bag_mb": report.source_bytes as f64 / 1e6,
        "seconds": report.elapsed_s,
        "read_mbps": report.read_mbps(),
        "cpu_s": cpu_s,
        "read_mbps_per_cpu_s": cpu_mbps,
        "messages_per_s": msgs_per_s,
        "frames": report.frames,
        "peak_rss_mb": peak_mb,
        "peak_reset": reset,
        "threads": threads.name(),
    });
    Ok(Run { line, json })
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    let base = args.dir.clone().unwrap_or_else(std::env::temp_dir);
    let tmp = tempfile::Builder::new()
        .prefix("wayfaster-bench-import-")
        .tempdir_in(&base)
        .with_context(|| format!("making a temporary folder in {}", base.display()))?;
    let bytes = args.size_mb * 1_000_000;
    let cfg = super::super::import::robot_config(None)?;
    let mut results = serde_json::Map::new();
    let storages: &[Storage] = if args.mcap_only {
        &[Storage::Mcap]
    } else {
        &[Storage::Mcap, Storage::Sqlite3]
    };
    for &storage in storages {
        let name = storage.name();
        let bag = tmp.path().join(format!("bag-{name}"));
        let t0 = Instant::now();
        write_bag(&bag, storage, args.width, bytes)?;
        let gen_s = t0.elapsed().as_secs_f64();
        println!(
            "{name}: generated {:.0} MB in {gen_s:.1} s",
            bytes as f64 / 1e6
        );
        let modes: &[Threads] = if args.inline {
            &[Threads::WriterAndRecorder, Threads::Writer, Threads::Inline]
        } else {
            &[Threads::WriterAndRecorder]
        };
        for &threads in modes {
            let run = if threads == Threads::WriterAndRecorder {
                name.to_owned()
            } else {
                format!("{name} {}", threads.name())
            };
            let out = tmp.path().join(format!("imported-{name}.mcap"));
            let r = import_once(&bag, &cfg, &out, threads)?;
            println!("{run}: {}", r.line);
            results.insert(run, r.json);
            std::fs::remove_file(&out)?;
        }
        std::fs::remove_dir_all(&bag)?;
    }
    let mut summary = serde_json::Map::new();
    summary.insert("bench".into(), "import".into());
    summary.insert("size_mb".into(), args.size_mb.into());
    summary.extend(results);
    super::print_summary(&serde_json::Value::Object(summary));
    Ok(())
}
