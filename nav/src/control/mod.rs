//! The traversability-aware MPPI controller: the paper's MPC (eq. 3) solved by sampling.
//!
//! Each call samples `samples` smooth control sequences around the warm-started nominal one,
//! rolls them out through eq. (1) with μ and ν taken from the clearance-filtered BEV map (in the
//! map's ego frame), scores them with the [`critics`], and moves the nominal sequence to the
//! importance-weighted mean (temperature λ). The first action is the command.
//!
//! The hot path allocates nothing: every buffer lives in the [`Mppi`] workspace. Rollouts are
//! processed in chunks of [`critics::LANES`] (time-major, lanes innermost so the loops vectorize),
//! and fixed blocks of chunks are spread over rayon's threads or run on the caller's alone
//! ([`Threads`]), so the result does not depend on the thread count. The clock is the caller's: `now_ns` comes in, and timing is measured outside.

mod config;
pub mod critics;
mod footprint;
mod noise;
mod prepare;
mod rollout;
mod threads;
mod types;
mod weights;

#[cfg(test)]
mod closed_loop_tests;
#[cfg(test)]
mod reference_tests;

use crate::map::{BevMap, Clearance};
use crate::model::{Command, Pose2, wrap_angle};
pub use config::{MppiConfig, MppiParams};
use critics::{
    Collision, CriticCost, CriticSlot, LANES, PathHeading, PathPosition, RefView, Speed, Terminal,
    TractionMu, TractionNu, TurnRate,
};
use footprint::Footprint;
use noise::NoisePool;
use prepare::{Prepared, SeenMap};
use rollout::{Cell, ChunkBuf, ChunkNoise, Limits, MapView, Problem, clampf};
pub use threads::Threads;
pub use types::{
    ControlError, ControlInput, ControlOutput, FootprintOutcome, StopReason, WeightedRollout,
};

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
    /// The last map prepared, and what `filtered`, `cells` and `footprint` were made with.
    seen: SeenMap,
    prepared: Prepared,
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
    /// Where the blocks run.
    threads: Threads,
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
            seen: SeenMap::with_capacity(crate::map::BevGrid::PAPER.cells()),
            prepared: Prepared::default(),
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
            threads: Threads::Pool,
            cfg,
        })
    }

    /// Where the blocks run from the next call on (the result is the same either way).
    pub fn set_threads(&mut self, threads: Threads) {
        self.threads = threads;
    }

    pub fn threads(&self) -> Threads {
        self.threads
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
        self.prepare_map(&input.map.map, out)?;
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
        self.threads.for_each(&mut blocks, |b| {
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
                rollout::with_best_simd(rollout::RolloutGroup {
                    p: &problem,
                    nominal_v,
                    nominal_omega: nominal_w,
                    noise,
                    bufs: group,
                });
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
