//! The memory's tests: values set exactly (0, 1, a cell's own value) are compared exactly.
#![allow(clippy::float_cmp)]

use super::*;
use crate::perceive::camera::forward_camera;

fn small() -> MemoryConfig {
    MemoryConfig {
        size_m: 40.0,
        cell_m: 0.2,
        recentre_after_m: 10.0,
        ..MemoryConfig::DEFAULT
    }
}

/// A free map with one obstacle cell at the ego point `at`.
fn map_with_obstacle(at: [f64; 2]) -> BevMap {
    let g = BevGrid::PAPER;
    let mut m = BevMap::filled(g, 1.0, 1.0);
    let (ix, iy) = (g.x.index_of(at[0]).unwrap(), g.y.index_of(at[1]).unwrap());
    m.set(ix, iy, 0.0, 0.0);
    m
}

/// The forward camera of the simulated robot (0.6 m up, looking along +x, 90° wide).
fn visibility() -> Vec<f32> {
    let k = Intrinsics {
        fx: 160.0,
        fy: 160.0,
        cx: 159.5,
        cy: 89.5,
    };
    ground_visibility(
        &BevGrid::PAPER,
        &k,
        320,
        180,
        &forward_camera([0.0, 0.0, 0.6]),
        12.0,
    )
}

#[test]
fn the_camera_sees_ahead_and_not_behind_or_beside() {
    let v = visibility();
    let g = BevGrid::PAPER;
    let at = |x: f64, y: f64| v[g.y.index_of(y).unwrap() * g.nx() + g.x.index_of(x).unwrap()];
    assert_eq!(at(4.0, 0.0), 1.0);
    assert_eq!(at(-1.0, 0.0), 0.0);
    assert_eq!(at(1.0, 4.0), 0.0);
}

#[test]
fn a_tree_that_left_the_view_stays_in_the_controllers_map() {
    // The paper's figure 5: a tree seen 3 m ahead, then passed; beside and behind the robot it
    // is out of the camera's view, but the controller's map still holds it.
    let v = visibility();
    let mut mem = WorldMemory::new(small(), [0.0, 0.0]).unwrap();
    let start = Pose2::new(0.0, 0.0, 0.0);
    let tree_world = [3.1, 1.1];
    mem.fuse(&map_with_obstacle(tree_world), start, Some(&v))
        .unwrap();
    // Driven 4 m on: the tree is 1 m behind and 1 m to the left, and the fresh map shows only
    // free ground (it cannot see the tree).
    let later = Pose2::new(4.0, 0.0, 0.0);
    let fresh = BevMap::filled(BevGrid::PAPER, 1.0, 1.0);
    mem.fuse(&fresh, later, Some(&v)).unwrap();
    let mut local = BevMap::filled(BevGrid::PAPER, 0.0, 0.0);
    mem.compose_local(&BevGrid::PAPER, later, Some((&fresh, Some(&v))), &mut local)
        .unwrap();
    let ego = later.inverse().transform_point(tree_world);
    let (mu, _) = local.sample(ego[0], ego[1]);
    assert!(mu < 0.05, "the tree at ego {ego:?} reads mu = {mu}");
    // Without the memory the fresh map alone would have forgotten it.
    assert_eq!(fresh.sample(ego[0], ego[1]).0, 1.0);
    // Where the camera sees, the fresh map wins.
    assert_eq!(local.sample(4.0, 0.0).0, 1.0);
}

#[test]
fn unseen_cells_read_as_the_policy_says() {
    let mut cfg = small();
    let mem = WorldMemory::new(cfg, [0.0, 0.0]).unwrap();
    assert_eq!(mem.at([5.0, 5.0]), Some((1.0, 1.0, 0.0)));
    cfg.unseen = Unseen::Cautious;
    let mut mem = WorldMemory::new(cfg, [0.0, 0.0]).unwrap();
    assert_eq!(mem.at([5.0, 5.0]), Some((0.4, 0.4, 0.0)));
    // Switching the policy changes every unseen cell's reading, so the whole grid changed.
    mem.set_unseen(Unseen::Optimistic);
    assert_eq!(mem.at([5.0, 5.0]), Some((1.0, 1.0, 0.0)));
    assert_eq!(mem.take_changes(), Some(mem.whole()));
    assert_eq!(mem.at([500.0, 5.0]), None);
}

