//! Tests of the route planner: geometry of the routes it finds, its errors, and the incremental
//! repair checked against fresh searches and an independent Dijkstra search.

// Reason: costs and points are compared exactly where they were set or computed exactly.
#![allow(clippy::float_cmp)]

use super::*;
use rand::{Rng, SeedableRng};
use std::cmp::Reverse;

const CELL_M: f64 = 0.2;

/// A planner over a square grid of `n × n` cells of 0.2 m from the origin, all costing 1 s/m.
fn open(n: usize) -> Planner {
    let axis = GridSpec::new(0.0, n as f64 * CELL_M, CELL_M).unwrap();
    Planner::new(axis, axis, 1.0)
}

/// The centre of cell (`ix`, `iy`) in the grids made by [`open`].
fn at(ix: usize, iy: usize) -> [f64; 2] {
    [(ix as f64 + 0.5) * CELL_M, (iy as f64 + 0.5) * CELL_M]
}

/// The cell holding a point of a route.
fn cell_of(p: &Planner, point: [f64; 2]) -> (usize, usize) {
    (
        p.x().index_of(point[0]).unwrap(),
        p.y().index_of(point[1]).unwrap(),
    )
}

/// Every cell a route passes through, in order, checking that each leg between two points is one
/// straight or diagonal run of moves (the simplification keeps the route in its cells).
fn cells_of(p: &Planner, route: &Route) -> Vec<(usize, usize)> {
    let mut cells = vec![cell_of(p, route.points_world[0])];
    for leg in route.points_world.windows(2) {
        let (ax, ay) = cell_of(p, leg[0]);
        let (bx, by) = cell_of(p, leg[1]);
        let (dx, dy) = (bx as isize - ax as isize, by as isize - ay as isize);
        assert!(
            dx == 0 || dy == 0 || dx.abs() == dy.abs(),
            "leg {leg:?} is not one run of moves"
        );
        let steps = dx.abs().max(dy.abs());
        assert!(steps > 0, "repeated point {:?}", leg[0]);
        for k in 1..=steps {
            cells.push((
                (ax as isize + dx.signum() * k) as usize,
                (ay as isize + dy.signum() * k) as usize,
            ));
        }
    }
    cells
}

/// Checks that a route never enters a blocked cell, never cuts a blocked corner, and that its
/// time and length are those of its cells. Returns its cells.
fn check_route(p: &Planner, route: &Route) -> Vec<(usize, usize)> {
    let cells = cells_of(p, route);
    let (mut time_s, mut length_m) = (0.0, 0.0);
    for pair in cells.windows(2) {
        let ((ax, ay), (bx, by)) = (pair[0], pair[1]);
        assert!(p.cost(ax, ay).is_finite(), "route enters blocked {ax},{ay}");
        assert!(p.cost(bx, by).is_finite(), "route enters blocked {bx},{by}");
        let step_m = if ax != bx && ay != by {
            assert!(
                p.cost(bx, ay).is_finite() && p.cost(ax, by).is_finite(),
                "route cuts a corner from {ax},{ay} to {bx},{by}"
            );
            CELL_M * std::f64::consts::SQRT_2
        } else {
            CELL_M
        };
        time_s += step_m * 0.5 * (f64::from(p.cost(ax, ay)) + f64::from(p.cost(bx, by)));
        length_m += step_m;
    }
    assert!((route.expected_time_s - time_s).abs() < 1e-9 * time_s.max(1.0));
    assert!((route.length_m - length_m).abs() < 1e-9 * length_m.max(1.0));
    cells
}

