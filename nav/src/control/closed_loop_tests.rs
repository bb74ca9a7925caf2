//! Closed-loop tests of the controller with the model (eq. 1) as the plant.
//!
//! Each step builds the ego map from a world-frame truth field at the robot's pose (so the map
//! moves with the robot, as perception's would), runs a mission's reference through the
//! controller, and steps the plant with the truth traction at the robot.

use super::*;
use crate::geo::{Datum, Enu, LatLonAlt};
use crate::map::{BevGrid, BevMap, PlacedMap};
use crate::mission::{Mission, MissionConfig, MissionStatus};
use crate::model::{Traction, step};

const DT_S: f64 = 0.1;
const CRUISE_MPS: f64 = 0.7;

/// A truth field: (μ, ν) at a world point.
type Field = dyn Fn(f64, f64) -> (f64, f64);

/// An axis-aligned rectangle `[x0, x1] × [y0, y1]` in the world.
#[derive(Debug, Clone, Copy)]
struct Rect {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
}

impl Rect {
    fn contains(&self, x: f64, y: f64) -> bool {
        (self.x0..=self.x1).contains(&x) && (self.y0..=self.y1).contains(&y)
    }

    fn distance(&self, x: f64, y: f64) -> f64 {
        let dx = (self.x0 - x).max(x - self.x1).max(0.0);
        let dy = (self.y0 - y).max(y - self.y1).max(0.0);
        dx.hypot(dy)
    }
}

/// The ego map at `pose`: the truth sampled at every cell centre.
fn ego_map(field: &Field, pose: Pose2) -> PlacedMap {
    let g = BevGrid::PAPER;
    let mut map = BevMap::filled(g, 0.0, 0.0);
    for iy in 0..g.ny() {
        for ix in 0..g.nx() {
            let [wx, wy] = pose.transform_point(g.centre_m(ix, iy));
            let (mu, nu) = field(wx, wy);
            map.set(ix, iy, mu as f32, nu as f32);
        }
    }
    PlacedMap {
        map,
        world_from_ego: pose,
    }
}

fn datum() -> Datum {
    Datum::new(LatLonAlt::new(40.11, -88.23, 220.0).unwrap()).unwrap()
}

fn geodetic(x_m: f64, y_m: f64) -> LatLonAlt {
    datum()
        .to_geodetic(Enu {
            east_m: x_m,
            north_m: y_m,
            up_m: 0.0,
        })
        .unwrap()
}

/// What a closed-loop run did.
#[derive(Debug)]
struct Run {
    path: Vec<Pose2>,
    status: MissionStatus,
    t_s: f64,
}

/// Drives a mission through local waypoints; `seen` is the controller's map, `truth` the
/// plant's ground (usually the same field).
fn drive(
    truth: &Field,
    seen: &Field,
    waypoints: &[(f64, f64)],
    params: MppiParams,
    max_s: f64,
) -> Run {
    let cfg = MppiConfig {
        params,
        ..MppiConfig::default()
    };
    drive_with(truth, seen, waypoints, cfg, max_s)
}

/// [`drive`] with a whole controller configuration.
fn drive_with(
    truth: &Field,
    seen: &Field,
    waypoints: &[(f64, f64)],
    cfg: MppiConfig,
    max_s: f64,
) -> Run {
    let wps: Vec<_> = waypoints.iter().map(|&(x, y)| geodetic(x, y)).collect();
    let mut mission = Mission::new(&wps, datum(), MissionConfig::WHEELED).unwrap();
    mission.start().unwrap();
    let steps = cfg.steps;
    let mut mppi = Mppi::new(cfg).unwrap();
    let mut pose = Pose2::default();
    let mut cmd = Command::STOP;
    let mut path = vec![pose];
    let mut out = ControlOutput::default();
    let mut reference = Vec::new();
    let mut t = 0u64;
    let max_steps = (max_s / DT_S) as usize;
    for _ in 0..max_steps {
        let now_ns = t * 100_000_000;
        if mission.update(pose, now_ns).status != MissionStatus::Running {
            break;
        }
        mission.reference_into(pose, steps, DT_S, CRUISE_MPS, &mut reference);
        let placed = ego_map(seen, pose);
        mppi.optimize_into(
            &ControlInput {
                now_ns,
                pose_in_world: pose,
                estimate_ok: true,
                map: &placed,
                map_t_ns: now_ns,
                reference: &reference,
                current_command: cmd,
            },
            &mut out,
        );
        assert_eq!(out.stop_reason, None, "at t = {:.1} s", t as f64 * DT_S);
        cmd = out.command;
        let (mu, nu) = truth(pose.x_m, pose.y_m);
        pose = step(pose, cmd, Traction { mu, nu }, DT_S);
        path.push(pose);
        t += 1;
    }
    Run {
        path,
        status: mission.state().status,
        t_s: t as f64 * DT_S,
    }
}

