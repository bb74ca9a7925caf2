//! State out: `/rhe/estimate`, `/robot/pose` and `/tf`, `/robot/state`, `/mission/state` and
//! `/mission/geojson`, and `/diagnostics`.

use protocol::{PerceptionMode, messages};
use serde_json::{Value, json};

use super::status_of;
use crate::pipeline::{MPPI_SAMPLES, Pipeline, estimator};
use crate::schemas::{self, fg};

impl Pipeline {
    pub(in crate::pipeline) fn publish_estimate(&mut self, now: u64) {
        let data = self.est.message(now);
        self.emit(self.ch.rhe_estimate, now, data);
    }

    pub(in crate::pipeline) fn tick_pose(&mut self, now: u64) {
        let Some(p) = self.pose() else {
            return;
        };
        let (pose, tf) = estimator::pose_messages(now, p);
        self.emit(self.ch.robot_pose, now, pose);
        self.emit(self.ch.tf, now, tf);
        if self
            .track
            .last()
            .is_none_or(|l| (l[0] - p.x_m).hypot(l[1] - p.y_m) > 0.5)
        {
            self.track.push([p.x_m, p.y_m]);
        }
    }

    pub(in crate::pipeline) fn tick_state(&mut self, now: u64) {
        let v = messages::RobotState {
            speed_mps: self.speed_mps,
            collisions: self.collisions,
            perception_mode: self.params.perception,
            perception_note: self.perception_note(),
            model: self.learned.as_ref().ok().map(|l| l.name().to_owned()),
            ..estimator::robot_state(now, self.pose(), &self.datum, self.applied_command())
        };
        self.emit(self.ch.robot_state, now, schemas::encode_json(&v));
        if self.mission_dirty {
            self.publish_mission(now);
        }
    }

    pub(in crate::pipeline) fn publish_mission(&mut self, now: u64) {
        self.mission_dirty = false;
        let state = self.mission.as_ref().map(|m| m.state().clone());
        let waypoints = state
            .as_ref()
            .map(|s| {
                s.waypoints
                    .iter()
                    .map(|w| messages::Waypoint {
                        lat_deg: w.lat_deg,
                        lon_deg: w.lon_deg,
                        x_m: w.x_m,
                        y_m: w.y_m,
                        reached: w.reached,
                    })
                    .collect()
            })
            .unwrap_or_default();
        let reason = self
            .pause_reason
            .clone()
            .or_else(|| state.as_ref().and_then(|s| s.reason.clone()));
        let v = messages::MissionState {
            t_ns: now,
            state: status_of(self.status()),
            reason,
            waypoints,
            active_index: state.as_ref().map_or(0, |s| s.active_index),
            distance_to_next_m: state.as_ref().and_then(|s| s.distance_to_next_m),
            controller: self.safety.controller_name(),
            estop: self.safety.estop,
        };
        self.emit(self.ch.mission_state, now, schemas::encode_json(&v));
        let gj = fg::GeoJson {
            geojson: self.geojson().to_string(),
        };
        self.emit(self.ch.mission_geojson, now, schemas::encode_proto(&gj));
    }

    /// The waypoints as Points and the driven track as a LineString named `track`.
    pub(in crate::pipeline) fn geojson(&self) -> Value {
        let mut features: Vec<Value> = self
            .mission
            .iter()
            .flat_map(|m| m.state().waypoints.iter())
            .enumerate()
            .map(|(i, w)| {
                json!({"type": "Feature", "geometry": {"type": "Point",
                    "coordinates": [w.lon_deg, w.lat_deg]},
                    "properties": {"index": i, "reached": w.reached}})
            })
            .collect();
        let track: Vec<Value> = self
            .track
            .iter()
            .filter_map(|p| self.lla(p[0], p[1]))
            .map(|l| json!([l.lon_deg, l.lat_deg]))
            .collect();
        if track.len() >= 2 {
            features.push(json!({"type": "Feature", "geometry": {"type": "LineString",
                "coordinates": track}, "properties": {"name": "track"}}));
        }
        json!({"type": "FeatureCollection", "features": features})
    }