#[test]
fn new_observations_replace_old_ones_at_the_blend_rate() {
    let mut mem = WorldMemory::new(small(), [0.0, 0.0]).unwrap();
    let pose = Pose2::new(0.0, 0.0, 0.0);
    let g = BevGrid::PAPER;
    mem.fuse(&BevMap::filled(g, 0.0, 0.0), pose, None).unwrap();
    assert_eq!(mem.at([1.0, 0.0]).unwrap().0, 0.0);
    // The tree was cut down: a few maps of free ground and it is gone.
    for _ in 0..6 {
        mem.fuse(&BevMap::filled(g, 1.0, 1.0), pose, None).unwrap();
    }
    let (mu, _, conf) = mem.at([1.0, 0.0]).unwrap();
    assert!(mu > 0.95, "mu = {mu}");
    assert_eq!(conf, 1.0);
}

#[test]
fn the_driven_path_corrects_the_memory() {
    let mut mem = WorldMemory::new(small(), [0.0, 0.0]).unwrap();
    let pose = Pose2::new(0.0, 0.0, 0.0);
    mem.fuse(&BevMap::filled(BevGrid::PAPER, 0.9, 0.9), pose, None)
        .unwrap();
    mem.take_changes();
    // The robot crossed mud the map thought was good ground.
    for _ in 0..10 {
        mem.correct_driven([2.0, 0.0], 0.3, 0.4, 0.4);
    }
    let (mu, nu, _) = mem.at([2.0, 0.0]).unwrap();
    assert!(
        (mu - 0.3).abs() < 0.02 && (nu - 0.4).abs() < 0.02,
        "{mu} {nu}"
    );
    assert!(mem.at([3.0, 0.0]).unwrap().0 > 0.85);
    assert!(mem.take_changes().is_some());
}

#[test]
fn the_grid_follows_the_robot_and_keeps_what_stays_inside() {
    let mut mem = WorldMemory::new(small(), [0.0, 0.0]).unwrap();
    let pose = Pose2::new(0.0, 0.0, 0.0);
    mem.fuse(&map_with_obstacle([5.0, 0.0]), pose, None)
        .unwrap();
    mem.take_changes();
    assert!(!mem.follow([5.0, 0.0]).unwrap());
    assert!(mem.follow([12.0, 3.0]).unwrap());
    assert_eq!(mem.generation(), 1);
    assert!(mem.x().contains(30.0) && !mem.x().contains(-10.0));
    assert_eq!(mem.at([5.0, 0.0]).unwrap().0, 0.0);
    assert_eq!(mem.take_changes(), Some(mem.whole()));
}

#[test]
fn bad_input_is_refused_and_changes_nothing() {
    let mut mem = WorldMemory::new(small(), [0.0, 0.0]).unwrap();
    let m = BevMap::filled(BevGrid::PAPER, 0.0, 0.0);
    let nan = Pose2::new(f64::NAN, 0.0, 0.0);
    assert!(matches!(
        mem.fuse(&m, nan, None),
        Err(MemoryError::NonFinitePose)
    ));
    let short = vec![1.0; 3];
    let pose = Pose2::new(0.0, 0.0, 0.0);
    assert!(matches!(
        mem.fuse(&m, pose, Some(&short)),
        Err(MemoryError::WrongVisibility { got: 3, .. })
    ));
    assert_eq!(mem.at([1.0, 0.0]), Some((1.0, 1.0, 0.0)));
    assert!(mem.take_changes().is_none());
    assert!(mem.follow([f64::NAN, 0.0]).is_err());
    let bad = MemoryConfig {
        blend: 0.0,
        ..small()
    };
    assert!(matches!(
        WorldMemory::new(bad, [0.0, 0.0]),
        Err(MemoryError::BadConfig { name: "blend", .. })
    ));
}

