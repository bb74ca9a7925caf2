//! Foxglove WebSocket protocol pieces: the JSON ops we send, the binary frame layouts, and the
//! services we advertise (docs/protocol.md).

use base64::Engine;
use bytes::{BufMut, Bytes, BytesMut};
use serde_json::{Value, json};

use crate::sinks::Registry;

/// Subprotocols we accept, in preference order; the chosen one is echoed.
pub const SUBPROTOCOLS: [&str; 2] = ["foxglove.sdk.v1", "foxglove.websocket.v1"];

/// Server → client binary opcodes.
pub const OP_MESSAGE_DATA: u8 = 0x01;
/// Time.
pub const OP_TIME: u8 = 0x02;
/// Service call response.
pub const OP_SERVICE_RESPONSE: u8 = 0x03;

/// Client → server binary opcodes.
pub const OP_CLIENT_MESSAGE: u8 = 0x01;
/// Service call request.
pub const OP_SERVICE_REQUEST: u8 = 0x02;

/// The service name of a wire id (the protocol's service table).
pub fn service_name(id: u32) -> Option<&'static str> {
    protocol::services::by_id(id).map(|s| s.name)
}

/// `serverInfo`.
pub fn server_info(metadata: &Value, session_id: &str) -> String {
    let mut capabilities = vec![
        "clientPublish",
        "parameters",
        "parametersSubscribe",
        "services",
        "time",
    ];
    if metadata.get("mode").and_then(Value::as_str) == Some("replay") {
        capabilities.push("playbackControl");
    }
    json!({
        "op": "serverInfo",
        "name": "wayfaster",
        "capabilities": capabilities,
        "supportedEncodings": ["json"],
        "metadata": metadata,
        "sessionId": session_id,
    })
    .to_string()
}

/// `advertise` for every channel of the registry.
pub fn advertise(registry: &Registry) -> String {
    let b64 = base64::engine::general_purpose::STANDARD;
    let channels: Vec<Value> = registry
        .channels()
        .iter()
        .map(|c| {
            let schema = if c.schema_encoding == "protobuf" {
                b64.encode(&c.schema)
            } else {
                String::from_utf8_lossy(&c.schema).into_owned()
            };
            json!({"id": c.id, "topic": c.topic, "encoding": c.message_encoding,
                   "schemaName": c.schema_name, "schema": schema,
                   "schemaEncoding": c.schema_encoding})
        })
        .collect();
    json!({"op": "advertise", "channels": channels}).to_string()
}

/// `unadvertise` of these channel ids.
pub fn unadvertise(channel_ids: &[u32]) -> String {
    json!({"op": "unadvertise", "channelIds": channel_ids}).to_string()
}

/// `advertiseServices`.
pub fn advertise_services() -> String {
    let open = json!({"type": "object"}).to_string();
    let services: Vec<Value> = protocol::SERVICES
        .iter()
        .enumerate()
        .map(|(i, spec)| {
            let name = spec.name;
            json!({"id": i + 1, "name": name, "type": format!("wayfaster{}", name.replace('/', ".")),
                   "request": {"encoding": "json", "schemaName": "wayfaster.Request",
                               "schemaEncoding": "jsonschema", "schema": open},
                   "response": {"encoding": "json", "schemaName": "wayfaster.Response",
                                "schemaEncoding": "jsonschema", "schema": open}})
        })
        .collect();
    json!({"op": "advertiseServices", "services": services}).to_string()
}

/// `status` (level 0 info, 1 warning, 2 error).
pub fn status(level: u8, message: &str) -> String {
    json!({"op": "status", "level": level, "message": message}).to_string()
}

/// `parameterValues`.
pub fn parameter_values(values: &[(String, Value)], id: Option<&Value>) -> String {
    let ps: Vec<Value> = values
        .iter()
        .map(|(n, v)| json!({"name": n, "value": v}))
        .collect();
    let mut o = json!({"op": "parameterValues", "parameters": ps});
    if let Some(id) = id {
        o["id"] = id.clone();
    }
    o.to_string()
}