fn describe(run: &Run) -> String {
    let pts: Vec<String> = run
        .path
        .iter()
        .step_by(10)
        .map(|p| format!("({:.2},{:.2})", p.x_m, p.y_m))
        .collect();
    format!("{:?} after {:.1} s: {}", run.status, run.t_s, pts.join(" "))
}

fn open_field(_x: f64, _y: f64) -> (f64, f64) {
    (1.0, 1.0)
}

const WALL: Rect = Rect {
    x0: 4.0,
    x1: 4.6,
    y0: -1.5,
    y1: 1.5,
};

fn wall_field(x: f64, y: f64) -> (f64, f64) {
    if WALL.contains(x, y) {
        (0.0, 0.0)
    } else {
        (1.0, 1.0)
    }
}

#[test]
fn a_wall_across_the_way_is_never_touched() {
    // The README's example: the goal straight beyond a wall 3 m wide. The controller alone
    // sees the wall and stops short of it instead of pushing into it; going round a wall wider
    // than the rollouts reach is the route planner's work (its closed-loop test is in `route`).
    let run = drive(
        &wall_field,
        &wall_field,
        &[(10.0, 0.0)],
        MppiParams::default(),
        20.0,
    );
    // The footprint (a disc of 0.3 m) never touches the wall.
    assert!(
        run.path.iter().all(|p| WALL.distance(p.x_m, p.y_m) > 0.3),
        "{}",
        describe(&run)
    );
}

/// A band of tall grass across the whole route (|y| ≤ 15 m): going round is > 3× longer.
const GRASS: Rect = Rect {
    x0: 4.0,
    x1: 5.0,
    y0: -15.0,
    y1: 15.0,
};

fn grass_field(x: f64, y: f64) -> (f64, f64) {
    if GRASS.contains(x, y) {
        (0.8, 0.8)
    } else {
        (1.0, 1.0)
    }
}

/// What a geometric (obstacle/free) map makes of the grass: an obstacle.
fn geometric_field(x: f64, y: f64) -> (f64, f64) {
    if GRASS.contains(x, y) {
        (0.0, 0.0)
    } else {
        (1.0, 1.0)
    }
}

#[test]
fn tall_grass_is_driven_straight_through() {
    // The detour round the band's end is more than three times the straight route.
    let detour = 2.0 * (4.5f64.hypot(GRASS.y1) + 5.5f64.hypot(GRASS.y1));
    assert!(detour > 3.0 * 10.0);
    let run = drive(
        &grass_field,
        &grass_field,
        &[(10.0, 0.0)],
        MppiParams::default(),
        30.0,
    );
    assert_eq!(run.status, MissionStatus::Reached, "{}", describe(&run));
    let max_abs_y = run.path.iter().map(|p| p.y_m.abs()).fold(0.0, f64::max);
    assert!(max_abs_y < 1.0, "{}", describe(&run));
    assert!(run.t_s < 20.0, "{}", describe(&run));

    // One planning step in front of the band: with the learned map the chosen path crosses it;
    // with a geometric map it stops at the band.
    let plan = |field: &Field| {
        let placed = ego_map(field, Pose2::new(2.0, 0.0, 0.0));
        let reference: Vec<Pose2> = (1..=56)
            .map(|i| Pose2::new(2.0 + CRUISE_MPS * DT_S * i as f64, 0.0, 0.0))
            .collect();
        let mut mppi = Mppi::new(MppiConfig::default()).unwrap();
        let mut out = ControlOutput::default();
        for i in 0..5 {
            let now_ns = i * 100_000_000;
            mppi.optimize_into(
                &ControlInput {
                    now_ns,
                    pose_in_world: Pose2::new(2.0, 0.0, 0.0),
                    estimate_ok: true,
                    map: &placed,
                    map_t_ns: now_ns,
                    reference: &reference,
                    current_command: Command {
                        v_mps: CRUISE_MPS,
                        omega_radps: 0.0,
                    },
                },
                &mut out,
            );
        }
        out.best_path_world
            .iter()
            .map(|p| p.x_m)
            .fold(f64::MIN, f64::max)
    };
    let learned = plan(&grass_field);
    let geometric = plan(&geometric_field);
    assert!(learned > GRASS.x1, "learned map path ends at x = {learned}");
    assert!(
        geometric <= GRASS.x0 + 0.01,
        "geometric map path reaches x = {geometric}"
    );
}

