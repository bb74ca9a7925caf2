//! The services (protocol::SERVICES): the lease, the e-stop and the mission. Each checks the
//! lease where the table says so and changes nothing when it refuses.

use std::time::Instant;

use nav::geo::LatLonAlt;
use nav::mission::{Mission, MissionStatus};
use nav::model::Command;
use protocol::ClientId;
use serde_json::{Value, json};

use super::Pipeline;
use super::publish::status_name;
use super::safety::SafetyError;
use super::waypoints::parse_waypoints;
use crate::sinks::Note;

/// Why a service call was refused; nothing changed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ServiceError {
    /// The lease rules refuse it.
    #[error(transparent)]
    Safety(#[from] SafetyError),
    /// The request or the mission's state refuses it; the message says why.
    #[error("{0}")]
    Refused(String),
}

impl From<String> for ServiceError {
    fn from(why: String) -> Self {
        Self::Refused(why)
    }
}

impl From<&str> for ServiceError {
    fn from(why: &str) -> Self {
        Self::Refused(why.to_owned())
    }
}

impl Pipeline {
    fn mission_mut(&mut self, service: &str) -> Result<&mut Mission, String> {
        self.mission
            .as_mut()
            .ok_or_else(|| format!("{service}: no waypoints; call /mission/set_waypoints"))
    }

    pub(super) fn service(
        &mut self,
        client: ClientId,
        name: &str,
        req: &Value,
    ) -> Result<Value, ServiceError> {
        let now = self.source.now_ns();
        let r = match name {
            "/control/acquire" => {
                let who = req
                    .get("name")
                    .and_then(Value::as_str)
                    .map(str::to_owned)
                    .or_else(|| self.clients.get(&client).cloned())
                    .unwrap_or_else(|| format!("client-{client}"));
                let force = req.get("force").and_then(Value::as_bool).unwrap_or(false);
                let confirm = req.get("confirm").and_then(Value::as_str);
                let acquired =
                    self.safety
                        .acquire(client, &who, force, confirm, Instant::now(), now)?;
                if let Some((old_client, old_name)) = &acquired.taken_from {
                    let by = self.safety.controller_name().unwrap_or_default();
                    if self.status() == MissionStatus::Running {
                        self.pause(&format!(
                            "control taken over by {by} from {old_name}: robot stopped, mission \
                             paused"
                        ));
                    }
                    self.note(&Note::Takeover {
                        t_ns: now,
                        from_client: *old_client,
                        from: old_name.clone(),
                        by,
                    });
                }
                self.mission_dirty = true;
                json!({"ok": true, "controller": self.safety.controller_name(),
                    "lease_token": acquired.lease_token,
                    "taken_from": acquired.taken_from.map(|(_, n)| n)})
            }
            "/control/release" => {
                self.safety.need_lease(client)?;
                self.safety.controller = None;
                if self.status() == MissionStatus::Running {
                    self.pause("control released: robot stopped, mission paused");
                }
                self.mission_dirty = true;
                json!({"ok": true})
            }
            "/estop" => {
                let engaged = req
                    .get("engaged")
                    .and_then(Value::as_bool)
                    .ok_or("/estop: expected {\"engaged\": true|false}")?;
                if engaged {
                    self.safety.estop = true;
                    self.command = Command::STOP;
                    let who = self.clients.get(&client).cloned().unwrap_or_default();
                    self.pause(&format!("e-stop engaged by {who}"));
                } else {
                    self.safety.need_lease(client)?;
                    self.safety.estop = false;
                    self.mission_dirty = true;
                }
                json!({"ok": true, "estop": self.safety.estop})
            }
            "/mission/set_waypoints" | "/mission/use_scenario_waypoints" => {
                self.safety.need_lease(client)?;
                if self.status() == MissionStatus::Running {
                    return Err(
                        format!("{name}: the mission is running; pause or abort it first").into(),
                    );
                }
                let wps = if name == "/mission/set_waypoints" {
                    parse_waypoints(req)?
                } else {
                    self.source.default_waypoints()
                };
                let n = self.set_waypoints_lla(&wps)?;
                json!({"ok": true, "count": n})
            }
            "/mission/start" => {
                self.safety.need_lease(client)?;
                if self.safety.estop {
                    return Err("/mission/start: the e-stop is engaged; release it first".into());
                }
                self.source
                    .ready()
                    .map_err(|why| format!("{name}: cannot start: {why}"))?;
                self.mission_mut(name)?
                    .start()
                    .map_err(|e| format!("{name}: {e}"))?;
                self.track.clear();
                self.pause_reason = None;
                self.mission_dirty = true;
                json!({"ok": true, "state": "running"})
            }
            "/mission/pause" => {
                self.safety.need_lease(client)?;
                if self.status() != MissionStatus::Running {
                    return Err(format!("{name}: mission is {}", status_name(self.status())).into());
                }
                self.pause("paused by the operator");
                json!({"ok": true, "state": "paused"})
            }
            "/mission/resume" => {
                self.safety.need_lease(client)?;
                if self.safety.estop {
                    return Err("/mission/resume: the e-stop is engaged; release it first".into());
                }
                self.source
                    .ready()
                    .map_err(|why| format!("{name}: cannot resume: {why}"))?;
                self.mission_mut(name)?
                    .resume()
                    .map_err(|e| format!("{name}: {e}"))?;
                self.pause_reason = None;
                self.mission_dirty = true;
                json!({"ok": true, "state": "running"})
            }
            "/mission/abort" => {
                self.safety.need_lease(client)?;
                self.mission_mut(name)?
                    .abort("aborted by the operator")
                    .map_err(|e| format!("{name}: {e}"))?;
                self.command = Command::STOP;
                self.pause_reason = None;
                self.mission_dirty = true;
                json!({"ok": true, "state": "aborted"})
            }
            other => return Err(format!("unknown service {other:?}").into()),
        };
        if self.mission_dirty {
            self.publish_mission(now);
        }
        Ok(r)
    }

