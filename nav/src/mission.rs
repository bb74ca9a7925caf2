//! GNSS waypoint missions: validation, progress (idle, running, paused, reached, failed,
//! aborted) and the reference path for the controller.
//!
//! Waypoints come as (lat, lon) and are converted into the local ENU world frame about the
//! datum. The reference handed to the controller is a path from the robot through the remaining
//! waypoints, sampled at the cruise speed, so the controller sees where the route turns instead
//! of a single goal point repeated over the horizon.

use crate::geo::{Datum, GeoError, LatLonAlt};
use crate::model::Pose2;

/// Why a mission or an operation on it was refused. A refused mission changes nothing.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MissionError {
    #[error("a mission needs at least one waypoint")]
    Empty,
    #[error("waypoint {index}: {source}")]
    Invalid { index: usize, source: GeoError },
    #[error("waypoint {index} is {distance_m:.0} m from the datum, more than {limit_m:.0} m")]
    TooFar {
        index: usize,
        distance_m: f64,
        limit_m: f64,
    },
    #[error(
        "waypoint {index} duplicates waypoint {previous} ({distance_m:.3} m apart, \
         minimum {min_m} m)"
    )]
    Duplicate {
        index: usize,
        previous: usize,
        distance_m: f64,
        min_m: f64,
    },
    #[error("mission config {name} = {value} is invalid: must be {rule}")]
    BadConfig {
        name: &'static str,
        value: f64,
        rule: &'static str,
    },
    #[error("cannot {action} a mission that is {status:?}")]
    BadTransition {
        action: &'static str,
        status: MissionStatus,
    },
}

/// Mission settings; the goal radius comes from the robot profile.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MissionConfig {
    /// A waypoint is reached within this distance (1.5 m wheeled, 0.5 m quadruped).
    pub goal_radius_m: f64,
    /// Waypoints farther than this from the datum are refused.
    pub max_distance_from_datum_m: f64,
    /// Consecutive waypoints closer than this are duplicates. Non-adjacent repeats are allowed,
    /// so a loop may end where it started.
    pub min_spacing_m: f64,
    /// The mission fails when the distance to the active waypoint has not shrunk by
    /// `stall_progress_m` for this long.
    pub stall_timeout_s: f64,
    pub stall_progress_m: f64,
}

impl MissionConfig {
    /// The wheeled robot's profile (goal radius 1.5 m).
    pub const WHEELED: Self = Self {
        goal_radius_m: 1.5,
        max_distance_from_datum_m: 5000.0,
        min_spacing_m: 0.1,
        stall_timeout_s: 60.0,
        stall_progress_m: 0.5,
    };

    /// The quadruped's profile (goal radius 0.5 m).
    pub const QUADRUPED: Self = Self {
        goal_radius_m: 0.5,
        ..Self::WHEELED
    };

    fn validate(&self) -> Result<(), MissionError> {
        for (name, value) in [
            ("goal_radius_m", self.goal_radius_m),
            ("max_distance_from_datum_m", self.max_distance_from_datum_m),
            ("stall_timeout_s", self.stall_timeout_s),
            ("stall_progress_m", self.stall_progress_m),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(MissionError::BadConfig {
                    name,
                    value,
                    rule: "finite and > 0",
                });
            }
        }
        if !(self.min_spacing_m.is_finite() && self.min_spacing_m >= 0.0) {
            return Err(MissionError::BadConfig {
                name: "min_spacing_m",
                value: self.min_spacing_m,
                rule: "finite and >= 0",
            });
        }
        Ok(())
    }
}

impl Default for MissionConfig {
    fn default() -> Self {
        Self::WHEELED
    }
}

/// Where a mission stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MissionStatus {
    Idle,
    Running,
    Paused,
    Reached,
    Failed,
    Aborted,
}

/// One waypoint: as given, in the local frame, and whether it was reached.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WaypointState {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub x_m: f64,
    pub y_m: f64,
    pub reached: bool,
}

/// The mission's state, as streamed on `/mission/state`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MissionState {
    pub status: MissionStatus,
    pub reason: Option<String>,
    pub waypoints: Vec<WaypointState>,
    /// The waypoint being driven to (equal to the count once all are reached).
    pub active_index: usize,
    pub distance_to_next_m: Option<f64>,
}

