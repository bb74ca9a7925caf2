//! The global route planner: the quickest 8-connected path over a world-frame cost grid, repaired
//! incrementally when cells change.
//!
//! Every cell holds a cost in seconds per metre (the time it takes to cross a metre of it), so
//! mud is slow rather than forbidden; `f32::INFINITY` blocks a cell. Moving between two
//! neighbouring cells costs the move's length times the mean of the two cells' costs, and a
//! diagonal move is only allowed when both cells beside it are free, so a route never cuts a
//! blocked corner.
//!
//! The search is D* Lite (Koenig & Likhachev, 2002) in its optimized form. It searches from the
//! goal towards the robot, so the start may move between calls: the heuristic's offset `km` grows
//! by the distance the start moved, and only the cells whose costs changed, and what their change
//! affects, are searched again. A different goal starts a fresh search. The heuristic is the
//! octile distance times the lowest cost in the grid when the search started, or the floor set
//! with [`Planner::set_cost_floor`] when that is lower; setting a cell below it restarts the
//! search on the next call, so the heuristic never overestimates.
//!
//! The priority queue is a binary heap with lazy deletion: each queued cell carries a stamp, and a
//! heap entry whose stamp is no longer its cell's is skipped when it reaches the top. Nothing is
//! allocated per expanded cell beyond the heap's own growth.

use crate::map::GridSpec;
use std::cmp::Ordering;
use std::collections::BinaryHeap;

#[cfg(test)]
mod tests;

/// A planned route.
#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    /// Cell centres from the start's cell to the goal's, world frame, in metres. Points in the
    /// middle of a straight run of moves are dropped, so consecutive points are joined by moves in
    /// one direction and the polyline stays within the cells the search chose.
    pub points_world: Vec<[f64; 2]>,
    /// The route's cost: the time it takes to drive, in seconds.
    pub expected_time_s: f64,
    /// The route's length, in metres.
    pub length_m: f64,
    /// The number of cells this call expanded (taken from the queue and made consistent).
    pub expansions: usize,
}

/// Why a route could not be planned or a cost grid was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RouteError {
    #[error("the {what} ({x_m}, {y_m}) is outside the planner's grid")]
    OutsideGrid {
        what: &'static str,
        x_m: f64,
        y_m: f64,
    },
    #[error("the {what} ({x_m}, {y_m}) is in a blocked cell")]
    Blocked {
        what: &'static str,
        x_m: f64,
        y_m: f64,
    },
    #[error(
        "no route to ({:.1}, {:.1}): the nearest reachable place is ({:.1}, {:.1})",
        .goal[0], .goal[1], .nearest_m[0], .nearest_m[1]
    )]
    NoRoute { goal: [f64; 2], nearest_m: [f64; 2] },
    #[error("the cost grid has {got} cells, the planner's grid has {want}")]
    WrongLength { got: usize, want: usize },
    #[error("cell {index} costs {value} s/m: a cost must be positive (+inf or NaN blocks a cell)")]
    BadCost { index: usize, value: f32 },
}

/// The eight moves, as (dx, dy) in cells: the four orthogonal ones first, then the diagonals.
const MOVES: [(isize, isize); 8] = [
    (1, 0),
    (-1, 0),
    (0, 1),
    (0, -1),
    (1, 1),
    (1, -1),
    (-1, 1),
    (-1, -1),
];

/// When more cells than this fraction of the grid are changed between two calls, the next call
/// searches afresh instead of repairing: a fresh search is then cheaper, and the change list stays
/// bounded.
const MAX_CHANGED_FRACTION: usize = 8;

/// The heuristic is shrunk by this relative margin so that rounding can never make it overestimate.
const HEURISTIC_MARGIN: f64 = 1.0 - 1e-9;

/// One queue entry: a cell and its key at the time it was queued.
#[derive(Debug, Clone, Copy)]
struct Entry {
    k1_s: f64,
    k2_s: f64,
    node: usize,
    stamp: u32,
}

impl PartialEq for Entry {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}

