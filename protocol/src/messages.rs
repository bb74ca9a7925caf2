//! The payloads of our JSON channels (`wayfaster.*`) as serde types. The pipeline builds each
//! message from these types and the advertised JSON Schema is derived from the same types, so
//! a payload and its schema cannot disagree. Times are sim (or robot) clock nanoseconds.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::ops::PerceptionMode;

/// A planar pose `world_from_body` in ENU about the datum.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Pose {
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
}

/// A velocity command.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Command {
    pub v_mps: f64,
    pub omega_radps: f64,
}

/// The estimator's uncertainties and what it used (nav's `RheQuality`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RheStd {
    pub std_east_m: f64,
    pub std_north_m: f64,
    pub std_yaw_rad: f64,
    pub std_mu: f64,
    pub std_nu: f64,
    pub std_compass_offset_rad: f64,
    /// GNSS fixes in this horizon.
    pub gnss_used: usize,
    /// Heading readings in this horizon.
    pub yaw_used: usize,
    pub mu_observable: bool,
    pub nu_observable: bool,
    pub compass_observable: bool,
    /// Whether the change test fired this update.
    pub change_detected: bool,
}

/// `/rhe/estimate` (`wayfaster.RheEstimate`). When a solve fails (or before the first),
/// `pose`, `mu`, `nu` and `dtheta_rad` are null, `ok` is false and `reason` says why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RheEstimate {
    pub t_ns: u64,
    pub pose: Option<Pose>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lat_deg: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lon_deg: Option<f64>,
    pub mu: Option<f64>,
    pub nu: Option<f64>,
    pub dtheta_rad: Option<f64>,
    /// 1/(1 + σ_position in m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quality: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub std: Option<RheStd>,
    pub solve_ms: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub iterations: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cost: Option<f64>,
    pub ok: bool,
    pub reason: Option<String>,
}

impl RheEstimate {
    /// The estimate of a failed solve (or of none yet): no pose, no traction, and why.
    pub fn failed(t_ns: u64, solve_ms: f64, reason: String) -> Self {
        Self {
            t_ns,
            pose: None,
            lat_deg: None,
            lon_deg: None,
            mu: None,
            nu: None,
            dtheta_rad: None,
            quality: None,
            std: None,
            solve_ms,
            iterations: None,
            cost: None,
            ok: false,
            reason: Some(reason),
        }
    }
}

/// One rollout of `/mppi/plan`: its weight and its path `[[x_m, y_m]]` in the world frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Rollout {
    pub w: f64,
    pub xy: Vec<[f64; 2]>,
}

/// `/mppi/plan` (`wayfaster.Plan`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Plan {
    pub t_ns: u64,
    /// The command applied (zero when stopped).
    pub command: Command,
    /// The chosen path `[[x_m, y_m]]`, world frame.
    pub best: Vec<[f64; 2]>,
    pub timing_ms: f64,
    pub stop_reason: Option<String>,
    pub effective_samples: f64,
    pub temperature: f64,
    pub clearance_k_used: usize,
    /// The radius of the disc the controller keeps clear of obstacles (the robot profile's).
    pub footprint_radius_m: f64,
    /// What the footprint check did: `clear`, `cheapest_clear` or `turn_only`.
    pub footprint: String,
    /// The top 20 rollouts.
    pub rollouts: Vec<Rollout>,
}

/// `/plan/route` (`wayfaster.Route`): the route planner's route to the active waypoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Route {
    pub t_ns: u64,
    /// `planned`, `no_route` (the mission pauses; `reason` says where), `unavailable` (the
    /// planner could not run; the controller drives the straight line) or `idle` (no mission).
    pub status: String,
    pub reason: Option<String>,
    /// The waypoint the route leads to (its index in the mission).
    pub waypoint_index: Option<usize>,
    /// The route `[[x_m, y_m]]`, world frame, from near the robot to the waypoint.
    pub points: Vec<[f64; 2]>,
    /// The time the route takes at the cruise speed over the memory's μ and ν.
    pub expected_time_s: Option<f64>,
    pub length_m: Option<f64>,
    /// Where the robot can get closest to the waypoint, when there is no route.
    pub nearest_reachable: Option<[f64; 2]>,
    /// How long the replan took, and how many cells it expanded.
    pub replan_ms: f64,
    pub expansions: u64,
}