/// A mission: waypoints in the local frame and the progress through them.
#[derive(Debug, Clone)]
pub struct Mission {
    cfg: MissionConfig,
    datum: Datum,
    state: MissionState,
    /// The best distance to the active waypoint, and when it last improved.
    stall_best_m: f64,
    stall_since_ns: Option<u64>,
}

impl Mission {
    /// A mission through `waypoints` (altitudes are ignored), idle until started.
    pub fn new(
        waypoints: &[LatLonAlt],
        datum: Datum,
        cfg: MissionConfig,
    ) -> Result<Self, MissionError> {
        cfg.validate()?;
        let waypoints = validate(waypoints, &datum, &cfg)?;
        Ok(Self {
            cfg,
            datum,
            state: MissionState {
                status: MissionStatus::Idle,
                reason: None,
                waypoints,
                active_index: 0,
                distance_to_next_m: None,
            },
            stall_best_m: f64::INFINITY,
            stall_since_ns: None,
        })
    }

    /// Replaces the waypoints (the mission becomes idle). On error nothing changes.
    pub fn set_waypoints(&mut self, waypoints: &[LatLonAlt]) -> Result<(), MissionError> {
        let fresh = Self::new(waypoints, self.datum, self.cfg)?;
        *self = fresh;
        Ok(())
    }

    pub fn state(&self) -> &MissionState {
        &self.state
    }

    pub fn config(&self) -> &MissionConfig {
        &self.cfg
    }

    pub fn datum(&self) -> &Datum {
        &self.datum
    }

    /// Starts (or restarts) from the first waypoint.
    pub fn start(&mut self) -> Result<&MissionState, MissionError> {
        if matches!(
            self.state.status,
            MissionStatus::Running | MissionStatus::Paused
        ) {
            return Err(self.bad("start"));
        }
        for w in &mut self.state.waypoints {
            w.reached = false;
        }
        self.state.active_index = 0;
        self.state.reason = None;
        self.state.status = MissionStatus::Running;
        self.reset_stall();
        Ok(&self.state)
    }

    pub fn pause(&mut self) -> Result<&MissionState, MissionError> {
        self.transition("pause", MissionStatus::Running, MissionStatus::Paused)
    }

    pub fn resume(&mut self) -> Result<&MissionState, MissionError> {
        self.transition("resume", MissionStatus::Paused, MissionStatus::Running)?;
        self.reset_stall();
        Ok(&self.state)
    }

    /// Aborts a running or paused mission (by the operator).
    pub fn abort(&mut self, reason: &str) -> Result<&MissionState, MissionError> {
        self.end("abort", MissionStatus::Aborted, reason)
    }

    /// Fails a running or paused mission (for the caller's own reasons, e.g. the robot is stuck).
    pub fn fail(&mut self, reason: &str) -> Result<&MissionState, MissionError> {
        self.end("fail", MissionStatus::Failed, reason)
    }

    /// Tracks progress: marks waypoints within the goal radius as reached (skipping any next
    /// waypoint that is already within it), finishes the mission after the last, and fails it
    /// when no progress is made for `stall_timeout_s`.
    pub fn update(&mut self, pose: Pose2, now_ns: u64) -> &MissionState {
        if self.state.status != MissionStatus::Running || !pose.is_finite() {
            return &self.state;
        }
        let n = self.state.waypoints.len();
        let mut d = self.distance_to_active(pose);
        while let Some(dist) = d {
            if dist > self.cfg.goal_radius_m {
                break;
            }
            let i = self.state.active_index;
            self.state.waypoints[i].reached = true;
            self.state.active_index += 1;
            self.reset_stall();
            d = self.distance_to_active(pose);
        }
        self.state.distance_to_next_m = d;
        let Some(dist) = d else {
            self.state.active_index = n;
            self.state.status = MissionStatus::Reached;
            return &self.state;
        };
        if dist <= self.stall_best_m - self.cfg.stall_progress_m || self.stall_since_ns.is_none() {
            self.stall_best_m = dist;
            self.stall_since_ns = Some(now_ns);
        } else if let Some(since) = self.stall_since_ns {
            let stalled_s = now_ns.saturating_sub(since) as f64 / 1e9;
            if stalled_s > self.cfg.stall_timeout_s {
                self.state.status = MissionStatus::Failed;
                self.state.reason = Some(format!(
                    "no progress toward waypoint {} for {:.0} s ({dist:.1} m away)",
                    self.state.active_index, stalled_s
                ));
            }
        }
        &self.state
    }

