//! The scalar reference implementation of the rollout and the costs (plain f64, one sample at a
//! time, through `model::step` and `BevMap::sample`), and the check that the fast path equals it
//! given the same noise. Also the safety stops and parameter validation.

use super::*;
use crate::map::{BevGrid, BevMap, PlacedMap};
use crate::model::{Traction, step};

/// The footprint rule by brute force: the distance from a point's cell centre to the nearest
/// obstacle cell centre of `raw` (μ below the config's threshold), `None` off the map.
fn obstacle_distance(raw: &BevMap, cfg: &MppiConfig, x: f64, y: f64) -> Option<f64> {
    let g = raw.grid();
    let (ix, iy) = (g.x.index_of(x)?, g.y.index_of(y)?);
    let c = g.centre_m(ix, iy);
    let mut best = f64::INFINITY;
    for oy in 0..g.ny() {
        for ox in 0..g.nx() {
            if f64::from(raw.cell(ox, oy).0) < cfg.obstacle_below_mu {
                let o = g.centre_m(ox, oy);
                best = best.min((c[0] - o[0]).hypot(c[1] - o[1]));
            }
        }
    }
    Some(best)
}

/// The straightforward rollout and the eight cost terms (eq. 3 and the collision term),
/// unweighted, in f64: `map` is the filtered map the dynamics read, `raw` the map before the
/// kernel that the footprint rule reads.
#[allow(clippy::too_many_arguments)] // The two maps, the start, the controls and the reference.
fn reference_costs(
    map: &BevMap,
    raw: &BevMap,
    cfg: &MppiConfig,
    start: Pose2,
    dt_s: f64,
    v: &[f32],
    w: &[f32],
    r: &RefView<'_>,
) -> [f64; 8] {
    let n = v.len();
    let g = raw.grid();
    let diagonal = g.x.cell_m.hypot(g.y.cell_m);
    let floor = cfg.footprint_radius_m + diagonal + cfg.contact_margin_m;
    let band = floor + cfg.collision_margin_m;
    let far = |d: Option<f64>| d.unwrap_or(f64::INFINITY);
    let mut prev_d = far(obstacle_distance(raw, cfg, start.x_m, start.y_m));
    let escape = prev_d < floor;
    let mut pose = start;
    let mut alive = true;
    let mut hits = 0usize;
    let (mut mu, mut nu) = map.sample(pose.x_m, pose.y_m);
    let mut c = [0.0f64; 8];
    for t in 0..n {
        let cmd = Command {
            v_mps: f64::from(v[t]),
            omega_radps: f64::from(w[t]),
        };
        let traction = Traction {
            mu: f64::from(mu),
            nu: f64::from(nu),
        };
        let next = step(pose, cmd, traction, dt_s);
        let full = Traction {
            mu: 1.0,
            ..traction
        };
        let reach = step(pose, cmd, full, dt_s);
        let d = far(obstacle_distance(raw, cfg, reach.x_m, reach.y_m));
        let closer = d < prev_d - 1e-6;
        // The start of this test is clear of the obstacles, so a move below the floor is
        // always refused (the escape rule has its own test in `footprint`).
        assert!(!escape, "the test's start is below the floor");
        let refused = d < floor - 1e-6 || (closer && d < band - 1e-6);
        alive &= !refused;
        if alive {
            prev_d = d;
        }
        pose = if alive {
            next
        } else {
            Pose2 {
                yaw_rad: next.yaw_rad,
                ..pose
            }
        };
        (mu, nu) = map.sample(pose.x_m, pose.y_m);
        if !alive {
            mu = 0.0;
            hits += 1;
        }
        let dx = pose.x_m - f64::from(r.x[t]);
        let dy = pose.y_m - f64::from(r.y[t]);
        let dyaw = wrap_angle(pose.yaw_rad - f64::from(r.yaw[t]));
        if t + 1 < n {
            c[0] += dx * dx + dy * dy;
            c[1] += dyaw * dyaw;
        } else {
            c[4] = dx * dx + dy * dy;
        }
        c[2] += (cmd.v_mps - f64::from(r.v[t])).powi(2);
        c[3] += (cmd.omega_radps - f64::from(r.omega[t])).powi(2);
        c[5] -= f64::from(mu);
        c[6] -= f64::from(nu);
    }
    if hits > 0 {
        c[7] = 1.0 + hits as f64 / n as f64;
    }
    c
}

