//! The traversability-aware MPPI controller: the paper's MPC (eq. 3) solved by sampling.
//!
//! Each call samples `samples` smooth control sequences around the warm-started nominal one,
//! rolls them out through eq. (1) with μ and ν taken from the clearance-filtered BEV map (in the
//! map's ego frame), scores them with the [`critics`], and moves the nominal sequence to the
//! importance-weighted mean (temperature λ). The first action is the command.
//!
//! The hot path allocates nothing: every buffer lives in the [`Mppi`] workspace. Rollouts are
//! processed in chunks of [`critics::LANES`] (time-major, lanes innermost so the loops vectorize),
//! and rayon spreads fixed blocks of chunks over the threads, so the result does not depend on
//! the thread count. The clock is the caller's: `now_ns` comes in, and timing is measured outside.

pub mod critics;
mod footprint;
mod noise;
mod rollout;

#[cfg(test)]
mod closed_loop_tests;
#[cfg(test)]
mod reference_tests;

use crate::map::{BevMap, Clearance, PlacedMap};
use crate::model::{Command, Pose2, wrap_angle};
use critics::{
    Collision, CriticCost, CriticSlot, LANES, PathHeading, PathPosition, RefView, Speed, Terminal,
    TractionMu, TractionNu, TurnRate,
};
use footprint::Footprint;
use noise::{NoisePool, POOL_ROWS};
use rayon::prelude::*;
use rollout::{Cell, ChunkBuf, ChunkNoise, Limits, MapView, Problem, clampf};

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

/// The tunable parameters, settable at run time (protocol names: `clearance_k`, `q_pos`, …).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MppiParams {
    /// The clearance kernel size: odd, 1–9.
    pub clearance_k: usize,
    /// Path position weight (Q on x, y).
    pub q_pos: f64,
    /// Path heading weight (Q on θ).
    pub q_yaw: f64,
    /// Speed tracking weight (R on v).
    pub r_v: f64,
    /// Yaw-rate tracking weight (R on ω).
    pub r_omega: f64,
    /// Terminal position weight (Q_N).
    pub qn_pos: f64,
    /// Reward weight of μ.
    pub w_mu: f64,
    /// Reward weight of ν.
    pub w_nu: f64,
    /// The temperature λ of the importance weights, relative to the cost spread: the weights
    /// are `exp(−(c − c_min) / (λ · (c_mean − c_min)))`, so a sample as costly as the average
    /// weighs `e^(−1/λ)` of the best one, whatever the scale of the critics' weights. Smaller is
    /// greedier (fewer effective samples).
    pub lambda: f64,
    /// The speed limit, in (0, `MppiConfig::speed_ceiling_mps`].
    pub max_speed_mps: f64,
}

impl Default for MppiParams {
    fn default() -> Self {
        Self {
            clearance_k: 3,
            q_pos: 1.0,
            q_yaw: 0.05,
            r_v: 0.5,
            r_omega: 0.1,
            qn_pos: 4.0,
            w_mu: 6.0,
            w_nu: 1.0,
            lambda: 0.1,
            max_speed_mps: 1.0,
        }
    }
}

impl MppiParams {
    /// Checks every parameter; the error names the first bad one.
    pub fn validate(&self, speed_ceiling_mps: f64) -> Result<(), ControlError> {
        let k = self.clearance_k;
        if !(1..=9).contains(&k) || k.is_multiple_of(2) {
            return Err(ControlError::BadParam {
                name: "clearance_k",
                value: k as f64,
                rule: "odd, 1-9",
            });
        }
        for (name, value) in [
            ("q_pos", self.q_pos),
            ("q_yaw", self.q_yaw),
            ("r_v", self.r_v),
            ("r_omega", self.r_omega),
            ("qn_pos", self.qn_pos),
            ("w_mu", self.w_mu),
            ("w_nu", self.w_nu),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ControlError::BadParam {
                    name,
                    value,
                    rule: "finite and >= 0",
                });
            }
        }
        if !(self.lambda.is_finite() && self.lambda > 0.0) {
            return Err(ControlError::BadParam {
                name: "lambda",
                value: self.lambda,
                rule: "finite and > 0",
            });
        }
        let v = self.max_speed_mps;
        if !(v.is_finite() && v > 0.0 && v <= speed_ceiling_mps) {
            return Err(ControlError::BadParam {
                name: "max_speed_mps",
                value: v,
                rule: "in (0, speed_ceiling_mps]",
            });
        }
        Ok(())
    }

    /// The weight of each critic, by critic name.
    fn weight_of(&self, name: &str) -> f64 {
        match name {
            "path_position" => self.q_pos,
            "path_heading" => self.q_yaw,
            "speed" => self.r_v,
            "turn_rate" => self.r_omega,
            "terminal" => self.qn_pos,
            "traction_mu" => self.w_mu,
            "traction_nu" => self.w_nu,
            _ => 0.0,
        }
    }
}

