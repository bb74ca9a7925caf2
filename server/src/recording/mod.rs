//! MCAP recording: the writer with bounded, often-flushed chunks, crash recovery, the
//! recordings listing, and the reader API that the labeller and replay use.
//!
//! A recording is `recordings/<UTC time>-<scenario>.mcap`. Every channel of the console is in it
//! (Foxglove schemas protobuf-encoded, our own as JSON), plus the raw sensor channels needed to
//! re-label and train, and the sim's ground truth on `/truth/...` channels. The session
//! (scenario, robot, seed, start time) is the `wayfaster.session` metadata record; every
//! parameter change is a `wayfaster.parameters` metadata record; every mission plan is an
//! attachment `mission-plan.json`; the closing `wayfaster.summary` metadata record holds the
//! duration and the distance so that listing a folder does not read whole files.

pub mod clip;
pub mod copy;
pub mod reader;
pub mod recover;
pub mod sink;
pub mod stats;
pub mod writer;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

pub use copy::{ExtraChannel, copy_adding_channels};
pub use reader::{Recording, RecordingInfo, list_recordings};
pub use recover::{RecoverReport, recover_file, recover_unfinished};
pub use sink::RecorderSink;
pub use stats::RecorderStats;
pub use writer::{Recorder, RecorderConfig};

/// Metadata record naming the session: scenario, robot, seed, start time, mode.
pub const META_SESSION: &str = "wayfaster.session";
/// Metadata record written on every accepted parameter change (`t_ns` plus `name` → JSON value).
pub const META_PARAMETERS: &str = "wayfaster.parameters";
/// Metadata record of a forced takeover of the control lease (t_ns, from, by).
pub const META_TAKEOVER: &str = "wayfaster.takeover";
/// Metadata record of a switch of the learned model (t_ns, from, to).
pub const META_MODEL_SWITCH: &str = "wayfaster.model_switch";
/// Metadata record closing a recording: `duration_s`, `distance_m`, message count.
pub const META_SUMMARY: &str = "wayfaster.summary";
/// Attachment name of a mission plan (JSON: the waypoints as set).
pub const ATTACHMENT_MISSION_PLAN: &str = "mission-plan.json";

/// The MCAP header's library: this software with its version and commit.
pub fn library() -> String {
    format!("wayfaster {}", crate::VERSION)
}

/// Errors of the recording area.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: MCAP error: {source}")]
    Mcap {
        path: PathBuf,
        #[source]
        source: mcap::McapError,
    },
    #[error("{path}: not an MCAP file (no magic at the start; {len} bytes)")]
    NotMcap { path: PathBuf, len: usize },
    #[error("{path}: channel {channel} is not in this recording ({count} channels)")]
    UnknownChannel {
        path: PathBuf,
        channel: u16,
        count: usize,
    },
    #[error("{path}: is locked by a running recorder")]
    Locked { path: PathBuf },
    #[error(
        "bad recording name {name:?}: a plain file name of [A-Za-z0-9._-] ending in .mcap is needed"
    )]
    BadName { name: String },
}