/// A map with a few obstacles, a grass patch and smooth variation.
fn test_map() -> BevMap {
    let g = BevGrid::PAPER;
    let mut map = BevMap::filled(g, 1.0, 1.0);
    for iy in 0..g.ny() {
        for ix in 0..g.nx() {
            let [x, y] = g.centre_m(ix, iy);
            let mut mu = 0.8 + 0.2 * (0.7 * x).sin() * (0.5 * y).cos();
            if (x - 3.0).abs() < 0.4 && (y - 0.3).abs() < 0.8 {
                mu = 0.0;
            }
            if (x - 5.5).abs() < 1.0 && y < -1.0 {
                mu = 0.5;
            }
            map.set(ix, iy, mu as f32, (0.9 * mu) as f32);
        }
    }
    map
}

fn input<'a>(map: &'a PlacedMap, reference: &'a [Pose2], now_ns: u64) -> ControlInput<'a> {
    ControlInput {
        now_ns,
        pose_in_world: Pose2::new(10.2, -4.9, 0.35),
        estimate_ok: true,
        map,
        map_t_ns: now_ns,
        reference,
        current_command: Command {
            v_mps: 0.4,
            omega_radps: -0.1,
        },
    }
}

fn curve(steps: usize, dt_s: f64) -> Vec<Pose2> {
    (1..=steps)
        .map(|i| {
            let s = 0.7 * dt_s * i as f64;
            Pose2::new(10.0 + s, -5.0 + 0.1 * s * s, 0.2 * s)
        })
        .collect()
}

/// Compares every sample's per-critic cost with the scalar reference.
fn check(cfg: MppiConfig, calls: usize) {
    let placed = PlacedMap {
        map: test_map(),
        world_from_ego: Pose2::new(10.0, -5.0, 0.3),
    };
    let reference = curve(cfg.steps, cfg.dt_s);
    let (samples, dt_s) = (cfg.samples, cfg.dt_s);
    let cfg_copy = cfg.clone();
    let mut mppi = Mppi::new(cfg).unwrap();
    let mut out = ControlOutput::default();
    for i in 0..calls {
        mppi.optimize_into(
            &input(&placed, &reference, i as u64 * 100_000_000),
            &mut out,
        );
        assert_eq!(out.stop_reason, None);
    }
    let mut worst = 0.0f64;
    for k in 0..samples {
        let (v, w, fast) = mppi.debug_sample(k);
        let (map, start, _, r) = mppi.debug_state();
        let want = reference_costs(map, &placed.map, &cfg_copy, start, dt_s, &v, &w, &r);
        for (c, (&f, &s)) in fast.iter().zip(&want).enumerate() {
            let err = (f64::from(f) - s).abs() / s.abs().max(1.0);
            worst = worst.max(err);
            assert!(
                err <= 1e-4,
                "sample {k} critic {c}: fast {f}, reference {s}"
            );
        }
    }
    assert!(worst > 0.0, "the comparison compared something");
}

#[test]
fn fast_rollouts_equal_the_scalar_reference() {
    check(MppiConfig::default(), 3);
    check(
        MppiConfig {
            samples: 64,
            steps: 20,
            dt_s: 0.2,
            max_omega_radps: 2.0,
            top_k: 10,
            blocks: 3,
            ..MppiConfig::default()
        },
        2,
    );
}

#[test]
fn the_result_does_not_depend_on_the_thread_count() {
    let placed = PlacedMap {
        map: test_map(),
        world_from_ego: Pose2::new(10.0, -5.0, 0.3),
    };
    let reference = curve(56, 0.1);
    let run = |threads: usize, on: Threads| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut mppi = Mppi::new(MppiConfig::default()).unwrap();
            mppi.set_threads(on);
            (0..3)
                .map(|i| mppi.optimize(&input(&placed, &reference, i * 100_000_000)))
                .last()
                .unwrap()
        })
    };
    let spread = run(2, Threads::Pool);
    assert_eq!(run(1, Threads::Pool), spread);
    // On the caller's thread alone: the same blocks, summed in the same order.
    assert_eq!(run(2, Threads::Caller), spread);
}

