//! The world around the map: the traversability memory every map is fused into, and the route
//! planner over it.
//!
//! - The controller's map is the fresh map where the camera sees and the memory elsewhere, so a
//!   tree that has left the view is still avoided; its ν is the robot's (the quadruped's is 2.5
//!   times the wheeled robot's, whose terms the maps are in).
//! - Once a second the memory's changes become planner costs and the route to the active
//!   waypoint is repaired (a new waypoint is a fresh search); the controller follows the route
//!   instead of the straight line. No route pauses the mission with the place named.
//! - `/plan/route` carries each replan, `/world/grid` the memory decimated for light clients.

use std::time::Instant;

use nav::map::{BevGrid, BevMap, GridSpec, NU_MAX};
use nav::memory::{MemoryConfig, RouteCostScratch, RouteCosts, WorldMemory, ground_visibility};
use nav::model::Pose2;
use nav::route::{Planner, Route, RouteError};
use protocol::messages;

use super::Pipeline;
use crate::schemas;
use crate::sources::Frame;

/// The ground within this distance of the robot is where it stands: the memory's word there
/// gives way to the fresh map's.
const UNDER_ROBOT_M: f64 = 0.4;
/// How far the camera's view counts for the memory.
const VIEW_RANGE_M: f64 = 9.0;
/// Cost steps of the planner (relative): memory updates smaller than this do not reach it.
const COST_STEP: f32 = 0.05;
/// How far from a blocked start or goal the planner looks for a free cell.
const FREE_SEARCH_M: f64 = 1.5;
/// A new route replaces the one being followed only when it is quicker by this share (and
/// [`ROUTE_SWITCH_S`]); otherwise two nearly equal ways round an obstacle would flap at each
/// replan and the robot would dither between them.
const ROUTE_SWITCH_SHARE: f64 = 0.15;
const ROUTE_SWITCH_S: f64 = 3.0;
/// The step along a route at which its remaining cost is summed.
const ROUTE_STEP_M: f64 = 0.1;
/// The decimation of `/world/grid`: 5 memory cells of 0.2 m to a block of 1 m.
const WORLD_GRID_FACTOR: usize = 5;

/// The camera geometry a visibility mask was made for.
#[derive(Debug, Clone, PartialEq)]
struct CameraKey {
    width: u32,
    height: u32,
    intrinsics: [f64; 4],
    extrinsic: [f64; 7],
}

/// The latest route and what it leads to.
#[derive(Debug, Clone)]
pub(super) struct PlannedRoute {
    pub waypoint: usize,
    pub route: Route,
}

/// What one replan found.
#[derive(Debug, Clone)]
pub(super) enum Replan {
    Planned,
    /// No route exists: the message names the waypoint and the nearest reachable place.
    NoRoute(String),
    /// The planner could not run (the robot or waypoint is off the memory's grid): the
    /// controller drives the straight line.
    Unavailable(String),
}

/// The memory, the planner and their scratch.
#[allow(missing_debug_implementations)] // Megabytes of grids.
pub(super) struct World {
    memory: WorldMemory,
    costs: RouteCosts,
    scratch: RouteCostScratch,
    planner: Planner,
    /// The memory generation (grid position) the planner's grid matches.
    generation: u64,
    /// The memory's generation when it was made, until the planner's first costing: a memory
    /// that has not moved since holds unseen ground outside the changes it reports.
    pristine: Option<u64>,
    visibility: Option<(CameraKey, Vec<f32>)>,
    composed: BevMap,
    nu_scale: f32,
    pub route: Option<PlannedRoute>,
    pub last_replan: Option<messages::Route>,
}

impl World {
    /// An empty world centred on `centre` for a robot whose ν is `nu_scale` times the maps'.
    pub fn new(centre: [f64; 2], nu_scale: f64, cruise_mps: f64) -> anyhow::Result<Self> {
        let memory = WorldMemory::new(MemoryConfig::DEFAULT, centre)?;
        let costs = RouteCosts {
            cruise_mps,
            nu_scale,
            ..RouteCosts::DEFAULT
        };
        let planner = fresh_planner(&memory, &costs);
        let pristine = Some(memory.generation());
        Ok(Self {
            pristine,
            memory,
            costs,
            scratch: RouteCostScratch::default(),
            planner,
            generation: u64::MAX,
            visibility: None,
            composed: BevMap::filled(BevGrid::PAPER, 0.0, 0.0),
            nu_scale: nu_scale as f32,
            route: None,
            last_replan: None,
        })
    }