impl RecordingError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    pub(crate) fn mcap(path: &Path, source: mcap::McapError) -> Self {
        Self::Mcap {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// One channel as the recorder sees it; maps 1:1 onto an MCAP schema + channel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelSpec {
    pub topic: String,
    /// `protobuf` or `json`.
    pub message_encoding: String,
    /// For example `foxglove.Grid` or `wayfaster.RheEstimate`.
    pub schema_name: String,
    /// `protobuf` (a `FileDescriptorSet`) or `jsonschema`.
    pub schema_encoding: String,
    pub schema: Vec<u8>,
}

impl ChannelSpec {
    /// A JSON channel with a JSON Schema.
    pub fn json(topic: &str, schema_name: &str, json_schema: &str) -> Self {
        Self {
            topic: topic.to_owned(),
            message_encoding: "json".to_owned(),
            schema_name: schema_name.to_owned(),
            schema_encoding: "jsonschema".to_owned(),
            schema: json_schema.as_bytes().to_vec(),
        }
    }
}

/// The recordings folder: `flag`, else the environment's `WAYFASTER_RECORDINGS`, else
/// `recordings`.
pub fn recordings_dir(flag: Option<&Path>) -> PathBuf {
    flag.map(Path::to_path_buf)
        .or_else(|| std::env::var_os("WAYFASTER_RECORDINGS").map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from("recordings"))
}

/// Whether `name` is an acceptable recording file name: `[A-Za-z0-9._-]+\.mcap`, not hidden.
pub fn is_valid_name(name: &str) -> bool {
    let Some(stem) = name.strip_suffix(".mcap") else {
        return false;
    };
    !stem.is_empty()
        && !name.starts_with('.')
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
}

/// The path of recording `name` inside `dir`, refusing anything but a plain valid name.
pub fn resolve_name(dir: &Path, name: &str) -> Result<PathBuf, RecordingError> {
    if is_valid_name(name) {
        Ok(dir.join(name))
    } else {
        Err(RecordingError::BadName {
            name: name.to_owned(),
        })
    }
}

/// A UTC time as `YYYY-MM-DDTHHMMSSZ` (no colons, so it is a portable file name).
pub fn utc_stamp(t: SystemTime) -> String {
    humantime::format_rfc3339_seconds(t)
        .to_string()
        .replace(':', "")
}

/// The file name of a new recording: `<UTC time>-<scenario>.mcap`, with the scenario reduced to
/// the allowed characters.
pub fn recording_file_name(t: SystemTime, scenario: &str) -> String {
    let clean: String = scenario
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect();
    let clean = if clean.is_empty() {
        "run".to_owned()
    } else {
        clean
    };
    format!("{}-{clean}.mcap", utc_stamp(t))
}

/// The session metadata of a recording.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SessionInfo {
    pub scenario: String,
    pub robot: String,
    pub seed: Option<u64>,
    /// `live`, `sim-record`, ...
    pub mode: String,
}

impl SessionInfo {
    fn to_metadata(&self, start: SystemTime) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        m.insert("scenario".into(), self.scenario.clone());
        m.insert("robot".into(), self.robot.clone());
        m.insert("mode".into(), self.mode.clone());
        if let Some(seed) = self.seed {
            m.insert("seed".into(), seed.to_string());
        }
        m.insert(
            "start_utc".into(),
            humantime::format_rfc3339_seconds(start).to_string(),
        );
        m.insert("version".into(), crate::VERSION.into());
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(name: &str, ok: bool) {
        assert_eq!(is_valid_name(name), ok, "{name:?}");
        assert_eq!(resolve_name(Path::new("/r"), name).is_ok(), ok, "{name:?}");
    }

    #[test]
    fn names_refuse_traversal() {
        check("2026-12-13T062538Z-belltower.mcap", true);
        check("a.mcap", true);
        check("../a.mcap", false);
        check("..%2Fa.mcap", false);
        check("a/b.mcap", false);
        check("/etc/passwd.mcap", false);
        check("a\\b.mcap", false);
        check(".mcap", false);
        check("..mcap", false);
        check(".hidden.mcap", false);
        check("a.mcap.tmp", false);
        check("a.txt", false);
        check("", false);
        check("é.mcap", false);
        check("a b.mcap", false);
        check("a\0.mcap", false);
    }

    #[test]
    fn file_names_are_valid() {
        let t = SystemTime::UNIX_EPOCH + std::time::Duration::from_secs(1_797_000_000);
        let name = recording_file_name(t, "bell tower/../x");
        assert!(is_valid_name(&name), "{name}");
        assert!(name.ends_with("-bell_tower____x.mcap"), "{name}");
        assert!(name.starts_with("2026-"), "{name}");
    }
}
