//! `wayfaster bench plan-route`: the global route planner on a 1000×1000 grid of 0.2 m cells
//! with random obstacles (rectangles and discs) and mud, a 150 m route, timed from scratch (a
//! fresh search) and as a repair after a local change near the robot with the start moved on.

use anyhow::Context;
use nav::map::GridSpec;
use nav::route::{Planner, Route};
use rand::{Rng, SeedableRng};
use std::time::Instant;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Cells per side of the square grid (0.2 m cells).
    #[arg(long, default_value_t = 1000)]
    cells: usize,
    /// Straight-line distance from the start to the goal, in metres.
    #[arg(long, default_value_t = 150.0)]
    route_m: f64,
    /// Obstacles (half rectangles, half discs) and as many mud patches.
    #[arg(long, default_value_t = 400)]
    obstacles: usize,
    /// Number of timed runs of each kind.
    #[arg(long, default_value_t = 21)]
    runs: usize,
    /// How far ahead along the route the changed 2 m × 2 m block lies, in metres.
    #[arg(long, default_value_t = 6.0)]
    change_ahead_m: f64,
    /// Seed of the random world.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

/// The cost of open ground, in seconds per metre (a robot at 1 m/s).
const OPEN_S_PER_M: f32 = 1.0;
/// The side of the square block changed before each replan, in cells (2 m).
const CHANGE_CELLS: usize = 10;

/// A random world: open ground, mud patches at 3 to 5 times its cost, and blocked rectangles and
/// discs; the start's and goal's surroundings are left open.
fn world(args: &Args, start_m: [f64; 2], goal_m: [f64; 2]) -> Vec<f32> {
    let n = args.cells;
    let cell_m = 0.2;
    let side_m = n as f64 * cell_m;
    let mut rng = rand_pcg::Pcg64::seed_from_u64(args.seed);
    let mut costs = vec![OPEN_S_PER_M; n * n];
    let paint = |costs: &mut [f32], inside: &dyn Fn(f64, f64) -> bool, bounds: [f64; 4], cost| {
        let [x0, y0, x1, y1] = bounds.map(|m| (m / cell_m).clamp(0.0, n as f64) as usize);
        for iy in y0..y1 {
            for ix in x0..x1 {
                let (x, y) = ((ix as f64 + 0.5) * cell_m, (iy as f64 + 0.5) * cell_m);
                if inside(x, y) {
                    costs[iy * n + ix] = cost;
                }
            }
        }
    };
    for k in 0..2 * args.obstacles {
        let (cx, cy) = (rng.random_range(0.0..side_m), rng.random_range(0.0..side_m));
        let is_mud = k % 2 == 0;
        let cost = if is_mud {
            OPEN_S_PER_M * rng.random_range(3.0..5.0)
        } else {
            f32::INFINITY
        };
        let size_m = if is_mud {
            rng.random_range(1.0..5.0)
        } else {
            rng.random_range(0.5..4.0)
        };
        if rng.random_bool(0.5) {
            let (hw, hh) = (size_m, rng.random_range(0.2..1.0) * size_m);
            let inside = |_: f64, _: f64| true;
            paint(
                &mut costs,
                &inside,
                [cx - hw, cy - hh, cx + hw, cy + hh],
                cost,
            );
        } else {
            let inside = |x: f64, y: f64| (x - cx).hypot(y - cy) < size_m;
            let b = [cx - size_m, cy - size_m, cx + size_m, cy + size_m];
            paint(&mut costs, &inside, b, cost);
        }
    }
    for [px, py] in [start_m, goal_m] {
        let inside = |x: f64, y: f64| (x - px).hypot(y - py) < 3.0;
        paint(
            &mut costs,
            &inside,
            [px - 3.0, py - 3.0, px + 3.0, py + 3.0],
            OPEN_S_PER_M,
        );
    }
    costs
}