impl Eq for Entry {}

impl PartialOrd for Entry {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Entry {
    /// Reversed, so that the max-heap pops the smallest key first.
    fn cmp(&self, other: &Self) -> Ordering {
        other
            .k1_s
            .total_cmp(&self.k1_s)
            .then(other.k2_s.total_cmp(&self.k2_s))
    }
}

/// Whether key `a` sorts before key `b` (lexicographic order).
fn key_less(a: [f64; 2], b: [f64; 2]) -> bool {
    a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])) == Ordering::Less
}

/// The search's state of one cell.
#[derive(Debug, Clone, Copy)]
struct Node {
    /// The cost of the best route found from the cell to the goal, in seconds.
    g_s: f64,
    /// The one-step lookahead of `g_s`: the best over the cell's neighbours of move plus `g_s`.
    rhs_s: f64,
    /// The stamp of the cell's current heap entry.
    stamp: u32,
    /// Whether the cell is in the queue (then its valid entry is the one with its stamp).
    queued: bool,
}

impl Node {
    /// A cell the search has not reached.
    const UNSEEN: Self = Self {
        g_s: f64::INFINITY,
        rhs_s: f64::INFINITY,
        stamp: 0,
        queued: false,
    };
}

/// The state of the search towards one goal.
#[derive(Debug, Clone, Copy)]
struct Search {
    goal: usize,
    /// The start cell of the last call, from which `km` is advanced, and its column and row
    /// (the heuristic measures from them).
    last_start: usize,
    start_ix: usize,
    start_iy: usize,
    /// D* Lite's key offset: the heuristic distance the start has moved since the search began.
    km_s: f64,
    /// The heuristic's cost per metre: a lower bound of every cell's cost.
    h_s_per_m: f64,
}

/// The incremental route planner over one cost grid.
pub struct Planner {
    x: GridSpec,
    y: GridSpec,
    nx: usize,
    ny: usize,
    /// The length of each move in [`MOVES`], in metres.
    move_m: [f64; 8],
    cost_s_per_m: Vec<f32>,
    /// The search's state of each cell, kept together so that a visit touches one cache line.
    nodes: Vec<Node>,
    queued_count: usize,
    heap: BinaryHeap<Entry>,
    search: Option<Search>,
    /// Cells whose cost changed since the last call, for the repair; may hold repeats.
    changed: Vec<usize>,
    /// Whether the next call must search afresh even for the same goal.
    restart: bool,
    /// A fixed lower bound of every cost, used as the heuristic's scale when set.
    floor_s_per_m: Option<f32>,
    /// [`Planner::nearest_reachable`]'s flood fill, kept between calls.
    reach_seen: Vec<bool>,
    reach_stack: Vec<usize>,
}

impl std::fmt::Debug for Planner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Planner")
            .field("x", &self.x)
            .field("y", &self.y)
            .field("search", &self.search)
            .field("queued", &self.queued_count)
            .field("changed", &self.changed.len())
            .field("restart", &self.restart)
            .field("floor_s_per_m", &self.floor_s_per_m)
            .finish_non_exhaustive()
    }
}

/// A cost as the planner stores it: a positive finite cost, or `f32::INFINITY` for a blocked cell
/// (which is what every value that is not a positive number becomes).
fn normalized(cost_s_per_m: f32) -> f32 {
    if cost_s_per_m > 0.0 {
        cost_s_per_m
    } else {
        f32::INFINITY
    }
}

impl Planner {
    /// A planner over the grid with axes `x` and `y` ([`GridSpec`]: world frame, cell centres at
    /// `min + (i + ½)·cell`, row-major with x fastest: `index = iy·nx + ix`). Every cell starts
    /// with the cost `initial_s_per_m`; a value that is not positive (or NaN) blocks them all.
    pub fn new(x: GridSpec, y: GridSpec, initial_s_per_m: f32) -> Self {
        let mut planner = Self {
            x,
            y,
            nx: 0,
            ny: 0,
            move_m: [0.0; 8],
            cost_s_per_m: Vec::new(),
            nodes: Vec::new(),
            queued_count: 0,
            heap: BinaryHeap::new(),
            search: None,
            changed: Vec::new(),
            restart: true,
            floor_s_per_m: None,
            reach_seen: Vec::new(),
            reach_stack: Vec::new(),
        };
        planner.reset(x, y, initial_s_per_m);
        planner
    }