/// The quickest time between two cells by a plain Dijkstra search written independently of the
/// planner (same moves, same costs, same corner rule); `None` when unreachable.
fn dijkstra_s(p: &Planner, from: (usize, usize), to: (usize, usize)) -> Option<f64> {
    let (nx, ny) = (p.x().len(), p.y().len());
    let mut best_s = vec![f64::INFINITY; nx * ny];
    let mut heap = BinaryHeap::new();
    best_s[from.1 * nx + from.0] = 0.0;
    // Times are non-negative, so their bit patterns sort like the numbers.
    heap.push(Reverse((0.0f64.to_bits(), from.0, from.1)));
    while let Some(Reverse((bits, ix, iy))) = heap.pop() {
        let here_s = f64::from_bits(bits);
        if here_s > best_s[iy * nx + ix] {
            continue;
        }
        if (ix, iy) == to {
            return Some(here_s);
        }
        for dy in -1isize..=1 {
            for dx in -1isize..=1 {
                let (jx, jy) = (ix as isize + dx, iy as isize + dy);
                if (dx, dy) == (0, 0) || jx < 0 || jy < 0 || jx >= nx as isize || jy >= ny as isize
                {
                    continue;
                }
                let (jx, jy) = (jx as usize, jy as usize);
                let (a, b) = (p.cost(ix, iy), p.cost(jx, jy));
                if !a.is_finite() || !b.is_finite() {
                    continue;
                }
                let step_m = if dx != 0 && dy != 0 {
                    if !p.cost(jx, iy).is_finite() || !p.cost(ix, jy).is_finite() {
                        continue;
                    }
                    CELL_M * std::f64::consts::SQRT_2
                } else {
                    CELL_M
                };
                let there_s = here_s + step_m * 0.5 * (f64::from(a) + f64::from(b));
                if there_s < best_s[jy * nx + jx] {
                    best_s[jy * nx + jx] = there_s;
                    heap.push(Reverse((there_s.to_bits(), jx, jy)));
                }
            }
        }
    }
    None
}

/// Asserts two times agree within 1e-3 relative.
fn assert_close(a_s: f64, b_s: f64, what: &str) {
    assert!(
        (a_s - b_s).abs() <= 1e-3 * a_s.abs().max(b_s.abs()),
        "{what}: {a_s} s against {b_s} s"
    );
}

#[test]
fn route_in_open_grid_is_a_straight_line() {
    let mut p = open(100);
    let route = p.plan(at(5, 20), at(75, 20)).unwrap();
    assert_eq!(route.points_world, vec![at(5, 20), at(75, 20)]);
    assert_close(route.length_m, 70.0 * CELL_M, "length");
    assert_close(route.expected_time_s, 70.0 * CELL_M, "time");
    assert!(route.expansions >= 70);
    // A diagonal route is one diagonal run.
    let route = p.plan(at(10, 10), at(40, 40)).unwrap();
    assert_eq!(route.points_world, vec![at(10, 10), at(40, 40)]);
    check_route(&p, &route);
}

#[test]
fn route_from_the_goal_to_itself_is_one_point() {
    let mut p = open(10);
    let route = p.plan(at(3, 3), at(3, 3)).unwrap();
    assert_eq!(route.points_world, vec![at(3, 3)]);
    assert_eq!(route.length_m, 0.0);
    assert_eq!(route.expected_time_s, 0.0);
}

#[test]
fn route_detours_round_a_wall() {
    let mut p = open(60);
    // A wall across x = 30 from y = 5 to y = 50.
    for iy in 5..=50 {
        p.set_cost(30, iy, f32::INFINITY);
    }
    let route = p.plan(at(10, 30), at(50, 30)).unwrap();
    let cells = check_route(&p, &route);
    // The wall's top end (y = 50) is nearer the straight line than its bottom end (y = 5).
    assert!(cells.iter().any(|&(ix, iy)| ix == 30 && iy > 50));
    assert!(route.length_m > 40.0 * CELL_M);
    assert_close(
        route.expected_time_s,
        dijkstra_s(&p, (10, 30), (50, 30)).unwrap(),
        "against Dijkstra",
    );
}

#[test]
fn route_never_enters_a_blocked_cell() {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
    let mut p = open(80);
    for _ in 0..1500 {
        let (ix, iy) = (rng.random_range(0..80), rng.random_range(0..80));
        p.set_cost(ix, iy, f32::INFINITY);
    }
    for (ix, iy) in [(2, 2), (77, 77), (2, 77), (77, 2)] {
        p.set_cost(ix, iy, 1.0);
    }
    let route = p.plan(at(2, 2), at(77, 77)).unwrap();
    check_route(&p, &route);
    assert_close(
        route.expected_time_s,
        dijkstra_s(&p, (2, 2), (77, 77)).unwrap(),
        "against Dijkstra",
    );
    let route = p.plan(at(2, 77), at(77, 2)).unwrap();
    check_route(&p, &route);
}

