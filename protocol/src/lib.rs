//! The wire contract of the WayFASTER console, in one place: the operations a client asks of
//! the pipeline and their replies, the table of parameters, the table of services, the table of
//! topics, and the JSON message payloads as serde types whose JSON Schemas derive from the same
//! types.
//!
//! This crate depends on nothing else of the project. The server, the browser console
//! (`web/src/protocol.json`, written by [`contract::contract_json`]) and the docs
//! (docs/protocol.md's tables, written by [`contract`]) all derive from it, and tests check that
//! the derived copies are current.

pub mod colours;
pub mod contract;
pub mod depth_view;
pub mod limits;
pub mod map_detail;
pub mod messages;
pub mod ops;
pub mod params;
pub mod services;
pub mod topics;

pub use ops::{ClientId, Op, PerceptionMode, PlaybackCommand, Reply};
pub use params::{LeaseRule, PARAMETERS, ParamDefault, ParamKind, ParamSpec, ParamValue};
pub use services::{SERVICES, ServiceSpec};
pub use topics::{Priority, TOPICS, Topic, TopicEncoding};

/// A request that does not follow the contract; the message names the field and the value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProtocolError {
    /// A parameter name that is not in [`PARAMETERS`].
    #[error("unknown parameter {0:?}")]
    UnknownParameter(String),
    /// A parameter value of the wrong type or out of its range.
    #[error("parameter {name}: {why}, got {got}")]
    BadParameter {
        /// The parameter.
        name: &'static str,
        /// What it must be.
        why: String,
        /// The value received, as JSON.
        got: String,
    },
    /// A playbackControl request with a bad field.
    #[error("playbackControl: {0}")]
    BadPlayback(String),
}
