//! The publishers, one file per topic family: `sensors` (GNSS, IMU, commands, camera, truth),
//! `map` (the BEV grid and image), `plan` (MPPI's plan, critics and rollouts) and `state`
//! (estimate, pose, robot, mission, diagnostics). JSON payloads are built from the protocol's
//! message types, so they follow their advertised schemas.

mod map;
mod plan;
mod sensors;

pub use sensors::raw_messages;
mod state;

use nav::mission::MissionStatus;
use nav::model::Pose2;
use protocol::messages;

/// The wire form of a mission status.
pub(super) fn status_of(s: MissionStatus) -> messages::MissionStatus {
    match s {
        MissionStatus::Idle => messages::MissionStatus::Idle,
        MissionStatus::Running => messages::MissionStatus::Running,
        MissionStatus::Paused => messages::MissionStatus::Paused,
        MissionStatus::Reached => messages::MissionStatus::Reached,
        MissionStatus::Failed => messages::MissionStatus::Failed,
        MissionStatus::Aborted => messages::MissionStatus::Aborted,
    }
}

/// A mission status in words, as on the wire (`idle`, `running`, …).
pub(super) fn status_name(s: MissionStatus) -> String {
    serde_json::to_value(status_of(s))
        .ok()
        .and_then(|v| v.as_str().map(str::to_owned))
        .unwrap_or_default()
}

pub(in crate::pipeline) fn pose_msg(p: Pose2) -> messages::Pose {
    messages::Pose {
        x_m: p.x_m,
        y_m: p.y_m,
        yaw_rad: p.yaw_rad,
    }
}

pub(in crate::pipeline) fn command_msg(c: nav::model::Command) -> messages::Command {
    messages::Command {
        v_mps: c.v_mps,
        omega_radps: c.omega_radps,
    }
}