    /// Makes this planner as [`Planner::new`] makes one (no search, no cost floor), reusing its
    /// buffers: a grid that moves every few tens of metres then allocates nothing.
    pub fn reset(&mut self, x: GridSpec, y: GridSpec, initial_s_per_m: f32) {
        let (nx, ny) = (x.len(), y.len());
        let n = nx * ny;
        let diagonal_m = x.cell_m.hypot(y.cell_m);
        self.move_m = MOVES.map(|(dx, dy)| match (dx, dy) {
            (_, 0) => x.cell_m,
            (0, _) => y.cell_m,
            _ => diagonal_m,
        });
        (self.x, self.y, self.nx, self.ny) = (x, y, nx, ny);
        self.cost_s_per_m.clear();
        self.cost_s_per_m.resize(n, normalized(initial_s_per_m));
        self.nodes.clear();
        self.nodes.resize(n, Node::UNSEEN);
        self.queued_count = 0;
        self.heap.clear();
        self.search = None;
        self.changed.clear();
        self.restart = true;
        self.floor_s_per_m = None;
    }

    /// The grid's x axis.
    pub fn x(&self) -> &GridSpec {
        &self.x
    }

    /// The grid's y axis.
    pub fn y(&self) -> &GridSpec {
        &self.y
    }

    /// Sets a fixed lower bound of every cost the caller will set, in seconds per metre. The
    /// heuristic then uses it (or the grid's lowest cost, when that is lower), so lowering a cell
    /// to any value at or above it never restarts the search. A value that is not positive and
    /// finite removes the floor. It takes effect at the next fresh search, which this forces.
    pub fn set_cost_floor(&mut self, floor_s_per_m: f32) {
        self.floor_s_per_m =
            (floor_s_per_m.is_finite() && floor_s_per_m > 0.0).then_some(floor_s_per_m);
        self.restart = true;
    }

    /// The cost of cell (`ix`, `iy`) in seconds per metre; `f32::INFINITY` for a blocked cell or
    /// one outside the grid.
    pub fn cost(&self, ix: usize, iy: usize) -> f32 {
        if ix < self.nx && iy < self.ny {
            self.cost_s_per_m[iy * self.nx + ix]
        } else {
            f32::INFINITY
        }
    }

    /// The whole grid's costs, row-major with x fastest.
    pub fn costs(&self) -> &[f32] {
        &self.cost_s_per_m
    }

    /// Sets the cost of cell (`ix`, `iy`) in seconds per metre, and records the change for the
    /// next call's repair (nothing when the cost is unchanged). `f32::INFINITY` blocks the cell;
    /// so does any value that is not a positive number, since this call cannot refuse it and an
    /// invalid cost must never make a cell cheaper. A cell outside the grid is ignored.
    pub fn set_cost(&mut self, ix: usize, iy: usize, cost_s_per_m: f32) {
        if ix >= self.nx || iy >= self.ny {
            return;
        }
        let node = iy * self.nx + ix;
        let cost_s_per_m = normalized(cost_s_per_m);
        if self.cost_s_per_m[node].to_bits() == cost_s_per_m.to_bits() {
            return;
        }
        self.cost_s_per_m[node] = cost_s_per_m;
        if self.restart {
            return;
        }
        if let Some(search) = &self.search
            && f64::from(cost_s_per_m) < search.h_s_per_m
        {
            // The heuristic would overestimate through this cell: only a fresh search with a
            // lower scale is admissible.
            self.restart = true;
            self.changed.clear();
            return;
        }
        if self.changed.len() >= self.cost_s_per_m.len() / MAX_CHANGED_FRACTION {
            self.restart = true;
            self.changed.clear();
            return;
        }
        self.changed.push(node);
    }