#[test]
fn route_does_not_cut_a_blocked_corner() {
    let mut p = open(10);
    // Two blocked cells touching at a corner: the diagonal between them is closed.
    p.set_cost(4, 4, f32::INFINITY);
    p.set_cost(5, 5, f32::INFINITY);
    let route = p.plan(at(4, 5), at(5, 4)).unwrap();
    let cells = check_route(&p, &route);
    assert!(
        cells.len() > 2,
        "round the corner, not through it: {cells:?}"
    );
    assert_close(
        route.expected_time_s,
        dijkstra_s(&p, (4, 5), (5, 4)).unwrap(),
        "against Dijkstra",
    );
    // One blocked cell beside a diagonal closes it too.
    let mut p = open(10);
    p.set_cost(5, 4, f32::INFINITY);
    let route = p.plan(at(4, 4), at(5, 5)).unwrap();
    let cells = check_route(&p, &route);
    assert_eq!(cells, vec![(4, 4), (4, 5), (5, 5)]);
}

#[test]
fn mud_is_avoided_when_the_detour_is_cheaper() {
    let mut p = open(60);
    // A mud patch 6 cells wide across the straight line, 4 s/m, 10 cells tall.
    for iy in 25..35 {
        for ix in 27..33 {
            p.set_cost(ix, iy, 4.0);
        }
    }
    let route = p.plan(at(10, 30), at(50, 30)).unwrap();
    let cells = check_route(&p, &route);
    assert!(
        cells.iter().all(|&(ix, iy)| p.cost(ix, iy) == 1.0),
        "goes round the mud"
    );
    assert!(route.expected_time_s < 40.0 * CELL_M + 6.0 * 3.0 * CELL_M);
}

#[test]
fn mud_is_crossed_when_the_detour_is_long() {
    let mut p = open(60);
    // The same mud, but as a band across the whole grid but for a far gap.
    for iy in 0..58 {
        for ix in 27..33 {
            p.set_cost(ix, iy, 4.0);
        }
    }
    let route = p.plan(at(10, 5), at(50, 5)).unwrap();
    let cells = check_route(&p, &route);
    assert!(cells.iter().any(|&(ix, iy)| p.cost(ix, iy) == 4.0));
    assert_eq!(route.points_world, vec![at(10, 5), at(50, 5)]);
    // Crossing is 33 moves at 1 s/m, 5 inside the mud at 4 s/m and 2 across its borders at the
    // mean, 2.5 s/m.
    assert_close(
        route.expected_time_s,
        (33.0 * 1.0 + 5.0 * 4.0 + 2.0 * 2.5) * CELL_M,
        "time",
    );
}

#[test]
fn no_route_names_the_nearest_reachable_place() {
    let mut p = open(40);
    // A closed ring of blocked cells round the goal at (30, 20): the square 25..=35.
    for k in 25..=35 {
        for (ix, iy) in [(k, 25), (k, 35), (25, k), (35, k)] {
            p.set_cost(ix, iy, f32::INFINITY);
        }
    }
    let goal = at(30, 20 + 10);
    let err = p.plan(at(5, 30), goal).unwrap_err();
    let RouteError::NoRoute { goal: g, nearest_m } = err.clone() else {
        panic!("{err:?}");
    };
    assert_eq!(g, goal);
    // The reachable cells nearest to (30, 30) lie just outside the ring's sides, 6 cells away.
    let (nx, ny) = cell_of(&p, nearest_m);
    let d = (nx as f64 - 30.0).hypot(ny as f64 - 30.0);
    assert!((d - 6.0).abs() < 1e-9, "nearest cell {nx},{ny}");
    assert!(
        err.to_string()
            .starts_with("no route to (6.1, 6.1): the nearest")
    );
    // The same goal again is a repair, and still says so.
    assert!(matches!(
        p.plan(at(6, 30), goal),
        Err(RouteError::NoRoute { .. })
    ));
    // Opening the ring gives a route.
    p.set_cost(30, 25, 1.0);
    let route = p.plan(at(6, 30), goal).unwrap();
    check_route(&p, &route);
    assert_close(
        route.expected_time_s,
        dijkstra_s(&p, (6, 30), (30, 30)).unwrap(),
        "against Dijkstra",
    );
}