/// The fixed configuration: sizes, horizon, noise, limits and safety thresholds.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MppiConfig {
    /// Rollouts per call: a multiple of 8, 8–65536.
    pub samples: usize,
    /// Horizon steps N.
    pub steps: usize,
    /// Horizon step Δt.
    pub dt_s: f64,
    /// How many of the best rollouts to return for display.
    pub top_k: usize,
    /// Standard deviation of the speed noise.
    pub noise_v_mps: f64,
    /// Standard deviation of the yaw-rate noise.
    pub noise_omega_radps: f64,
    /// Neighbour correlation of the coloured noise, in [0, 1): higher is smoother.
    pub noise_smoothing: f64,
    /// The lowest speed (0 forbids reversing).
    pub min_speed_mps: f64,
    /// The yaw-rate limit.
    pub max_omega_radps: f64,
    /// The acceleration limit.
    pub max_accel_mps2: f64,
    /// The angular acceleration limit.
    pub max_angular_accel_radps2: f64,
    /// The upper bound that `max_speed_mps` may be set to.
    pub speed_ceiling_mps: f64,
    /// A map older than this stops the robot.
    pub map_stale_after_ns: u64,
    /// Reference points are clipped into the map shrunk by this margin.
    pub reference_margin_m: f64,
    /// The robot stops when μ at its position in the map is below this: every rollout would
    /// stand still, so no command could move it. (Below it only after the clearance kernel, the
    /// call plans without the kernel instead.)
    pub stuck_below_mu: f64,
    /// The robot's footprint: a disc of this radius about its centre.
    pub footprint_radius_m: f64,
    /// The least clearance the footprint keeps from what the map shows, beyond the radius and
    /// the cells' quantization: no rollout goes closer.
    pub contact_margin_m: f64,
    /// The band beyond that in which rollouts may drive along or away from an obstacle but
    /// not toward it.
    pub collision_margin_m: f64,
    /// A cell whose μ (before the clearance kernel) is below this is an obstacle.
    pub obstacle_below_mu: f64,
    /// The weight of the collision critic, far above the tunable weights: it orders rollouts
    /// only when none keeps clear (otherwise touching rollouts weigh nothing).
    pub collision_weight: f64,
    /// Work blocks for rayon (fixed, so results do not depend on the thread count).
    pub blocks: usize,
    /// Seed of the noise pools and offsets.
    pub seed: u64,
    /// The initial parameters.
    pub params: MppiParams,
}

impl Default for MppiConfig {
    fn default() -> Self {
        Self {
            samples: 2000,
            steps: 56,
            dt_s: 0.1,
            top_k: 50,
            noise_v_mps: 0.3,
            noise_omega_radps: 1.0,
            noise_smoothing: 0.9,
            min_speed_mps: 0.0,
            max_omega_radps: 1.5,
            max_accel_mps2: 1.5,
            max_angular_accel_radps2: 4.0,
            speed_ceiling_mps: 2.0,
            map_stale_after_ns: 500_000_000,
            reference_margin_m: 0.5,
            stuck_below_mu: 0.01,
            footprint_radius_m: 0.3,
            contact_margin_m: 0.05,
            collision_margin_m: 0.1,
            obstacle_below_mu: 0.15,
            collision_weight: 1000.0,
            blocks: 16,
            seed: 0x5eed,
            params: MppiParams::default(),
        }
    }
}

impl MppiConfig {
    fn validate(&self) -> Result<(), ControlError> {
        let bad = |name, value: f64, rule| Err(ControlError::BadConfig { name, value, rule });
        let s = self.samples;
        if !(8..=65_536).contains(&s) || !s.is_multiple_of(LANES) {
            return bad("samples", s as f64, "a multiple of 8 in 8-65536");
        }
        if !(1..=1000).contains(&self.steps) || self.steps + 1 >= POOL_ROWS {
            return bad("steps", self.steps as f64, "in 1-1000");
        }
        if !(self.dt_s.is_finite() && self.dt_s > 0.0) {
            return bad("dt_s", self.dt_s, "finite and > 0");
        }
        if self.top_k > self.samples {
            return bad("top_k", self.top_k as f64, "at most samples");
        }
        if !(1..=1024).contains(&self.blocks) {
            return bad("blocks", self.blocks as f64, "in 1-1024");
        }
        for (name, value) in [
            ("noise_v_mps", self.noise_v_mps),
            ("noise_omega_radps", self.noise_omega_radps),
            ("max_omega_radps", self.max_omega_radps),
            ("max_accel_mps2", self.max_accel_mps2),
            ("max_angular_accel_radps2", self.max_angular_accel_radps2),
            ("speed_ceiling_mps", self.speed_ceiling_mps),
            ("reference_margin_m", self.reference_margin_m),
            ("footprint_radius_m", self.footprint_radius_m),
            ("contact_margin_m", self.contact_margin_m),
            ("collision_margin_m", self.collision_margin_m),
            ("collision_weight", self.collision_weight),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return bad(name, value, "finite and >= 0");
            }
        }
        if !(0.0..=1.0).contains(&self.obstacle_below_mu) {
            return bad("obstacle_below_mu", self.obstacle_below_mu, "in [0, 1]");
        }
        if !(0.0..=1.0).contains(&self.stuck_below_mu) {
            return bad("stuck_below_mu", self.stuck_below_mu, "in [0, 1]");
        }
        if !(0.0..1.0).contains(&self.noise_smoothing) {
            return bad("noise_smoothing", self.noise_smoothing, "in [0, 1)");
        }
        if !(self.min_speed_mps.is_finite() && self.min_speed_mps <= 0.0) {
            return bad("min_speed_mps", self.min_speed_mps, "finite and <= 0");
        }
        // The heading polynomial in the rollout is accurate for step angles up to 0.5 rad.
        if self.max_omega_radps * self.dt_s > 0.5 {
            return bad(
                "max_omega_radps",
                self.max_omega_radps,
                "such that max_omega_radps * dt_s <= 0.5",
            );
        }
        self.params.validate(self.speed_ceiling_mps)
    }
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