    /// Replaces the whole grid's costs (row-major, x fastest); the next call searches afresh.
    /// `f32::INFINITY` and NaN block a cell; a cost of zero or below, or a grid of the wrong
    /// length, is refused and changes nothing.
    pub fn set_costs(&mut self, costs_s_per_m: &[f32]) -> Result<(), RouteError> {
        if costs_s_per_m.len() != self.cost_s_per_m.len() {
            return Err(RouteError::WrongLength {
                got: costs_s_per_m.len(),
                want: self.cost_s_per_m.len(),
            });
        }
        if let Some((index, &value)) = costs_s_per_m.iter().enumerate().find(|(_, c)| **c <= 0.0) {
            return Err(RouteError::BadCost { index, value });
        }
        for (to, &from) in self.cost_s_per_m.iter_mut().zip(costs_s_per_m) {
            *to = normalized(from);
        }
        self.restart = true;
        self.changed.clear();
        Ok(())
    }

    /// Plans the quickest route from `start_world` to `goal_world` (world frame, metres). When the
    /// goal is in the same cell as the last call's, the previous search is repaired: only the
    /// cells whose costs changed since, and what they affect between the goal and the start, are
    /// searched again, and the start may have moved. A new goal starts a fresh search.
    pub fn plan(
        &mut self,
        start_world: [f64; 2],
        goal_world: [f64; 2],
    ) -> Result<Route, RouteError> {
        let start = self.free_cell("start", start_world)?;
        let goal = self.free_cell("goal", goal_world)?;
        let mut expansions = match self.search {
            Some(search) if !self.restart && search.goal == goal => {
                self.repair(start);
                self.compute(start)
            }
            _ => {
                self.begin(goal, start);
                self.compute(start)
            }
        };
        if !self.nodes[start].rhs_s.is_finite() {
            return Err(RouteError::NoRoute {
                goal: goal_world,
                nearest_m: self.nearest_reachable(start, goal),
            });
        }
        if let Some(route) = self.trace(start, goal, expansions) {
            return Ok(route);
        }
        // Following the best successors should always reach the goal; should rounding ever leave
        // a loop, a fresh search gives consistent values again.
        self.begin(goal, start);
        expansions += self.compute(start);
        self.trace(start, goal, expansions)
            .ok_or(RouteError::NoRoute {
                goal: goal_world,
                nearest_m: self.centre(start),
            })
    }

    /// The cell holding a point, refused when outside the grid or blocked.
    fn free_cell(&self, what: &'static str, p: [f64; 2]) -> Result<usize, RouteError> {
        let [x_m, y_m] = p;
        let (Some(ix), Some(iy)) = (self.x.index_of(x_m), self.y.index_of(y_m)) else {
            return Err(RouteError::OutsideGrid { what, x_m, y_m });
        };
        let node = iy * self.nx + ix;
        if self.cost_s_per_m[node].is_infinite() {
            return Err(RouteError::Blocked { what, x_m, y_m });
        }
        Ok(node)
    }

    /// The centre of a cell in the world frame.
    fn centre(&self, node: usize) -> [f64; 2] {
        [
            self.x.centre_m(node % self.nx),
            self.y.centre_m(node / self.nx),
        ]
    }

    /// The neighbour of cell (`ix`, `iy`) by move `m` and the move's cost in seconds
    /// (`f64::INFINITY` when either cell is blocked or a diagonal would cut a blocked corner), or
    /// `None` outside the grid.
    #[inline]
    fn step(&self, ix: usize, iy: usize, m: usize) -> Option<(usize, f64)> {
        let (dx, dy) = MOVES[m];
        let jx = ix.checked_add_signed(dx).filter(|&j| j < self.nx)?;
        let jy = iy.checked_add_signed(dy).filter(|&j| j < self.ny)?;
        let from = self.cost_s_per_m[iy * self.nx + ix];
        let to = self.cost_s_per_m[jy * self.nx + jx];
        let node = jy * self.nx + jx;
        if dx != 0
            && dy != 0
            && (self.cost_s_per_m[iy * self.nx + jx].is_infinite()
                || self.cost_s_per_m[jy * self.nx + ix].is_infinite())
        {
            return Some((node, f64::INFINITY));
        }
        let cost_s = self.move_m[m] * 0.5 * (f64::from(from) + f64::from(to));
        Some((node, cost_s))
    }