/// The point `ahead_m` along a route from its start (its end when the route is shorter).
fn along(route: &Route, ahead_m: f64) -> [f64; 2] {
    let mut left_m = ahead_m;
    for leg in route.points_world.windows(2) {
        let (a, b) = (leg[0], leg[1]);
        let leg_m = (b[0] - a[0]).hypot(b[1] - a[1]);
        if left_m <= leg_m && leg_m > 0.0 {
            let t = left_m / leg_m;
            return [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
        }
        left_m -= leg_m;
    }
    route.points_world.last().copied().unwrap_or([0.0, 0.0])
}

/// The median of a set of counts.
fn median_count(counts: &mut [usize]) -> usize {
    counts.sort_unstable();
    counts.get(counts.len() / 2).copied().unwrap_or(0)
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    anyhow::ensure!(args.runs > 0, "--runs must be at least 1");
    let side_m = args.cells as f64 * 0.2;
    anyhow::ensure!(
        args.route_m > 0.0 && args.route_m < side_m - 10.0,
        "--route-m must fit in the {side_m} m grid with 5 m to spare each side"
    );
    anyhow::ensure!(
        args.change_ahead_m.is_finite() && args.change_ahead_m >= 2.0,
        "--change-ahead-m must be at least 2 m, so the changed block misses the robot"
    );
    let axis = GridSpec::new(0.0, side_m, 0.2)?;
    // The route runs mostly along x with a slight slant, centred in the grid.
    let (dx_m, dy_m) = (
        args.route_m * 0.98,
        args.route_m * (1.0f64 - 0.98 * 0.98).sqrt(),
    );
    let centre_m = side_m / 2.0;
    let start_m = [centre_m - dx_m / 2.0, centre_m - dy_m / 2.0];
    let goal_m = [centre_m + dx_m / 2.0, centre_m + dy_m / 2.0];
    let costs = world(args, start_m, goal_m);
    let blocked = costs.iter().filter(|c| c.is_infinite()).count();
    let mud = costs
        .iter()
        .filter(|c| c.is_finite() && **c > OPEN_S_PER_M)
        .count();
    let mut planner = Planner::new(axis, axis, OPEN_S_PER_M);
    println!(
        "grid {n}×{n} at 0.2 m ({side_m} m square): {:.1} % blocked, {:.1} % mud; start \
         ({:.1}, {:.1}), goal ({:.1}, {:.1}), {:.0} m apart",
        100.0 * blocked as f64 / costs.len() as f64,
        100.0 * mud as f64 / costs.len() as f64,
        start_m[0],
        start_m[1],
        goal_m[0],
        goal_m[1],
        args.route_m,
        n = args.cells,
    );

    // From scratch: every run restarts the search (set_costs does) and plans once.
    let mut scratch_ms = Vec::with_capacity(args.runs);
    let mut scratch_expansions = Vec::with_capacity(args.runs);
    let mut route = None;
    for _ in 0..args.runs {
        planner.set_costs(&costs)?;
        let t0 = Instant::now();
        let r = planner
            .plan(start_m, goal_m)
            .context("the benchmark world has no route; try another --seed")?;
        scratch_ms.push(t0.elapsed().as_secs_f64() * 1e3);
        scratch_expansions.push(r.expansions);
        route = Some(r);
    }
    let route = route.context("no run")?;
    let (scratch_median_ms, scratch_p99_ms) = super::median_p99(&mut scratch_ms);
    let scratch_expansions = median_count(&mut scratch_expansions);
    println!(
        "route: {:.1} m, {:.1} s expected, {} points",
        route.length_m,
        route.expected_time_s,
        route.points_world.len()
    );
    println!(
        "from scratch: median {scratch_median_ms:.2} ms, p99 {scratch_p99_ms:.2} ms, \
         {scratch_expansions} expansions (median of {})",
        args.runs
    );

    // Replan: the robot moves 0.5 m along its route, then a 2 m × 2 m block `--change-ahead-m`
    // ahead on the route changes (alternately blocked and turned back to open ground, so the
    // world stays solvable), and the planner repairs the search for the same goal.
    let mut replan_ms = Vec::with_capacity(args.runs);
    let mut replan_expansions = Vec::with_capacity(args.runs);
    let mut current = route;
    let mut start = start_m;
    let mut last_block: Option<(usize, usize)> = None;
    for run in 0..args.runs {
        start = along(&current, 0.5);
        let (ix0, iy0) = match last_block.take() {
            Some(block) if run % 2 == 1 => block,
            _ => {
                let [x, y] = along(&current, args.change_ahead_m);
                let ix = axis.index_of(x).context("block outside the grid")?;
                let iy = axis.index_of(y).context("block outside the grid")?;
                let block = (
                    ix.saturating_sub(CHANGE_CELLS / 2),
                    iy.saturating_sub(CHANGE_CELLS / 2),
                );
                last_block = Some(block);
                block
            }
        };
        let cost = if run % 2 == 0 {
            f32::INFINITY
        } else {
            OPEN_S_PER_M
        };
        for iy in iy0..iy0 + CHANGE_CELLS {
            for ix in ix0..ix0 + CHANGE_CELLS {
                planner.set_cost(ix, iy, cost);
            }
        }
        let t0 = Instant::now();
        let r = planner
            .plan(start, goal_m)
            .context("a replan found no route")?;
        replan_ms.push(t0.elapsed().as_secs_f64() * 1e3);
        replan_expansions.push(r.expansions);
        current = r;
    }
    let (replan_median_ms, replan_p99_ms) = super::median_p99(&mut replan_ms);
    let replan_expansions = median_count(&mut replan_expansions);
    println!(
        "replan after a 2 m × 2 m change {} m ahead, start moved 0.5 m: median \
         {replan_median_ms:.2} ms, p99 {replan_p99_ms:.2} ms, {replan_expansions} expansions \
         (median of {}); robot now at ({:.1}, {:.1})",
        args.change_ahead_m, args.runs, start[0], start[1]
    );
    super::print_summary(&serde_json::json!({
        "bench": "plan_route",
        "cells": args.cells,
        "route_m": args.route_m,
        "runs": args.runs,
        "seed": args.seed,
        "change_ahead_m": args.change_ahead_m,
        "blocked_fraction": blocked as f64 / costs.len() as f64,
        "mud_fraction": mud as f64 / costs.len() as f64,
        "route_length_m": current.length_m,
        "route_time_s": current.expected_time_s,
        "scratch_median_ms": scratch_median_ms,
        "scratch_p99_ms": scratch_p99_ms,
        "scratch_expansions": scratch_expansions,
        "replan_median_ms": replan_median_ms,
        "replan_p99_ms": replan_p99_ms,
        "replan_expansions": replan_expansions,
    }));
    Ok(())
}