#[test]
fn start_or_goal_outside_the_grid_or_blocked_is_refused() {
    let mut p = open(10);
    p.set_cost(5, 5, f32::INFINITY);
    let inside = at(1, 1);
    for (start, goal, what) in [
        ([-0.1, 1.0], inside, "start"),
        ([f64::NAN, 1.0], inside, "start"),
        ([1.0, 2.0], inside, "start"),
        (inside, [1.0, f64::INFINITY], "goal"),
        (inside, [1.0, -1e-9], "goal"),
    ] {
        match p.plan(start, goal) {
            Err(RouteError::OutsideGrid { what: w, .. }) => assert_eq!(w, what),
            other => panic!("{start:?} → {goal:?}: {other:?}"),
        }
    }
    assert_eq!(
        p.plan(at(5, 5), inside),
        Err(RouteError::Blocked {
            what: "start",
            x_m: at(5, 5)[0],
            y_m: at(5, 5)[1]
        })
    );
    assert!(matches!(
        p.plan(inside, at(5, 5)),
        Err(RouteError::Blocked { what: "goal", .. })
    ));
    // NaN, zero and negative costs given one at a time block a cell.
    for (ix, value) in [(0, f32::NAN), (1, 0.0), (2, -1.0)] {
        p.set_cost(ix, 9, value);
        assert_eq!(p.cost(ix, 9), f32::INFINITY);
    }
    assert_eq!(p.cost(10, 0), f32::INFINITY);
}

#[test]
fn set_costs_refuses_a_wrong_length_or_a_bad_cost() {
    let mut p = open(10);
    assert_eq!(
        p.set_costs(&[1.0; 99]),
        Err(RouteError::WrongLength { got: 99, want: 100 })
    );
    let mut costs = vec![2.0f32; 100];
    costs[42] = -3.0;
    assert_eq!(
        p.set_costs(&costs),
        Err(RouteError::BadCost {
            index: 42,
            value: -3.0
        })
    );
    assert_eq!(p.cost(2, 4), 1.0, "a refused grid changes nothing");
    costs[42] = f32::NAN;
    p.set_costs(&costs).unwrap();
    assert_eq!(p.cost(2, 4), f32::INFINITY);
    assert_eq!(p.cost(3, 4), 2.0);
    let route = p.plan(at(0, 5), at(9, 5)).unwrap();
    assert_close(route.expected_time_s, 2.0 * 9.0 * CELL_M, "time");
}

/// Random obstacles and mud on an `n × n` grid, the corners kept free.
fn random_world(rng: &mut impl Rng, n: usize) -> Planner {
    let mut p = open(n);
    for _ in 0..n / 3 {
        let (cx, cy) = (rng.random_range(0..n), rng.random_range(0..n));
        let (w, h) = (rng.random_range(1..n / 6), rng.random_range(1..n / 6));
        let cost = if rng.random_bool(0.5) {
            f32::INFINITY
        } else {
            rng.random_range(3.0..5.0)
        };
        for iy in cy..(cy + h).min(n) {
            for ix in cx..(cx + w).min(n) {
                p.set_cost(ix, iy, cost);
            }
        }
    }
    for (ix, iy) in [(1, 1), (n - 2, n - 2)] {
        p.set_cost(ix, iy, 1.0);
    }
    p
}

/// A fresh planner with the same costs.
fn fresh_copy(p: &Planner) -> Planner {
    let mut q = Planner::new(*p.x(), *p.y(), 1.0);
    q.set_costs(p.costs()).unwrap();
    q
}

/// Plans with `p` (a repair) and with a fresh copy, and checks both against Dijkstra.
fn check_repair(p: &mut Planner, start: (usize, usize), goal: (usize, usize), what: &str) {
    let repaired = p.plan(at(start.0, start.1), at(goal.0, goal.1));
    let fresh = fresh_copy(p).plan(at(start.0, start.1), at(goal.0, goal.1));
    match (repaired, fresh, dijkstra_s(p, start, goal)) {
        (Ok(r), Ok(f), Some(d_s)) => {
            check_route(p, &r);
            assert_close(r.expected_time_s, f.expected_time_s, what);
            assert_close(r.expected_time_s, d_s, what);
        }
        (Err(RouteError::NoRoute { .. }), Err(RouteError::NoRoute { .. }), None) => {}
        (r, f, d) => panic!("{what}: repaired {r:?}, fresh {f:?}, Dijkstra {d:?}"),
    }
}