#[test]
fn outputs_are_consistent() {
    let placed = PlacedMap {
        map: test_map(),
        world_from_ego: Pose2::new(10.0, -5.0, 0.3),
    };
    let reference = curve(56, 0.1);
    let mut mppi = Mppi::new(MppiConfig::default()).unwrap();
    let out = mppi.optimize(&input(&placed, &reference, 0));
    assert_eq!(out.rollouts_world.len(), 50);
    assert_eq!(out.best_path_world.len(), 57);
    assert!(
        out.rollouts_world
            .windows(2)
            .all(|w| w[0].cost <= w[1].cost && w[0].weight >= w[1].weight)
    );
    assert!(out.rollouts_world.iter().all(|r| r.path_world.len() == 57));
    let sum: f64 = out.critics.iter().map(|c| c.cost).sum();
    assert!((sum - out.total_cost).abs() < 1e-9);
    assert_eq!(out.critics.len(), 8);
    assert!(out.effective_samples >= 1.0 && out.effective_samples <= 2000.0);
    // The first pose of every path is the robot.
    let p0 = out.best_path_world[0];
    assert!((p0.x_m - 10.2).abs() < 1e-6 && (p0.y_m + 4.9).abs() < 1e-6);
    // Limits: the command is within one step of acceleration from the current command.
    let cfg = MppiConfig::default();
    assert!((out.command.v_mps - 0.4).abs() <= cfg.max_accel_mps2 * cfg.dt_s + 1e-6);
    assert!(out.command.v_mps <= MppiParams::default().max_speed_mps + 1e-9);
}

