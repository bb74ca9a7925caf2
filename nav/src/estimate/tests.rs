//! Scenario tests of the estimator on synthetic logs with known μ, ν and Δθ (the problem's
//! mathematics, the Jacobian and the bounded minimum, are tested in `problem_tests.rs`).

// Reason: the reference solver indexes matrices as in the formulas.
#![allow(clippy::needless_range_loop)]
// Reason: exact equality is the point here (bounds held exactly, labels frozen bit for bit).
#![allow(clippy::float_cmp)]

use super::synth::{Gaussian, SynthSpec, synth_datum, synthesize, weave};
use super::*;
use crate::geo::LatLonAlt;
use crate::model::{Command, Traction, wrap_angle};

/// One label compared with the truth at its time.
#[derive(Debug)]
struct Compared {
    t_s: f64,
    est: RheEstimate,
    /// Mean |ω| commanded over the horizon that ended here.
    mean_turn_radps: f64,
    pos_err_m: f64,
}

/// Synthesizes a log, labels it and pairs each label with the truth.
fn check(
    spec: &SynthSpec,
    config: &RheConfig,
    command: impl Fn(f64) -> Command + Copy,
    traction: impl Fn(f64) -> Traction,
) -> Vec<Compared> {
    let log = synthesize(spec, command, traction).unwrap();
    let out = label_log(&log.rows, config).unwrap();
    let datum = synth_datum().unwrap();
    out.labels
        .into_iter()
        .map(|est| {
            let t_s = est.t_ns as f64 * 1e-9;
            let k = (t_s / spec.dt_s).round() as usize;
            let truth_pose = log.truth[k].0;
            let enu = datum
                .to_enu(LatLonAlt::new(est.lat_deg, est.lon_deg, 0.0).unwrap())
                .unwrap();
            let pos_err_m = (enu.east_m - truth_pose.x_m).hypot(enu.north_m - truth_pose.y_m);
            let n = config.horizon_steps;
            let mean_turn_radps = (k.saturating_sub(n)..k)
                .map(|i| command(i as f64 * spec.dt_s).omega_radps.abs())
                .sum::<f64>()
                / n as f64;
            assert!(
                est.pose.is_finite() && est.traction.mu.is_finite(),
                "{est:?}"
            );
            assert!((0.0..=1.0).contains(&est.traction.mu), "{est:?}");
            assert!((0.0..=1.0).contains(&est.traction.nu), "{est:?}");
            assert!(
                (-std::f64::consts::PI..std::f64::consts::PI).contains(&est.compass_offset_rad)
            );
            Compared {
                t_s,
                est,
                mean_turn_radps,
                pos_err_m,
            }
        })
        .collect()
}