/// One critic's part of the cost.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CriticCost {
    pub name: String,
    pub enabled: bool,
    pub weight: f64,
    /// The weighted cost along the chosen path (0 when disabled).
    pub cost: f64,
}

/// `/mppi/critics` (`wayfaster.CriticCosts`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CriticCosts {
    pub t_ns: u64,
    pub total: f64,
    pub critics: Vec<CriticCost>,
}

/// A mission's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum MissionStatus {
    Idle,
    Running,
    Paused,
    Reached,
    Failed,
    Aborted,
}

/// One waypoint of `/mission/state`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Waypoint {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub x_m: f64,
    pub y_m: f64,
    pub reached: bool,
}

/// `/mission/state` (`wayfaster.MissionState`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct MissionState {
    pub t_ns: u64,
    pub state: MissionStatus,
    /// Why the mission stopped or paused, when it did.
    pub reason: Option<String>,
    pub waypoints: Vec<Waypoint>,
    pub active_index: usize,
    pub distance_to_next_m: Option<f64>,
    /// The controlling client's name, or null.
    pub controller: Option<String>,
    pub estop: bool,
}

/// A geodetic datum.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Datum {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
}

/// `/robot/state` (`wayfaster.RobotState`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RobotState {
    pub t_ns: u64,
    pub pose: Option<Pose>,
    pub lat_deg: Option<f64>,
    pub lon_deg: Option<f64>,
    pub speed_mps: f64,
    pub command: Command,
    pub collisions: u32,
    pub perception_mode: PerceptionMode,
    /// Why `learned` is unavailable (null when it is available).
    pub perception_note: Option<String>,
    /// The learned mode's model: its name in the model store (or its file's stem when it was
    /// not run from the store); null when none is loaded.
    #[serde(default)]
    pub model: Option<String>,
    pub datum: Datum,
}

/// One item of `/diagnostics`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DiagnosticItem {
    pub name: String,
    /// 0 ok, 1 warning, 2 error.
    pub level: u8,
    pub message: String,
}

/// `/diagnostics` (`wayfaster.Diagnostics`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Diagnostics {
    pub t_ns: u64,
    pub items: Vec<DiagnosticItem>,
    pub stop_reason: Option<String>,
    pub map_age_ms: Option<f64>,
    pub estimate_ok: bool,
    /// Wall seconds since the pipeline started.
    pub wall_s: f64,
}

/// `/link` (`wayfaster.Link`): one client's own link statistics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Link {
    /// This client's name.
    pub you: String,
    pub client_id: u64,
    pub sent_bytes_per_s: f64,
    /// Messages overwritten unsent, by topic.
    pub dropped: std::collections::BTreeMap<String, u64>,
    pub camera_quality: u8,
    pub camera_fps: f64,
    /// Milliseconds since this client's last op frame reached the server.
    pub uplink_age_ms: Option<f64>,
    /// How far (ms of session time) the newest stamp this client's heartbeat echoed lies
    /// behind the newest one sent: the downlink's lag as the robot sees it (`None` before the
    /// first echo).
    pub echo_lag_ms: Option<f64>,
}

/// `/robot/link` (`wayfaster.RobotLink`): a live robot's link, one row per topic.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RobotLink {
    pub t_ns: u64,
    /// What the source is (robot, profile, DDS domain).
    pub source: String,
    /// Whether a mission may start: every required sensor is there and usable.
    pub ready: bool,
    /// Each missing kind of data (GNSS, heading, camera) with its topic and why.
    pub missing: Vec<String>,
    /// Why the commands are held at zero now, if they are.
    pub hold: Option<String>,
    pub topics: Vec<LinkTopic>,
}