#[test]
fn repair_after_blocking_unblocking_and_moving_matches_a_fresh_search() {
    let n = 60;
    for seed in 0..12 {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
        let mut p = random_world(&mut rng, n);
        let goal = (n - 2, n - 2);
        let mut start = (1, 1);
        let Ok(first) = p.plan(at(start.0, start.1), at(goal.0, goal.1)) else {
            continue;
        };
        let mut route_cells = check_route(&p, &first);
        let mut blocked = Vec::new();
        for round in 0..6 {
            // Block a few cells on the current route (never the start or the goal).
            for _ in 0..3 {
                let (ix, iy) = route_cells[rng.random_range(0..route_cells.len())];
                if (ix, iy) != start && (ix, iy) != goal {
                    p.set_cost(ix, iy, f32::INFINITY);
                    blocked.push((ix, iy));
                }
            }
            // Make some mud somewhere and clear some elsewhere.
            for _ in 0..5 {
                let (ix, iy) = (rng.random_range(0..n), rng.random_range(0..n));
                if (ix, iy) != start && (ix, iy) != goal {
                    p.set_cost(ix, iy, rng.random_range(1.0..5.0));
                }
            }
            // Unblock some cells blocked earlier.
            if round % 2 == 1 {
                for _ in 0..blocked.len() / 2 {
                    let (ix, iy) = blocked.swap_remove(rng.random_range(0..blocked.len()));
                    p.set_cost(ix, iy, 1.0);
                }
            }
            check_repair(&mut p, start, goal, &format!("seed {seed} round {round}"));
            // Move the start a few cells along the route, as the robot would.
            let Ok(route) = p.plan(at(start.0, start.1), at(goal.0, goal.1)) else {
                break;
            };
            route_cells = check_route(&p, &route);
            start = route_cells[3.min(route_cells.len() - 1)];
            check_repair(
                &mut p,
                start,
                goal,
                &format!("seed {seed} round {round} moved"),
            );
            let Ok(route) = p.plan(at(start.0, start.1), at(goal.0, goal.1)) else {
                break;
            };
            route_cells = check_route(&p, &route);
        }
    }
}

#[test]
fn repair_expands_less_than_a_fresh_search() {
    let mut p = open(200);
    let goal = at(190, 100);
    let first = p.plan(at(10, 100), goal).unwrap();
    // A wall of 10 cells across the route near the start.
    for iy in 95..105 {
        p.set_cost(20, iy, f32::INFINITY);
    }
    let repaired = p.plan(at(11, 100), goal).unwrap();
    check_route(&p, &repaired);
    let fresh = fresh_copy(&p).plan(at(11, 100), goal).unwrap();
    assert_close(repaired.expected_time_s, fresh.expected_time_s, "repair");
    assert!(
        repaired.expansions < fresh.expansions,
        "repair {} against fresh {} (first {})",
        repaired.expansions,
        fresh.expansions,
        first.expansions
    );
}

#[test]
fn cost_below_the_heuristic_scale_keeps_routes_optimal() {
    let mut p = open(50);
    p.set_costs(&[2.0; 2500]).unwrap();
    let goal = (45, 25);
    p.plan(at(5, 25), at(goal.0, goal.1)).unwrap();
    // A fast road at 0.5 s/m, below the 2 s/m the search's heuristic was scaled with.
    for ix in 0..50 {
        p.set_cost(ix, 40, 0.5);
    }
    check_repair(&mut p, (5, 25), goal, "after a fast road");
    // With a floor, lowering costs above it repairs instead.
    p.set_cost_floor(0.25);
    p.plan(at(5, 25), at(goal.0, goal.1)).unwrap();
    for ix in 0..50 {
        p.set_cost(ix, 10, 0.3);
    }
    check_repair(&mut p, (5, 25), goal, "after a second road");
}

