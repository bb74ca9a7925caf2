//! The one table of topics: name, schema, encoding, link priority, rate and meaning. The
//! server registers its channels from it, in its order; docs/protocol.md's channel table and
//! the console's copy are made from it.

/// How a sink treats a channel when its link or disk is slow.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Priority {
    /// Small state and command feedback: sent first, never adapted.
    State = 0,
    /// Maps and plans: medium size, sent after state.
    Map = 1,
    /// Camera images for viewers: sent last, with rate and quality adapted per client.
    Image = 2,
    /// Raw sensor data and ground truth, for recording and re-labelling (large, lowest priority
    /// on a link).
    Raw = 3,
}

/// A topic's message encoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum TopicEncoding {
    /// A Foxglove well-known schema, protobuf-encoded (schema: a `FileDescriptorSet`).
    Protobuf,
    /// One of our `wayfaster.*` JSON payloads (schema: a JSON Schema from [`crate::messages`]).
    Json,
}

/// One topic of a session.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Topic {
    /// Topic name.
    pub topic: &'static str,
    /// Schema name: `foxglove.*` or `wayfaster.*`.
    pub schema_name: &'static str,
    /// Message encoding.
    pub encoding: TopicEncoding,
    /// Link priority.
    pub priority: Priority,
    /// Nominal rate, in words.
    pub rate: &'static str,
    /// What it carries.
    pub description: &'static str,
}

const fn topic(
    topic: &'static str,
    schema_name: &'static str,
    priority: Priority,
    rate: &'static str,
    description: &'static str,
) -> Topic {
    // Our own schemas are JSON; Foxglove's are protobuf.
    let json = schema_name.as_bytes()[0] == b'w';
    Topic {
        topic,
        schema_name,
        encoding: if json {
            TopicEncoding::Json
        } else {
            TopicEncoding::Protobuf
        },
        priority,
        rate,
        description,
    }
}

use Priority::{Image, Map, Raw, State};