#[test]
fn route_costs_block_obstacles_and_their_margin_and_make_mud_slow() {
    let mut mem = WorldMemory::new(small(), [0.0, 0.0]).unwrap();
    let g = BevGrid::PAPER;
    let mut m = BevMap::filled(g, 1.0, 1.0);
    for iy in 0..g.ny() {
        for ix in 0..g.nx() {
            let [x, y] = g.centre_m(ix, iy);
            if (3.0..3.4).contains(&x) && y.abs() < 2.0 {
                m.set(ix, iy, 0.0, 0.0);
            }
            if (6.0..7.0).contains(&x) && y.abs() < 1.0 {
                m.set(ix, iy, 0.3, 0.4);
            }
        }
    }
    mem.fuse(&m, Pose2::new(0.0, 0.0, 0.0), None).unwrap();
    let rect = mem.take_changes().unwrap();
    let mut costs = vec![f32::NAN; mem.nx() * mem.ny()];
    let nx = mem.nx();
    let set = mem.route_costs(
        rect,
        &RouteCosts::DEFAULT,
        &mut RouteCostScratch::default(),
        |ix, iy, c| {
            costs[iy * nx + ix] = c;
        },
    );
    assert!(set.x0 <= rect.x0 && set.x1 >= rect.x1);
    let at = |x: f64, y: f64| {
        let (ix, iy) = mem.cell_of([x, y]).unwrap();
        costs[iy * nx + ix]
    };
    let free = RouteCosts::DEFAULT.floor_s_per_m();
    assert_eq!(at(3.1, 0.0), f32::INFINITY);
    // 0.3 m from the wall the footprint would touch it.
    assert_eq!(at(2.75, 0.0), f32::INFINITY);
    // Near the wall it costs more, far from it the least.
    assert!(at(2.3, 0.0) > free * 1.1 && at(2.3, 0.0).is_finite());
    assert!(
        (at(0.0, 0.0) - free).abs() < 1e-4,
        "{} vs {free}",
        at(0.0, 0.0)
    );
    // Mud (μ 0.3) takes more than three times as long, but is not blocked.
    assert!(at(6.5, 0.0) > 3.0 * free && at(6.5, 0.0).is_finite());
    // Unseen cells beyond the map are optimistic (the floor cost).
    assert!(at(-5.0, 8.0).is_nan() || (at(-5.0, 8.0) - free).abs() < 1e-4);
}

#[test]
fn an_obstacle_remembered_under_the_robot_is_forgotten() {
    let mut mem = WorldMemory::new(small(), [0.0, 0.0]).unwrap();
    mem.fuse(
        &map_with_obstacle([2.0, 0.0]),
        Pose2::new(0.0, 0.0, 0.0),
        None,
    )
    .unwrap();
    mem.take_changes();
    assert_eq!(mem.at([2.0, 0.0]).unwrap().0, 0.0);
    mem.forget_obstacles_near([2.0, 0.0], 0.4, 0.15);
    assert_eq!(mem.at([2.0, 0.0]), Some((1.0, 1.0, 0.0)));
    // Free ground nearby is kept as seen.
    assert_eq!(mem.at([2.3, 0.3]).unwrap().2, 0.25);
    assert!(mem.take_changes().is_some());
}

/// Every cell of two memories, read as the planner reads them.
fn same_cells(a: &WorldMemory, b: &WorldMemory) -> bool {
    a.x() == b.x()
        && a.y() == b.y()
        && (0..a.ny()).all(|iy| (0..a.nx()).all(|ix| a.cell(ix, iy) == b.cell(ix, iy)))
}