const POST: Rect = Rect {
    x0: 4.7,
    x1: 5.3,
    y0: 0.25,
    y1: 0.85,
};

fn post_field(x: f64, y: f64) -> (f64, f64) {
    if POST.contains(x, y) {
        (0.0, 0.0)
    } else {
        (1.0, 1.0)
    }
}

#[test]
fn a_larger_clearance_kernel_keeps_the_path_farther_from_an_obstacle() {
    // The footprint rule alone keeps the path 0.9 m from the post; without it (a point robot)
    // the kernel's own effect shows.
    let clearance = |k: usize| {
        let cfg = MppiConfig {
            params: MppiParams {
                clearance_k: k,
                ..MppiParams::default()
            },
            footprint_radius_m: 0.0,
            collision_margin_m: 0.0,
            ..MppiConfig::default()
        };
        let run = drive_with(&post_field, &post_field, &[(10.0, 0.0)], cfg, 30.0);
        assert_eq!(
            run.status,
            MissionStatus::Reached,
            "k = {k}: {}",
            describe(&run)
        );
        let d = run
            .path
            .iter()
            .map(|p| POST.distance(p.x_m, p.y_m))
            .fold(f64::INFINITY, f64::min);
        (d, run)
    };
    let (d1, r1) = clearance(1);
    let (d7, r7) = clearance(7);
    assert!(
        d7 > d1 + 0.1,
        "k=1: {d1:.3} m, k=7: {d7:.3} m\n{}\n{}",
        describe(&r1),
        describe(&r7)
    );
}

#[test]
fn a_mission_through_three_waypoints_completes() {
    let run = drive(
        &open_field,
        &open_field,
        &[(6.0, 0.0), (6.0, 6.0), (0.0, 6.0)],
        MppiParams::default(),
        60.0,
    );
    assert_eq!(run.status, MissionStatus::Reached, "{}", describe(&run));
    let end = run.path.last().copied().unwrap_or_default();
    assert!(end.x_m.hypot(end.y_m - 6.0) <= 1.5, "{}", describe(&run));
}

/// A pit of untraversable ground (μ = 0, ν = 1: the robot could turn on the spot, not move).
const PIT: Rect = Rect {
    x0: -0.5,
    x1: 0.5,
    y0: -0.5,
    y1: 0.5,
};

fn pit_field(x: f64, y: f64) -> (f64, f64) {
    if PIT.contains(x, y) {
        (0.0, 1.0)
    } else {
        (1.0, 1.0)
    }
}

/// One controller call at `pose` on the ego map of `field`, with a straight reference ahead.
fn plan_at(
    mppi: &mut Mppi,
    field: &Field,
    pose: Pose2,
    now_ns: u64,
    cmd: Command,
) -> ControlOutput {
    let reference: Vec<Pose2> = (1..=56)
        .map(|i| pose.compose(&Pose2::new(CRUISE_MPS * DT_S * i as f64, 0.0, 0.0)))
        .collect();
    mppi.optimize(&ControlInput {
        now_ns,
        pose_in_world: pose,
        estimate_ok: true,
        map: &ego_map(field, pose),
        map_t_ns: now_ns,
        reference: &reference,
        current_command: cmd,
    })
}