/// Every topic of a live session, in registration (channel id) order.
pub const TOPICS: [Topic; 28] = [
    topic(
        "/bev/grid",
        "foxglove.Grid",
        Map,
        "2.5 Hz (every other map)",
        "fields `mu`, `nu` as float32 (after the clearance kernel), 100×100 cells of 0.1 m, \
         frame `world`; `pose` is the ego grid's lower corner (x min, y min) = the robot's pose \
         at map time composed with (−2, −5) m, so its yaw is the map's heading; a client's \
         `map_detail` may ask for uint8 fields or larger cells",
    ),
    topic(
        "/bev/image",
        "foxglove.CompressedImage",
        Map,
        "5 Hz (map rate)",
        "PNG colour map (dark blue 0 → yellow 1) of the channel named by parameter \
         `bev_channel`; top row = far edge (x max), left column = +y (the robot's left), as \
         seen from behind the robot",
    ),
    topic(
        "/mppi/rollouts",
        "foxglove.SceneUpdate",
        Map,
        "control rate",
        "top-K rollouts (line entities coloured by weight) and the chosen path, frame `world`",
    ),
    topic(
        "/mppi/critics",
        "wayfaster.CriticCosts",
        State,
        "control rate (20 Hz, while a mission runs)",
        "each critic's weighted cost along the chosen path; names are nav::control's critics \
         (`path_position`, `path_heading`, `speed`, `turn_rate`, `terminal`, `traction_mu`, \
         `traction_nu`, …)",
    ),
    topic(
        "/mppi/plan",
        "wayfaster.Plan",
        Map,
        "control rate (while a mission runs; at most 5 Hz to a client whose `map_detail` is not \
         `full`)",
        "light form for the console, world frame: the applied command (zero when stopped), \
         the chosen path (coordinates rounded to 1 mm), the top 20 rollouts (rounded to \
         1 cm); `temperature` is the λ the weights used \
         (`lambda` × the cost spread); `clearance_k_used` is 1 while the robot stands within \
         the clearance margin of an obstacle, else `clearance_k`; `footprint_radius_m` is the \
         disc kept clear, and `footprint` what its check did (`clear`, `cheapest_clear`, \
         `turn_only`)",
    ),
    topic(
        "/rhe/estimate",
        "wayfaster.RheEstimate",
        State,
        "10 Hz",
        "the estimator's pose, μ, ν and Δθ with their standard deviations; `quality` = 1/(1 + \
         σ_position in m); when a solve fails (or before the first) `pose`, `mu`, `nu` and \
         `dtheta_rad` are null, `ok` is false and `reason` says why",
    ),
    topic(
        "/gnss/fix",
        "foxglove.LocationFix",
        State,
        "5–10 Hz",
        "the GNSS fix as received",
    ),
    topic(
        "/robot/pose",
        "foxglove.PoseInFrame",
        State,
        "20 Hz",
        "the estimated pose, frame `world` (ENU about the datum)",
    ),
    topic(
        "/tf",
        "foxglove.FrameTransform",
        State,
        "20 Hz",
        "`world` → `base_link`",
    ),
    topic(
        "/camera/color",
        "foxglove.CompressedImage",
        Image,
        "adaptive",
        "JPEG; quality and rate adapt per client",
    ),
    topic(
        "/camera/depth",
        "foxglove.CompressedImage",
        Image,
        "adaptive",
        "PNG colour map of depth: log depth over 0.3–8 m, warm near to cool far, black where there is none (`depth_view` in the contract)",
    ),
    topic(
        "/mission/geojson",
        "foxglove.GeoJSON",
        State,
        "on change + 1 Hz",
        "the waypoints (Points with `index`, `reached`) and the driven track (a LineString \
         named `track`)",
    ),
    topic(
        "/mission/state",
        "wayfaster.MissionState",
        State,
        "on change + 2 Hz",
        "the mission's state, why it stopped, its waypoints, who controls (a client name or \
         null) and the e-stop",
    ),
    topic(
        "/robot/state",
        "wayfaster.RobotState",
        State,
        "10 Hz",
        "pose, position, speed, applied command, collisions, perception mode; \
         `perception_note` is why `learned` is unavailable (null when it is available)",
    ),
    topic(
        "/diagnostics",
        "wayfaster.Diagnostics",
        State,
        "1 Hz",
        "named items with a level (0 ok, 1 warning, 2 error) and the current stop reason",
    ),
    topic(
        "/link",
        "wayfaster.Link",
        State,
        "1 Hz per client",
        "that client's own link statistics (not recorded), with the link as the robot sees it \
         (`uplink_age_ms`, `echo_lag_ms`: what the deadman acts on); who controls is in \
         `/mission/state.controller`",
    ),
    topic(
        "/raw/camera/color",
        "foxglove.RawImage",
        Raw,
        "camera rate (5 Hz)",
        "`rgb8`, 320×180, frame `camera` (for recording and re-labelling; WS clients may \
         subscribe)",
    ),
    topic(
        "/raw/camera/depth",
        "foxglove.RawImage",
        Raw,
        "camera rate",
        "`16UC1`, z-depth in millimetres, 0 = invalid",
    ),
    topic(
        "/raw/camera/calibration",
        "foxglove.CameraCalibration",
        Raw,
        "camera rate",
        "K (row-major 3×3), P, no distortion",
    ),
    topic(
        "/raw/camera/extrinsic",
        "foxglove.FrameTransform",
        Raw,
        "camera rate",
        "`base_link` → `camera` (optical frame: z forward, x right, y down)",
    ),
    topic(
        "/raw/gnss",
        "wayfaster.RawGnss",
        Raw,
        "GNSS rate (10 Hz)",
        "the fix with its ENU covariance (3×3 row-major)",
    ),
    topic(
        "/raw/imu",
        "wayfaster.RawImu",
        Raw,
        "IMU rate",
        "attitude; yaw carries the compass offset Δθ",
    ),
    topic(
        "/raw/command",
        "wayfaster.RawCommand",
        Raw,
        "20 Hz",
        "the command applied to the wheels",
    ),
    topic(
        "/truth/state",
        "wayfaster.TruthState",
        Raw,
        "sim only",
        "the true pose, μ, ν, collisions, Δθ and speed",
    ),
    topic(
        "/truth/bev",
        "foxglove.Grid",
        Raw,
        "5 Hz, sim only",
        "the true μ/ν in the ego grid at the true pose, same layout as `/bev/grid` (before \
         clearance)",
    ),
    topic(
        "/plan/route",
        "wayfaster.Route",
        Map,
        "1 Hz (each replan)",
        "the route planner's route to the active waypoint over the world memory (world frame), \
         its expected time and length; `status` `no_route` pauses the mission and names the \
         nearest reachable place",
    ),
    topic(
        "/world/grid",
        "foxglove.Grid",
        Map,
        "0.2 Hz",
        "the world-frame traversability memory decimated to 1 m cells (200×200): fields `mu` \
         (the least μ of each block's seen cells) and `confidence` (0 = never seen), float32, \
         frame `world`, `pose` = the grid's lower corner; a client's `map_detail` may ask for \
         uint8 fields",
    ),
    topic(
        "/robot/link",
        "wayfaster.RobotLink",
        State,
        "1 Hz",
        "the robot link (ROS 2): per topic its rate, age, drops, refusals and problem; whether \
         a mission may start and, if not, which of GNSS, heading and camera is missing (no \
         topics with the simulator)",
    ),
];

/// The topic the console publishes to keep the deadman alive (JSON [`crate::messages::Heartbeat`]).
pub const HEARTBEAT: &str = "/console/heartbeat";

/// The topic of this name.
pub fn by_name(name: &str) -> Option<&'static Topic> {
    TOPICS.iter().find(|t| t.topic == name)
}

/// The link priority of a topic; a recorded topic this table does not know (an older or a
/// foreign recording) gets one by its prefix.
pub fn priority_of(name: &str) -> Priority {
    if let Some(t) = by_name(name) {
        return t.priority;
    }
    if name.starts_with("/camera/") {
        Image
    } else if name.starts_with("/raw/") || name.starts_with("/truth/") {
        Raw
    } else if name.starts_with("/bev/") || name.starts_with("/mppi/") {
        Map
    } else {
        State
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_are_unique_and_json_ones_have_a_schema() {
        for (i, t) in TOPICS.iter().enumerate() {
            assert!(
                TOPICS[..i].iter().all(|o| o.topic != t.topic),
                "{} twice",
                t.topic
            );
            if t.encoding == TopicEncoding::Json {
                assert!(
                    crate::messages::json_schema(t.schema_name).is_some(),
                    "{} has no JSON Schema",
                    t.schema_name
                );
            }
        }
        assert_eq!(priority_of("/camera/other"), Image);
        assert_eq!(priority_of("/bev/grid"), Map);
    }
}