    /// The admissible, consistent heuristic between two cells `dx` columns and `dy` rows apart:
    /// the octile distance (the shortest 8-connected path on an empty grid) times the search's
    /// lowest cost per metre.
    #[inline]
    fn heuristic_s(&self, dx: usize, dy: usize, h_s_per_m: f64) -> f64 {
        let (dx, dy) = (dx as f64, dy as f64);
        let diagonals = dx.min(dy);
        let straight_m = if dx > dy {
            (dx - dy) * self.x.cell_m
        } else {
            (dy - dx) * self.y.cell_m
        };
        (diagonals * self.move_m[4] + straight_m) * h_s_per_m * HEURISTIC_MARGIN
    }

    /// D* Lite's key of a cell for the search's current start.
    #[inline]
    fn key(&self, node: usize, search: &Search) -> [f64; 2] {
        let best_s = self.nodes[node].g_s.min(self.nodes[node].rhs_s);
        if best_s.is_infinite() {
            return [f64::INFINITY, f64::INFINITY];
        }
        let (ix, iy) = (node % self.nx, node / self.nx);
        let h_s = self.heuristic_s(
            ix.abs_diff(search.start_ix),
            iy.abs_diff(search.start_iy),
            search.h_s_per_m,
        );
        [best_s + h_s + search.km_s, best_s]
    }

    /// The lookahead of a cell: the best move plus the neighbour's cost to go.
    fn lookahead_s(&self, node: usize) -> f64 {
        let (ix, iy) = (node % self.nx, node / self.nx);
        let mut best_s = f64::INFINITY;
        for m in 0..MOVES.len() {
            if let Some((next, move_s)) = self.step(ix, iy, m) {
                best_s = best_s.min(move_s + self.nodes[next].g_s);
            }
        }
        best_s
    }

    /// Queues a cell with its key, replacing any entry it had.
    fn push(&mut self, node: usize, key: [f64; 2]) {
        if !self.nodes[node].queued {
            self.nodes[node].queued = true;
            self.queued_count += 1;
        }
        self.nodes[node].stamp = self.nodes[node].stamp.wrapping_add(1);
        self.heap.push(Entry {
            k1_s: key[0],
            k2_s: key[1],
            node,
            stamp: self.nodes[node].stamp,
        });
        if self.heap.len() > 4 * self.queued_count + 4096 {
            // Drop the stale entries so the heap stays proportional to the queue.
            let nodes = &self.nodes;
            self.heap
                .retain(|e| nodes[e.node].queued && nodes[e.node].stamp == e.stamp);
        }
    }

    /// Takes a cell out of the queue (its entries become stale).
    fn unqueue(&mut self, node: usize) {
        if self.nodes[node].queued {
            self.nodes[node].queued = false;
            self.queued_count -= 1;
        }
    }

    /// The valid entry at the top of the queue, dropping stale ones on the way.
    fn top(&mut self) -> Option<Entry> {
        while let Some(&e) = self.heap.peek() {
            if self.nodes[e.node].queued && self.nodes[e.node].stamp == e.stamp {
                return Some(e);
            }
            self.heap.pop();
        }
        None
    }

    /// D* Lite's UpdateVertex, given that the cell's lookahead is already up to date: queues the
    /// cell when it is inconsistent and takes it out when it is consistent.
    // Reason: consistency is exact equality in D* Lite; both values come from the same sums.
    #[allow(clippy::float_cmp)]
    fn update_vertex(&mut self, node: usize, search: &Search) {
        if self.nodes[node].g_s != self.nodes[node].rhs_s {
            let key = self.key(node, search);
            self.push(node, key);
        } else {
            self.unqueue(node);
        }
    }

