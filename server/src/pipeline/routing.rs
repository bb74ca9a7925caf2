//! The route planner's side of the world: a mirror of the traversability memory, kept up to
//! date by patches, the planner's costs over it, and the route being followed.
//!
//! - Each replan is a [`Job`]: the memory's changes since the last one (a [`MemoryPatch`]), the
//!   costs' settings, the robot's pose and the waypoint. It gives a [`Done`]: the route, its
//!   `/plan/route` message and what the pipeline must do about it.
//! - With `--speed 0` (the headless runs and their tests) and on a live robot a job is done
//!   inline, in the tick that made it, so a headless run stays deterministic. In a paced sim run
//!   it goes to a thread of its own
//!   ("route planner", at [`crate::priority::PLANNER_NICE`]), so a fresh search (15–20 ms for 150 m) or a
//!   whole-grid costing (some 60 ms) never holds the control loop; its result is taken at the end
//!   of a later step. At most one job is in flight: a replan that falls due while one runs is
//!   skipped, and its changes travel with the next.
//! - The planner reads only its mirror, never the memory the pipeline writes, so nothing is
//!   shared between the threads but the messages.

use std::sync::mpsc;
use std::time::Instant;

use nav::memory::{MemoryPatch, RouteCostScratch, RouteCosts, WorldMemory};
use nav::model::Pose2;
use nav::route::{Planner, Route, RouteError};
use protocol::messages;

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
    /// The planner could not run (the robot or waypoint is off the memory's grid, or the
    /// planner's thread stopped): the controller drives the straight line.
    Unavailable(String),
}

/// One replan's input.
#[allow(missing_debug_implementations)] // A patch may hold megabytes of grid.
pub(super) struct Job {
    pub now_ns: u64,
    pub pose: Pose2,
    pub waypoint: usize,
    pub goal: [f64; 2],
    /// The memory's changes since the last job (`None`: nothing changed).
    pub patch: Option<MemoryPatch>,
    pub costs: RouteCosts,
    /// Forget the route being followed first (the mission's waypoints were set again).
    pub clear: bool,
    /// The world's route epoch when the job was made: a result of an older epoch is dropped.
    pub epoch: u64,
}

/// One replan's result.
#[derive(Debug, Clone)]
pub(super) struct Done {
    pub now_ns: u64,
    pub epoch: u64,
    pub waypoint: usize,
    pub outcome: Replan,
    pub message: messages::Route,
    pub route: Option<PlannedRoute>,
    /// The copy of the memory a whole patch replaced, for the next whole patch to reuse.
    pub spare: Option<Box<WorldMemory>>,
}

/// The mirror, the planner over it and the route being followed.
#[allow(missing_debug_implementations)] // Megabytes of grids.
pub(super) struct Routing {
    mirror: WorldMemory,
    costs: RouteCosts,
    scratch: RouteCostScratch,
    planner: Planner,
    /// The mirror's generation (grid position) the planner's grid matches.
    generation: u64,
    /// The memory's generation when it was made, until the planner's first costing: a memory
    /// that has not moved since holds unseen ground outside the changes it reports.
    pristine: Option<u64>,
    route: Option<PlannedRoute>,
    /// A copy of the mirror made with it, handed to the pipeline with the first result: the
    /// buffer the first whole patch then travels in.
    first_spare: Option<Box<WorldMemory>>,
}

impl Routing {
    /// A planner over `mirror`, a copy of the memory as it is now (a fresh memory: every cell
    /// unseen).
    pub fn new(mirror: WorldMemory, costs: RouteCosts) -> Self {
        // Every grid is made at its full size and resident now (on the planner's thread, when
        // it has one), so the first time the grid moves allocates and faults in nothing.
        Self {
            planner: fresh_planner(&mirror, &costs),
            pristine: Some(mirror.generation()),
            scratch: RouteCostScratch::for_grid(&mirror),
            first_spare: Some(Box::new(mirror.clone())),
            mirror,
            costs,
            generation: u64::MAX,
            route: None,
        }
    }