    pub(super) fn set_waypoints_lla(&mut self, wps: &[LatLonAlt]) -> Result<usize, String> {
        let m = Mission::new(wps, self.datum, self.mission_cfg)
            .map_err(|e| format!("/mission/set_waypoints: {e}"))?;
        let n = m.state().waypoints.len();
        self.mission = Some(m);
        if let Some(w) = self.world.as_mut() {
            w.clear_route();
        }
        self.pause_reason = None;
        self.mission_dirty = true;
        let now = self.source.now_ns();
        let geojson = self.geojson().to_string();
        self.note(&Note::MissionPlan { t_ns: now, geojson });
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use protocol::{LeaseRule, Op, PerceptionMode, Reply, SERVICES};

    use crate::pipeline::{Config, Pipeline};
    use crate::sources::sim::{Camera, SimSource};

    fn pipeline() -> Pipeline {
        let source = SimSource::new("open-field", "terrasentia", 1, Camera::Off).expect("sim");
        let cfg = Config {
            speed: 0.0,
            perception: PerceptionMode::Oracle,
            deadman: Duration::from_secs(1),
            seed: 1,
            duration_ns: None,
        };
        Pipeline::new(Box::new(source), cfg).expect("pipeline").0
    }

    fn call(
        p: &mut Pipeline,
        client: u64,
        name: &str,
        req: serde_json::Value,
    ) -> Result<String, String> {
        match p.on_request(client, Op::Service(name.into(), req)) {
            Reply::Service(Ok(v)) => Ok(v.to_string()),
            Reply::Service(Err(e)) | Reply::Error(e) => Err(e),
            other => Err(format!("{other:?}")),
        }
    }

    #[test]
    fn every_service_of_the_table_is_answered_and_its_lease_rule_kept() {
        let mut p = pipeline();
        for s in &SERVICES {
            // Another client takes the lease, so that client 7 stays a viewer throughout.
            let client = if s.name == "/control/acquire" { 99 } else { 7 };
            let got = call(&mut p, client, s.name, serde_json::json!({}));
            assert!(
                !got.as_ref()
                    .is_err_and(|e| e.starts_with("unknown service")),
                "{}: {got:?}",
                s.name
            );
            // Nobody holds the lease yet: a service that needs it refuses a viewer.
            if s.lease == LeaseRule::Required {
                assert!(
                    got.as_ref()
                        .is_err_and(|e| e.starts_with("not the controller:")),
                    "{}: {got:?}",
                    s.name
                );
            }
        }
    }

    #[test]
    fn a_viewer_cannot_drive_and_the_controller_can() {
        let mut p = pipeline();
        assert!(
            call(
                &mut p,
                1,
                "/control/acquire",
                serde_json::json!({"name": "ann"})
            )
            .is_ok()
        );
        let viewer = call(
            &mut p,
            2,
            "/mission/use_scenario_waypoints",
            serde_json::json!({}),
        );
        assert!(viewer.is_err_and(|e| e.contains("ann holds control")));
        assert!(
            call(
                &mut p,
                1,
                "/mission/use_scenario_waypoints",
                serde_json::json!({})
            )
            .is_ok()
        );
        // Anyone may engage the e-stop; the mission then cannot start until it is released.
        assert!(call(&mut p, 2, "/estop", serde_json::json!({"engaged": true})).is_ok());
        let start = call(&mut p, 1, "/mission/start", serde_json::json!({}));
        assert!(start.is_err_and(|e| e.contains("e-stop")));
        assert!(call(&mut p, 2, "/estop", serde_json::json!({"engaged": false})).is_err());
        assert!(call(&mut p, 1, "/estop", serde_json::json!({"engaged": false})).is_ok());
        assert!(call(&mut p, 1, "/mission/start", serde_json::json!({})).is_ok());
        // The controller's disconnect pauses the running mission.
        let _ = p.on_request(1, Op::Disconnected);
        assert_eq!(p.status(), nav::mission::MissionStatus::Paused);
    }

    #[test]
    fn a_forced_takeover_needs_the_terminal_code_and_pauses_the_mission() {
        use serde_json::json;
        let mut p = pipeline();
        assert!(call(&mut p, 1, "/control/acquire", json!({"name": "ann"})).is_ok());
        assert!(call(&mut p, 1, "/mission/use_scenario_waypoints", json!({})).is_ok());
        assert!(call(&mut p, 1, "/mission/start", json!({})).is_ok());
        // Ann is driving and heard from: force alone is refused, the mission runs on.
        let forced = call(
            &mut p,
            2,
            "/control/acquire",
            json!({"name": "bob", "force": true}),
        );
        assert!(forced.is_err_and(|e| e.contains("confirm code")));
        assert_eq!(p.status(), nav::mission::MissionStatus::Running);
        let wrong = json!({"name": "bob", "force": true, "confirm": "not-the-code"});
        assert!(call(&mut p, 2, "/control/acquire", wrong).is_err());
        // With the code the server printed, Bob takes it; the mission pauses and says why.
        let code = p.handle.takeover_code().to_owned();
        let taken = call(
            &mut p,
            2,
            "/control/acquire",
            json!({"name": "bob", "force": true, "confirm": code}),
        );
        assert!(
            taken
                .as_ref()
                .is_ok_and(|r| r.contains("\"taken_from\":\"ann\"")),
            "{taken:?}"
        );
        assert_eq!(p.status(), nav::mission::MissionStatus::Paused);
        assert!(
            p.pause_reason
                .as_deref()
                .is_some_and(|r| r.contains("taken over by bob from ann")),
            "{:?}",
            p.pause_reason
        );
        // Ann is a viewer now.
        let resume = call(&mut p, 1, "/mission/resume", json!({}));
        assert!(resume.is_err_and(|e| e.contains("bob holds control")));
    }

    #[test]
    fn what_every_client_sees_is_the_controllers_to_change() {
        use serde_json::json;
        let mut p = pipeline();
        let bev = || Op::SetParameters(vec![("bev_channel".into(), json!("nu"))]);
        // Nobody controls yet: the lease rule of the table still asks for the lease.
        assert!(matches!(p.on_request(2, bev()), Reply::Error(_)));
        assert!(call(&mut p, 1, "/control/acquire", json!({"name": "ann"})).is_ok());
        let viewer = p.on_request(2, bev());
        assert!(
            matches!(&viewer, Reply::Error(e) if e.contains("ann holds control")),
            "{viewer:?}"
        );
        assert!(matches!(p.on_request(1, bev()), Reply::Parameters(_)));
        // In a replay, playback moves every client's view: the controller's alone.
        let (tx, rx) = std::sync::mpsc::channel();
        assert!(matches!(p.on_request(1, Op::Replay(tx)), Reply::Done));
        let seek = || {
            Op::Service(
                protocol::ops::PLAYBACK_SERVICE.into(),
                json!({"op": "playbackControl", "playbackCommand": 1, "playbackSpeed": 1.0,
                    "requestId": "r"}),
            )
        };
        let refused = p.on_request(2, seek());
        assert!(
            matches!(&refused, Reply::Error(e) if e.starts_with("playbackControl: not the controller")),
            "{refused:?}"
        );
        assert!(rx.try_recv().is_err());
        assert!(matches!(p.on_request(1, seek()), Reply::Done));
        assert!(rx.try_recv().is_ok());
    }

    #[test]
    fn a_model_switch_waits_for_a_paused_mission_and_is_a_note() {
        use serde_json::json;
        let tiny = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../models/fixtures/tiny/tiny.onnx");
        let load = || crate::perception::load(&tiny, 1).expect("the tiny model loads");
        let mut p = pipeline();
        let use_model = |name: &str, l| Op::UseModel {
            name: name.into(),
            model: Box::new(l),
        };
        assert!(call(&mut p, 1, "/control/acquire", json!({"name": "ann"})).is_ok());
        assert!(call(&mut p, 1, "/mission/use_scenario_waypoints", json!({})).is_ok());
        assert!(call(&mut p, 1, "/mission/start", json!({})).is_ok());
        // While the mission runs the switch is refused and nothing changes.
        let refused = p.on_request(0, use_model("b", load()));
        assert!(
            matches!(&refused, Reply::Error(e) if e.contains("a mission is running")),
            "{refused:?}"
        );
        assert!(p.learned.is_err());
        // Paused, it is taken; the next frame goes to it.
        assert!(call(&mut p, 1, "/mission/pause", json!({})).is_ok());
        assert!(matches!(
            p.on_request(0, use_model("b", load())),
            Reply::Done
        ));
        assert_eq!(p.learned.as_ref().map(|l| l.name()), Ok("b"));
        assert!(matches!(
            p.on_request(0, use_model("c", load())),
            Reply::Done
        ));
        let l = p.learned.as_ref().expect("a model");
        assert!(l.model().ends_with(", model c"), "{}", l.model());
        // Anything but a loaded model is refused.
        let odd = p.on_request(
            0,
            Op::UseModel {
                name: "d".into(),
                model: Box::new(3_u8),
            },
        );
        assert!(
            matches!(&odd, Reply::Error(e) if e.contains("not a loaded")),
            "{odd:?}"
        );
        assert_eq!(p.learned.as_ref().map(|l| l.name()), Ok("c"));
    }
}