/// A fixed slice of the samples, processed by one rayon task, with its own scratch.
#[derive(Debug)]
struct Block {
    first_chunk: usize,
    chunks: usize,
    /// The controls and states of the chunks being rolled out together.
    bufs: Vec<ChunkBuf>,
    /// Per-critic unweighted costs, `[critic][local sample]`.
    critic_costs: Vec<f32>,
    /// Weighted totals per local sample.
    totals: Vec<f32>,
    /// Whether each local sample kept its footprint clear.
    clear: Vec<bool>,
    /// The weighted sums of the block's controls per step and lane, `[t][lane]`.
    acc_v: Vec<[f32; LANES]>,
    acc_omega: Vec<[f32; LANES]>,
}

/// The MPPI controller and its preallocated workspace.
#[derive(Debug)]
pub struct Mppi {
    cfg: MppiConfig,
    params: MppiParams,
    critics: Vec<CriticSlot>,
    noise: NoisePool,
    clearance: Clearance,
    filtered: BevMap,
    footprint: Footprint,
    blocks: Vec<Block>,
    /// One noise-pool row per chunk of eight samples.
    offsets: Vec<u32>,
    scales: Vec<f32>,
    /// The filtered map's bilinear coefficients, one load per lookup.
    cells: Vec<Cell>,
    totals: Vec<f32>,
    /// Whether each sample kept its footprint clear.
    clear: Vec<bool>,
    clear_count: usize,
    weights: Vec<f32>,
    order: Vec<u32>,
    /// The nominal sequence the samples were drawn around (after the warm-start shift).
    nominal_v: Vec<f32>,
    nominal_omega: Vec<f32>,
    /// The optimized sequence of the last call, and when it was made.
    next_v: Vec<f32>,
    next_omega: Vec<f32>,
    last_ns: Option<u64>,
    /// The reference in the ego frame.
    ref_x: Vec<f32>,
    ref_y: Vec<f32>,
    ref_yaw: Vec<f32>,
    ref_v: Vec<f32>,
    ref_omega: Vec<f32>,
    start_ego: Pose2,
    start_cmd: [f32; 2],
    best: ChunkBuf,
    /// The temperature of the last call's weights.
    lambda_used: f64,
}

impl Mppi {
    /// A controller with its workspace allocated for `cfg.samples × cfg.steps`.
    pub fn new(cfg: MppiConfig) -> Result<Self, ControlError> {
        cfg.validate()?;
        let (k, n) = (cfg.samples, cfg.steps);
        let chunks = k / LANES;
        let nblocks = cfg.blocks.min(chunks);
        let mut critics: Vec<CriticSlot> = [
            Box::new(PathPosition) as Box<dyn critics::Critic>,
            Box::new(PathHeading),
            Box::new(Speed),
            Box::new(TurnRate),
            Box::new(Terminal),
            Box::new(TractionMu),
            Box::new(TractionNu),
            Box::new(Collision),
        ]
        .into_iter()
        .map(|critic| CriticSlot {
            critic,
            weight: 0.0,
            enabled: true,
        })
        .collect();
        for slot in &mut critics {
            slot.weight = weight_of(&cfg, &cfg.params, slot.critic.name()) as f32;
        }
        let nc = critics.len();
        let blocks = (0..nblocks)
            .map(|b| {
                let first_chunk = b * chunks / nblocks;
                let end = (b + 1) * chunks / nblocks;
                let local = (end - first_chunk) * LANES;
                Block {
                    first_chunk,
                    chunks: end - first_chunk,
                    bufs: vec![ChunkBuf::new(n); rollout::GROUP],
                    critic_costs: vec![0.0; nc * local],
                    totals: vec![0.0; local],
                    clear: vec![true; local],
                    acc_v: vec![[0.0; LANES]; n],
                    acc_omega: vec![[0.0; LANES]; n],
                }
            })
            .collect();
        let mut scales = vec![1.0; k];
        // Sample 0 is the nominal sequence itself, without noise.
        scales[0] = 0.0;
        Ok(Self {
            params: cfg.params,
            noise: NoisePool::new(cfg.seed, cfg.noise_smoothing),
            clearance: Clearance::default(),
            filtered: BevMap::filled(crate::map::BevGrid::PAPER, 0.0, 0.0),
            footprint: Footprint::default(),
            blocks,
            critics,
            offsets: vec![0; k / LANES],
            cells: Vec::with_capacity(crate::map::BevGrid::PAPER.cells()),
            scales,
            totals: vec![0.0; k],
            clear: vec![true; k],
            clear_count: k,
            weights: vec![0.0; k],
            order: (0..k as u32).collect(),
            nominal_v: vec![0.0; n],
            nominal_omega: vec![0.0; n],
            next_v: vec![0.0; n],
            next_omega: vec![0.0; n],
            last_ns: None,
            ref_x: vec![0.0; n],
            ref_y: vec![0.0; n],
            ref_yaw: vec![0.0; n],
            ref_v: vec![0.0; n],
            ref_omega: vec![0.0; n],
            start_ego: Pose2::default(),
            start_cmd: [0.0; 2],
            best: ChunkBuf::new(n),
            lambda_used: 0.0,
            cfg,
        })
    }

    pub fn config(&self) -> &MppiConfig {
        &self.cfg
    }

    pub fn params(&self) -> &MppiParams {
        &self.params
    }