/// One topic of [`RobotLink`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LinkTopic {
    /// `gnss`, `imu`, `color`, `camera_info`, `depth`, `odometry`, `tf_static` or `command`.
    pub role: String,
    /// The ROS topic name.
    pub topic: String,
    /// The DDS type expected on it (`sensor_msgs::msg::dds_::NavSatFix_`).
    pub type_name: String,
    /// Whether a mission needs it.
    pub required: bool,
    /// Usable messages per second (sent, for the command).
    pub rate_hz: f64,
    /// Seconds since the latest usable message; null before the first.
    pub age_s: Option<f64>,
    /// Messages read (sent, for the command).
    pub received: u64,
    /// Messages the publisher sent that never arrived (sequence gaps).
    pub dropped: u64,
    /// Messages read but not used (stale, from the future, bad content).
    pub refused: u64,
    /// `ok`, `silent`, `stale` or `error`.
    pub status: String,
    /// What is wrong, in words.
    pub problem: Option<String>,
}

/// `/raw/gnss` (`wayfaster.RawGnss`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RawGnss {
    pub t_ns: u64,
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
    /// ENU covariance, 3×3 row-major.
    pub covariance_enu_m2: [f64; 9],
}

/// `/raw/imu` (`wayfaster.RawImu`). Yaw carries the compass offset Δθ.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RawImu {
    pub t_ns: u64,
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub yaw_rad: f64,
}

/// `/raw/command` (`wayfaster.RawCommand`): the command applied to the wheels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RawCommand {
    pub t_ns: u64,
    pub v_mps: f64,
    pub omega_radps: f64,
}

/// `/truth/state` (`wayfaster.TruthState`), sim only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TruthState {
    pub t_ns: u64,
    pub pose: Pose,
    pub mu: f64,
    pub nu: f64,
    pub collisions: u32,
    pub dtheta_rad: f64,
    pub speed_mps: f64,
}

/// `/console/heartbeat`, published by the console.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Heartbeat {
    /// The console's clock, in ms.
    pub t_ms: f64,
}

/// The JSON Schema text of a `wayfaster.*` schema name, derived from its type.
pub fn json_schema(schema_name: &str) -> Option<String> {
    let schema = match schema_name {
        "wayfaster.RheEstimate" => schemars::schema_for!(RheEstimate),
        "wayfaster.Plan" => schemars::schema_for!(Plan),
        "wayfaster.Route" => schemars::schema_for!(Route),
        "wayfaster.CriticCosts" => schemars::schema_for!(CriticCosts),
        "wayfaster.MissionState" => schemars::schema_for!(MissionState),
        "wayfaster.RobotState" => schemars::schema_for!(RobotState),
        "wayfaster.Diagnostics" => schemars::schema_for!(Diagnostics),
        "wayfaster.Link" => schemars::schema_for!(Link),
        "wayfaster.RobotLink" => schemars::schema_for!(RobotLink),
        "wayfaster.RawGnss" => schemars::schema_for!(RawGnss),
        "wayfaster.RawImu" => schemars::schema_for!(RawImu),
        "wayfaster.RawCommand" => schemars::schema_for!(RawCommand),
        "wayfaster.TruthState" => schemars::schema_for!(TruthState),
        "wayfaster.Heartbeat" => schemars::schema_for!(Heartbeat),
        _ => return None,
    };
    serde_json::to_string(&schema).ok()
}

#[cfg(test)]
mod tests {
    use serde_json::{Value, json};

    use super::*;

    #[test]
    fn a_failed_estimate_is_allowed_a_null_pose_by_its_schema() {
        // The drift this caught: the hand-written schema required a `pose` object while a
        // failed solve sends `"pose": null`.
        let schema: Value = json_schema("wayfaster.RheEstimate")
            .and_then(|s| serde_json::from_str(&s).ok())
            .unwrap_or(Value::Null);
        let pose = &schema["properties"]["pose"];
        let text = pose.to_string();
        assert!(text.contains("null"), "pose is not nullable: {text}");
        let failed = RheEstimate::failed(1, 0.1, "no fix".into());
        let v = serde_json::to_value(&failed).unwrap_or(Value::Null);
        assert_eq!(v["pose"], Value::Null);
        assert_eq!(v["reason"], json!("no fix"));
    }
}