    /// The reference for the controller: `steps` poses at times Δt, 2Δt, … along the path from
    /// the robot through the remaining waypoints at `cruise_mps`, holding at the last waypoint.
    /// Empty unless the mission is running.
    pub fn reference(&self, pose: Pose2, steps: usize, dt_s: f64, cruise_mps: f64) -> Vec<Pose2> {
        let mut out = Vec::with_capacity(steps);
        self.reference_into(pose, steps, dt_s, cruise_mps, &mut out);
        out
    }

    /// [`Mission::reference`] into a reused vector.
    pub fn reference_into(
        &self,
        pose: Pose2,
        steps: usize,
        dt_s: f64,
        cruise_mps: f64,
        out: &mut Vec<Pose2>,
    ) {
        self.reference_via(pose, &[], steps, dt_s, cruise_mps, out);
    }

    /// The reference along a route to the active waypoint (the planner's, world frame, from
    /// near the robot to the waypoint) and then on through the remaining waypoints. The route
    /// is joined at its point nearest the robot, so a route planned a moment ago still fits;
    /// an empty route is the straight line.
    pub fn reference_via(
        &self,
        pose: Pose2,
        route_world: &[[f64; 2]],
        steps: usize,
        dt_s: f64,
        cruise_mps: f64,
        out: &mut Vec<Pose2>,
    ) {
        out.clear();
        if self.state.status != MissionStatus::Running || !pose.is_finite() {
            return;
        }
        let rest = &self.state.waypoints[self.state.active_index.min(self.state.waypoints.len())..];
        if rest.is_empty() {
            return;
        }
        let here = [pose.x_m, pose.y_m];
        let join = nearest_vertex(route_world, here).map_or(route_world.len(), |i| i + 1);
        let via = &route_world[join.min(route_world.len())..];
        let point = |i: usize| -> Option<[f64; 2]> {
            match via.get(i) {
                Some(p) => Some(*p),
                None => rest.get(i - via.len()).map(|w| [w.x_m, w.y_m]),
            }
        };
        let step_m = (cruise_mps * dt_s).max(0.0);
        // Walk the polyline robot → via … → rest[0] → rest[1] … carrying the arc length left.
        let mut seg = 0;
        let mut a = here;
        let mut yaw = pose.yaw_rad;
        let mut left_m = step_m;
        while out.len() < steps {
            let Some(b) = point(seg) else {
                // Past the last waypoint: hold it.
                out.push(Pose2::new(a[0], a[1], yaw));
                continue;
            };
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let len = dx.hypot(dy);
            if len > 1e-9 {
                yaw = dy.atan2(dx);
            }
            if left_m <= len {
                let f = if len > 1e-9 { left_m / len } else { 0.0 };
                a = [a[0] + f * dx, a[1] + f * dy];
                out.push(Pose2::new(a[0], a[1], yaw));
                left_m = step_m;
            } else {
                left_m -= len;
                a = b;
                seg += 1;
            }
        }
    }

    /// The active waypoint in the world frame, with its index; `None` when none is left.
    pub fn active_waypoint(&self) -> Option<(usize, [f64; 2])> {
        let i = self.state.active_index;
        self.state.waypoints.get(i).map(|w| (i, [w.x_m, w.y_m]))
    }

    fn distance_to_active(&self, pose: Pose2) -> Option<f64> {
        self.state
            .waypoints
            .get(self.state.active_index)
            .map(|w| (w.x_m - pose.x_m).hypot(w.y_m - pose.y_m))
    }

    fn reset_stall(&mut self) {
        self.stall_best_m = f64::INFINITY;
        self.stall_since_ns = None;
    }

    fn bad(&self, action: &'static str) -> MissionError {
        MissionError::BadTransition {
            action,
            status: self.state.status,
        }
    }

    fn transition(
        &mut self,
        action: &'static str,
        from: MissionStatus,
        to: MissionStatus,
    ) -> Result<&MissionState, MissionError> {
        if self.state.status != from {
            return Err(self.bad(action));
        }
        self.state.status = to;
        Ok(&self.state)
    }

