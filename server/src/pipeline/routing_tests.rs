//! The planner's side of the world: its costing and its mirror.

use super::*;
use nav::map::{BevGrid, BevMap};
use nav::memory::MemoryConfig;

fn pose(x_m: f64, y_m: f64, yaw_rad: f64) -> Pose2 {
    Pose2 { x_m, y_m, yaw_rad }
}

/// A job with only a patch: it brings the mirror up to date (the replan itself is beside the
/// point).
fn patch_job(patch: Option<MemoryPatch>, costs: RouteCosts) -> Job {
    Job {
        now_ns: 0,
        pose: pose(4.0, -1.5, 0.0),
        waypoint: 0,
        goal: [10.0, -1.5],
        patch,
        costs,
        clear: false,
        epoch: 0,
    }
}

/// The first costing of a memory that has not moved covers only what changed; it must give the
/// planner the costs a whole-grid costing gives.
#[test]
fn the_first_costing_of_a_fresh_world_equals_a_whole_grid_costing() {
    let mut memory = WorldMemory::new(MemoryConfig::DEFAULT, [3.0, -2.0]).expect("memory");
    let costs = RouteCosts {
        obstacle_below_mu: 0.3,
        ..RouteCosts::DEFAULT
    };
    let mut quick = Routing::new(memory.clone(), costs);
    let mut whole = Routing::new(memory.clone(), costs);
    whole.pristine = None;
    let mut map = BevMap::filled(BevGrid::PAPER, 0.8, 0.9);
    for (ix, iy) in [(10, 40), (11, 40), (30, 5), (49, 99)] {
        map.set(ix, iy, 0.05, 0.1);
    }
    memory.fuse(&map, pose(4.0, -1.5, 0.7), None).expect("fuse");
    memory.fuse(&map, pose(6.0, -1.5, 0.7), None).expect("fuse");
    let patch = memory.take_patch(memory.generation(), &mut None);
    let _ = quick.run(patch_job(patch.clone(), costs));
    let _ = whole.run(patch_job(patch, costs));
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

#[test]
fn a_patch_the_mirror_refuses_drives_the_straight_line_and_says_why() {
    let mut memory = WorldMemory::new(MemoryConfig::DEFAULT, [0.0, 0.0]).expect("memory");
    let mut routing = Routing::new(memory.clone(), RouteCosts::DEFAULT);
    memory.correct_driven([0.5, 0.0], 0.4, 0.6, 0.3);
    let stale = memory.take_patch(memory.generation(), &mut None);
    // The mirror's grid moves on its own (it never does in use): the patch no longer fits.
    assert!(routing.mirror.follow([80.0, 0.0]).expect("follow"));
    let done = routing.run(patch_job(stale, RouteCosts::DEFAULT));
    let Replan::Unavailable(why) = &done.outcome else {
        panic!("{:?}", done.outcome);
    };
    assert!(why.contains("does not fit"), "{why}");
    assert_eq!(done.message.status, "unavailable");
    assert!(done.route.is_none());
}