    /// The camera's view of the ground in the BEV grid (cached per camera geometry).
    pub fn visibility(&mut self, f: &Frame, grid: &BevGrid) -> &[f32] {
        let (t, q) = f.base_from_camera;
        let key = CameraKey {
            width: f.width,
            height: f.height,
            intrinsics: f.intrinsics,
            extrinsic: [t[0], t[1], t[2], q[0], q[1], q[2], q[3]],
        };
        let stale = self.visibility.as_ref().is_none_or(|(k, _)| *k != key);
        if stale {
            let [fx, fy, cx, cy] = f.intrinsics;
            let k = nav::perceive::Intrinsics { fx, fy, cx, cy };
            let mask = ground_visibility(
                grid,
                &k,
                f.width as usize,
                f.height as usize,
                &f.rigid_base_from_camera(),
                VIEW_RANGE_M,
            );
            self.visibility = Some((key, mask));
        }
        self.visibility.as_ref().map_or(&[], |(_, m)| m.as_slice())
    }

    /// Fuses a map taken at `pose` (seen where `visibility` says, all of it for `None`) and
    /// returns the controller's map: the fresh map where the camera sees, the memory elsewhere,
    /// ν in the robot's terms.
    pub fn fuse(
        &mut self,
        raw: &BevMap,
        pose: Pose2,
        visibility: Option<&[f32]>,
    ) -> Result<BevMap, String> {
        self.memory
            .follow([pose.x_m, pose.y_m])
            .map_err(|e| e.to_string())?;
        self.memory
            .fuse(raw, pose, visibility)
            .map_err(|e| e.to_string())?;
        let grid = *raw.grid();
        self.memory
            .compose_local(&grid, pose, Some((raw, visibility)), &mut self.composed)
            .map_err(|e| e.to_string())?;
        // The robot stands where it is, so there is no obstacle under it, whatever the memory
        // says: one remembered there was fused at a wrong pose (an estimate that ran on while
        // GNSS was silent, say). Such cells read as unseen ground here and are forgotten.
        let below = self.costs.obstacle_below_mu;
        let (unseen_mu, unseen_nu) = self.memory.config().unseen.traction();
        for iy in 0..grid.ny() {
            for ix in 0..grid.nx() {
                let [x, y] = grid.centre_m(ix, iy);
                if x.hypot(y) <= UNDER_ROBOT_M && self.composed.cell(ix, iy).0 < below {
                    self.composed.set(ix, iy, unseen_mu, unseen_nu);
                }
            }
        }
        self.memory
            .forget_obstacles_near([pose.x_m, pose.y_m], UNDER_ROBOT_M, below);
        let mut out = self.composed.clone();
        if (self.nu_scale - 1.0).abs() > f32::EPSILON {
            let nu: Vec<f32> = out
                .nu()
                .iter()
                .map(|v| (v * self.nu_scale).min(NU_MAX))
                .collect();
            out = BevMap::from_channels(grid, out.mu().to_vec(), nu).map_err(|e| e.to_string())?;
        }
        Ok(out)
    }

    /// Corrects the memory under the robot with the traction it measured (the RHE's μ, ν in
    /// the robot's terms).
    pub fn correct(&mut self, pose: Pose2, mu: f64, nu: f64) {
        let nu_map = nu / f64::from(self.nu_scale);
        self.memory
            .correct_driven([pose.x_m, pose.y_m], mu, nu_map, 0.3);
    }

    /// Sets how unseen ground reads; a change re-costs the grid (and the planner starts afresh,
    /// as unseen cells may become cheaper).
    pub fn set_unseen(&mut self, unseen: nav::memory::Unseen) {
        if self.memory.config().unseen != unseen {
            self.memory.set_unseen(unseen);
            self.generation = u64::MAX;
        }
    }

    /// Sets the robot's ν relative to the maps' (1 for the sim's truth, which is already in
    /// the robot's terms).
    pub fn set_nu_scale(&mut self, nu_scale: f64) {
        if (f64::from(self.nu_scale) - nu_scale).abs() > f64::EPSILON {
            self.nu_scale = nu_scale as f32;
            self.costs.nu_scale = nu_scale;
            self.generation = u64::MAX;
        }
    }

    /// Sets what μ counts as an obstacle (by perception mode); a change re-costs the grid.
    pub fn set_obstacle_below_mu(&mut self, mu: f32) {
        if (self.costs.obstacle_below_mu - mu).abs() > f32::EPSILON {
            self.costs.obstacle_below_mu = mu;
            self.generation = u64::MAX;
        }
    }