    fn end(
        &mut self,
        action: &'static str,
        to: MissionStatus,
        reason: &str,
    ) -> Result<&MissionState, MissionError> {
        if !matches!(
            self.state.status,
            MissionStatus::Running | MissionStatus::Paused
        ) {
            return Err(self.bad(action));
        }
        self.state.status = to;
        self.state.reason = Some(reason.to_owned());
        Ok(&self.state)
    }
}

/// Checks and converts waypoints: finite and in range, near the datum, no consecutive duplicates.
fn validate(
    waypoints: &[LatLonAlt],
    datum: &Datum,
    cfg: &MissionConfig,
) -> Result<Vec<WaypointState>, MissionError> {
    if waypoints.is_empty() {
        return Err(MissionError::Empty);
    }
    let mut out: Vec<WaypointState> = Vec::with_capacity(waypoints.len());
    for (index, w) in waypoints.iter().enumerate() {
        let flat = LatLonAlt {
            alt_m: datum.origin().alt_m,
            ..*w
        };
        let enu = datum
            .to_enu(flat)
            .map_err(|source| MissionError::Invalid { index, source })?;
        let distance_m = enu.east_m.hypot(enu.north_m);
        if distance_m.is_nan() || distance_m > cfg.max_distance_from_datum_m {
            return Err(MissionError::TooFar {
                index,
                distance_m,
                limit_m: cfg.max_distance_from_datum_m,
            });
        }
        if let Some(prev) = out.last() {
            let d = (prev.x_m - enu.east_m).hypot(prev.y_m - enu.north_m);
            if d < cfg.min_spacing_m || d == 0.0 {
                return Err(MissionError::Duplicate {
                    index,
                    previous: index - 1,
                    distance_m: d,
                    min_m: cfg.min_spacing_m,
                });
            }
        }
        out.push(WaypointState {
            lat_deg: w.lat_deg,
            lon_deg: w.lon_deg,
            x_m: enu.east_m,
            y_m: enu.north_m,
            reached: false,
        });
    }
    Ok(out)
}

