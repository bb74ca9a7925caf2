//! The world around the map: the traversability memory every map is fused into, and the route
//! planner over it.
//!
//! - The controller's map is the fresh map where the camera sees and the memory elsewhere, so a
//!   tree that has left the view is still avoided; its ν is the robot's (the quadruped's is 2.5
//!   times the wheeled robot's, whose terms the maps are in).
//! - Once a second the memory's changes become planner costs and the route to the active
//!   waypoint is repaired (a new waypoint is a fresh search); the controller follows the route
//!   instead of the straight line. No route pauses the mission with the place named. The planner
//!   works on a mirror of the memory (`routing`), on a thread of its own in paced sim runs.
//! - `/plan/route` carries each replan, `/world/grid` the memory decimated for light clients.

use nav::map::{BevGrid, BevMap, GridSpec, NU_MAX};
use nav::memory::{MemoryConfig, RouteCosts, WorldMemory, ground_visibility};
use nav::model::Pose2;
use nav::route::Route;
use protocol::messages;

use super::Pipeline;
use super::routing::{Done, Job, PlannedRoute, Replan, Worker};
use crate::schemas;
use crate::sources::Frame;

/// The ground within this distance of the robot is where it stands: the memory's word there
/// gives way to the fresh map's.
const UNDER_ROBOT_M: f64 = 0.4;
/// How far the camera's view counts for the memory.
const VIEW_RANGE_M: f64 = 9.0;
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

/// The memory, the route planner's worker and the latest route it gave.
#[allow(missing_debug_implementations)] // Megabytes of grids.
pub(super) struct World {
    memory: WorldMemory,
    /// The costs' settings, sent with each replan (fusion uses their obstacle threshold too).
    costs: RouteCosts,
    worker: Worker,
    /// The memory generation the planner's mirror has (what the last patch brought it).
    mirror_generation: u64,
    /// Bumped when the route is cleared: a replan made before is dropped when it comes.
    epoch: u64,
    /// The route was cleared since the last replan was given: the planner forgets its own.
    clear_pending: bool,
    visibility: Option<(CameraKey, Vec<f32>)>,
    composed: BevMap,
    nu_scale: f32,
    pub route: Option<PlannedRoute>,
    pub last_replan: Option<messages::Route>,
    /// A copy of the memory the planner's mirror gave back, for the next whole patch.
    spare: Option<Box<WorldMemory>>,
}