    /// Brings the planner's costs up to date with the memory.
    fn sync_costs(&mut self) {
        if self.generation != self.memory.generation() {
            self.planner = fresh_planner(&self.memory, &self.costs);
            self.generation = self.memory.generation();
            let changes = self.memory.take_changes();
            // The fresh planner already holds the cost of unseen ground, so a memory that has
            // not moved since it was made is costed where it changed (a few milliseconds, where
            // the whole grid takes some 60 ms: the first replan of every run).
            let rect = if self.pristine.take() == Some(self.generation) {
                changes
            } else {
                Some(self.memory.whole())
            };
            let planner = &mut self.planner;
            let floor = self.costs.floor_s_per_m();
            if let Some(rect) = rect {
                self.memory
                    .route_costs(rect, &self.costs, &mut self.scratch, |ix, iy, c| {
                        planner.set_cost(ix, iy, quantize(c, floor));
                    });
            }
            return;
        }
        if let Some(rect) = self.memory.take_changes() {
            let planner = &mut self.planner;
            let floor = self.costs.floor_s_per_m();
            self.memory
                .route_costs(rect, &self.costs, &mut self.scratch, |ix, iy, c| {
                    planner.set_cost(ix, iy, quantize(c, floor));
                });
        }
    }

    /// Replans the route from `pose` to waypoint `index` at `goal`.
    pub fn replan(&mut self, now_ns: u64, pose: Pose2, index: usize, goal: [f64; 2]) -> Replan {
        let started = Instant::now();
        self.sync_costs();
        let start = self.free_near([pose.x_m, pose.y_m]);
        // A waypoint beyond the memory's grid is planned to the grid's edge toward it; the
        // grid follows the robot, so the rest of the way is planned as it comes in.
        let goal_free = self.free_near(self.within_grid(goal));
        let result = match (start, goal_free) {
            (Some(s), Some(g)) => self.planner.plan(s, g),
            (None, _) => Err(RouteError::Blocked {
                what: "start",
                x_m: pose.x_m,
                y_m: pose.y_m,
            }),
            (_, None) => Err(RouteError::Blocked {
                what: "goal",
                x_m: goal[0],
                y_m: goal[1],
            }),
        };
        let replan_ms = started.elapsed().as_secs_f64() * 1e3;
        let mut msg = messages::Route {
            t_ns: now_ns,
            status: "planned".into(),
            reason: None,
            waypoint_index: Some(index),
            points: Vec::new(),
            expected_time_s: None,
            length_m: None,
            nearest_reachable: None,
            replan_ms,
            expansions: 0,
        };
        // Keep following the old route while it is still open and nearly as quick.
        let result = match (result, self.route.as_ref()) {
            (Ok(new), Some(old)) if old.waypoint == index => {
                match self.remaining_cost_s(&old.route.points_world, [pose.x_m, pose.y_m]) {
                    Some(old_s)
                        if old_s
                            <= new.expected_time_s * (1.0 + ROUTE_SWITCH_SHARE)
                                + ROUTE_SWITCH_S =>
                    {
                        Ok(Route {
                            expected_time_s: old_s,
                            expansions: new.expansions,
                            ..old.route.clone()
                        })
                    }
                    _ => Ok(new),
                }
            }
            (r, _) => r,
        };
        let outcome = match result {
            Ok(route) => {
                msg.points = route.points_world.clone();
                msg.expected_time_s = Some(route.expected_time_s);
                msg.length_m = Some(route.length_m);
                msg.expansions = route.expansions as u64;
                self.route = Some(PlannedRoute {
                    waypoint: index,
                    route,
                });
                Replan::Planned
            }
            Err(RouteError::NoRoute { nearest_m, .. }) => {
                let message = format!(
                    "no route to waypoint {index} at ({:.1}, {:.1}) m: the nearest reachable \
                     place is ({:.1}, {:.1}) m",
                    goal[0], goal[1], nearest_m[0], nearest_m[1]
                );
                msg.status = "no_route".into();
                msg.reason = Some(message.clone());
                msg.nearest_reachable = Some(nearest_m);
                self.route = None;
                Replan::NoRoute(message)
            }
            Err(e) => {
                let message = format!("route planner: {e}");
                msg.status = "unavailable".into();
                msg.reason = Some(message.clone());
                self.route = None;
                Replan::Unavailable(message)
            }
        };
        self.last_replan = Some(msg);
        outcome
    }

    /// The route to waypoint `index`, if the last replan found one.
    pub fn route_to(&self, index: usize) -> Option<&Route> {
        self.route
            .as_ref()
            .filter(|r| r.waypoint == index)
            .map(|r| &r.route)
    }