    pub(in crate::pipeline) fn tick_diagnostics(&mut self, now: u64) {
        let item = |name: &str, level: u8, message: String| messages::DiagnosticItem {
            name: name.to_owned(),
            level,
            message,
        };
        let map_age_ms = self
            .map
            .as_ref()
            .map(|(t, _)| now.saturating_sub(*t) as f64 * 1e-6);
        let mut items = vec![
            item("source", 0, self.source.describe()),
            self.perception_item(),
            item(
                "timing",
                0,
                format!(
                    "RHE {:.1} ms, MPPI {:.1} ms ({} samples, {}); {}",
                    self.est.solve_ms,
                    self.control_ms,
                    MPPI_SAMPLES,
                    match self.control_threads {
                        1 => "on the control thread".to_owned(),
                        n => format!("{n} threads"),
                    },
                    self.control_priority
                ),
            ),
        ];
        if self.cfg.speed > 0.0 && !self.source.live() {
            let (late_steps, worst_lag) = self.stages.late();
            let level = u8::from(late_steps > 0);
            let most: Vec<_> = (self.stages.most_late_after(3).into_iter())
                .map(|(stage, n)| format!("{stage} {n}"))
                .collect();
            let most = if most.is_empty() {
                String::new()
            } else {
                format!("; the most after {}", most.join(", "))
            };
            items.push(item(
                "pacing",
                level,
                format!(
                    "{} late steps (more than {:.1} ms, one control period, behind), {} of them \
                     the machine's; worst lag {:.1} ms{most}",
                    late_steps,
                    self.control_period_wall().as_secs_f64() * 1e3,
                    self.stages.late_by_the_machine(),
                    worst_lag.as_secs_f64() * 1e3
                ),
            ));
        }
        if let Some((level, text)) = self.faults.describe(now) {
            items.push(item("faults", level, text));
        }
        if let Some(d) = &self.degraded {
            items.push(item("sensors", 1, d.clone()));
        }
        for s in &self.sinks {
            let (level, text) = match s.problem() {
                Some(why) => (2, format!("{why} ({} dropped)", s.dropped())),
                None => (0, format!("{} dropped", s.dropped())),
            };
            items.push(item(&format!("sink {}", s.name()), level, text));
        }
        let route = self.world.as_ref().and_then(|w| w.last_replan.as_ref());
        match (route, &self.route_note) {
            (_, Some(note)) => items.push(item("route", 1, note.clone())),
            (Some(r), None) if r.status == "no_route" => {
                items.push(item("route", 2, r.reason.clone().unwrap_or_default()));
            }
            (Some(r), None) => items.push(item(
                "route",
                0,
                format!(
                    "{} m to waypoint {}, {:.0} s expected (replan {:.1} ms{})",
                    r.length_m.map_or("?".into(), |l| format!("{l:.0}")),
                    r.waypoint_index.unwrap_or_default(),
                    r.expected_time_s.unwrap_or(f64::NAN),
                    r.replan_ms,
                    match self.world.as_ref().map_or(0, |w| w.replans_skipped()) {
                        0 => String::new(),
                        n => format!("; {n} skipped while the one before ran"),
                    }
                ),
            )),
            (None, None) => {}
        }
        match &self.est.estimate {
            Err(r) => items.push(item("estimate", 2, r.clone())),
            Ok(e) if !e.ok => items.push(item("estimate", 1, e.reason.clone().unwrap_or_default())),
            Ok(_) => {}
        }
        let v = messages::Diagnostics {
            t_ns: now,
            items,
            stop_reason: self.stop_reason.clone(),
            map_age_ms,
            estimate_ok: self.est.estimate.as_ref().is_ok_and(|e| e.ok),
            wall_s: self.started.elapsed().as_secs_f64(),
        };
        self.emit(self.ch.diagnostics, now, schemas::encode_json(&v));
    }

    /// The diagnostics item of the map source: what runs, and what went wrong.
    fn perception_item(&self) -> messages::DiagnosticItem {
        let what = match (self.params.perception, &self.learned) {
            (PerceptionMode::Geometric, _) => {
                "geometric: occupancy from depth (nav::perceive)".to_owned()
            }
            (PerceptionMode::Oracle, _) => "oracle: the sim's ground-truth μ/ν map".to_owned(),
            (PerceptionMode::Learned, Ok(l)) => l.describe(),
            (PerceptionMode::Learned, Err(why)) => format!("learned unavailable: {why}"),
        };
        let (level, message) = match (&self.perception_error, self.perception_note()) {
            (Some(e), _) => (2, format!("{what}; map update failed: {e}")),
            (None, Some(note)) => (1, format!("{what}; {note}")),
            (None, None) => (0, what),
        };
        messages::DiagnosticItem {
            name: "perception".into(),
            level,
            message,
        }
    }

    /// Why the learned mode cannot be chosen, for the console (`/robot/state`).
    fn perception_note(&self) -> Option<String> {
        self.learned
            .as_ref()
            .err()
            .map(|why| format!("learned unavailable: {why}"))
    }
}