    /// Sets what μ counts as an obstacle for the footprint (a learned map's noise dips lower
    /// than a geometric map's zeros are far from its grass); outside [0, 1] it is refused.
    pub fn set_obstacle_below_mu(&mut self, mu: f64) -> Result<(), ControlError> {
        if !(0.0..=1.0).contains(&mu) {
            return Err(ControlError::BadConfig {
                name: "obstacle_below_mu",
                value: mu,
                rule: "in [0, 1]",
            });
        }
        self.cfg.obstacle_below_mu = mu;
        Ok(())
    }

    /// Replaces the parameters after checking them; on error nothing changes.
    pub fn set_params(&mut self, params: MppiParams) -> Result<(), ControlError> {
        params.validate(self.cfg.speed_ceiling_mps)?;
        self.params = params;
        for slot in &mut self.critics {
            slot.weight = weight_of(&self.cfg, &params, slot.critic.name()) as f32;
        }
        Ok(())
    }

    /// The critics' names, in evaluation order.
    pub fn critic_names(&self) -> Vec<&'static str> {
        self.critics.iter().map(|c| c.critic.name()).collect()
    }

    /// Forgets the warm start (the next call starts from a zero sequence).
    pub fn reset(&mut self) {
        self.next_v.fill(0.0);
        self.next_omega.fill(0.0);
        self.last_ns = None;
    }

    /// One control step; allocates a fresh output. See [`Mppi::optimize_into`].
    pub fn optimize(&mut self, input: &ControlInput<'_>) -> ControlOutput {
        let mut out = ControlOutput::default();
        self.optimize_into(input, &mut out);
        out
    }

    /// One control step into a reused output (whose vectors keep their capacity).
    pub fn optimize_into(&mut self, input: &ControlInput<'_>, out: &mut ControlOutput) {
        out.command = Command::STOP;
        out.stop_reason = None;
        out.best_path_world.clear();
        out.total_cost = 0.0;
        out.effective_samples = 0.0;
        out.temperature = 0.0;
        out.clearance_k_used = 0;
        out.clear_samples = 0;
        out.footprint = FootprintOutcome::Clear;
        self.fill_critic_names(out);
        if let Err(reason) = self.run(input, out) {
            out.command = Command::STOP;
            out.stop_reason = Some(reason);
            out.best_path_world.clear();
            out.rollouts_world.clear();
            out.total_cost = 0.0;
            for c in &mut out.critics {
                c.cost = 0.0;
            }
            self.reset();
        }
    }

    fn fill_critic_names(&self, out: &mut ControlOutput) {
        out.critics.truncate(self.critics.len());
        for (i, slot) in self.critics.iter().enumerate() {
            let entry = CriticCost {
                name: String::new(),
                enabled: slot.enabled,
                weight: f64::from(slot.weight),
                cost: 0.0,
            };
            if i == out.critics.len() {
                out.critics.push(entry);
            } else {
                let c = &mut out.critics[i];
                (c.enabled, c.weight, c.cost) = (entry.enabled, entry.weight, 0.0);
            }
            if out.critics[i].name != slot.critic.name() {
                out.critics[i].name = slot.critic.name().to_owned();
            }
        }
    }

    /// Checks the inputs, prepares the problem and runs the optimization.
    fn run(&mut self, input: &ControlInput<'_>, out: &mut ControlOutput) -> Result<(), StopReason> {
        if !input.estimate_ok {
            return Err(StopReason::EstimateBad);
        }
        if !input.pose_in_world.is_finite() {
            return Err(StopReason::PoseNonFinite);
        }
        let world_from_ego = input.map.world_from_ego;
        if !world_from_ego.is_finite() {
            return Err(StopReason::MapPoseNonFinite);
        }
        let age_ns = input.now_ns.saturating_sub(input.map_t_ns);
        if age_ns > self.cfg.map_stale_after_ns {
            return Err(StopReason::MapStale {
                age_ms: age_ns as f64 / 1e6,
                limit_ms: self.cfg.map_stale_after_ns as f64 / 1e6,
            });
        }
        if input.reference.is_empty() {
            return Err(StopReason::NoReference);
        }
        if let Some(index) = input.reference.iter().position(|p| !p.is_finite()) {
            return Err(StopReason::ReferenceNonFinite { index });
        }
        let cells = input.map.map.grid().cells();
        if cells > rollout::MAX_CELLS {
            return Err(StopReason::MapInvalid {
                message: format!("{cells} cells, more than {}", rollout::MAX_CELLS),
            });
        }
        let ego_from_world = world_from_ego.inverse();
        self.start_ego = ego_from_world.compose(&input.pose_in_world);
        self.filter_map(&input.map.map, out)?;
        let sizes = footprint::Sizes {
            radius_m: self.cfg.footprint_radius_m,
            contact_margin_m: self.cfg.contact_margin_m,
            band_m: self.cfg.collision_margin_m,
            obstacle_below_mu: self.cfg.obstacle_below_mu as f32,
        };
        self.footprint.update(
            &input.map.map,
            &sizes,
            (self.start_ego.x_m, self.start_ego.y_m),
        );
        rollout::build_cells(&self.filtered, &mut self.cells);
        let cmd = input.current_command;
        self.start_cmd = [
            finite_or_zero(cmd.v_mps) as f32,
            finite_or_zero(cmd.omega_radps) as f32,
        ];
        self.prepare_reference(&ego_from_world, input.reference);
        self.warm_start(input.now_ns);
        self.noise
            .draw_offsets(self.cfg.steps, &mut self.offsets[..]);
        self.evaluate_samples();
        self.update_weights()?;
        self.weighted_mean();
        self.finish(&world_from_ego, out);
        self.last_ns = Some(input.now_ns);
        Ok(())
    }

    /// Applies the clearance kernel, and checks that the robot can move on the result.
    ///
    /// On ground that is untraversable in the map itself the robot stops. If only the kernel
    /// made the robot's spot untraversable (it stands within the margin of an obstacle), this
    /// call plans on the map without the kernel (`clearance_k_used = 1`), so the rollouts can
    /// move and the robot can leave the margin, instead of every rollout standing still.
    fn filter_map(&mut self, map: &BevMap, out: &mut ControlOutput) -> Result<(), StopReason> {
        let invalid = |e: crate::map::MapError| StopReason::MapInvalid {
            message: e.to_string(),
        };
        let k = self.params.clearance_k;
        self.clearance
            .apply(map, k, &mut self.filtered)
            .map_err(invalid)?;
        out.clearance_k_used = k;
        let (x, y) = (self.start_ego.x_m, self.start_ego.y_m);
        let (mu, _) = self.filtered.sample(x, y);
        let limit = self.cfg.stuck_below_mu;
        if f64::from(mu) >= limit {
            return Ok(());
        }
        let (raw_mu, _) = map.sample(x, y);
        if f64::from(raw_mu) < limit {
            return Err(StopReason::Untraversable {
                mu: f64::from(raw_mu),
                limit,
            });
        }
        self.clearance
            .apply(map, 1, &mut self.filtered)
            .map_err(invalid)?;
        out.clearance_k_used = 1;
        Ok(())
    }

    fn limits(&self) -> Limits {
        let dt = self.cfg.dt_s;
        Limits {
            v_min: self.cfg.min_speed_mps as f32,
            v_max: self.params.max_speed_mps as f32,
            omega_max: self.cfg.max_omega_radps as f32,
            dv_max: (self.cfg.max_accel_mps2 * dt) as f32,
            domega_max: (self.cfg.max_angular_accel_radps2 * dt) as f32,
        }
    }

    /// Converts the reference into the ego frame, clips it into the map and derives `u^r`.
    ///
    /// Points beyond the map (shrunk by the margin) are clamped into it, so the tracking terms
    /// pull toward the part of the path the map can see: a goal far ahead becomes a lookahead
    /// point at the map's front, where the traversability reward still means something.
    fn prepare_reference(&mut self, ego_from_world: &Pose2, reference: &[Pose2]) {
        let n = self.cfg.steps;
        let dt = self.cfg.dt_s;
        let g = *self.filtered.grid();
        let m = self.cfg.reference_margin_m;
        let (x_lo, x_hi) = inner(g.x.min_m, g.x.max_m, m);
        let (y_lo, y_hi) = inner(g.y.min_m, g.y.max_m, m);
        let l = self.limits();
        let at = |t: usize| reference[t.min(reference.len() - 1)];
        for t in 0..n {
            let p = ego_from_world.compose(&at(t));
            self.ref_x[t] = p.x_m.clamp(x_lo, x_hi) as f32;
            self.ref_y[t] = p.y_m.clamp(y_lo, y_hi) as f32;
            self.ref_yaw[t] = p.yaw_rad as f32;
            let (a, b) = if t + 1 < reference.len() {
                (at(t), at(t + 1))
            } else if t >= 1 && t < reference.len() {
                (at(t - 1), at(t))
            } else {
                (at(t), at(t))
            };
            let v = (b.x_m - a.x_m).hypot(b.y_m - a.y_m) / dt;
            let w = wrap_angle(b.yaw_rad - a.yaw_rad) / dt;
            self.ref_v[t] = clampf(v as f32, l.v_min.max(0.0), l.v_max);
            self.ref_omega[t] = clampf(w as f32, -l.omega_max, l.omega_max);
        }
    }

    /// Shifts the last optimized sequence by the time elapsed since it was made.
    fn warm_start(&mut self, now_ns: u64) {
        let n = self.cfg.steps;
        let shift = match self.last_ns {
            Some(t) if now_ns >= t => (now_ns - t) as f64 / 1e9 / self.cfg.dt_s,
            _ => 0.0,
        };
        for t in 0..n {
            let u = t as f64 + shift;
            let i0 = (u.floor() as usize).min(n - 1);
            let i1 = (i0 + 1).min(n - 1);
            let f = (u - u.floor()).clamp(0.0, 1.0) as f32;
            let f = if u >= (n - 1) as f64 { 0.0 } else { f };
            self.nominal_v[t] = self.next_v[i0] * (1.0 - f) + self.next_v[i1] * f;
            self.nominal_omega[t] = self.next_omega[i0] * (1.0 - f) + self.next_omega[i1] * f;
        }
    }

    fn problem(&self) -> Problem<'_> {
        Problem {
            map: MapView::new(
                &self.filtered,
                &self.cells,
                &self.footprint.dist_m,
                self.footprint.rule,
            ),
            start: [
                self.start_ego.x_m as f32,
                self.start_ego.y_m as f32,
                self.start_ego.yaw_rad as f32,
            ],
            start_cmd: self.start_cmd,
            dt_s: self.cfg.dt_s as f32,
            steps: self.cfg.steps,
            limits: self.limits(),
            sigma_v: self.cfg.noise_v_mps as f32,
            sigma_omega: self.cfg.noise_omega_radps as f32,
            pool_v: &self.noise.v,
            pool_omega: &self.noise.omega,
        }
    }

    fn ref_view(&self) -> RefView<'_> {
        RefView {
            x: &self.ref_x,
            y: &self.ref_y,
            yaw: &self.ref_yaw,
            v: &self.ref_v,
            omega: &self.ref_omega,
        }
    }

    /// Phase 1 (parallel): sample, roll out and score every chunk.
    fn evaluate_samples(&mut self) {
        let mut blocks = std::mem::take(&mut self.blocks);
        let problem = self.problem();
        let reference = self.ref_view();
        let (critics, offsets, scales) = (&self.critics, &self.offsets, &self.scales);
        let (nominal_v, nominal_w) = (&self.nominal_v, &self.nominal_omega);
        let steps = self.cfg.steps;
        blocks.par_iter_mut().for_each(|b| {
            let local_n = b.chunks * LANES;
            let mut c0 = 0;
            while c0 < b.chunks {
                let group = &mut b.bufs[..(b.chunks - c0).min(rollout::GROUP)];
                let mut noise = [ChunkNoise {
                    offset: 0,
                    scales: [0.0; LANES],
                }; rollout::GROUP];
                for (g, n) in noise.iter_mut().enumerate().take(group.len()) {
                    let (offset, scales) =
                        lanes_of(offsets, scales, (b.first_chunk + c0 + g) * LANES);
                    *n = ChunkNoise { offset, scales };
                }
                let noise = &noise[..group.len()];
                rollout::rollout_group(&problem, nominal_v, nominal_w, noise, group);
                for (g, buf) in group.iter().enumerate() {
                    let c = c0 + g;
                    let lanes = buf.lanes(steps);
                    let mut total = [0.0f32; LANES];
                    for (ci, slot) in critics.iter().enumerate() {
                        let mut cost = [0.0f32; LANES];
                        if slot.enabled {
                            slot.critic.add_cost(&lanes, &reference, &mut cost);
                        }
                        let dst = &mut b.critic_costs[ci * local_n + c * LANES..][..LANES];
                        dst.copy_from_slice(&cost);
                        for (t, &x) in total.iter_mut().zip(&cost) {
                            *t += slot.weight * x;
                        }
                    }
                    b.totals[c * LANES..(c + 1) * LANES].copy_from_slice(&total);
                    let last = &lanes.hit[(steps - 1) * LANES..steps * LANES];
                    for (dst, &h) in b.clear[c * LANES..(c + 1) * LANES].iter_mut().zip(last) {
                        *dst = h == 0.0;
                    }
                }
                c0 += group.len();
            }
        });
        self.blocks = blocks;
    }

    /// Phase 2: gathers the totals and turns them into normalized importance weights.
    ///
    /// The footprint is a hard constraint: when some rollouts keep clear, the others weigh
    /// nothing, and the temperature and the best cost are those of the clear ones.
    fn update_weights(&mut self) -> Result<(), StopReason> {
        for b in &self.blocks {
            let first = b.first_chunk * LANES;
            self.totals[first..first + b.totals.len()].copy_from_slice(&b.totals);
            self.clear[first..first + b.clear.len()].copy_from_slice(&b.clear);
        }
        self.clear_count = self.clear.iter().filter(|&&c| c).count();
        if let Some((sample, &cost)) = self.totals.iter().enumerate().find(|(_, c)| !c.is_finite())
        {
            return Err(StopReason::CostNotFinite {
                sample,
                cost: f64::from(cost),
            });
        }
        let lambda = self.temperature();
        self.lambda_used = lambda;
        let only_clear = self.clear_count > 0;
        let min = self
            .totals
            .iter()
            .zip(&self.clear)
            .filter(|(_, ok)| **ok || !only_clear)
            .map(|(&c, _)| c)
            .fold(f32::INFINITY, f32::min);
        let inv_lambda = (1.0 / lambda) as f32;
        let mut sum = 0.0f64;
        for ((w, &c), &ok) in self.weights.iter_mut().zip(&self.totals).zip(&self.clear) {
            if only_clear && !ok {
                *w = 0.0;
                continue;
            }
            let x = (c - min) * inv_lambda;
            // Past e^-60 a weight is 0: it could not change the mean, and denormal weights would
            // make every product with them dozens of times slower.
            *w = if x < NEGLIGIBLE_EXPONENT {
                (-x).exp()
            } else {
                0.0
            };
            sum += f64::from(*w);
        }
        // The cheapest sample has weight 1 before normalizing, so the sum is at least 1.
        let inv = (1.0 / sum) as f32;
        for w in &mut self.weights {
            *w *= inv;
        }
        Ok(())
    }

    /// The temperature of this call's weights.
    ///
    /// `params.lambda` is relative: the temperature is `lambda · (mean − min)` of the sampled
    /// costs, so the weights keep their shape whatever the scale of the critics' weights, and a
    /// sample as costly as the average weighs `e^(−1/lambda)` of the best one. A spread of 0
    /// (every sample equal) gives equal weights.
    fn temperature(&self) -> f64 {
        let only_clear = self.clear_count > 0;
        let counted = || {
            self.totals
                .iter()
                .zip(&self.clear)
                .filter(move |(_, ok)| **ok || !only_clear)
                .map(|(&c, _)| c)
        };
        let min = counted().fold(f32::INFINITY, f32::min);
        let (sum, n) = counted().fold((0.0f64, 0usize), |(s, n), c| {
            (s + f64::from(c - min), n + 1)
        });
        let spread = sum / n.max(1) as f64;
        (self.params.lambda * spread).max(MIN_TEMPERATURE)
    }

    /// Phase 3 (parallel): the weighted mean of the sampled controls becomes the new sequence.
    ///
    /// Each block re-makes its chunks' controls from the noise and sums them per lane
    /// (vectorized); the lanes and blocks are added in a fixed order, so the result does not
    /// depend on the thread count. A chunk whose weights are all zero adds nothing and is skipped.
    fn weighted_mean(&mut self) {
        let mut blocks = std::mem::take(&mut self.blocks);
        let problem = self.problem();
        let (offsets, scales, weights) = (&self.offsets, &self.scales, &self.weights);
        let (nominal_v, nominal_w) = (&self.nominal_v, &self.nominal_omega);
        blocks.par_iter_mut().for_each(|b| {
            b.acc_v.fill([0.0; LANES]);
            b.acc_omega.fill([0.0; LANES]);
            for c in 0..b.chunks {
                let first = (b.first_chunk + c) * LANES;
                let mut w = [0.0f32; LANES];
                w.copy_from_slice(&weights[first..first + LANES]);
                if w.iter().all(|&x| x == 0.0) {
                    continue;
                }
                let (o, s) = lanes_of(offsets, scales, first);
                let (av, aw) = (&mut b.acc_v, &mut b.acc_omega);
                rollout::accumulate_chunk(&problem, nominal_v, nominal_w, o, &s, &w, av, aw);
            }
        });
        self.blocks = blocks;
        let steps = self.cfg.steps;
        for t in 0..steps {
            let (mut sv, mut sw) = (0.0f64, 0.0f64);
            for b in &self.blocks {
                for lane in 0..LANES {
                    sv += f64::from(b.acc_v[t][lane]);
                    sw += f64::from(b.acc_omega[t][lane]);
                }
            }
            self.next_v[t] = sv as f32;
            self.next_omega[t] = sw as f32;
        }
    }

    /// Rolls out the new sequence, scores it, picks the top K and fills the output.
    fn finish(&mut self, world_from_ego: &Pose2, out: &mut ControlOutput) {
        let steps = self.cfg.steps;
        let mut best = std::mem::take(&mut self.best);
        let problem = self.problem();
        rollout::sample_chunk(
            &problem,
            &self.next_v,
            &self.next_omega,
            0,
            &[0.0; LANES],
            &mut best.v,
            &mut best.omega,
        );
        best.propagate(&problem);
        self.best = best;
        out.clear_samples = self.clear_count;
        out.footprint = self.check_footprint();
        let lanes = self.best.lanes(steps);
        let reference = self.ref_view();
        let mut total = 0.0;
        for (slot, entry) in self.critics.iter().zip(&mut out.critics) {
            let mut cost = [0.0f32; LANES];
            if slot.enabled {
                slot.critic.add_cost(&lanes, &reference, &mut cost);
            }
            entry.cost = f64::from(slot.weight * cost[0]);
            total += entry.cost;
        }
        out.total_cost = total;
        // The sequence is clamped into the limits, so its first action is a valid command.
        out.command = Command {
            v_mps: f64::from(self.best.v[0]),
            omega_radps: f64::from(self.best.omega[0]),
        };
        out.best_path_world
            .push(world_from_ego.compose(&self.start_ego));
        for t in 0..steps {
            let i = t * LANES;
            let st = &self.best.states;
            let p = Pose2::new(f64::from(st.x[i]), f64::from(st.y[i]), f64::from(st.yaw[i]));
            out.best_path_world.push(world_from_ego.compose(&p));
        }
        out.effective_samples = 1.0
            / self
                .weights
                .iter()
                .map(|&w| f64::from(w) * f64::from(w))
                .sum::<f64>();
        out.temperature = self.lambda_used;
        self.top_k(world_from_ego, out);
    }

    /// The footprint check of the command: when the optimized sequence (the weighted mean, in
    /// `best`) touches an obstacle, the cheapest rollout that keeps clear replaces it, as the
    /// command and as the next call's warm start; when none keeps clear, the sequence keeps
    /// only its turning (speed 0), which a disc footprint always allows.
    fn check_footprint(&mut self) -> FootprintOutcome {
        let steps = self.cfg.steps;
        let touched = |b: &ChunkBuf| b.states.hit[(steps - 1) * LANES] != 0.0;
        if !touched(&self.best) {
            return FootprintOutcome::Clear;
        }
        let cheapest = (0..self.totals.len())
            .filter(|&i| self.clear[i])
            .min_by(|&a, &b| self.totals[a].total_cmp(&self.totals[b]));
        let mut best = std::mem::take(&mut self.best);
        let outcome = match cheapest {
            Some(idx) => {
                let problem = self.problem();
                let mut o = [0usize; LANES];
                let mut sc = [0.0f32; LANES];
                for lane in 0..LANES {
                    o[lane] = self.offsets[idx / LANES] as usize * LANES + idx % LANES;
                    sc[lane] = self.scales[idx];
                }
                rollout::sample_lanes(
                    &problem,
                    &self.nominal_v,
                    &self.nominal_omega,
                    &o,
                    &sc,
                    &mut best,
                );
                best.propagate(&problem);
                FootprintOutcome::CheapestClear
            }
            None => {
                best.v.fill(0.0);
                FootprintOutcome::TurnOnly
            }
        };
        if outcome == FootprintOutcome::TurnOnly {
            best.propagate(&self.problem());
        }
        for t in 0..steps {
            self.next_v[t] = best.v[t * LANES];
            self.next_omega[t] = best.omega[t * LANES];
        }
        self.best = best;
        outcome
    }

    /// The `top_k` cheapest rollouts, re-rolled in chunks of up to eight for display.
    fn top_k(&mut self, world_from_ego: &Pose2, out: &mut ControlOutput) {
        let k = self.cfg.top_k;
        out.rollouts_world.truncate(k);
        if k == 0 {
            return;
        }
        let totals = &self.totals;
        let cmp = |a: &u32, b: &u32| totals[*a as usize].total_cmp(&totals[*b as usize]);
        self.order.select_nth_unstable_by(k - 1, cmp);
        self.order[..k].sort_unstable_by(cmp);
        let mut buf = std::mem::take(&mut self.best);
        let problem = self.problem();
        let start = self.start_ego.transform_point([0.0, 0.0]);
        let start_world = world_from_ego.transform_point(start);
        for (g, group) in self.order[..k].chunks(LANES).enumerate() {
            let (mut o, mut s) = ([0usize; LANES], [0.0f32; LANES]);
            for lane in 0..LANES {
                let idx = group[lane.min(group.len() - 1)] as usize;
                o[lane] = self.offsets[idx / LANES] as usize * LANES + idx % LANES;
                s[lane] = self.scales[idx];
            }
            rollout::sample_lanes(
                &problem,
                &self.nominal_v,
                &self.nominal_omega,
                &o,
                &s,
                &mut buf,
            );
            buf.propagate(&problem);
            for (lane, &idx) in group.iter().enumerate() {
                let slot = g * LANES + lane;
                if slot == out.rollouts_world.len() {
                    out.rollouts_world.push(WeightedRollout::default());
                }
                let r = &mut out.rollouts_world[slot];
                r.weight = f64::from(self.weights[idx as usize]);
                r.cost = f64::from(self.totals[idx as usize]);
                r.path_world.clear();
                r.path_world.push(start_world);
                for t in 0..self.cfg.steps {
                    let i = t * LANES + lane;
                    let p = [f64::from(buf.states.x[i]), f64::from(buf.states.y[i])];
                    r.path_world.push(world_from_ego.transform_point(p));
                }
            }
        }
        self.best = buf;
    }
}