#[test]
fn a_1000_by_1000_grid_plans_and_repairs() {
    let n = 1000;
    let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
    let mut p = open(n);
    // Blocked discs and mud rectangles, away from the start and the goal.
    for k in 0..600 {
        let (cx, cy) = (rng.random_range(0..n), rng.random_range(0..n));
        let r = rng.random_range(2..25usize);
        let cost = if k % 2 == 0 {
            f32::INFINITY
        } else {
            rng.random_range(3.0..5.0)
        };
        for iy in cy.saturating_sub(r)..(cy + r).min(n) {
            for ix in cx.saturating_sub(r)..(cx + r).min(n) {
                let near_ends = [(125, 450), (875, 550)]
                    .iter()
                    .any(|&(ex, ey)| ix.abs_diff(ex) < 15 && iy.abs_diff(ey) < 15);
                let inside =
                    k % 2 == 1 || (ix.abs_diff(cx).pow(2) + iy.abs_diff(cy).pow(2) < r * r);
                if inside && !near_ends {
                    p.set_cost(ix, iy, cost);
                }
            }
        }
    }
    let (start, goal) = ((125, 450), (875, 550));
    let t0 = std::time::Instant::now();
    let route = p.plan(at(start.0, start.1), at(goal.0, goal.1)).unwrap();
    let scratch_s = t0.elapsed().as_secs_f64();
    let cells = check_route(&p, &route);
    // Block a 10 × 10 block on the route 30 cells ahead and move the start 3 cells on.
    let (bx, by) = cells[30];
    for iy in by - 5..by + 5 {
        for ix in bx - 5..bx + 5 {
            p.set_cost(ix, iy, f32::INFINITY);
        }
    }
    let start = cells[3];
    let t0 = std::time::Instant::now();
    let repaired = p.plan(at(start.0, start.1), at(goal.0, goal.1)).unwrap();
    let repair_s = t0.elapsed().as_secs_f64();
    check_route(&p, &repaired);
    let fresh = fresh_copy(&p)
        .plan(at(start.0, start.1), at(goal.0, goal.1))
        .unwrap();
    assert_close(repaired.expected_time_s, fresh.expected_time_s, "repair");
    println!(
        "1000×1000: {:.1} m route, scratch {:.1} ms ({} expansions), repair {:.2} ms ({} \
         expansions), fresh after the change {} expansions",
        route.length_m,
        scratch_s * 1e3,
        route.expansions,
        repair_s * 1e3,
        repaired.expansions,
        fresh.expansions
    );
    assert!(repaired.expansions < fresh.expansions);
}

#[test]
fn goal_blocked_after_a_search_is_refused_then_repaired_when_cleared() {
    let mut p = open(30);
    let (start, goal) = (at(2, 2), at(25, 20));
    let first = p.plan(start, goal).unwrap();
    p.set_cost(25, 20, f32::INFINITY);
    assert!(matches!(
        p.plan(start, goal),
        Err(RouteError::Blocked { what: "goal", .. })
    ));
    // Mud round the goal while it is blocked, then the goal cleared: the repair sees both.
    for (ix, iy) in [(24, 20), (26, 20), (25, 19), (25, 21), (24, 19)] {
        p.set_cost(ix, iy, 3.0);
    }
    p.set_cost(25, 20, 1.0);
    let repaired = p.plan(start, goal).unwrap();
    check_route(&p, &repaired);
    assert!(repaired.expected_time_s > first.expected_time_s);
    assert_close(
        repaired.expected_time_s,
        dijkstra_s(&p, (2, 2), (25, 20)).unwrap(),
        "against Dijkstra",
    );
}

#[test]
fn a_reset_planner_plans_as_a_new_one_and_keeps_its_buffers() {
    let wall = |p: &mut Planner| {
        for iy in 5..35 {
            p.set_cost(20, iy, f32::INFINITY);
        }
        p.set_cost(10, 10, 3.0);
    };
    let mut used = open(40);
    used.set_cost(25, 25, f32::INFINITY);
    used.plan(at(2, 2), at(37, 30)).unwrap();
    used.plan(at(3, 2), at(37, 30)).unwrap();
    let buffers = (used.costs().as_ptr(), used.nodes.as_ptr());
    let axis = *used.x();
    used.reset(axis, axis, 1.0);
    assert_eq!(buffers, (used.costs().as_ptr(), used.nodes.as_ptr()));
    let mut fresh = open(40);
    wall(&mut used);
    wall(&mut fresh);
    let (a, b) = (
        used.plan(at(2, 20), at(37, 20)).unwrap(),
        fresh.plan(at(2, 20), at(37, 20)).unwrap(),
    );
    assert_eq!(a.points_world, b.points_world);
    assert_eq!(a.expected_time_s, b.expected_time_s);
}
