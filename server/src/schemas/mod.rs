//! The session's channels: Foxglove well-known schemas (protobuf, with the `foxglove` crate's
//! `FileDescriptorSet`s) and our JSON channels, plus the helpers that encode messages for them.
//!
//! The topic table here is the one in docs/protocol.md; every sink (WebSocket, MCAP) sees the
//! same [`Registry`] and the same bytes.

pub mod images;
pub mod json;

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
}

fn proto<T: Encode>(r: &mut Registry, topic: &str, priority: Priority) -> u32 {
    // Every well-known Foxglove type carries its schema; the fallback keeps the channel
    // advertised (and decodable by name) should a future version return none.
    let (name, encoding, data) = match T::get_schema() {
        Some(s) => (s.name, s.encoding, Bytes::from(s.data.into_owned())),
        None => ("unknown".to_owned(), String::new(), Bytes::new()),
    };
    r.add(topic, &name, &encoding, data, "protobuf", priority)
}

fn json_channel(r: &mut Registry, topic: &str, name: &str, priority: Priority) -> u32 {
    let schema = json::schema_for(name);
    r.add(
        topic,
        name,
        "jsonschema",
        Bytes::from(schema),
        "json",
        priority,
    )
}

impl Channels {
    /// Registers every channel of a session, in the order of docs/protocol.md.
    pub fn register(r: &mut Registry) -> Self {
        use Priority::{Image, Map, Raw, State};
        Self {
            bev_grid: proto::<fg::Grid>(r, "/bev/grid", Map),
            bev_image: proto::<fg::CompressedImage>(r, "/bev/image", Map),
            mppi_rollouts: proto::<fg::SceneUpdate>(r, "/mppi/rollouts", Map),
            mppi_critics: json_channel(r, "/mppi/critics", "wayfaster.CriticCosts", State),
            mppi_plan: json_channel(r, "/mppi/plan", "wayfaster.Plan", Map),
            rhe_estimate: json_channel(r, "/rhe/estimate", "wayfaster.RheEstimate", State),
            gnss_fix: proto::<fg::LocationFix>(r, "/gnss/fix", State),
            robot_pose: proto::<fg::PoseInFrame>(r, "/robot/pose", State),
            tf: proto::<fg::FrameTransform>(r, "/tf", State),
            camera_color: proto::<fg::CompressedImage>(r, "/camera/color", Image),
            camera_depth: proto::<fg::CompressedImage>(r, "/camera/depth", Image),
            mission_geojson: proto::<fg::GeoJson>(r, "/mission/geojson", State),
            mission_state: json_channel(r, "/mission/state", "wayfaster.MissionState", State),
            robot_state: json_channel(r, "/robot/state", "wayfaster.RobotState", State),
            diagnostics: json_channel(r, "/diagnostics", "wayfaster.Diagnostics", State),
            link: json_channel(r, "/link", "wayfaster.Link", State),
            raw_color: proto::<fg::RawImage>(r, "/raw/camera/color", Raw),
            raw_depth: proto::<fg::RawImage>(r, "/raw/camera/depth", Raw),
            raw_calibration: proto::<fg::CameraCalibration>(r, "/raw/camera/calibration", Raw),
            raw_extrinsic: proto::<fg::FrameTransform>(r, "/raw/camera/extrinsic", Raw),
            raw_gnss: json_channel(r, "/raw/gnss", "wayfaster.RawGnss", Raw),
            raw_imu: json_channel(r, "/raw/imu", "wayfaster.RawImu", Raw),
            raw_command: json_channel(r, "/raw/command", "wayfaster.RawCommand", Raw),
            truth_state: json_channel(r, "/truth/state", "wayfaster.TruthState", Raw),
            truth_bev: proto::<fg::Grid>(r, "/truth/bev", Raw),
        }
    }
}

/// Encodes a protobuf message into the bytes a sink receives.
pub fn encode_proto<T: prost::Message>(m: &T) -> Bytes {
    Bytes::from(m.encode_to_vec())
}

/// Encodes a JSON value into the bytes a sink receives.
pub fn encode_json(v: &serde_json::Value) -> Bytes {
    Bytes::from(v.to_string())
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
    fn every_channel_has_its_schema() {
        let mut r = Registry::default();
        let ch = Channels::register(&mut r);
        check(&r, "/bev/grid", "foxglove.Grid", "protobuf");
        check(&r, "/camera/color", "foxglove.CompressedImage", "protobuf");
        check(&r, "/gnss/fix", "foxglove.LocationFix", "protobuf");
        check(&r, "/robot/pose", "foxglove.PoseInFrame", "protobuf");
        check(&r, "/tf", "foxglove.FrameTransform", "protobuf");
        check(&r, "/mppi/rollouts", "foxglove.SceneUpdate", "protobuf");
        check(&r, "/mission/geojson", "foxglove.GeoJSON", "protobuf");
        check(&r, "/rhe/estimate", "wayfaster.RheEstimate", "json");
        check(&r, "/raw/camera/depth", "foxglove.RawImage", "protobuf");
        check(&r, "/truth/state", "wayfaster.TruthState", "json");
        assert_eq!(r.channels().len() as u32, ch.truth_bev + 1);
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
