//! What goes into and comes out of a controller call, and why a call or a configuration fails.

use super::critics::CriticCost;
use crate::map::PlacedMap;
use crate::model::{Command, Pose2};

/// Why a configuration or parameter set was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControlError {
    #[error("MPPI parameter {name} = {value} is invalid: must be {rule}")]
    BadParam {
        name: &'static str,
        value: f64,
        rule: &'static str,
    },
    #[error("MPPI config {name} = {value} is invalid: must be {rule}")]
    BadConfig {
        name: &'static str,
        value: f64,
        rule: &'static str,
    },
}

/// Why the controller commanded zero instead of optimizing.
#[derive(Debug, Clone, PartialEq, thiserror::Error, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum StopReason {
    #[error("map is stale: {age_ms:.0} ms old, limit {limit_ms:.0} ms")]
    MapStale { age_ms: f64, limit_ms: f64 },
    #[error("state estimate is flagged bad")]
    EstimateBad,
    #[error("robot pose is not finite")]
    PoseNonFinite,
    #[error("map placement (world_from_ego) is not finite")]
    MapPoseNonFinite,
    #[error("map is unusable: {message}")]
    MapInvalid { message: String },
    #[error("no reference path (no active mission)")]
    NoReference,
    #[error("reference pose {index} is not finite")]
    ReferenceNonFinite { index: usize },
    #[error("rollout cost is not finite (sample {sample}, cost {cost})")]
    CostNotFinite { sample: usize, cost: f64 },
    #[error(
        "robot is on untraversable ground (or off the map): mu = {mu:.3} at the robot, below \
         {limit:.3}, so no command can move it"
    )]
    Untraversable { mu: f64, limit: f64 },
}

/// What the controller needs each call. All poses are in the world frame.
#[derive(Debug, Clone, Copy)]
pub struct ControlInput<'a> {
    pub now_ns: u64,
    pub pose_in_world: Pose2,
    /// False when the state estimator flags its output as unusable.
    pub estimate_ok: bool,
    /// The BEV map (before clearance) and where it sits in the world.
    pub map: &'a PlacedMap,
    /// When the map was made.
    pub map_t_ns: u64,
    /// Desired poses at times Δt, 2Δt, …; a shorter list holds its last pose.
    pub reference: &'a [Pose2],
    /// The command applied now (the acceleration limits start from it).
    pub current_command: Command,
}

/// One displayed rollout with its importance weight.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct WeightedRollout {
    /// Normalized importance weight (all samples sum to 1).
    pub weight: f64,
    pub cost: f64,
    /// The start and the N states, world frame.
    pub path_world: Vec<[f64; 2]>,
}

/// What the controller produces each call.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct ControlOutput {
    /// The command to apply now (zero when `stop_reason` is set).
    pub command: Command,
    pub stop_reason: Option<StopReason>,
    /// The chosen trajectory (the start and N states) in the world frame.
    pub best_path_world: Vec<Pose2>,
    /// The `top_k` cheapest rollouts, cheapest first.
    pub rollouts_world: Vec<WeightedRollout>,
    /// Each critic's weighted cost along the chosen trajectory.
    pub critics: Vec<CriticCost>,
    /// The total cost of the chosen trajectory (the sum of `critics`).
    pub total_cost: f64,
    /// The effective sample size `1 / Σ w²` of the importance weights (1 to `samples`).
    pub effective_samples: f64,
    /// The temperature the weights were made with: `lambda` times the cost spread.
    pub temperature: f64,
    /// The clearance kernel this call planned with: `clearance_k`, or 1 while the robot stands
    /// within the kernel's margin of an obstacle (so it can leave it).
    pub clearance_k_used: usize,
    /// How many rollouts kept the footprint clear of every obstacle the map shows.
    pub clear_samples: usize,
    /// What the footprint check did to the command.
    pub footprint: FootprintOutcome,
}

/// What the footprint check did to this call's command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FootprintOutcome {
    /// The optimized sequence keeps clear: it is the command.
    #[default]
    Clear,
    /// The optimized (mean) sequence touched an obstacle, so the cheapest rollout that keeps
    /// clear is the command instead.
    CheapestClear,
    /// No rollout keeps clear: the command only turns (a disc can always turn in place).
    TurnOnly,
}