    /// Does one job: brings the mirror and the costs up to date, then replans.
    pub fn run(&mut self, mut job: Job) -> Done {
        let started = Instant::now();
        let (mut refused, mut spare) = (None, None);
        if let Some(patch) = job.patch.take() {
            let unseen = self.mirror.config().unseen;
            match self.mirror.apply_patch(patch) {
                Ok(replaced) => spare = replaced,
                Err(e) => refused = Some(e.to_string()),
            }
            // Unseen cells may have become cheaper: the search starts afresh.
            if self.mirror.config().unseen != unseen {
                self.generation = u64::MAX;
            }
        }
        if job.costs != self.costs {
            self.costs = job.costs;
            self.generation = u64::MAX;
        }
        if job.clear {
            self.route = None;
        }
        let (outcome, message) = match refused {
            // A patch the mirror refuses is a bug; the straight line is driven, and says so.
            Some(why) => {
                self.route = None;
                let message = format!("route planner: {why}");
                (
                    Replan::Unavailable(message.clone()),
                    unavailable(job.now_ns, job.waypoint, message),
                )
            }
            None => self.replan(&job, started),
        };
        Done {
            now_ns: job.now_ns,
            epoch: job.epoch,
            waypoint: job.waypoint,
            outcome,
            message,
            route: self.route.clone(),
            spare: spare.or_else(|| self.first_spare.take()),
        }
    }

    /// Brings the planner's costs up to date with the mirror.
    fn sync_costs(&mut self) {
        if self.generation != self.mirror.generation() {
            reset_planner(&mut self.planner, &self.mirror, &self.costs);
            self.generation = self.mirror.generation();
            let changes = self.mirror.take_changes();
            // The fresh planner already holds the cost of unseen ground, so a memory that has
            // not moved since it was made is costed where it changed (a few milliseconds, where
            // the whole grid takes some 60 ms: the first replan of every run).
            let rect = if self.pristine.take() == Some(self.generation) {
                changes
            } else {
                Some(self.mirror.whole())
            };
            if let Some(rect) = rect {
                self.cost(rect);
            }
            return;
        }
        if let Some(rect) = self.mirror.take_changes() {
            self.cost(rect);
        }
    }

    fn cost(&mut self, rect: nav::memory::CellRect) {
        let planner = &mut self.planner;
        let floor = self.costs.floor_s_per_m();
        self.mirror
            .route_costs(rect, &self.costs, &mut self.scratch, |ix, iy, c| {
                planner.set_cost(ix, iy, quantize(c, floor));
            });
    }

    /// Replans the route from the job's pose to its waypoint.
    fn replan(&mut self, job: &Job, started: Instant) -> (Replan, messages::Route) {
        let (pose, goal, index) = (job.pose, job.goal, job.waypoint);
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
            t_ns: job.now_ns,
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
        (outcome, msg)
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
}

/// The `/plan/route` message of a replan that could not run.
fn unavailable(now_ns: u64, waypoint: usize, message: String) -> messages::Route {
    messages::Route {
        t_ns: now_ns,
        status: "unavailable".into(),
        reason: Some(message),
        waypoint_index: Some(waypoint),
        points: Vec::new(),
        expected_time_s: None,
        length_m: None,
        nearest_reachable: None,
        replan_ms: 0.0,
        expansions: 0,
    }
}

/// Where replans are done: inline, or on the planner's thread.
#[allow(missing_debug_implementations)] // Megabytes of grids.
pub(super) enum Worker {
    Inline(Box<Routing>),
    Thread {
        jobs: mpsc::SyncSender<Job>,
        done: mpsc::Receiver<Done>,
        /// A job was sent and its result has not come back.
        busy: bool,
        /// Replans skipped because one was still running.
        skipped: u64,
    },
}

impl Worker {
    /// A worker planning with `costs` over a mirror of a memory as `make_mirror` makes it
    /// (the memory as it was made: a fresh memory is all unseen): on its own thread when
    /// `threaded`, else inline. On the thread the mirror and the planner are made there, so
    /// their megabytes (some 30 ms) do not hold the step that made the world. A thread that
    /// cannot be started leaves the work inline, which is only slower.
    pub fn new<F>(make_mirror: F, costs: RouteCosts, threaded: bool) -> anyhow::Result<Self>
    where
        F: Fn() -> anyhow::Result<WorldMemory> + Clone + Send + 'static,
    {
        if !threaded {
            return Ok(Self::Inline(Box::new(Routing::new(make_mirror()?, costs))));
        }
        let (jobs, job_rx) = mpsc::sync_channel::<Job>(1);
        let (done_tx, done) = mpsc::sync_channel::<Done>(1);
        let make = make_mirror.clone();
        let spawned = std::thread::Builder::new()
            .name("route planner".into())
            .spawn(move || {
                crate::priority::lower_this_thread(crate::priority::PLANNER_NICE);
                // The same memory was made on the pipeline's side first, so this cannot fail;
                // if it did, the thread would stop and every replan would say so.
                let Ok(mirror) = make() else {
                    return;
                };
                let mut routing = Routing::new(mirror, costs);
                while let Ok(job) = job_rx.recv() {
                    if done_tx.send(routing.run(job)).is_err() {
                        return;
                    }
                }
            });
        match spawned {
            Ok(_) => Ok(Self::Thread {
                jobs,
                done,
                busy: false,
                skipped: 0,
            }),
            Err(_) => Self::new(make_mirror, costs, false),
        }
    }