    /// Forgets the route (the mission ended or changed).
    pub fn clear_route(&mut self) {
        self.route = None;
    }

    /// The time along `route` from its point nearest `from` to its end under the planner's
    /// current costs; `None` when it now crosses a blocked cell or leaves the grid.
    fn remaining_cost_s(&self, route: &[[f64; 2]], from: [f64; 2]) -> Option<f64> {
        let nearest = route
            .iter()
            .enumerate()
            .map(|(i, p)| (i, (p[0] - from[0]).hypot(p[1] - from[1])))
            .min_by(|a, b| a.1.total_cmp(&b.1))?
            .0;
        let (x, y) = (self.planner.x(), self.planner.y());
        let mut total = 0.0;
        for w in route[nearest..].windows(2) {
            let (a, b) = (w[0], w[1]);
            let len = (b[0] - a[0]).hypot(b[1] - a[1]);
            let n = (len / ROUTE_STEP_M).ceil().max(1.0) as usize;
            for k in 0..n {
                let f = (k as f64 + 0.5) / n as f64;
                let p = [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])];
                let c = self.planner.cost(x.index_of(p[0])?, y.index_of(p[1])?);
                if !c.is_finite() {
                    return None;
                }
                total += f64::from(c) * len / n as f64;
            }
        }
        Some(total)
    }

    /// `p` moved into the planner's grid (1 m inside its edge) along the line from the grid's
    /// centre, when it lies outside.
    fn within_grid(&self, p: [f64; 2]) -> [f64; 2] {
        let (x, y) = (self.planner.x(), self.planner.y());
        let c = [0.5 * (x.min_m + x.max_m), 0.5 * (y.min_m + y.max_m)];
        let half = [
            0.5 * (x.max_m - x.min_m) - 1.0,
            0.5 * (y.max_m - y.min_m) - 1.0,
        ];
        let d = [p[0] - c[0], p[1] - c[1]];
        let over = (d[0].abs() / half[0]).max(d[1].abs() / half[1]);
        if over <= 1.0 || !over.is_finite() {
            return p;
        }
        [c[0] + d[0] / over, c[1] + d[1] / over]
    }

    /// The cell centre nearest to `p` whose cost is finite, within [`FREE_SEARCH_M`].
    fn free_near(&self, p: [f64; 2]) -> Option<[f64; 2]> {
        let (x, y) = (self.planner.x(), self.planner.y());
        let (cx, cy) = (x.index_of(p[0])?, y.index_of(p[1])?);
        if self.planner.cost(cx, cy).is_finite() {
            return Some(p);
        }
        let reach = (FREE_SEARCH_M / x.cell_m).ceil() as i64;
        let mut best: Option<(f64, [f64; 2])> = None;
        for dy in -reach..=reach {
            for dx in -reach..=reach {
                let (ix, iy) = (cx as i64 + dx, cy as i64 + dy);
                if ix < 0 || iy < 0 || ix >= x.len() as i64 || iy >= y.len() as i64 {
                    continue;
                }
                let (ix, iy) = (ix as usize, iy as usize);
                if !self.planner.cost(ix, iy).is_finite() {
                    continue;
                }
                let c = [x.centre_m(ix), y.centre_m(iy)];
                let d = (c[0] - p[0]).hypot(c[1] - p[1]);
                if d <= FREE_SEARCH_M && best.is_none_or(|(b, _)| d < b) {
                    best = Some((d, c));
                }
            }
        }
        best.map(|(_, c)| c)
    }

    /// `/world/grid`: the memory decimated for light clients.
    pub fn grid_message(&self, now_ns: u64) -> bytes::Bytes {
        let (cx, cy, mu, conf) = self.memory.decimated(WORLD_GRID_FACTOR);
        let (x, y) = (self.memory.x(), self.memory.y());
        let block = x.cell_m * WORLD_GRID_FACTOR as f64;
        let axis = |a: &GridSpec, n: usize| GridSpec {
            min_m: a.min_m,
            max_m: a.min_m + n as f64 * block,
            cell_m: block,
        };
        let grid = BevGrid {
            x: axis(x, cx),
            y: axis(y, cy),
        };
        let to_f32 = |b: &[u8]| b.iter().map(|&v| f32::from(v) / 255.0).collect::<Vec<_>>();
        let g = schemas::float_grid(
            now_ns,
            "world",
            schemas::pose(x.min_m, y.min_m, 0.0),
            &grid,
            &[("mu", &to_f32(&mu)), ("confidence", &to_f32(&conf))],
        );
        schemas::encode_proto(&g)
    }
}