/// A critic's weight: the operator's parameter, or the fixed collision weight.
fn weight_of(cfg: &MppiConfig, params: &MppiParams, name: &str) -> f64 {
    if name == critics::Critic::name(&Collision) {
        cfg.collision_weight
    } else {
        params.weight_of(name)
    }
}

/// The noise row and the noise scales of the chunk of eight samples starting at `first`.
#[inline]
fn lanes_of(offsets: &[u32], scales: &[f32], first: usize) -> (u32, [f32; LANES]) {
    let mut s = [0.0f32; LANES];
    s.copy_from_slice(&scales[first..first + LANES]);
    (offsets[first / LANES], s)
}

/// Weights below `e^-NEGLIGIBLE_EXPONENT` (relative to the best sample's) are set to 0.
const NEGLIGIBLE_EXPONENT: f32 = 60.0;

/// The lowest temperature, for a set of samples whose costs are all equal.
const MIN_TEMPERATURE: f64 = 1e-9;

/// An interval shrunk by a margin on both sides, or its midpoint when too small.
fn inner(lo: f64, hi: f64, margin: f64) -> (f64, f64) {
    if hi - lo > 2.0 * margin {
        (lo + margin, hi - margin)
    } else {
        let mid = 0.5 * (lo + hi);
        (mid, mid)
    }
}