/// The index of the route vertex nearest to `p`, `None` for an empty route.
fn nearest_vertex(route: &[[f64; 2]], p: [f64; 2]) -> Option<usize> {
    route
        .iter()
        .enumerate()
        .map(|(i, q)| (i, (q[0] - p[0]).hypot(q[1] - p[1])))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(i, _)| i)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::Enu;

    fn datum() -> Datum {
        Datum::new(LatLonAlt::new(40.1, -88.2, 200.0).unwrap()).unwrap()
    }

    /// The geodetic position of a local point.
    fn at(x_m: f64, y_m: f64) -> LatLonAlt {
        datum()
            .to_geodetic(Enu {
                east_m: x_m,
                north_m: y_m,
                up_m: 0.0,
            })
            .unwrap()
    }

    /// A mission through local points, started, with the given profile.
    fn check(points: &[(f64, f64)], cfg: MissionConfig) -> Mission {
        let wps: Vec<_> = points.iter().map(|&(x, y)| at(x, y)).collect();
        let mut m = Mission::new(&wps, datum(), cfg).unwrap();
        assert_eq!(m.state().status, MissionStatus::Idle);
        for (w, &(x, y)) in m.state().waypoints.iter().zip(points) {
            assert!((w.x_m - x).abs() < 1e-3 && (w.y_m - y).abs() < 1e-3);
        }
        m.start().unwrap();
        m
    }

    #[test]
    fn progress_through_waypoints_to_reached() {
        let mut m = check(
            &[(5.0, 0.0), (5.0, 5.0), (0.0, 5.0)],
            MissionConfig::WHEELED,
        );
        let s = m.update(Pose2::new(0.0, 0.0, 0.0), 0);
        assert_eq!((s.status, s.active_index), (MissionStatus::Running, 0));
        assert!((s.distance_to_next_m.unwrap() - 5.0).abs() < 1e-3);
        // 1.4 m from the first waypoint is within the wheeled radius.
        let s = m.update(Pose2::new(3.6, 0.0, 0.0), 1);
        assert_eq!(s.active_index, 1);
        assert!(s.waypoints[0].reached && !s.waypoints[1].reached);
        m.update(Pose2::new(5.0, 4.0, 0.0), 2);
        let s = m.update(Pose2::new(0.5, 5.0, 0.0), 3);
        assert_eq!(s.status, MissionStatus::Reached);
        assert!(s.waypoints.iter().all(|w| w.reached));
        assert!(m.reference(Pose2::default(), 5, 0.1, 1.0).is_empty());
    }

    #[test]
    fn the_quadruped_radius_is_tighter_and_next_waypoints_in_reach_are_skipped() {
        let mut m = check(&[(5.0, 0.0), (5.0, 5.0)], MissionConfig::QUADRUPED);
        assert_eq!(m.update(Pose2::new(4.0, 0.0, 0.0), 0).active_index, 0);
        assert_eq!(m.update(Pose2::new(4.6, 0.0, 0.0), 1).active_index, 1);
        // Waypoints 1 and 2 lie within the wheeled radius of the robot: both are skipped.
        let mut m = check(
            &[(1.0, 0.0), (1.5, 0.5), (6.0, 0.0)],
            MissionConfig::WHEELED,
        );
        let s = m.update(Pose2::new(0.5, 0.0, 0.0), 0);
        assert_eq!(s.active_index, 2);
        assert!(s.waypoints[0].reached && s.waypoints[1].reached);
    }

    #[test]
    fn validation_refuses_bad_waypoints_and_leaves_the_mission_untouched() {
        let mut m = check(&[(5.0, 0.0), (5.0, 5.0)], MissionConfig::WHEELED);
        m.update(Pose2::new(4.0, 0.0, 0.0), 0);
        let before = m.state().clone();
        let nan = LatLonAlt {
            lat_deg: f64::NAN,
            lon_deg: 0.0,
            alt_m: 0.0,
        };
        type Case = (Vec<LatLonAlt>, fn(&MissionError) -> bool);
        let cases: [Case; 5] = [
            (vec![], |e| matches!(e, MissionError::Empty)),
            (vec![at(1.0, 1.0), nan], |e| {
                matches!(e, MissionError::Invalid { index: 1, .. })
            }),
            (vec![at(6000.0, 0.0)], |e| {
                matches!(e, MissionError::TooFar { index: 0, .. })
            }),
            (vec![at(1.0, 1.0), at(1.0, 1.0)], |e| {
                matches!(e, MissionError::Duplicate { index: 1, .. })
            }),
            (
                vec![LatLonAlt {
                    lat_deg: 91.0,
                    lon_deg: 0.0,
                    alt_m: 0.0,
                }],
                |e| matches!(e, MissionError::Invalid { index: 0, .. }),
            ),
        ];
        for (wps, want) in cases {
            let err = m.set_waypoints(&wps).unwrap_err();
            assert!(want(&err), "{err}");
            assert!(!err.to_string().is_empty());
            assert_eq!(*m.state(), before);
        }
        // A loop that closes on its first waypoint is allowed; a configurable limit applies.
        assert!(
            Mission::new(
                &[at(0.0, 5.0), at(5.0, 5.0), at(0.0, 5.0)],
                datum(),
                MissionConfig::WHEELED
            )
            .is_ok()
        );
        let near = MissionConfig {
            max_distance_from_datum_m: 100.0,
            ..MissionConfig::WHEELED
        };
        assert!(Mission::new(&[at(150.0, 0.0)], datum(), near).is_err());
        m.set_waypoints(&[at(2.0, 2.0)]).unwrap();
        assert_eq!(m.state().status, MissionStatus::Idle);
    }

    #[test]
    fn transitions_pause_resume_abort_fail_and_stall() {
        let mut m = check(&[(10.0, 0.0)], MissionConfig::WHEELED);
        assert!(m.start().is_err());
        assert!(m.resume().is_err());
        m.pause().unwrap();
        assert!(m.reference(Pose2::default(), 5, 0.1, 1.0).is_empty());
        // A paused mission does not advance.
        assert_eq!(
            m.update(Pose2::new(10.0, 0.0, 0.0), 0).status,
            MissionStatus::Paused
        );
        m.resume().unwrap();
        m.abort("operator").unwrap();
        assert_eq!(m.state().status, MissionStatus::Aborted);
        assert_eq!(m.state().reason.as_deref(), Some("operator"));
        assert!(m.pause().is_err());
        // Restart, then stall: no progress for longer than the timeout fails the mission.
        m.start().unwrap();
        let s = 1_000_000_000u64;
        m.update(Pose2::new(0.0, 0.0, 0.0), 0);
        m.update(Pose2::new(0.3, 0.0, 0.0), 30 * s);
        assert_eq!(
            m.update(Pose2::new(0.4, 0.0, 0.0), 59 * s).status,
            MissionStatus::Running
        );
        let st = m.update(Pose2::new(0.4, 0.0, 0.0), 61 * s);
        assert_eq!(st.status, MissionStatus::Failed);
        assert!(st.reason.as_deref().unwrap_or("").contains("no progress"));
        m.start().unwrap();
        m.fail("controller stopped").unwrap();
        assert_eq!(m.state().status, MissionStatus::Failed);
    }

    #[test]
    fn the_reference_follows_the_path_at_cruise_speed() {
        let mut m = check(&[(1.0, 0.0), (1.0, 1.0)], MissionConfig::QUADRUPED);
        m.update(Pose2::new(0.0, 0.0, 0.3), 0);
        let r = m.reference(Pose2::new(0.0, 0.0, 0.3), 30, 0.1, 0.5);
        assert_eq!(r.len(), 30);
        // 5 cm per step: 20 steps to the corner, 20 more up the second leg, then it holds.
        assert!((r[0].x_m - 0.05).abs() < 1e-3 && r[0].y_m.abs() < 1e-3);
        assert!(r[0].yaw_rad.abs() < 1e-3);
        assert!((r[19].x_m - 1.0).abs() < 1e-3 && r[19].y_m.abs() < 1e-3);
        assert!((r[24].x_m - 1.0).abs() < 1e-3 && (r[24].y_m - 0.25).abs() < 1e-3);
        assert!((r[24].yaw_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-3);
        assert!((r[29].y_m - 0.5).abs() < 1e-3);
        let r = m.reference(Pose2::new(0.0, 0.0, 0.3), 60, 0.1, 0.5);
        assert!((r[59].x_m - 1.0).abs() < 1e-3 && (r[59].y_m - 1.0).abs() < 1e-3);
        // Consecutive points are one cruise step apart until the hold.
        for w in r[..39].windows(2) {
            let d = (w[1].x_m - w[0].x_m).hypot(w[1].y_m - w[0].y_m);
            assert!((d - 0.05).abs() < 1e-3 || w[0].x_m > 0.97, "{d}");
        }
        assert_eq!(m.reference(Pose2::new(0.0, 0.0, 0.0), 4, 0.1, 0.0).len(), 4);
    }

    #[test]
    fn the_reference_follows_the_route_from_its_point_nearest_the_robot() {
        let mut m = check(&[(4.0, 0.0)], MissionConfig::QUADRUPED);
        let pose = Pose2::new(0.0, 0.0, 0.0);
        m.update(pose, 0);
        // Round an obstacle on the straight line: up to y = 1, along, and down to the goal.
        let route = [[-1.0, 0.0], [0.0, 1.0], [4.0, 1.0], [4.0, 0.0]];
        let mut r = Vec::new();
        m.reference_via(pose, &route, 200, 0.1, 0.5, &mut r);
        // The route is joined after its vertex nearest the robot ((0, 1) ties (-1, 0) at 1 m;
        // the first is taken), so the first leg heads up to (0, 1).
        assert!(
            r[0].x_m.abs() < 1e-9 && (r[0].y_m - 0.05).abs() < 1e-9,
            "{:?}",
            r[0]
        );
        assert!(r.iter().all(|p| p.y_m >= -1e-9 && p.x_m <= 4.0 + 1e-9));
        let last = r.last().unwrap();
        assert!(
            (last.x_m - 4.0).abs() < 1e-9 && last.y_m.abs() < 1e-9,
            "{last:?}"
        );
        // 1 m up, 4 m along and 1 m down at 5 cm a step, then it holds at the waypoint.
        assert!((r[99].x_m - 4.0).abs() < 1e-6 && (r[99].y_m - 1.0).abs() < 1e-6);
        assert!(r.iter().any(|p| (p.y_m - 1.0).abs() < 1e-9 && p.x_m > 1.0));
        let mut straight = Vec::new();
        m.reference_via(pose, &[], 10, 0.1, 0.5, &mut straight);
        assert_eq!(straight, m.reference(pose, 10, 0.1, 0.5));
    }
}
