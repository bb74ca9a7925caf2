//! What a client asks of the pipeline ([`Op`]), what it answers ([`Reply`]), the perception
//! modes and the playback commands of a replay.

use std::sync::mpsc;

use serde_json::Value;

use crate::ProtocolError;

/// A connected client, as the pipeline knows it.
pub type ClientId = u64;

/// Where the map comes from.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum PerceptionMode {
    /// Occupancy from depth (the paper's LiDAR-style baseline): occupied cells μ = ν = 0.
    Geometric,
    /// The sim's ground-truth μ/ν map.
    Oracle,
    /// The learned network (needs the ONNX model).
    Learned,
}

impl PerceptionMode {
    /// Every mode, in the order the console lists them.
    pub const ALL: [Self; 3] = [Self::Geometric, Self::Oracle, Self::Learned];

    /// The wire name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Geometric => "geometric",
            Self::Oracle => "oracle",
            Self::Learned => "learned",
        }
    }

    /// Parses a wire name.
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.as_str() == s)
    }
}

/// What a client asks of the pipeline.
#[derive(Debug)]
pub enum Op {
    /// A client connected under this display name.
    Connected(String),
    /// The client's connection closed.
    Disconnected,
    /// The client sent something (any frame counts for the deadman).
    Activity,
    /// The newest server log time (ns) the client has received and shown, from its heartbeat:
    /// the end-to-end deadman compares it with the source clock, so a stalled downlink stops
    /// the robot even while heartbeats still arrive.
    Seen(u64),
    /// Current values of these parameters (all when empty).
    GetParameters(Vec<String>),
    /// New parameter values, all or none.
    SetParameters(Vec<(String, Value)>),
    /// A service call by service name, with its JSON request.
    Service(String, Value),
    /// Freeze the live source and pass playbackControl to this player (`POST /api/replay`);
    /// refused while a mission runs. Sent again, it replaces the player.
    Replay(mpsc::Sender<PlaybackCommand>),
    /// Back to the live source (`POST /api/live`).
    Live,
    /// Run this loaded learned model from the next frame on (`POST /api/models/switch`);
    /// refused while a mission runs unpaused, and then the running model stays. `model` is the
    /// server's loaded model (this crate knows no model types), `name` its name in the store.
    UseModel {
        /// The model's name in the store.
        name: String,
        /// The loaded model.
        model: Box<dyn std::any::Any + Send>,
    },
}

/// The pipeline's answer.
#[derive(Debug, Clone)]
pub enum Reply {
    /// Parameter values.
    Parameters(Vec<(String, Value)>),
    /// A service response (JSON) or a failure message.
    Service(Result<Value, String>),
    /// The request was refused; nothing changed.
    Error(String),
    /// Nothing to say.
    Done,
}

/// The pseudo-service name that carries a client's playbackControl to a replay.
pub const PLAYBACK_SERVICE: &str = "playbackControl";

/// A client's playbackControl request.
#[derive(Debug, Clone, PartialEq)]
pub struct PlaybackCommand {
    /// Play (true) or pause.
    pub play: bool,
    /// Recording seconds per wall second, in (0, 100].
    pub speed: f64,
    /// Log time to jump to, in nanoseconds.
    pub seek_ns: Option<u64>,
    /// Echoed in the PlaybackState that answers it.
    pub request_id: String,
}

impl PlaybackCommand {
    /// The fastest playback speed accepted.
    pub const MAX_SPEED: f64 = 100.0;

    /// Parses `{op: "playbackControl", playbackCommand: 0 play | 1 pause, playbackSpeed,
    /// seekTime?, requestId}`; a bad field is an error naming it.
    pub fn parse(v: &Value) -> Result<Self, ProtocolError> {
        let bad = |s: String| Err(ProtocolError::BadPlayback(s));
        let play = match v.get("playbackCommand").and_then(Value::as_u64) {
            Some(0) => true,
            Some(1) => false,
            _ => {
                return bad(format!(
                    "`playbackCommand` must be 0 (play) or 1 (pause), got {}",
                    v.get("playbackCommand").unwrap_or(&Value::Null)
                ));
            }
        };
        let speed = match v.get("playbackSpeed") {
            None | Some(Value::Null) => 1.0,
            Some(s) => match s.as_f64() {
                Some(x) if x.is_finite() && x > 0.0 && x <= Self::MAX_SPEED => x,
                _ => {
                    return bad(format!(
                        "`playbackSpeed` must be a number in (0, 100], got {s}"
                    ));
                }
            },
        };
        let seek_ns = match v.get("seekTime") {
            None | Some(Value::Null) => None,
            Some(t) => match t.as_u64() {
                Some(t) => Some(t),
                None => {
                    return bad(format!(
                        "`seekTime` must be a non-negative integer of ns, got {t}"
                    ));
                }
            },
        };
        let request_id = match v.get("requestId") {
            None | Some(Value::Null) => String::new(),
            Some(Value::String(s)) => s.clone(),
            Some(other) => other.to_string(),
        };
        Ok(Self {
            play,
            speed,
            seek_ns,
            request_id,
        })
    }
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    use super::*;

    #[test]
    fn perception_modes_round_trip_their_wire_names() {
        for m in PerceptionMode::ALL {
            assert_eq!(PerceptionMode::parse(m.as_str()), Some(m));
            assert_eq!(
                serde_json::to_value(m).ok(),
                Some(Value::String(m.as_str().into()))
            );
        }
        assert_eq!(PerceptionMode::parse("lidar"), None);
    }

    #[test]
    fn playback_commands_name_their_bad_field() {
        let ok = PlaybackCommand::parse(&json!({"playbackCommand": 1, "seekTime": 5,
            "requestId": 7}));
        assert_eq!(
            ok,
            Ok(PlaybackCommand {
                play: false,
                speed: 1.0,
                seek_ns: Some(5),
                request_id: "7".into()
            })
        );
        for (v, field) in [
            (json!({"playbackCommand": 2}), "playbackCommand"),
            (
                json!({"playbackCommand": 0, "playbackSpeed": 1000}),
                "playbackSpeed",
            ),
            (json!({"playbackCommand": 0, "seekTime": -1}), "seekTime"),
        ] {
            let e = PlaybackCommand::parse(&v).err().map(|e| e.to_string());
            assert!(e.as_deref().is_some_and(|e| e.contains(field)), "{e:?}");
        }
    }
}