/// Runs one call and expects a zero command with the given kind of reason.
fn check_stop(mutate: impl Fn(&mut ControlInput<'_>), want: fn(&StopReason) -> bool) {
    let placed = PlacedMap {
        map: test_map(),
        world_from_ego: Pose2::new(10.0, -5.0, 0.3),
    };
    let reference = curve(56, 0.1);
    let mut mppi = Mppi::new(MppiConfig::default()).unwrap();
    let mut inp = input(&placed, &reference, 1_000_000_000);
    mutate(&mut inp);
    let out = mppi.optimize(&inp);
    assert_eq!(out.command, Command::STOP);
    let reason = out.stop_reason.expect("a stop reason");
    assert!(want(&reason), "{reason:?}");
    assert!(!reason.to_string().is_empty());
    assert!(out.rollouts_world.is_empty() && out.best_path_world.is_empty());
}

#[test]
fn unsafe_inputs_command_zero_with_a_reason() {
    check_stop(
        |i| i.map_t_ns = i.now_ns - 600_000_000,
        |r| matches!(r, StopReason::MapStale { age_ms, .. } if (*age_ms - 600.0).abs() < 1e-9),
    );
    check_stop(|i| i.estimate_ok = false, |r| *r == StopReason::EstimateBad);
    check_stop(
        |i| i.pose_in_world.x_m = f64::NAN,
        |r| *r == StopReason::PoseNonFinite,
    );
    check_stop(|i| i.reference = &[], |r| *r == StopReason::NoReference);
    // Off the map every rollout stands still (μ = 0 outside), like on untraversable ground.
    check_stop(
        |i| i.pose_in_world = Pose2::new(100.0, 100.0, 0.0),
        |r| matches!(r, StopReason::Untraversable { mu, .. } if *mu == 0.0),
    );
    // A NaN in the reference poisons every cost; it is caught before the rollouts.
    const BAD: [Pose2; 1] = [Pose2::new(f64::NAN, 0.0, 0.0)];
    check_stop(
        |i| i.reference = &BAD,
        |r| matches!(r, StopReason::ReferenceNonFinite { index: 0 }),
    );
}

#[test]
fn a_nan_cost_stops_the_robot() {
    // A reference that is finite but overflows f32 makes the costs infinite.
    let far = [Pose2::new(1e30, 1e30, 0.0)];
    let placed = PlacedMap {
        map: test_map(),
        world_from_ego: Pose2::new(10.0, -5.0, 0.3),
    };
    let mut mppi = Mppi::new(MppiConfig {
        reference_margin_m: 0.0,
        ..MppiConfig::default()
    })
    .unwrap();
    // Clipping keeps this one in the map, so it is fine.
    let out = mppi.optimize(&input(&placed, &far, 0));
    assert_eq!(out.stop_reason, None);
    // A huge speed reference is not clipped (it is clamped to the limits), but a huge weight
    // is refused by validation, so force a non-finite cost through the totals directly.
    mppi.totals.fill(0.0);
    mppi.blocks[0].totals[3] = f32::NAN;
    assert!(matches!(
        mppi.update_weights(),
        Err(StopReason::CostNotFinite { sample: 3, .. })
    ));
}

#[test]
fn params_are_validated_and_a_bad_set_changes_nothing() {
    let mut mppi = Mppi::new(MppiConfig::default()).unwrap();
    let good = MppiParams {
        clearance_k: 7,
        w_mu: 5.0,
        ..MppiParams::default()
    };
    mppi.set_params(good).unwrap();
    assert_eq!(*mppi.params(), good);
    let bad = [
        MppiParams {
            clearance_k: 4,
            ..good
        },
        MppiParams {
            clearance_k: 11,
            ..good
        },
        MppiParams { w_nu: -1.0, ..good },
        MppiParams {
            q_pos: f64::NAN,
            ..good
        },
        MppiParams {
            lambda: 0.0,
            ..good
        },
        MppiParams {
            max_speed_mps: 2.5,
            ..good
        },
        MppiParams {
            max_speed_mps: 0.0,
            ..good
        },
    ];
    for p in bad {
        let err = mppi.set_params(p).unwrap_err();
        assert!(matches!(err, ControlError::BadParam { .. }), "{err}");
        assert_eq!(*mppi.params(), good);
    }
    for cfg in [
        MppiConfig {
            samples: 100,
            ..MppiConfig::default()
        },
        MppiConfig {
            dt_s: 0.0,
            ..MppiConfig::default()
        },
        MppiConfig {
            noise_smoothing: 1.0,
            ..MppiConfig::default()
        },
        MppiConfig {
            top_k: 5000,
            ..MppiConfig::default()
        },
    ] {
        assert!(matches!(
            Mppi::new(cfg),
            Err(ControlError::BadConfig { .. })
        ));
    }
}

#[test]
fn the_temperature_follows_the_cost_spread() {
    let placed = PlacedMap {
        map: test_map(),
        world_from_ego: Pose2::new(10.0, -5.0, 0.3),
    };
    let reference = curve(56, 0.1);
    let run = |params: MppiParams| {
        let mut mppi = Mppi::new(MppiConfig {
            params,
            ..MppiConfig::default()
        })
        .unwrap();
        let out = mppi.optimize(&input(&placed, &reference, 0));
        assert_eq!(out.stop_reason, None);
        assert!(out.temperature > 0.0);
        out
    };
    let base = run(MppiParams::default());
    // The default keeps a useful share of the samples, neither one nor all of them.
    assert!(
        base.effective_samples > 20.0 && base.effective_samples < 1000.0,
        "{}",
        base.effective_samples
    );
    // Greedier with a smaller λ, smoother with a larger one.
    let greedy = run(MppiParams {
        lambda: 0.02,
        ..MppiParams::default()
    });
    let smooth = run(MppiParams {
        lambda: 0.5,
        ..MppiParams::default()
    });
    assert!(greedy.effective_samples < base.effective_samples);
    assert!(smooth.effective_samples > base.effective_samples);
    // Scaling every critic weight scales the costs and the temperature alike, so the weights,
    // and with them the effective sample size, stay the same.
    let p = MppiParams::default();
    let scaled = run(MppiParams {
        q_pos: 10.0 * p.q_pos,
        q_yaw: 10.0 * p.q_yaw,
        r_v: 10.0 * p.r_v,
        r_omega: 10.0 * p.r_omega,
        qn_pos: 10.0 * p.qn_pos,
        w_mu: 10.0 * p.w_mu,
        w_nu: 10.0 * p.w_nu,
        ..p
    });
    let ratio = scaled.effective_samples / base.effective_samples;
    assert!((ratio - 1.0).abs() < 0.01, "{ratio}");
    assert!((scaled.temperature / base.temperature - 10.0).abs() < 0.1);
}