impl World {
    /// An empty world centred on `centre` for a robot whose ν is `nu_scale` times the maps';
    /// its planner works on a thread of its own when `threaded` (a paced sim run).
    pub fn new(
        centre: [f64; 2],
        nu_scale: f64,
        cruise_mps: f64,
        threaded: bool,
    ) -> anyhow::Result<Self> {
        let make = move || Ok(WorldMemory::new(MemoryConfig::DEFAULT, centre)?);
        let memory = make()?;
        let costs = RouteCosts {
            cruise_mps,
            nu_scale,
            ..RouteCosts::DEFAULT
        };
        Ok(Self {
            worker: Worker::new(make, costs, threaded)?,
            mirror_generation: memory.generation(),
            memory,
            costs,
            epoch: 0,
            clear_pending: false,
            visibility: None,
            composed: BevMap::filled(BevGrid::PAPER, 0.0, 0.0),
            nu_scale: nu_scale as f32,
            route: None,
            last_replan: None,
            spare: None,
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
    /// as unseen cells may become cheaper) with the next replan.
    pub fn set_unseen(&mut self, unseen: nav::memory::Unseen) {
        self.memory.set_unseen(unseen);
    }

    /// Sets the robot's ν relative to the maps' (1 for the sim's truth, which is already in
    /// the robot's terms).
    pub fn set_nu_scale(&mut self, nu_scale: f64) {
        if (f64::from(self.nu_scale) - nu_scale).abs() > f64::EPSILON {
            self.nu_scale = nu_scale as f32;
            self.costs.nu_scale = nu_scale;
        }
    }

    /// Sets what μ counts as an obstacle (by perception mode); a change re-costs the grid with
    /// the next replan.
    pub fn set_obstacle_below_mu(&mut self, mu: f32) {
        if (self.costs.obstacle_below_mu - mu).abs() > f32::EPSILON {
            self.costs.obstacle_below_mu = mu;
        }
    }

    /// Gives the planner a replan from `pose` to waypoint `index` at `goal`, with the memory's
    /// changes since the last one. Returns its result when it was done inline; on the planner's
    /// thread it comes from [`World::poll_replan`]. Nothing is given while a replan is still
    /// running: the changes wait for the next.
    pub fn replan(
        &mut self,
        now_ns: u64,
        pose: Pose2,
        index: usize,
        goal: [f64; 2],
    ) -> Option<Done> {
        if !self.worker.ready() {
            return None;
        }
        let job = Job {
            now_ns,
            pose,
            waypoint: index,
            goal,
            patch: self
                .memory
                .take_patch(self.mirror_generation, &mut self.spare),
            costs: self.costs,
            clear: std::mem::take(&mut self.clear_pending),
            epoch: self.epoch,
        };
        self.mirror_generation = self.memory.generation();
        self.worker.give(job)
    }

    /// The result of the replan on the planner's thread, when it has come.
    pub fn poll_replan(&mut self) -> Option<Done> {
        self.worker.poll()
    }

    /// Takes a replan's result as the latest route; `false` (and nothing taken but the memory's
    /// copy it brought back) when the route was cleared after the replan was given.
    pub fn accept(&mut self, done: &mut Done) -> bool {
        if let Some(spare) = done.spare.take() {
            self.spare = Some(spare);
        }
        if done.epoch != self.epoch && done.epoch != u64::MAX {
            return false;
        }
        self.route.clone_from(&done.route);
        self.last_replan = Some(done.message.clone());
        true
    }

    /// Replans skipped because the one before was still running on the planner's thread.
    pub fn replans_skipped(&self) -> u64 {
        self.worker.skipped()
    }

    /// The route to waypoint `index`, if the last replan found one.
    pub fn route_to(&self, index: usize) -> Option<&Route> {
        self.route
            .as_ref()
            .filter(|r| r.waypoint == index)
            .map(|r| &r.route)
    }

    /// Forgets the route (the mission's waypoints were set again), here and, with the next
    /// replan, in the planner; a replan given before is dropped when it comes.
    pub fn clear_route(&mut self) {
        self.route = None;
        self.epoch += 1;
        self.clear_pending = true;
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
        if let Some(done) = world.replan(now, pose, index, goal) {
            self.take_replan(done);
        }
    }

    /// Takes the result of a replan done on the planner's thread, when one has come (each
    /// step).
    pub(super) fn poll_replan(&mut self) {
        if let Some(done) = self.world.as_mut().and_then(World::poll_replan) {
            self.take_replan(done);
        }
    }

    /// Publishes a replan's route and acts on it. A result that comes after the mission moved on
    /// (another waypoint, a pause, new waypoints) is shown but changes nothing.
    fn take_replan(&mut self, mut done: Done) {
        use nav::mission::MissionStatus;
        let Some(world) = self.world.as_mut() else {
            return;
        };
        if !world.accept(&mut done) {
            return;
        }
        self.emit(
            self.ch.plan_route,
            done.now_ns,
            schemas::encode_json(&done.message),
        );
        let current = self.status() == MissionStatus::Running
            && (self.mission.as_ref().and_then(|m| m.active_waypoint()))
                .is_some_and(|(i, _)| i == done.waypoint);
        match done.outcome {
            Replan::Planned => self.route_note = None,
            Replan::NoRoute(message) if current => self.pause(&message),
            Replan::NoRoute(_) => {}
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

    fn pose(x_m: f64, y_m: f64) -> Pose2 {
        Pose2 {
            x_m,
            y_m,
            yaw_rad: 0.0,
        }
    }

    /// A world that has seen a free map with a wall across the way east of the start.
    fn world(threaded: bool) -> World {
        let mut w = World::new([0.0, 0.0], 1.0, 0.7, threaded).expect("world");
        let mut map = BevMap::filled(BevGrid::PAPER, 0.9, 0.9);
        for iy in 20..80 {
            map.set(30, iy, 0.0, 0.0);
        }
        w.fuse(&map, pose(0.0, 0.0), None).expect("fuse");
        w
    }

    /// Waits for the planner's thread to give its result back.
    fn wait(w: &mut World) -> Done {
        let t0 = std::time::Instant::now();
        loop {
            if let Some(d) = w.poll_replan() {
                return d;
            }
            assert!(
                t0.elapsed().as_secs() < 30,
                "the planner's thread never answered"
            );
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
    }

    #[test]
    fn a_replan_on_the_planners_thread_gives_the_route_an_inline_replan_gives() {
        let goal = [15.0, 0.0];
        let mut inline = world(false);
        let mut a = inline
            .replan(1, pose(0.0, 0.0), 0, goal)
            .expect("done inline");
        let mut threaded = world(true);
        assert!(threaded.replan(1, pose(0.0, 0.0), 0, goal).is_none());
        let mut b = wait(&mut threaded);
        assert!(matches!(a.outcome, Replan::Planned), "{:?}", a.outcome);
        assert!(matches!(b.outcome, Replan::Planned), "{:?}", b.outcome);
        assert!(inline.accept(&mut a) && threaded.accept(&mut b));
        let (ra, rb) = (
            inline.route_to(0).expect("route"),
            threaded.route_to(0).expect("route"),
        );
        assert_eq!(ra.points_world, rb.points_world);
        assert_eq!(ra.expected_time_s.to_bits(), rb.expected_time_s.to_bits());
        // The wall is in the way: the route goes round it.
        assert!(
            ra.points_world.iter().any(|p| p[1].abs() > 3.0),
            "{:?}",
            ra.points_world
        );
    }

    #[test]
    fn a_replan_due_while_one_runs_is_skipped_and_its_changes_go_with_the_next() {
        let goal = [15.0, 0.0];
        let mut w = world(true);
        assert!(w.replan(1, pose(0.0, 0.0), 0, goal).is_none());
        // The way round the wall's south end is closed while the planner works.
        let mut map = BevMap::filled(BevGrid::PAPER, 0.9, 0.9);
        for iy in 0..100 {
            map.set(30, iy, 0.0, 0.0);
        }
        w.fuse(&map, pose(0.0, 0.0), None).expect("fuse");
        // Until the result is taken, another replan is not given.
        assert!(w.replan(2, pose(0.0, 0.0), 0, goal).is_none());
        let first = wait(&mut w);
        assert_eq!(first.now_ns, 1);
        assert!(w.replans_skipped() <= 1);
        assert!(w.replan(3, pose(0.0, 0.0), 0, goal).is_none());
        let second = wait(&mut w);
        assert_eq!(second.now_ns, 3);
        // An inline world given the same maps and the replans that ran plans the same route.
        let mut inline = world(false);
        let _ = inline.replan(1, pose(0.0, 0.0), 0, goal).expect("inline");
        inline.fuse(&map, pose(0.0, 0.0), None).expect("fuse");
        let same = inline.replan(3, pose(0.0, 0.0), 0, goal).expect("inline");
        assert_eq!(
            second.route.map(|r| r.route.points_world),
            same.route.map(|r| r.route.points_world)
        );
    }

    #[test]
    fn a_replan_given_before_the_route_was_cleared_is_dropped_when_it_comes() {
        let mut w = world(true);
        assert!(w.replan(1, pose(0.0, 0.0), 0, [15.0, 0.0]).is_none());
        w.clear_route();
        let mut done = wait(&mut w);
        assert!(!w.accept(&mut done));
        assert!(w.route_to(0).is_none() && w.last_replan.is_none());
        // The next replan is of the new epoch, and the planner forgot its route first.
        assert!(w.replan(2, pose(0.0, 0.0), 0, [0.0, 15.0]).is_none());
        let mut done = wait(&mut w);
        assert!(w.accept(&mut done));
        assert!(w.route_to(0).is_some());
    }
}
