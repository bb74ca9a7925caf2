//! JSON Schemas of our own JSON channels (`wayfaster.*`), as advertised to clients and written
//! to recordings. They name the fields of docs/protocol.md; clients must ignore extra fields.

use serde_json::json;

fn object(required: &[&str], properties: serde_json::Value) -> serde_json::Value {
    let mut m = serde_json::Map::new();
    m.insert("type".into(), "object".into());
    m.insert("required".into(), json!(required));
    m.insert("properties".into(), properties);
    serde_json::Value::Object(m)
}

fn pose() -> serde_json::Value {
    object(
        &["x_m", "y_m", "yaw_rad"],
        json!({"x_m": {"type": "number"}, "y_m": {"type": "number"}, "yaw_rad": {"type": "number"}}),
    )
}

fn command() -> serde_json::Value {
    object(
        &["v_mps", "omega_radps"],
        json!({"v_mps": {"type": "number"}, "omega_radps": {"type": "number"}}),
    )
}

/// The JSON Schema text of a `wayfaster.*` schema name (an open object for unknown names).
pub fn schema_for(name: &str) -> String {
    let num = json!({"type": "number"});
    let t = json!({"type": "integer", "description": "sim time, ns"});
    let v = match name {
        "wayfaster.RheEstimate" => object(
            &["t_ns", "pose", "mu", "nu", "dtheta_rad", "ok"],
            json!({"t_ns": t, "pose": pose(), "lat_deg": num, "lon_deg": num, "mu": num,
                   "nu": num, "dtheta_rad": num, "quality": num, "solve_ms": num,
                   "iterations": {"type": "integer"}, "ok": {"type": "boolean"},
                   "reason": {"type": "string"}}),
        ),
        "wayfaster.Plan" => object(
            &["t_ns", "command", "best"],
            json!({"t_ns": t, "command": command(), "best": {"type": "array"},
                   "rollouts": {"type": "array"}, "timing_ms": num,
                   "stop_reason": {"type": "string"}}),
        ),
        "wayfaster.CriticCosts" => object(
            &["t_ns", "critics", "total"],
            json!({"t_ns": t, "critics": {"type": "array", "items": object(&["name", "cost"],
                   json!({"name": {"type": "string"}, "enabled": {"type": "boolean"},
                          "weight": num, "cost": num}))}, "total": num}),
        ),
        "wayfaster.MissionState" => object(
            &["state", "waypoints", "estop"],
            json!({"state": {"type": "string", "enum": ["idle", "running", "paused", "reached",
                   "failed", "aborted"]}, "reason": {"type": "string"},
                   "waypoints": {"type": "array"}, "active_index": {"type": "integer"},
                   "distance_to_next_m": num, "controller": {"type": ["string", "null"]},
                   "estop": {"type": "boolean"}}),
        ),
        "wayfaster.RobotState" => object(
            &["t_ns", "pose", "speed_mps", "command"],
            json!({"t_ns": t, "pose": pose(), "lat_deg": num, "lon_deg": num,
                   "speed_mps": num, "command": command(), "collisions": {"type": "integer"},
                   "perception_mode": {"type": "string"},
                   "perception_note": {"type": ["string", "null"]}, "datum": {"type": "object"}}),
        ),
        "wayfaster.Diagnostics" => object(
            &["t_ns", "items"],
            json!({"t_ns": t, "items": {"type": "array"}, "stop_reason": {"type": "string"},
                   "map_age_ms": num, "estimate_ok": {"type": "boolean"}}),
        ),
        "wayfaster.Link" => object(
            &["you"],
            json!({"you": {"type": "string"}, "controller": {"type": ["string", "null"]},
                   "sent_bytes_per_s": num, "dropped": {"type": "object"},
                   "camera_quality": {"type": "integer"}, "camera_fps": num}),
        ),
        "wayfaster.RawGnss" => object(
            &["t_ns", "lat_deg", "lon_deg", "alt_m"],
            json!({"t_ns": t, "lat_deg": num, "lon_deg": num, "alt_m": num,
                   "covariance_enu_m2": {"type": "array", "description": "3×3 row-major"}}),
        ),
        "wayfaster.RawImu" => object(
            &["t_ns", "roll_rad", "pitch_rad", "yaw_rad"],
            json!({"t_ns": t, "roll_rad": num, "pitch_rad": num, "yaw_rad": num}),
        ),
        "wayfaster.RawCommand" => object(
            &["t_ns", "v_mps", "omega_radps"],
            json!({"t_ns": t, "v_mps": num, "omega_radps": num}),
        ),
        "wayfaster.TruthState" => object(
            &["t_ns", "pose", "mu", "nu"],
            json!({"t_ns": t, "pose": pose(), "mu": num, "nu": num,
                   "collisions": {"type": "integer"}, "dtheta_rad": num}),
        ),
        _ => json!({"type": "object"}),
    };
    v.to_string()
}
