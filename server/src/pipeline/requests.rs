//! What clients ask of the pipeline: connections, parameters, services, and the switch
//! between the live source and a replay. Every request counts as a sign of life for the
//! deadman, and after each one the lease the HTTP side checks is brought up to date.

use std::any::Any;
use std::time::Instant;

use nav::mission::MissionStatus;
use nav::model::Command;
use nav::perceive::learned::Learned;
use protocol::{ClientId, Op, Reply};

use super::Pipeline;
use super::safety::MAX_NAME_CHARS;
use crate::perception::LearnedPerception;
use crate::sinks::Note;

impl Pipeline {
    pub(super) fn on_request(&mut self, client: ClientId, op: Op) -> Reply {
        let reply = self.answer(client, op);
        self.handle.publish_lease(self.safety.lease());
        reply
    }

    /// Whether a request still reaches the live pipeline while a recording is replayed: the
    /// session's own ops, the lease, and the e-stop (always honoured).
    fn live_during_replay(op: &Op) -> bool {
        match op {
            Op::Service(name, _) => {
                matches!(
                    name.as_str(),
                    "/estop" | "/control/acquire" | "/control/release"
                )
            }
            Op::Connected(_)
            | Op::Disconnected
            | Op::Activity
            | Op::GetParameters(_)
            | Op::Replay(_)
            | Op::Live
            // The live pipeline stands still meanwhile; its next frame goes to the new model.
            | Op::UseModel { .. } => true,
            // A replay's stamps are not the live clock's.
            Op::SetParameters(_) | Op::Seen(_) => false,
        }
    }

    /// Swaps the learned mode's model for `model` (a loaded [`Learned`]) between two events,
    /// so the next camera frame goes to it; refused while a mission runs unpaused, and then the
    /// running model stays. The switch is a note: the recording and its review keep it.
    fn use_model(&mut self, name: String, model: Box<dyn Any + Send>) -> Reply {
        if self.status() == MissionStatus::Running {
            return Reply::Error(format!(
                "a mission is running: pause it before switching the model to {name} (the \
                 running model stays)"
            ));
        }
        let Ok(learned) = model.downcast::<Learned>() else {
            return Reply::Error(format!("{name}: not a loaded learned model"));
        };
        let mut next = LearnedPerception::new(*learned, self.cfg.speed > 0.0);
        next.set_name(&name);
        let from = self.learned.as_ref().ok().map(|l| l.name().to_owned());
        let old = std::mem::replace(&mut self.learned, Ok(next));
        // The old model's worker may be in the middle of an update: it is joined off the loop.
        if let Ok(old) = old {
            let _ = std::thread::Builder::new()
                .name("model-drop".into())
                .spawn(move || drop(old));
        }
        self.perception_error = None;
        let now = self.source.now_ns();
        self.note(&Note::ModelSwitch {
            t_ns: now,
            from: from.unwrap_or_else(|| "none".into()),
            to: name,
        });
        Reply::Done
    }

    fn answer(&mut self, client: ClientId, op: Op) -> Reply {
        self.safety
            .heard(client, Instant::now(), self.source.now_ns());
        if let Some((player, _)) = &self.replay
            && !Self::live_during_replay(&op)
        {
            // Playback moves every client's view: while someone controls, only they may.
            if matches!(&op, Op::Service(name, _) if name == protocol::ops::PLAYBACK_SERVICE)
                && let Err(e) = self.safety.need_lease_if_held(client)
            {
                return Reply::Error(format!("playbackControl: {e}"));
            }
            return crate::sources::replay::answer(op, player);
        }
        match op {
            Op::Replay(player) => {
                if self.status() == MissionStatus::Running {
                    return Reply::Error(
                        "a mission is running: stop it first (pause or abort) before opening a \
                         recording"
                            .into(),
                    );
                }
                let since = self.replay.take().map_or_else(Instant::now, |(_, t)| t);
                self.command = Command::STOP;
                self.replay = Some((player, since));
                Reply::Done
            }
            Op::Live => {
                // Echoes from before (of the replay's clock) say nothing of the live link.
                self.safety.forget_echo();
                if let Some((_, since)) = self.replay.take() {
                    // The sim stood still meanwhile: shift the pacing anchor so that it does
                    // not race to catch up with the wall clock.
                    self.started += since.elapsed();
                    self.mission_dirty = true;
                }
                Reply::Done
            }
            Op::UseModel { name, model } => self.use_model(name, model),
            Op::Connected(name) => {
                self.clients
                    .insert(client, name.chars().take(MAX_NAME_CHARS).collect());
                Reply::Done
            }
            Op::Disconnected => {
                self.clients.remove(&client);
                if let Some(name) = self.safety.drop_lease_of(client) {
                    if self.status() == MissionStatus::Running {
                        self.pause(&format!(
                            "the controller ({name}) disconnected: robot stopped, mission paused"
                        ));
                    }
                    self.mission_dirty = true;
                }
                Reply::Done
            }
            Op::Activity => Reply::Done,
            Op::Seen(t_ns) => {
                self.safety.seen(client, t_ns);
                Reply::Done
            }
            Op::GetParameters(names) => self.get_parameters(names),
            Op::SetParameters(list) => self.set_parameters(client, list),
            Op::Service(name, req) => {
                Reply::Service(self.service(client, &name, &req).map_err(|e| e.to_string()))
            }
        }
    }
}