    /// Starts a fresh search towards `goal`.
    fn begin(&mut self, goal: usize, start: usize) {
        // The heap is emptied below, so the stamps need no reset.
        for node in &mut self.nodes {
            (node.g_s, node.rhs_s, node.queued) = (f64::INFINITY, f64::INFINITY, false);
        }
        self.queued_count = 0;
        self.heap.clear();
        self.changed.clear();
        self.restart = false;
        let lowest_s_per_m = self
            .cost_s_per_m
            .iter()
            .copied()
            .filter(|c| c.is_finite())
            .fold(f32::INFINITY, f32::min);
        let h_s_per_m = match self.floor_s_per_m {
            Some(floor) => floor.min(lowest_s_per_m),
            None => lowest_s_per_m,
        };
        let search = Search {
            goal,
            last_start: start,
            start_ix: start % self.nx,
            start_iy: start / self.nx,
            km_s: 0.0,
            // An all-blocked grid has no finite cost; the start or goal check refuses it first,
            // but the heuristic stays finite regardless.
            h_s_per_m: if h_s_per_m.is_finite() {
                f64::from(h_s_per_m)
            } else {
                0.0
            },
        };
        self.search = Some(search);
        self.nodes[goal].rhs_s = 0.0;
        let key = self.key(goal, &search);
        self.push(goal, key);
    }

    /// Brings the search up to date with a moved start and the cells changed since the last call.
    fn repair(&mut self, start: usize) {
        let Some(mut search) = self.search else {
            return;
        };
        let (ix, iy) = (start % self.nx, start / self.nx);
        search.km_s += self.heuristic_s(
            ix.abs_diff(search.start_ix),
            iy.abs_diff(search.start_iy),
            search.h_s_per_m,
        );
        (search.last_start, search.start_ix, search.start_iy) = (start, ix, iy);
        self.search = Some(search);
        let changed = std::mem::take(&mut self.changed);
        for &cell in &changed {
            // A cell's cost enters the moves into and out of it, and the diagonals round its
            // corners: the lookaheads of the cell and of its eight neighbours are recomputed.
            let (ix, iy) = (cell % self.nx, cell / self.nx);
            for (dx, dy) in std::iter::once((0, 0)).chain(MOVES) {
                let jx = ix.checked_add_signed(dx).filter(|&j| j < self.nx);
                let jy = iy.checked_add_signed(dy).filter(|&j| j < self.ny);
                let (Some(jx), Some(jy)) = (jx, jy) else {
                    continue;
                };
                let node = jy * self.nx + jx;
                if node != search.goal {
                    self.nodes[node].rhs_s = self.lookahead_s(node);
                    self.update_vertex(node, &search);
                }
            }
        }
        self.changed = changed;
        self.changed.clear();
    }

