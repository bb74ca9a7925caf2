//! Control: the mission's progress and MPPI at the control rate, the command the source
//! applies (zero unless a mission runs with the e-stop released, scaled down as the
//! controller's link goes quiet), and pausing with a reason.

use std::time::Instant;

use nav::control::ControlInput;
use nav::mission::MissionStatus;
use nav::model::Command;

use super::Pipeline;

impl Pipeline {
    /// The command the source applies now.
    pub(super) fn applied_command(&self) -> Command {
        if self.safety.estop || self.status() != MissionStatus::Running {
            return Command::STOP;
        }
        let scale = self
            .safety
            .command_scale(Instant::now(), self.source.now_ns())
            * self.health_scale;
        Command {
            v_mps: self.command.v_mps * scale,
            omega_radps: self.command.omega_radps * scale,
        }
    }

    pub(super) fn tick_control(&mut self, now: u64) {
        let started = Instant::now();
        let reason = self.control_step(now);
        self.control_ms = started.elapsed().as_secs_f64() * 1e3;
        if reason.is_some() {
            self.command = Command::STOP;
        }
        self.stop_reason = reason.clone();
        let stop = reason.or_else(|| {
            if self.safety.estop {
                Some("e-stop engaged".into())
            } else if self.status() != MissionStatus::Running {
                Some(format!(
                    "mission {}",
                    super::publish::status_name(self.status())
                ))
            } else {
                None
            }
        });
        if let Some(p) = self.plan.take() {
            self.publish_plan(now, &p, stop);
            self.plan = Some(p);
        }
    }

    /// Runs mission progress and MPPI when a mission runs; returns why the command must be
    /// zero.
    fn control_step(&mut self, now: u64) -> Option<String> {
        if self.status() != MissionStatus::Running {
            self.degraded = None;
            return None;
        }
        // The robot's data first: a silent link or data too old to dead-reckon on stops the
        // robot (the mission stays running, so it drives on once the data is back).
        let verdict = self.health.verdict(now);
        self.health_scale = verdict.scale;
        self.degraded = verdict.degraded;
        if let Some(why) = verdict.stop {
            return Some(why);
        }
        let est = match &self.est.estimate {
            Ok(e) => e.clone(),
            Err(r) => return Some(format!("no estimate: {r}")),
        };
        let Some((map_t, map)) = &self.map else {
            return Some("no map yet".into());
        };
        self.stages.map_used(now, *map_t);
        let cruise = self.params.mppi.max_speed_mps;
        let mppi_cfg = self.mppi.config().clone();
        let mission = self.mission.as_mut()?;
        let before = mission.state().clone();
        let state = mission.update(est.pose, now).clone();
        if state != before {
            self.mission_dirty = true;
        }
        if state.status != MissionStatus::Running {
            self.command = Command::STOP;
            return None;
        }
        let route = mission.active_waypoint().and_then(|(i, _)| {
            self.world
                .as_ref()
                .and_then(|w| w.route_to(i))
                .map(|r| r.points_world.clone())
        });
        let mut reference = Vec::with_capacity(mppi_cfg.steps);
        mission.reference_via(
            est.pose,
            route.as_deref().unwrap_or(&[]),
            mppi_cfg.steps,
            mppi_cfg.dt_s,
            cruise,
            &mut reference,
        );
        let input = ControlInput {
            now_ns: now,
            pose_in_world: est.pose,
            estimate_ok: est.ok,
            map,
            map_t_ns: *map_t,
            reference: &reference,
            current_command: self.command,
        };
        let out = self.mppi.optimize(&input);
        self.command = out.command;
        let reason = out.stop_reason.as_ref().map(|r| format!("controller: {r}"));
        self.plan = Some(out);
        reason
    }

    /// Pauses a running mission whose controller is gone or silent past the deadman.
    pub(super) fn check_deadman(&mut self) {
        if self.status() != MissionStatus::Running {
            return;
        }
        if let Some(why) = self
            .safety
            .deadman_reason(Instant::now(), self.source.now_ns())
        {
            self.pause(&why);
        }
    }

    /// Stops the robot and pauses a running mission, saying why.
    pub(super) fn pause(&mut self, why: &str) {
        self.command = Command::STOP;
        if let Some(m) = self.mission.as_mut()
            && m.state().status == MissionStatus::Running
        {
            let _ = m.pause();
        }
        self.pause_reason = Some(why.to_owned());
        self.stop_reason = Some(why.to_owned());
        self.mission_dirty = true;
        let now = self.source.now_ns();
        self.publish_mission(now);
    }
}
