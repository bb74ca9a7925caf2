//! Sinks: where every encoded message of the pipeline goes (the WebSocket clients and the
//! MCAP recorder), all behind the one [`Sink`] trait.
//!
//! The pipeline encodes each message exactly once ([`Message`]) on a channel of the
//! [`Registry`]; every sink receives the same bytes and the same schemas, so a recording and a
//! replay carry exactly what the WebSocket streamed. A sink must never block the pipeline:
//! [`Sink::push`] hands the message to the sink's own bounded queue (the recorder's queue
//! bounded in bytes, or a WebSocket client's per-channel latest-value slots) and returns.

pub mod ws;

use std::sync::Arc;

use bytes::Bytes;

pub use protocol::Priority;

/// One channel: a topic with its schema, fixed for the whole session.
#[derive(Debug, Clone)]
pub struct ChannelSpec {
    /// Index of the channel in the [`Registry`]; also its advertised channel id on the wire.
    pub id: u32,
    /// Topic name, e.g. `/bev/grid`.
    pub topic: String,
    /// Schema name, e.g. `foxglove.Grid` or `wayfaster.RheEstimate`.
    pub schema_name: String,
    /// Schema encoding: `protobuf` (a binary `FileDescriptorSet`) or `jsonschema`.
    pub schema_encoding: String,
    /// The schema itself (descriptor set bytes or JSON Schema text).
    pub schema: Bytes,
    /// Message encoding: `protobuf` or `json`.
    pub message_encoding: String,
    /// Link priority.
    pub priority: Priority,
}

/// The fixed set of channels of a session, indexed by channel id.
#[derive(Debug, Clone, Default)]
pub struct Registry {
    channels: Vec<Arc<ChannelSpec>>,
}

impl Registry {
    /// Adds a channel and returns its id.
    pub fn add(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema_encoding: &str,
        schema: Bytes,
        message_encoding: &str,
        priority: Priority,
    ) -> u32 {
        let id = self.channels.len() as u32;
        self.channels.push(Arc::new(ChannelSpec {
            id,
            topic: topic.to_owned(),
            schema_name: schema_name.to_owned(),
            schema_encoding: schema_encoding.to_owned(),
            schema,
            message_encoding: message_encoding.to_owned(),
            priority,
        }));
        id
    }

    /// All channels in id order.
    pub fn channels(&self) -> &[Arc<ChannelSpec>] {
        &self.channels
    }

    /// The channel with this id.
    pub fn get(&self, id: u32) -> Option<&Arc<ChannelSpec>> {
        self.channels.get(id as usize)
    }

    /// The channel with this topic.
    pub fn by_topic(&self, topic: &str) -> Option<&Arc<ChannelSpec>> {
        self.channels.iter().find(|c| c.topic == topic)
    }
}

/// Other encodings of a message, for per-client adaptation: an image at another JPEG quality,
/// a map in the form a client's `map_detail` asks for. Each result is a complete message
/// payload of the same schema as [`Message::data`].
pub trait Reencode: Send + Sync + std::fmt::Debug {
    /// The payload at `quality` (10–95).
    fn at_quality(&self, quality: u8) -> Bytes;

    /// The payload at `detail`; None when it is the published one.
    fn at_detail(&self, _detail: protocol::map_detail::MapDetail) -> Option<Bytes> {
        None
    }
}

/// One encoded message, shared by every sink.
#[derive(Debug, Clone)]
pub struct Message {
    /// Channel id in the [`Registry`].
    pub channel: u32,
    /// Sim (or robot) clock time of the data, in nanoseconds.
    pub log_time_ns: u64,
    /// The encoded payload (protobuf or JSON, per the channel), at the session's default
    /// quality; this is what the recorder writes.
    pub data: Bytes,
    /// For camera images and maps: other encodings on demand (WebSocket adaptation only).
    pub variants: Option<Arc<dyn Reencode>>,
}

/// Session events that are not channel messages: the recorder writes them as MCAP metadata
/// or attachments, the WebSocket sink may ignore them.
#[derive(Debug, Clone)]
pub enum Note {
    /// The session started: what runs.
    Session {
        /// `live` or `replay`.
        mode: String,
        /// Scenario name.
        scenario: String,
        /// Robot profile.
        robot: String,
        /// Seed of the world and the noise.
        seed: u64,
        /// Perception mode at start.
        perception: String,
        /// The learned mode's model (its config, size, frames and weights), or why there is
        /// none.
        model: String,
    },
    /// A parameter took a new value.
    Parameter {
        /// Sim time of the change.
        t_ns: u64,
        /// Parameter name.
        name: String,
        /// The accepted value.
        value: serde_json::Value,
    },
    /// A new mission plan (the waypoints as a GeoJSON FeatureCollection).
    MissionPlan {
        /// Sim time of the change.
        t_ns: u64,
        /// GeoJSON FeatureCollection text.
        geojson: String,
    },
    /// The learned mode's model was switched (`POST /api/models/switch`).
    ModelSwitch {
        /// Sim time of the switch.
        t_ns: u64,
        /// The model that ran before (`none` when none was loaded).
        from: String,
        /// The model that runs now (its name in the store).
        to: String,
    },
    /// A forced takeover of the control lease: the WebSocket sink tells the old holder.
    Takeover {
        /// Sim time of the takeover.
        t_ns: u64,
        /// The old holder's connection.
        from_client: u64,
        /// The old holder's name.
        from: String,
        /// The new holder's name.
        by: String,
    },
}

/// A consumer of the pipeline's messages. Every method must return quickly: a slow sink
/// drops its own stale data, it never slows the pipeline.
pub trait Sink: Send {
    /// A short name for diagnostics.
    fn name(&self) -> &str;
    /// Called once, before any message, with the session's channels.
    fn open(&mut self, registry: &Registry) -> anyhow::Result<()>;
    /// Takes one message. Must not block.
    fn push(&mut self, msg: &Message);
    /// Takes one session note. Must not block.
    fn note(&mut self, note: &Note);
    /// Messages this sink has dropped so far because it was too slow.
    fn dropped(&self) -> u64;
    /// Why this sink stopped taking messages before the end of the session (a full disk), if
    /// it did; `/diagnostics` shows it as an error.
    fn problem(&self) -> Option<String> {
        None
    }
    /// Flushes and closes at the end of the session.
    fn close(&mut self) -> anyhow::Result<()>;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn registry_finds_by_topic() {
        let mut r = Registry::default();
        let a = r.add(
            "/a",
            "A",
            "jsonschema",
            Bytes::new(),
            "json",
            Priority::State,
        );
        let b = r.add(
            "/b",
            "B",
            "jsonschema",
            Bytes::new(),
            "json",
            Priority::Image,
        );
        assert_eq!((a, b), (0, 1));
        assert_eq!(r.by_topic("/b").map(|c| c.id), Some(1));
        assert!(r.by_topic("/c").is_none());
        assert_eq!(r.get(0).map(|c| c.topic.as_str()), Some("/a"));
    }
}