    /// D* Lite's ComputeShortestPath; returns the number of cells expanded.
    // Reason: whether a neighbour's lookahead came through the expanded cell is an exact test in
    // D* Lite; the lookahead was computed by the same sum.
    #[allow(clippy::float_cmp)]
    fn compute(&mut self, start: usize) -> usize {
        let Some(search) = self.search else {
            return 0;
        };
        let mut expansions = 0;
        while let Some(top) = self.top() {
            let k_old = [top.k1_s, top.k2_s];
            if !key_less(k_old, self.key(start, &search))
                && self.nodes[start].rhs_s <= self.nodes[start].g_s
            {
                break;
            }
            let u = top.node;
            self.heap.pop();
            self.unqueue(u);
            let k_new = self.key(u, &search);
            if key_less(k_old, k_new) {
                self.push(u, k_new);
                continue;
            }
            expansions += 1;
            let (ix, iy) = (u % self.nx, u / self.nx);
            if self.nodes[u].g_s > self.nodes[u].rhs_s {
                // Overconsistent: the cell's cost to go is now known; its neighbours may improve.
                let g_u = self.nodes[u].rhs_s;
                self.nodes[u].g_s = g_u;
                for m in 0..MOVES.len() {
                    let Some((s, move_s)) = self.step(ix, iy, m) else {
                        continue;
                    };
                    let via_u_s = move_s + g_u;
                    if s != search.goal && via_u_s < self.nodes[s].rhs_s {
                        self.nodes[s].rhs_s = via_u_s;
                        self.update_vertex(s, &search);
                    }
                }
            } else {
                // Underconsistent: the cell's cost to go rose; the neighbours that relied on it
                // look again, and so does the cell itself.
                let g_old = self.nodes[u].g_s;
                self.nodes[u].g_s = f64::INFINITY;
                for m in 0..MOVES.len() {
                    let Some((s, move_s)) = self.step(ix, iy, m) else {
                        continue;
                    };
                    if s != search.goal
                        && move_s.is_finite()
                        && self.nodes[s].rhs_s == move_s + g_old
                    {
                        self.nodes[s].rhs_s = self.lookahead_s(s);
                        self.update_vertex(s, &search);
                    }
                }
                self.update_vertex(u, &search);
            }
        }
        expansions
    }

    /// Follows the best successors from the start to the goal; `None` if that would loop.
    fn trace(&self, start: usize, goal: usize, expansions: usize) -> Option<Route> {
        let mut points_world = vec![self.centre(start)];
        let (mut expected_time_s, mut length_m) = (0.0, 0.0);
        let mut node = start;
        let mut last_move = None;
        for _ in 0..self.cost_s_per_m.len() {
            if node == goal {
                return Some(Route {
                    points_world,
                    expected_time_s,
                    length_m,
                    expansions,
                });
            }
            let (ix, iy) = (node % self.nx, node / self.nx);
            let mut best: Option<(usize, usize, f64, f64)> = None;
            for m in 0..MOVES.len() {
                let Some((next, move_s)) = self.step(ix, iy, m) else {
                    continue;
                };
                let total_s = move_s + self.nodes[next].g_s;
                if total_s.is_finite() && best.is_none_or(|(_, _, _, t)| total_s < t) {
                    best = Some((m, next, move_s, total_s));
                }
            }
            let (m, next, move_s, _) = best?;
            expected_time_s += move_s;
            length_m += self.move_m[m];
            let centre = self.centre(next);
            match points_world.last_mut() {
                Some(last) if last_move == Some(m) => *last = centre,
                _ => points_world.push(centre),
            }
            last_move = Some(m);
            node = next;
        }
        None
    }

    /// The centre of the cell reachable from `start` that is nearest to the goal (straight-line
    /// distance): the place to show the operator when there is no route.
    fn nearest_reachable(&mut self, start: usize, goal: usize) -> [f64; 2] {
        let goal_m = self.centre(goal);
        let distance_m = |p: &Self, node: usize| {
            let [x, y] = p.centre(node);
            (x - goal_m[0]).hypot(y - goal_m[1])
        };
        let (mut seen, mut stack) = (
            std::mem::take(&mut self.reach_seen),
            std::mem::take(&mut self.reach_stack),
        );
        seen.clear();
        seen.resize(self.cost_s_per_m.len(), false);
        stack.clear();
        stack.push(start);
        seen[start] = true;
        let (mut nearest, mut nearest_m) = (start, distance_m(self, start));
        while let Some(node) = stack.pop() {
            let d_m = distance_m(self, node);
            if d_m < nearest_m {
                (nearest, nearest_m) = (node, d_m);
            }
            let (ix, iy) = (node % self.nx, node / self.nx);
            for m in 0..MOVES.len() {
                if let Some((next, move_s)) = self.step(ix, iy, m)
                    && move_s.is_finite()
                    && !seen[next]
                {
                    seen[next] = true;
                    stack.push(next);
                }
            }
        }
        (self.reach_seen, self.reach_stack) = (seen, stack);
        self.centre(nearest)
    }
}
