//! The session's channels: Foxglove well-known schemas (protobuf, with the `foxglove` crate's
//! `FileDescriptorSet`s) and our JSON channels, plus the helpers that encode messages for them.
//!
//! The topics, their schema names and priorities come from the protocol's table; every sink
//! (WebSocket, MCAP) sees the same [`Registry`] and the same bytes.

pub mod compact;
pub mod images;

use bytes::Bytes;
use foxglove::Encode;

use crate::sinks::{Priority, Registry};

pub use foxglove::messages as fg;

/// Channel ids of the session, by role. Built once by [`Channels::register`].
#[derive(Debug, Clone, Copy)]
#[allow(missing_docs)] // Each field is the channel of the topic of the same name.
pub struct Channels {
    pub bev_grid: u32,
    pub bev_image: u32,
    pub mppi_rollouts: u32,
    pub mppi_critics: u32,
    pub mppi_plan: u32,
    pub rhe_estimate: u32,
    pub gnss_fix: u32,
    pub robot_pose: u32,
    pub tf: u32,
    pub camera_color: u32,
    pub camera_depth: u32,
    pub mission_geojson: u32,
    pub mission_state: u32,
    pub robot_state: u32,
    pub diagnostics: u32,
    pub link: u32,
    pub raw_color: u32,
    pub raw_depth: u32,
    pub raw_calibration: u32,
    pub raw_extrinsic: u32,
    pub raw_gnss: u32,
    pub raw_imu: u32,
    pub raw_command: u32,
    pub truth_state: u32,
    pub truth_bev: u32,
    pub plan_route: u32,
    pub world_grid: u32,
    pub robot_link: u32,
}

/// The protocol table's entry of a topic. Every topic registered here is in the table; a
/// test checks the whole registry against it.
fn spec(topic: &str) -> protocol::Topic {
    protocol::topics::by_name(topic)
        .copied()
        .unwrap_or(protocol::Topic {
            topic: "",
            schema_name: "",
            encoding: protocol::TopicEncoding::Json,
            priority: Priority::Raw,
            rate: "",
            description: "",
        })
}

fn proto<T: Encode>(r: &mut Registry, topic: &str) -> u32 {
    // Every well-known Foxglove type carries its schema; the fallback keeps the channel
    // advertised (and decodable by name) should a future version return none.
    let (name, encoding, data) = match T::get_schema() {
        Some(s) => (s.name, s.encoding, Bytes::from(s.data.into_owned())),
        None => ("unknown".to_owned(), String::new(), Bytes::new()),
    };
    r.add(
        topic,
        &name,
        &encoding,
        data,
        "protobuf",
        spec(topic).priority,
    )
}

fn json_channel(r: &mut Registry, topic: &str) -> u32 {
    let t = spec(topic);
    let schema = protocol::messages::json_schema(t.schema_name).unwrap_or_default();
    r.add(
        topic,
        t.schema_name,
        "jsonschema",
        Bytes::from(schema),
        "json",
        t.priority,
    )
}

impl Channels {
    /// Registers every channel of a session, in the order of the protocol's topic table.
    pub fn register(r: &mut Registry) -> Self {
        Self {
            bev_grid: proto::<fg::Grid>(r, "/bev/grid"),
            bev_image: proto::<fg::CompressedImage>(r, "/bev/image"),
            mppi_rollouts: proto::<fg::SceneUpdate>(r, "/mppi/rollouts"),
            mppi_critics: json_channel(r, "/mppi/critics"),
            mppi_plan: json_channel(r, "/mppi/plan"),
            rhe_estimate: json_channel(r, "/rhe/estimate"),
            gnss_fix: proto::<fg::LocationFix>(r, "/gnss/fix"),
            robot_pose: proto::<fg::PoseInFrame>(r, "/robot/pose"),
            tf: proto::<fg::FrameTransform>(r, "/tf"),
            camera_color: proto::<fg::CompressedImage>(r, "/camera/color"),
            camera_depth: proto::<fg::CompressedImage>(r, "/camera/depth"),
            mission_geojson: proto::<fg::GeoJson>(r, "/mission/geojson"),
            mission_state: json_channel(r, "/mission/state"),
            robot_state: json_channel(r, "/robot/state"),
            diagnostics: json_channel(r, "/diagnostics"),
            link: json_channel(r, "/link"),
            raw_color: proto::<fg::RawImage>(r, "/raw/camera/color"),
            raw_depth: proto::<fg::RawImage>(r, "/raw/camera/depth"),
            raw_calibration: proto::<fg::CameraCalibration>(r, "/raw/camera/calibration"),
            raw_extrinsic: proto::<fg::FrameTransform>(r, "/raw/camera/extrinsic"),
            raw_gnss: json_channel(r, "/raw/gnss"),
            raw_imu: json_channel(r, "/raw/imu"),
            raw_command: json_channel(r, "/raw/command"),
            truth_state: json_channel(r, "/truth/state"),
            truth_bev: proto::<fg::Grid>(r, "/truth/bev"),
            plan_route: json_channel(r, "/plan/route"),
            world_grid: proto::<fg::Grid>(r, "/world/grid"),
            robot_link: json_channel(r, "/robot/link"),
        }
    }
}

/// Encodes a protobuf message into the bytes a sink receives.
pub fn encode_proto<T: prost::Message>(m: &T) -> Bytes {
    Bytes::from(m.encode_to_vec())
}