    /// Whether a job may be given now (none is in flight).
    pub fn ready(&mut self) -> bool {
        match self {
            Self::Inline(_) => true,
            Self::Thread { busy, skipped, .. } => {
                if *busy {
                    *skipped += 1;
                }
                !*busy
            }
        }
    }

    /// Gives a job: done at once inline (its result returned), else sent to the thread.
    pub fn give(&mut self, job: Job) -> Option<Done> {
        match self {
            Self::Inline(r) => Some(r.run(job)),
            Self::Thread { jobs, busy, .. } => {
                let (now_ns, epoch, waypoint) = (job.now_ns, job.epoch, job.waypoint);
                match jobs.try_send(job) {
                    Ok(()) => {
                        *busy = true;
                        None
                    }
                    Err(_) => Some(stopped(now_ns, epoch, waypoint)),
                }
            }
        }
    }

    /// The result of the job in flight, when it has come.
    pub fn poll(&mut self) -> Option<Done> {
        let Self::Thread { done, busy, .. } = self else {
            return None;
        };
        if !*busy {
            return None;
        }
        match done.try_recv() {
            Ok(d) => {
                *busy = false;
                Some(d)
            }
            Err(mpsc::TryRecvError::Empty) => None,
            Err(mpsc::TryRecvError::Disconnected) => {
                *busy = false;
                Some(stopped(0, u64::MAX, 0))
            }
        }
    }

    /// Replans skipped because the one before was still running.
    pub fn skipped(&self) -> u64 {
        match self {
            Self::Inline(_) => 0,
            Self::Thread { skipped, .. } => *skipped,
        }
    }
}

/// The result given when the planner's thread has stopped: the straight line, with the reason.
fn stopped(now_ns: u64, epoch: u64, waypoint: usize) -> Done {
    let message = "route planner: its thread stopped; driving the straight line".to_owned();
    Done {
        now_ns,
        epoch,
        waypoint,
        outcome: Replan::Unavailable(message.clone()),
        message: unavailable(now_ns, waypoint, message),
        route: None,
        spare: None,
    }
}

/// A planner over the memory's grid, every cell at the unseen cost, with the cost floor as the
/// heuristic's scale.
fn fresh_planner(memory: &WorldMemory, costs: &RouteCosts) -> Planner {
    let mut p = Planner::new(*memory.x(), *memory.y(), unseen_cost(memory, costs));
    p.set_cost_floor(costs.floor_s_per_m());
    p
}

/// Makes `planner` as [`fresh_planner`] makes one, in its own buffers (the grid moves every few
/// tens of metres; a new planner each time would allocate and free some 20 MB).
fn reset_planner(planner: &mut Planner, memory: &WorldMemory, costs: &RouteCosts) {
    planner.reset(*memory.x(), *memory.y(), unseen_cost(memory, costs));
    planner.set_cost_floor(costs.floor_s_per_m());
}

/// The planner's cost of a cell the memory has never seen.
fn unseen_cost(memory: &WorldMemory, costs: &RouteCosts) -> f32 {
    let (mu, nu) = memory.config().unseen.traction();
    quantize(
        costs.cost_s_per_m(mu, nu, f32::INFINITY, memory.config().cell_m),
        costs.floor_s_per_m(),
    )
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

#[cfg(test)]
#[path = "routing_tests.rs"]
mod tests;