/// Binary MessageData.
pub fn message_data(subscription: u32, log_time_ns: u64, payload: &[u8]) -> Bytes {
    let mut b = BytesMut::with_capacity(13 + payload.len());
    b.put_u8(OP_MESSAGE_DATA);
    b.put_u32_le(subscription);
    b.put_u64_le(log_time_ns);
    b.put_slice(payload);
    b.freeze()
}

/// Binary Time.
pub fn time(t_ns: u64) -> Bytes {
    let mut b = BytesMut::with_capacity(9);
    b.put_u8(OP_TIME);
    b.put_u64_le(t_ns);
    b.freeze()
}

/// Binary ServiceCallResponse with a JSON payload.
pub fn service_response(service: u32, call: u32, payload: &Value) -> Bytes {
    let p = payload.to_string();
    let mut b = BytesMut::with_capacity(17 + p.len());
    b.put_u8(OP_SERVICE_RESPONSE);
    b.put_u32_le(service);
    b.put_u32_le(call);
    b.put_u32_le(4);
    b.put_slice(b"json");
    b.put_slice(p.as_bytes());
    b.freeze()
}

/// `serviceCallFailure`.
pub fn service_failure(service: u32, call: u32, message: &str) -> String {
    json!({"op": "serviceCallFailure", "serviceId": service, "callId": call, "message": message})
        .to_string()
}

/// A parsed client binary frame.
#[derive(Debug, PartialEq)]
pub enum ClientBinary<'a> {
    /// ClientMessageData: channel id and payload.
    Message(u32, &'a [u8]),
    /// ServiceCallRequest: service id, call id, encoding, payload.
    ServiceCall(u32, u32, &'a str, &'a [u8]),
}

fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    let s = b.get(at..at + 4)?;
    Some(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
}

/// Parses a client binary frame, or says what is wrong with it.
pub fn parse_client_binary(b: &[u8]) -> Result<ClientBinary<'_>, String> {
    match b.first() {
        Some(&OP_CLIENT_MESSAGE) => {
            let ch = u32_at(b, 1).ok_or("ClientMessageData shorter than 5 bytes")?;
            Ok(ClientBinary::Message(ch, &b[5..]))
        }
        Some(&OP_SERVICE_REQUEST) => {
            let short = || format!("ServiceCallRequest truncated ({} bytes)", b.len());
            let sid = u32_at(b, 1).ok_or_else(short)?;
            let cid = u32_at(b, 5).ok_or_else(short)?;
            let n = u32_at(b, 9).ok_or_else(short)? as usize;
            let enc = b.get(13..13 + n).ok_or_else(short)?;
            let enc = std::str::from_utf8(enc).map_err(|_| "encoding is not UTF-8".to_owned())?;
            Ok(ClientBinary::ServiceCall(sid, cid, enc, &b[13 + n..]))
        }
        Some(op) => Err(format!("unknown binary opcode 0x{op:02x}")),
        None => Err("empty binary frame".into()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(frame: &[u8]) -> Result<ClientBinary<'_>, String> {
        parse_client_binary(frame)
    }

    #[test]
    fn binary_frames_round_trip() {
        let mut f = vec![OP_SERVICE_REQUEST];
        f.extend(7_u32.to_le_bytes());
        f.extend(9_u32.to_le_bytes());
        f.extend(4_u32.to_le_bytes());
        f.extend(b"json{}");
        assert_eq!(
            check(&f),
            Ok(ClientBinary::ServiceCall(7, 9, "json", b"{}"))
        );
        assert!(check(&f[..10]).is_err());
        assert!(check(&[9]).is_err());
        assert!(check(&[]).is_err());
        assert_eq!(
            check(&[1, 3, 0, 0, 0, b'x']),
            Ok(ClientBinary::Message(3, b"x"))
        );
        let m = message_data(5, 6, b"ab");
        assert_eq!(m.len(), 15);
        assert_eq!(&m[..5], &[1, 5, 0, 0, 0]);
        assert_eq!(service_name(1), Some("/mission/set_waypoints"));
        assert_eq!(service_name(0), None);
    }
}