/// A planner over the memory's grid, every cell at the unseen cost, with the cost floor as the
/// heuristic's scale.
fn fresh_planner(memory: &WorldMemory, costs: &RouteCosts) -> Planner {
    let (mu, nu) = memory.config().unseen.traction();
    let unseen = quantize(
        costs.cost_s_per_m(mu, nu, f32::INFINITY, memory.config().cell_m),
        costs.floor_s_per_m(),
    );
    let mut p = Planner::new(*memory.x(), *memory.y(), unseen);
    p.set_cost_floor(costs.floor_s_per_m());
    p
}

/// A cost rounded up to the next of the planner's relative steps above `floor` (so it never
/// falls below the heuristic's floor), infinite staying infinite.
fn quantize(cost: f32, floor: f32) -> f32 {
    if !cost.is_finite() {
        return f32::INFINITY;
    }
    let ratio = (cost / floor).max(1.0);
    let steps = (ratio.ln() / COST_STEP.ln_1p()).ceil();
    floor * (steps * COST_STEP.ln_1p()).exp()
}

impl Pipeline {
    /// Replans the route to the active waypoint (1 Hz while a mission runs) and publishes it;
    /// no route pauses the mission.
    pub(super) fn tick_route(&mut self, now: u64) {
        use nav::mission::MissionStatus;
        if self.status() != MissionStatus::Running {
            return;
        }
        let Some(pose) = self.pose() else {
            return;
        };
        let Some((index, goal)) = self.mission.as_ref().and_then(|m| m.active_waypoint()) else {
            return;
        };
        let Some(world) = self.world.as_mut() else {
            return;
        };
        let outcome = world.replan(now, pose, index, goal);
        if let Some(msg) = world.last_replan.clone() {
            self.emit(self.ch.plan_route, now, schemas::encode_json(&msg));
        }
        match outcome {
            Replan::Planned => self.route_note = None,
            Replan::NoRoute(message) => self.pause(&message),
            Replan::Unavailable(message) => self.route_note = Some(message),
        }
    }

    /// Publishes `/world/grid` (every 5 s).
    pub(super) fn tick_world(&mut self, now: u64) {
        if let Some(w) = self.world.as_ref() {
            let bytes = w.grid_message(now);
            self.emit_grid(self.ch.world_grid, now, bytes, 1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The first costing of a memory that has not moved covers only what changed; it must give
    /// the planner the costs a whole-grid costing gives.
    #[test]
    fn the_first_costing_of_a_fresh_world_equals_a_whole_grid_costing() {
        let world = || {
            let mut w = World::new([3.0, -2.0], 1.0, 0.7).expect("world");
            let mut map = BevMap::filled(BevGrid::PAPER, 0.8, 0.9);
            for (ix, iy) in [(10, 40), (11, 40), (30, 5), (49, 99)] {
                map.set(ix, iy, 0.05, 0.1);
            }
            w.set_obstacle_below_mu(0.3);
            let pose = Pose2 {
                x_m: 4.0,
                y_m: -1.5,
                yaw_rad: 0.7,
            };
            w.fuse(&map, pose, None).expect("fuse");
            w.fuse(&map, Pose2 { x_m: 6.0, ..pose }, None)
                .expect("fuse");
            w
        };
        let mut quick = world();
        quick.sync_costs();
        let mut whole = world();
        whole.pristine = None;
        whole.sync_costs();
        let (q, w) = (quick.planner.costs(), whole.planner.costs());
        assert_eq!(q.len(), w.len());
        let differ = q
            .iter()
            .zip(w)
            .filter(|(a, b)| a.to_bits() != b.to_bits())
            .count();
        assert_eq!(differ, 0, "{differ} of {} cells differ", q.len());
        assert!(
            q.iter().any(|c| c.is_infinite()),
            "the obstacles are costed"
        );
    }

    #[test]
    fn quantized_costs_never_fall_below_the_floor_and_keep_their_order() {
        let floor = 1.0 / 0.7;
        let mut last = 0.0;
        for i in 0..200 {
            let c = floor * (1.0 + i as f32 * 0.037);
            let q = quantize(c, floor);
            assert!(
                q >= c * 0.9999 && q <= c * (1.0 + COST_STEP) * 1.0001,
                "{c} -> {q}"
            );
            assert!(q >= last);
            last = q;
        }
        assert!(quantize(floor, floor) >= floor);
        assert!(quantize(f32::INFINITY, floor).is_infinite());
    }
}