#[test]
fn a_mirror_kept_by_patches_reads_as_the_memory_and_reports_the_same_changes() {
    let mut mem = WorldMemory::new(small(), [0.0, 0.0]).unwrap();
    let mut mirror = mem.clone();
    let pose = Pose2::new(0.0, 0.0, 0.3);
    mem.fuse(&map_with_obstacle([5.0, 1.0]), pose, Some(&visibility()))
        .unwrap();
    mem.correct_driven([0.5, 0.0], 0.4, 0.6, 0.3);
    // The grid is where the mirror's is: only the changed cells travel.
    let patch = mem.take_patch(mirror.generation(), &mut None).unwrap();
    let MemoryPatch::Cells(cells) = &patch else {
        panic!("a patch of cells was expected");
    };
    let (rect, n) = (cells.rect, cells.mu.len());
    assert!(n > 0 && n < mem.nx() * mem.ny() / 4, "{rect:?}");
    mirror.apply_patch(patch).unwrap();
    assert!(same_cells(&mem, &mirror));
    assert_eq!(mirror.take_changes(), Some(rect));
    assert!(mem.take_patch(mirror.generation(), &mut None).is_none());
    // A change of how unseen ground reads travels with the next patch.
    mem.set_unseen(Unseen::Cautious);
    mirror
        .apply_patch(mem.take_patch(mirror.generation(), &mut None).unwrap())
        .unwrap();
    assert!(same_cells(&mem, &mirror));
    assert_eq!(mirror.take_changes(), Some(mirror.whole()));
    // The grid moved: the whole memory travels.
    assert!(mem.follow([12.0, 3.0]).unwrap());
    let patch = mem.take_patch(mirror.generation(), &mut None).unwrap();
    assert!(matches!(patch, MemoryPatch::Whole(_)));
    mirror.apply_patch(patch).unwrap();
    assert!(same_cells(&mem, &mirror));
    assert_eq!(mirror.generation(), mem.generation());
    assert_eq!(mirror.take_changes(), Some(mirror.whole()));
}

#[test]
fn a_patch_for_another_grid_position_is_refused_and_changes_nothing() {
    let mut mem = WorldMemory::new(small(), [0.0, 0.0]).unwrap();
    let mut mirror = mem.clone();
    mem.correct_driven([0.5, 0.0], 0.4, 0.6, 0.3);
    let stale = mem.take_patch(mem.generation(), &mut None).unwrap();
    // The mirror moved on its own (it never does in use): the patch no longer fits.
    assert!(mirror.follow([12.0, 3.0]).unwrap());
    let before = mirror.clone();
    mirror.take_changes();
    assert!(matches!(
        mirror.apply_patch(stale),
        Err(MemoryError::PatchMismatch { .. })
    ));
    assert!(same_cells(&before, &mirror));
    assert!(mirror.take_changes().is_none());
}

#[test]
fn a_grid_shifted_in_place_equals_one_copied_to_a_fresh_grid() {
    let (nx, ny) = (7_usize, 5_usize);
    let src: Vec<f32> = (0..nx * ny).map(|i| i as f32 + 1.0).collect();
    for shift_y in -6..=6_i64 {
        for shift_x in -8..=8_i64 {
            let mut got = src.clone();
            shift_cells(&mut got, nx, ny, shift_x, shift_y);
            let want: Vec<f32> = (0..ny * nx)
                .map(|d| {
                    let jx = (d % nx) as i64 + shift_x;
                    let jy = (d / nx) as i64 + shift_y;
                    let inside = (0..nx as i64).contains(&jx) && (0..ny as i64).contains(&jy);
                    if inside {
                        src[jy as usize * nx + jx as usize]
                    } else {
                        0.0
                    }
                })
                .collect();
            assert_eq!(got, want, "shift ({shift_x}, {shift_y})");
        }
    }
}

#[test]
fn a_grid_that_keeps_moving_sends_its_whole_patches_in_the_copy_the_mirror_gave_back() {
    let mut mem = WorldMemory::new(small(), [0.0, 0.0]).unwrap();
    let mut mirror = mem.clone();
    let mut spare: Option<Box<WorldMemory>> = None;
    for (k, x_m) in [12.0, 24.0, 36.0, 48.0].into_iter().enumerate() {
        let pose = Pose2::new(x_m - 12.0, 0.0, 0.3);
        mem.fuse(&map_with_obstacle([5.0, 1.0]), pose, Some(&visibility()))
            .unwrap();
        assert!(mem.follow([x_m, 0.0]).unwrap());
        let reused = spare.as_ref().map(|s| s.mu.as_ptr());
        let patch = mem.take_patch(mirror.generation(), &mut spare).unwrap();
        let MemoryPatch::Whole(whole) = &patch else {
            panic!("the grid moved: a whole patch was expected");
        };
        // From the second move on, the patch is written into the copy the mirror gave back.
        assert_eq!(reused.is_some(), k > 0);
        if let Some(p) = reused {
            assert_eq!(whole.mu.as_ptr(), p);
        }
        spare = mirror.apply_patch(patch).unwrap();
        assert!(spare.is_some());
        assert!(same_cells(&mem, &mirror));
        assert_eq!(mirror.generation(), mem.generation());
    }
}