#[test]
fn a_robot_on_untraversable_ground_stops_with_a_reason() {
    let mut mppi = Mppi::new(MppiConfig::default()).unwrap();
    let mut pose = Pose2::default();
    let mut cmd = Command {
        v_mps: 0.5,
        omega_radps: 0.2,
    };
    for i in 0..5u64 {
        let out = plan_at(&mut mppi, &pit_field, pose, i * 100_000_000, cmd);
        assert_eq!(out.command, Command::STOP, "call {i}");
        let reason = out.stop_reason.clone().expect("a stop reason");
        assert!(
            matches!(reason, StopReason::Untraversable { mu, .. } if mu == 0.0),
            "{reason:?}"
        );
        assert!(reason.to_string().contains("untraversable"), "{reason}");
        assert!(out.rollouts_world.is_empty() && out.best_path_world.is_empty());
        cmd = out.command;
        let (mu, nu) = pit_field(pose.x_m, pose.y_m);
        pose = step(pose, cmd, Traction { mu, nu }, DT_S);
    }
    assert_eq!(pose, Pose2::default(), "the robot did not move");

    // Out of the pit it drives again, with the clearance kernel.
    let pose = Pose2::new(PIT.x1 + 0.5, 0.0, 0.0);
    let out = plan_at(&mut mppi, &pit_field, pose, 1_000_000_000, Command::STOP);
    assert_eq!(out.stop_reason, None);
    assert_eq!(out.clearance_k_used, 3);
    assert!(out.command.v_mps > 0.0, "{:?}", out.command);

    // Just outside the pit the map is traversable, but the clearance kernel (k = 3) widens the
    // pit by a cell, so with it every rollout would stand still: the call plans without the
    // kernel, and the robot drives out of the margin.
    let mut pose = Pose2::new(PIT.x1 + 0.04, 0.0, 0.0);
    let mut cmd = Command::STOP;
    let mut used = Vec::new();
    for i in 0..20u64 {
        let out = plan_at(
            &mut mppi,
            &pit_field,
            pose,
            2_000_000_000 + i * 100_000_000,
            cmd,
        );
        assert_eq!(out.stop_reason, None, "call {i}");
        used.push(out.clearance_k_used);
        cmd = out.command;
        let (mu, nu) = pit_field(pose.x_m, pose.y_m);
        pose = step(pose, cmd, Traction { mu, nu }, DT_S);
    }
    assert_eq!(used[0], 1);
    assert_eq!(used.last(), Some(&3), "{used:?}");
    assert!(pose.x_m > PIT.x1 + 0.2, "{pose:?}");
}

/// A wall across the way with a doorway 1.8 m wide, centred 0.4 m off the straight line.
fn door_field(x: f64, y: f64) -> (f64, f64) {
    let in_wall = (4.0..=4.4).contains(&x) && y.abs() <= 6.0;
    let in_door = (y - 0.4).abs() < 0.9;
    if in_wall && !in_door {
        (0.0, 0.0)
    } else {
        (1.0, 1.0)
    }
}

/// The distance from a point to the door's wall (two slabs).
fn door_wall_distance(x: f64, y: f64) -> f64 {
    let slab = |y0: f64, y1: f64| {
        let dx = (4.0 - x).max(x - 4.4).max(0.0);
        let dy = (y0 - y).max(y - y1).max(0.0);
        dx.hypot(dy)
    };
    slab(-6.0, 0.4 - 0.9).min(slab(0.4 + 0.9, 6.0))
}

#[test]
fn a_doorway_1_8_m_wide_is_entered_without_touching_its_frame() {
    let run = drive(
        &door_field,
        &door_field,
        &[(9.0, 0.4)],
        MppiParams::default(),
        40.0,
    );
    assert_eq!(run.status, MissionStatus::Reached, "{}", describe(&run));
    let closest = run
        .path
        .iter()
        .map(|p| door_wall_distance(p.x_m, p.y_m))
        .fold(f64::INFINITY, f64::min);
    // The footprint is a disc of 0.3 m.
    assert!(
        closest > 0.3,
        "the footprint came within {closest:.3} m of the frame\n{}",
        describe(&run)
    );
}