/// Encodes a JSON payload (a protocol message type, or a JSON value) into the bytes a sink
/// receives.
pub fn encode_json<T: serde::Serialize>(v: &T) -> Bytes {
    Bytes::from(serde_json::to_vec(v).unwrap_or_default())
}

/// A Foxglove timestamp from sim-clock nanoseconds.
pub fn stamp(t_ns: u64) -> fg::Timestamp {
    let sec = u32::try_from(t_ns / 1_000_000_000).unwrap_or(u32::MAX);
    fg::Timestamp::new_checked(sec, (t_ns % 1_000_000_000) as u32).unwrap_or(fg::Timestamp::MAX)
}

/// A rotation about z as a Foxglove quaternion (fields x, y, z, w).
pub fn yaw_quaternion(yaw_rad: f64) -> fg::Quaternion {
    let q = nalgebra::UnitQuaternion::from_axis_angle(&nalgebra::Vector3::z_axis(), yaw_rad);
    fg::Quaternion {
        x: q.i,
        y: q.j,
        z: q.k,
        w: q.w,
    }
}

/// A planar pose as a Foxglove pose at z = 0.
pub fn pose(x_m: f64, y_m: f64, yaw_rad: f64) -> fg::Pose {
    fg::Pose {
        position: Some(fg::Vector3 {
            x: x_m,
            y: y_m,
            z: 0.0,
        }),
        orientation: Some(yaw_quaternion(yaw_rad)),
    }
}

/// A `foxglove.Grid` of float32 fields (`names`, one slice each, row-major x fastest) on a
/// BEV grid whose lower corner sits at `origin` in `frame_id`.
pub fn float_grid(
    t_ns: u64,
    frame_id: &str,
    origin: fg::Pose,
    grid: &nav::map::BevGrid,
    fields: &[(&str, &[f32])],
) -> fg::Grid {
    let cell_stride = 4 * fields.len() as u32;
    let nx = grid.nx();
    let cells = grid.cells();
    let mut data = Vec::with_capacity(cells * cell_stride as usize);
    for i in 0..cells {
        for (_, values) in fields {
            let v = values.get(i).copied().unwrap_or(0.0);
            data.extend_from_slice(&v.to_le_bytes());
        }
    }
    fg::Grid {
        timestamp: Some(stamp(t_ns)),
        frame_id: frame_id.to_owned(),
        pose: Some(origin),
        column_count: nx as u32,
        cell_size: Some(fg::Vector2 {
            x: grid.x.cell_m,
            y: grid.y.cell_m,
        }),
        row_stride: cell_stride * nx as u32,
        cell_stride,
        fields: fields
            .iter()
            .enumerate()
            .map(|(k, (name, _))| fg::PackedElementField {
                name: (*name).to_owned(),
                offset: 4 * k as u32,
                r#type: fg::packed_element_field::NumericType::Float32 as i32,
            })
            .collect(),
        data: Bytes::from(data),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message as _;

    fn check(r: &Registry, topic: &str, schema_name: &str, encoding: &str) {
        let c = r.by_topic(topic);
        assert!(c.is_some(), "{topic} registered");
        let Some(c) = c else { return };
        assert_eq!(c.schema_name, schema_name, "{topic}");
        assert_eq!(c.message_encoding, encoding, "{topic}");
        assert!(!c.schema.is_empty(), "{topic} has a schema");
        if encoding == "protobuf" {
            let set = prost_types_like::FileDescriptorSetLen::decode(c.schema.clone());
            assert!(set.is_ok(), "{topic}: schema is a descriptor set");
        } else {
            let v: Result<serde_json::Value, _> = serde_json::from_slice(&c.schema);
            assert!(v.is_ok(), "{topic}: schema is JSON");
        }
    }

    /// Just enough of `google.protobuf.FileDescriptorSet` to see that the bytes hold files.
    mod prost_types_like {
        #[derive(Clone, PartialEq, prost::Message)]
        pub struct FileDescriptorSetLen {
            #[prost(bytes = "vec", repeated, tag = "1")]
            pub file: Vec<Vec<u8>>,
        }
    }

    #[test]
    fn the_channels_are_the_protocol_table() {
        let mut r = Registry::default();
        let ch = Channels::register(&mut r);
        assert_eq!(r.channels().len(), protocol::TOPICS.len());
        assert_eq!(r.channels().len() as u32, ch.robot_link + 1);
        for (c, t) in r.channels().iter().zip(&protocol::TOPICS) {
            assert_eq!(c.topic, t.topic);
            assert_eq!(c.priority, t.priority, "{}", t.topic);
            let encoding = match t.encoding {
                protocol::TopicEncoding::Protobuf => "protobuf",
                protocol::TopicEncoding::Json => "json",
            };
            check(&r, t.topic, t.schema_name, encoding);
        }
    }

    #[test]
    fn grid_round_trips() {
        let g = nav::map::BevGrid::PAPER;
        let mu = vec![0.5_f32; g.cells()];
        let nu = vec![0.25_f32; g.cells()];
        let m = float_grid(
            1_500_000_000,
            "ego",
            pose(-2.0, -5.0, 0.0),
            &g,
            &[("mu", &mu), ("nu", &nu)],
        );
        let bytes = encode_proto(&m);
        let back = fg::Grid::decode(bytes).ok();
        assert_eq!(back.as_ref().map(|b| b.data.len()), Some(g.cells() * 8));
        assert_eq!(back.map(|b| b.row_stride), Some(800));
        assert_eq!(stamp(1_500_000_000).nsec(), 500_000_000);
    }
}