fn finite_or_zero(v: f64) -> f64 {
    if v.is_finite() { v } else { 0.0 }
}

#[cfg(test)]
impl Mppi {
    /// Test access: sample `k`'s controls and per-critic unweighted costs from the last call.
    pub(crate) fn debug_sample(&mut self, k: usize) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let problem = self.problem();
        let first = k / LANES * LANES;
        let (o, s) = lanes_of(&self.offsets, &self.scales, first);
        let mut buf = ChunkBuf::new(self.cfg.steps);
        let (nv, nw) = (&self.nominal_v, &self.nominal_omega);
        rollout::sample_chunk(&problem, nv, nw, o, &s, &mut buf.v, &mut buf.omega);
        let lane = k - first;
        let v = buf.v.iter().skip(lane).step_by(LANES).copied().collect();
        let w = buf
            .omega
            .iter()
            .skip(lane)
            .step_by(LANES)
            .copied()
            .collect();
        let block = self
            .blocks
            .iter()
            .find(|b| (b.first_chunk..b.first_chunk + b.chunks).contains(&(k / LANES)))
            .expect("every sample is in a block");
        let local_n = block.chunks * LANES;
        let local = k - block.first_chunk * LANES;
        let costs = (0..self.critics.len())
            .map(|c| block.critic_costs[c * local_n + local])
            .collect();
        (v, w, costs)
    }

    pub(crate) fn debug_state(&self) -> (&BevMap, Pose2, [f32; 2], RefView<'_>) {
        (
            &self.filtered,
            self.start_ego,
            self.start_cmd,
            self.ref_view(),
        )
    }
}