fn stats(errs: impl Iterator<Item = f64>) -> (f64, f64, f64) {
    let v: Vec<f64> = errs.collect();
    let n = v.len().max(1) as f64;
    let mean = v.iter().sum::<f64>() / n;
    let rms = (v.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
    let max = v.iter().fold(0.0_f64, |a, e| a.max(e.abs()));
    (mean, rms, max)
}

/// The first time after `from_s` from which the estimate stays within `tol` of `want`.
fn settle_time(got: &[Compared], from_s: f64, want: f64, tol: f64) -> Option<f64> {
    let mut since = None;
    for c in got.iter().filter(|c| c.t_s >= from_s) {
        if (c.est.traction.mu - want).abs() < tol {
            since.get_or_insert(c.t_s);
        } else {
            since = None;
        }
    }
    since.map(|t| t - from_s)
}

pub(super) fn spec(duration_s: f64, seed: u64) -> SynthSpec {
    SynthSpec {
        duration_s,
        compass_offset_rad: 12f64.to_radians(),
        seed,
        ..SynthSpec::default()
    }
}

/// The time after which the constant-parameter bounds hold on every update: the compass
/// offset starts unknown (the estimator assumes 0 against a true 12°) and must be learned from
/// the GNSS track; μ and ν are free from the first second.
const CONVERGENCE_S: f64 = 5.0;

#[test]
fn constant_parameters_are_recovered_with_5_cm_gnss() {
    // Slow weaving (a 16 s period) so that most horizons hold a sustained turn.
    let spec = spec(90.0, 7);
    let truth = Traction { mu: 0.7, nu: 0.6 };
    let got = check(&spec, &RheConfig::default(), weave(1.5, 0.6, 16.0), |_| {
        truth
    });
    let steady: Vec<&Compared> = got.iter().filter(|c| c.t_s >= CONVERGENCE_S).collect();
    assert!(steady.iter().all(|c| c.est.ok), "every solve converged");
    assert!(
        steady.iter().all(|c| !c.est.quality.change_detected),
        "the change test never fires on constant ground"
    );
    let (mu_mean, mu_rms, mu_max) = stats(steady.iter().map(|c| c.est.traction.mu - truth.mu));
    // "While turning": horizons with a commanded turn of at least 0.25 rad/s on average.
    let turning: Vec<&&Compared> = steady.iter().filter(|c| c.mean_turn_radps > 0.25).collect();
    assert!(turning.len() > 200, "{} turning horizons", turning.len());
    let (nu_mean, nu_rms, nu_max) = stats(turning.iter().map(|c| c.est.traction.nu - truth.nu));
    let (dt_mean, dt_rms, dt_max) = stats(
        steady
            .iter()
            .map(|c| wrap_angle(c.est.compass_offset_rad - spec.compass_offset_rad)),
    );
    let (_, pos_rms, pos_max) = stats(steady.iter().map(|c| c.pos_err_m));
    println!(
        "over {} updates after {CONVERGENCE_S} s: μ err mean {mu_mean:+.4} rms {mu_rms:.4} max \
         {mu_max:.4}; ν err mean {nu_mean:+.4} rms {nu_rms:.4} max {nu_max:.4}; Δθ err mean \
         {:+.3}° rms {:.3}° max {:.3}°; position rms {pos_rms:.3} m max {pos_max:.3} m",
        steady.len(),
        dt_mean.to_degrees(),
        dt_rms.to_degrees(),
        dt_max.to_degrees()
    );
    // The bounds on every single update, not only on average.
    assert!(mu_max < 0.02, "μ error up to {mu_max}");
    assert!(nu_max < 0.03, "ν error up to {nu_max} while turning");
    assert!(dt_max < 1f64.to_radians(), "Δθ error up to {dt_max} rad");
    // And the labels are unbiased.
    assert!(mu_mean.abs() < 0.005 && nu_mean.abs() < 0.005);
    assert!(pos_max < 0.1, "position error up to {pos_max} m");
}

#[test]
fn a_step_into_mud_is_tracked_within_2_s() {
    let step_s = 20.0;
    let got = check(
        &spec(40.0, 3),
        &RheConfig::default(),
        weave(1.0, 0.4, 8.0),
        |t| Traction {
            mu: if t < step_s { 1.0 } else { 0.3 },
            nu: 0.8,
        },
    );
    let before = got.iter().filter(|c| c.t_s >= 10.0 && c.t_s < step_s);
    let (_, _, before_max) = stats(before.map(|c| c.est.traction.mu - 1.0));
    let settle = settle_time(&got, step_s, 0.3, 0.05);
    let detected = got
        .iter()
        .find(|c| c.t_s >= step_s && c.est.quality.change_detected)
        .map(|c| c.t_s - step_s);
    println!(
        "μ before the step within {before_max:.4} of 1; change detected after {detected:?} s; \
         settles to 0.3 ± 0.05 in {settle:?} s"
    );
    assert!(before_max < 0.05);
    assert!(
        got.iter()
            .filter(|c| c.t_s >= 10.0 && c.t_s < step_s)
            .all(|c| !c.est.quality.change_detected)
    );
    assert!(
        detected.is_some_and(|d| d <= 1.0),
        "detected after {detected:?} s"
    );
    assert!(
        settle.is_some_and(|s| s <= 2.0 + 1e-9),
        "settled after {settle:?} s"
    );
}

#[test]
fn bounds_hold_when_the_data_pull_beyond_them() {
    // Faster than commanded: μ* = 1.3 and ν* = 1.25 pull above 1.
    let got = check(
        &spec(30.0, 11),
        &RheConfig::default(),
        weave(1.0, 0.6, 16.0),
        |_| Traction { mu: 1.3, nu: 1.25 },
    );
    let steady: Vec<&Compared> = got.iter().filter(|c| c.t_s >= 5.0).collect();
    // `check` asserts μ, ν ∈ [0, 1] on every label; here the bound is also exactly active.
    assert!(steady.iter().all(|c| c.est.traction.mu == 1.0 && c.est.ok));
    // With μ held at 1 below its true 1.3, the track's curvature νω/(μv) alone would ask for
    // ν ≈ 0.96 and the heading rate for 1.25, so a horizon may settle just inside the bound.
    let turning: Vec<&&Compared> = steady.iter().filter(|c| c.mean_turn_radps > 0.25).collect();
    let at_bound = turning.iter().filter(|c| c.est.traction.nu == 1.0).count();
    let alarms = steady
        .iter()
        .filter(|c| c.est.quality.change_detected)
        .count();
    println!(
        "ν at its bound on {at_bound} of {} turning horizons; {alarms} change alarms",
        turning.len()
    );
    assert!(
        at_bound * 20 >= turning.len() * 19,
        "{at_bound} of {}",
        turning.len()
    );
    assert!(steady.iter().all(|c| c.est.projected_gradient_norm < 1e-3));
    // Pushed backwards while commanded forward: μ* = −0.2 pulls below 0.
    let got = check(
        &spec(20.0, 12),
        &RheConfig::default(),
        weave(1.0, 0.0, 16.0),
        |_| Traction { mu: -0.2, nu: 1.0 },
    );
    let stuck: Vec<&Compared> = got.iter().filter(|c| c.t_s >= 5.0).collect();
    assert!(
        stuck.iter().all(|c| c.est.traction.mu == 0.0),
        "μ held at 0"
    );
}

#[test]
fn a_5_s_gnss_dropout_is_dead_reckoned_then_recovered() {
    let spec = SynthSpec {
        dropouts_s: vec![(20.0, 25.0)],
        ..spec(40.0, 5)
    };
    let truth = Traction { mu: 0.8, nu: 0.7 };
    let got = check(&spec, &RheConfig::default(), weave(1.0, 0.5, 8.0), |_| {
        truth
    });
    let during: Vec<&Compared> = got
        .iter()
        .filter(|c| c.t_s >= 20.0 && c.t_s < 25.0)
        .collect();
    assert!(during.iter().all(|c| c.est.ok));
    let (_, _, dr_max) = stats(during.iter().map(|c| c.pos_err_m));
    // Once the horizon holds no fix, μ and Δθ are held at their last estimate.
    let blind: Vec<&&Compared> = during.iter().filter(|c| c.t_s >= 22.05).collect();
    assert!(
        blind
            .iter()
            .all(|c| !c.est.quality.mu_observable && c.est.quality.gnss_used == 0)
    );
    assert!(
        blind
            .windows(2)
            .all(|w| w[0].est.traction.mu == w[1].est.traction.mu)
    );
    // The position uncertainty grows while dead reckoning.
    assert!(blind.last().unwrap().est.quality.std_east_m > blind[0].est.quality.std_east_m);
    let after: Vec<&Compared> = got.iter().filter(|c| c.t_s >= 27.0).collect();
    let (_, _, pos_after) = stats(after.iter().map(|c| c.pos_err_m));
    let (_, _, mu_after) = stats(after.iter().map(|c| c.est.traction.mu - truth.mu));
    println!(
        "dead reckoning error up to {dr_max:.3} m; after recovery position error up to \
         {pos_after:.3} m, μ error up to {mu_after:.4}"
    );
    assert!(dr_max < 0.5, "dead reckoning drifted {dr_max} m");
    assert!(pos_after < 0.1 && mu_after < 0.05);
    assert!(after.iter().all(|c| c.est.ok));
}

#[test]
fn a_standstill_does_not_move_the_labels() {
    let drive = weave(1.0, 0.5, 8.0);
    let command = move |t: f64| {
        if (15.0..30.0).contains(&t) {
            Command::STOP
        } else {
            drive(t)
        }
    };
    let got = check(&spec(40.0, 9), &RheConfig::default(), command, |_| {
        Traction { mu: 0.6, nu: 0.9 }
    });
    // From 17 s on the horizon holds no motion at all.
    let still: Vec<&Compared> = got
        .iter()
        .filter(|c| c.t_s >= 17.05 && c.t_s < 30.0)
        .collect();
    assert!(still.len() > 100);
    for w in still.windows(2) {
        assert_eq!(w[0].est.traction, w[1].est.traction);
        assert_eq!(w[0].est.compass_offset_rad, w[1].est.compass_offset_rad);
        assert!(!w[1].est.quality.mu_observable && !w[1].est.quality.compass_observable);
    }
    let (_, _, pos_max) = stats(still.iter().map(|c| c.pos_err_m));
    assert!(pos_max < 0.1, "standstill position error {pos_max} m");
    assert!((still[0].est.traction.mu - 0.6).abs() < 0.05);
}

#[test]
fn the_lever_arm_is_taken_into_account() {
    let lever_arm_m = [0.4, 0.15];
    let spec = SynthSpec {
        lever_arm_m,
        ..spec(40.0, 21)
    };
    let config = RheConfig {
        lever_arm_m,
        ..RheConfig::default()
    };
    let got = check(&spec, &config, weave(1.2, 0.6, 16.0), |_| Traction {
        mu: 0.9,
        nu: 0.5,
    });
    let steady: Vec<&Compared> = got.iter().filter(|c| c.t_s >= 10.0).collect();
    let (_, mu_rms, _) = stats(steady.iter().map(|c| c.est.traction.mu - 0.9));
    let (_, _, pos_max) = stats(steady.iter().map(|c| c.pos_err_m));
    let (_, dt_rms, _) = stats(
        steady
            .iter()
            .map(|c| wrap_angle(c.est.compass_offset_rad - spec.compass_offset_rad)),
    );
    assert!(mu_rms < 0.02 && pos_max < 0.1 && dt_rms < 1f64.to_radians());
}

#[test]
fn inaccurate_fixes_are_ignored() {
    let spec = spec(40.0, 4);
    let truth = Traction { mu: 0.8, nu: 0.7 };
    let mut log = synthesize(&spec, weave(1.0, 0.5, 8.0), |_| truth).unwrap();
    // Fixes 100 m off with a reported accuracy of 20 m, between 20 s and 25 s.
    for r in log
        .rows
        .iter_mut()
        .filter(|r| (20.0..25.0).contains(&r.t_s))
    {
        if let Some(g) = r.gnss.as_mut() {
            g.lat_deg += 0.001;
            g.accuracy_m = 20.0;
        }
    }
    let out = label_log(&log.rows, &RheConfig::default()).unwrap();
    let datum = synth_datum().unwrap();
    for est in &out.labels {
        let k = (est.t_ns as f64 * 1e-8).round() as usize;
        let enu = datum
            .to_enu(LatLonAlt::new(est.lat_deg, est.lon_deg, 0.0).unwrap())
            .unwrap();
        let err = (enu.east_m - log.truth[k].0.x_m).hypot(enu.north_m - log.truth[k].0.y_m);
        assert!(err < 0.5, "t = {} s: error {err} m", est.t_ns as f64 * 1e-9);
    }
}

#[test]
fn a_failed_solve_keeps_the_last_good_estimate_and_says_so() {
    // One iteration is too few to converge from a cold start, so some solves fail.
    let config = RheConfig {
        max_iterations: 1,
        ..RheConfig::default()
    };
    let log = synthesize(&spec(10.0, 2), weave(1.0, 0.5, 8.0), |_| Traction::FULL).unwrap();
    let out = label_log(&log.rows, &config).unwrap();
    let failed: Vec<&RheEstimate> = out.labels.iter().filter(|e| !e.ok).collect();
    assert!(!failed.is_empty());
    for e in &out.labels {
        assert!(
            e.pose.is_finite() && e.lat_deg.is_finite() && e.cost.is_finite(),
            "{e:?}"
        );
        assert!(
            e.traction.mu.is_finite() && e.quality.std_mu.is_finite(),
            "{e:?}"
        );
    }
    for e in failed {
        let reason = e.reason.as_deref().unwrap_or("");
        assert!(reason.contains("dead reckoning"), "{reason}");
    }
}

#[test]
fn bad_input_gets_a_clear_error() {
    let cfg = RheConfig::default();
    assert_eq!(label_log(&[], &cfg).unwrap_err(), LabelError::Empty);
    let log = synthesize(&spec(2.0, 1), weave(1.0, 0.0, 8.0), |_| Traction::FULL).unwrap();
    let mut rows = log.rows.clone();
    rows[5].t_s = 0.1;
    let e = label_log(&rows, &cfg).unwrap_err();
    assert!(matches!(e, LabelError::TimeBackwards { row: 5, .. }), "{e}");
    assert!(
        e.to_string().contains("row 5") && e.to_string().contains("backwards"),
        "{e}"
    );
    let mut rows = log.rows.clone();
    rows[7].yaw_rad = Some(f64::NAN);
    let e = label_log(&rows, &cfg).unwrap_err();
    assert!(
        matches!(
            e,
            LabelError::NonFinite {
                row: 7,
                field: "yaw_rad",
                ..
            }
        ),
        "{e}"
    );
    let mut rows = log.rows.clone();
    rows[3].command.v_mps = f64::INFINITY;
    assert_eq!(label_log(&rows, &cfg).unwrap_err().row(), Some(3));
    let mut rows = log.rows.clone();
    for r in &mut rows {
        if let Some(g) = r.gnss.as_mut() {
            g.accuracy_m = 25.0;
        }
    }
    assert!(matches!(
        label_log(&rows, &cfg).unwrap_err(),
        LabelError::NoFix { .. }
    ));
    let bad_cfg = RheConfig {
        dt_s: f64::NAN,
        ..RheConfig::default()
    };
    assert!(matches!(
        label_log(&log.rows, &bad_cfg).unwrap_err(),
        LabelError::Config(_)
    ));

    let mut rhe = Rhe::new(cfg, synth_datum().unwrap()).unwrap();
    let e = rhe.push_gnss(5, f64::NAN, 0.0, 1.0, None).unwrap_err();
    assert!(e.to_string().contains("t = 5 ns"), "{e}");
    assert!(rhe.push_gnss(5, 40.1106, -88.2073, 0.0, None).is_err());
    let not_pd = Some([[1.0, 2.0], [2.0, 1.0]]);
    assert!(matches!(
        rhe.push_gnss(5, 40.1106, -88.2073, 1.0, not_pd),
        Err(EstimateError::BadCovariance { .. })
    ));
    assert!(!rhe.push_gnss(6, 40.1106, -88.2073, 11.0, None).unwrap());
    assert!(
        rhe.push_gnss(7, 40.1106, -88.2073, 0.1, Some([[0.01, 0.0], [0.0, 0.04]]))
            .unwrap()
    );
    rhe.update(1_000_000_000).unwrap();
    assert!(matches!(
        rhe.update(900_000_000),
        Err(EstimateError::TimeBackwards { .. })
    ));
    assert!(rhe.push_yaw(3, 0.0).is_ok() && rhe.push_yaw(2, 0.0).is_err());
    assert!(
        rhe.push_command(
            1,
            Command {
                v_mps: f64::NAN,
                omega_radps: 0.0
            }
        )
        .is_err()
    );
}

#[test]
fn the_labeller_refuses_impossible_times() {
    let mut l = Labeller::new(RheConfig::default(), synth_datum().unwrap()).unwrap();
    l.push(10, Measurement::Yaw(0.0)).unwrap();
    let e = l.push(1 << 63, Measurement::Yaw(0.0)).unwrap_err();
    assert!(matches!(e, EstimateError::TimeTooLarge { .. }), "{e}");
    let e = l
        .push(label::MAX_GAP_NS + 11, Measurement::Yaw(0.0))
        .unwrap_err();
    assert!(matches!(e, EstimateError::TimeGap { .. }), "{e}");
    let e = l.push(5, Measurement::Yaw(0.0)).unwrap_err();
    assert!(matches!(e, EstimateError::TimeBackwards { .. }), "{e}");
    assert!(l.finish().unwrap().is_empty(), "no fix, no labels");
}

#[test]
fn before_the_first_fix_the_estimate_waits() {
    let mut rhe = Rhe::new(RheConfig::default(), synth_datum().unwrap()).unwrap();
    rhe.push_yaw(0, 0.5).unwrap();
    let e = rhe.update(100_000_000).unwrap();
    assert!(!e.ok && e.reason.is_some() && e.status.is_none());
    assert!(e.pose.is_finite() && e.lat_deg.is_finite());
}

/// A Gauss–Markov relative slip (σ 3 %, τ 0.5 s), the sim robot's, sampled every 0.1 s.
fn slip_series(seed: u64, steps: usize) -> Vec<[f64; 2]> {
    let mut noise = Gaussian::new(seed);
    let a = (-0.1_f64 / 0.5).exp();
    let mut slip = [0.0; 2];
    (0..=steps)
        .map(|_| {
            for v in &mut slip {
                *v = a * *v + 0.03 * (1.0 - a * a).sqrt() * noise.sample();
            }
            slip
        })
        .collect()
}

#[test]
fn the_bounds_hold_on_other_seeds_and_under_slip() {
    // The constant-parameter bounds on every update after convergence, over eight noise draws.
    let cfg = RheConfig::default();
    let truth = Traction { mu: 0.7, nu: 0.6 };
    let (mut mu_worst, mut nu_worst, mut dt_worst) = (0.0_f64, 0.0_f64, 0.0_f64);
    for seed in [1, 2, 3, 4, 5, 6, 7, 8] {
        let spec = spec(90.0, seed);
        let got = check(&spec, &cfg, weave(1.5, 0.6, 16.0), |_| truth);
        let steady: Vec<&Compared> = got.iter().filter(|c| c.t_s >= CONVERGENCE_S).collect();
        assert!(
            steady
                .iter()
                .all(|c| c.est.ok && !c.est.quality.change_detected)
        );
        mu_worst = mu_worst.max(stats(steady.iter().map(|c| c.est.traction.mu - truth.mu)).2);
        let turning = steady.iter().filter(|c| c.mean_turn_radps > 0.25);
        nu_worst = nu_worst.max(stats(turning.map(|c| c.est.traction.nu - truth.nu)).2);
        let dt = steady
            .iter()
            .map(|c| wrap_angle(c.est.compass_offset_rad - spec.compass_offset_rad));
        dt_worst = dt_worst.max(stats(dt).2);
    }
    // The sim's robot: RTK fixes (2 cm) and slip on μ and ν, which eq. (1) does not model.
    // The labels then follow the mean traction and the change test stays quiet.
    let (mut slip_alarms, mut slip_mu_worst, mut slip_mu_rms) = (0, 0.0_f64, 0.0_f64);
    for seed in [1, 2, 3] {
        let spec = SynthSpec {
            gnss_std_m: 0.02,
            ..spec(90.0, seed)
        };
        let slip = slip_series(seed + 100, 900);
        let got = check(&spec, &cfg, weave(1.0, 0.5, 12.0), |t| {
            let k = ((t / 0.1).round() as usize).min(900);
            Traction {
                mu: truth.mu * (1.0 + slip[k][0]),
                nu: truth.nu * (1.0 + slip[k][1]),
            }
        });
        let steady: Vec<&Compared> = got.iter().filter(|c| c.t_s >= CONVERGENCE_S).collect();
        slip_alarms += steady
            .iter()
            .filter(|c| c.est.quality.change_detected)
            .count();
        let (_, rms, max) = stats(steady.iter().map(|c| c.est.traction.mu - truth.mu));
        slip_mu_worst = slip_mu_worst.max(max);
        slip_mu_rms = slip_mu_rms.max(rms);
    }
    // The step into mud on other seeds.
    let settle: Vec<f64> = [1, 2, 4]
        .into_iter()
        .map(|seed| {
            let got = check(&spec(40.0, seed), &cfg, weave(1.0, 0.4, 8.0), |t| {
                Traction {
                    mu: if t < 20.0 { 1.0 } else { 0.3 },
                    nu: 0.8,
                }
            });
            settle_time(&got, 20.0, 0.3, 0.05).unwrap_or(f64::INFINITY)
        })
        .collect();
    println!(
        "worst over 8 seeds after {CONVERGENCE_S} s: μ {mu_worst:.4}, ν {nu_worst:.4}, Δθ \
         {:.3}°; under slip: {slip_alarms} change alarms, μ err (vs the mean) rms up to \
         {slip_mu_rms:.4}, max {slip_mu_worst:.4}; step settles in {settle:.1?} s",
        dt_worst.to_degrees()
    );
    assert!(mu_worst < 0.02 && nu_worst < 0.03 && dt_worst < 1f64.to_radians());
    assert_eq!(slip_alarms, 0);
    assert!(slip_mu_rms < 0.02);
    assert!(settle.iter().all(|&s| s <= 2.0 + 1e-9), "{settle:?}");
}
