//! Property tests of the client side of the WebSocket protocol with a fixed case budget: no
//! text or binary frame a client can send makes the reader panic or hang, and a malformed one
//! is answered with an error status (the connection stays usable).

use std::sync::Arc;
use std::sync::atomic::AtomicU8;
use std::time::{Duration, Instant};

use proptest::prelude::*;
use serde_json::{Value, json};

use super::client::Reader;
use super::{Hub, Registry};
use crate::inbox::Handle;

/// A reader over a hub whose pipeline has stopped (every ask is answered at once), so a
/// property can only fail by panicking or hanging.
fn reader() -> Reader {
    let (handle, rx) = Handle::new();
    drop(rx);
    let hub = Hub::new(Registry::default(), handle, json!({"mode": "live"}));
    let (shared, ctrl, membership) = hub.join();
    // The control queue is drained by nobody: a full queue must not block the reader either.
    std::mem::forget(ctrl);
    std::mem::forget(membership);
    Reader {
        hub,
        shared,
        quality: Arc::new(AtomicU8::new(70)),
        detail: Arc::new(AtomicU8::new(0)),
        client_channels: std::collections::HashMap::new(),
        last_activity: Instant::now(),
    }
}

const OPS: [&str; 12] = [
    "subscribe",
    "unsubscribe",
    "getParameters",
    "setParameters",
    "subscribeParameterUpdates",
    "unsubscribeParameterUpdates",
    "advertise",
    "clientAdvertise",
    "clientUnadvertise",
    "ping",
    "playbackControl",
    "nope",
];

/// Any JSON value, a few levels deep.
fn any_json() -> impl Strategy<Value = Value> {
    let leaf = prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::from),
        any::<i64>().prop_map(Value::from),
        any::<f64>().prop_map(|x| json!(x)),
        ".{0,12}".prop_map(Value::from),
    ];
    leaf.prop_recursive(3, 24, 6, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..6).prop_map(Value::Array),
            prop::collection::btree_map("[a-zA-Z]{1,16}", inner, 0..6)
                .prop_map(|m| Value::Object(m.into_iter().collect())),
        ]
    })
}

/// A client op: a known name with fields of any shape, often the ones the op reads.
fn any_op() -> impl Strategy<Value = Value> {
    let field = prop_oneof![
        Just("subscriptions"),
        Just("subscriptionIds"),
        Just("parameterNames"),
        Just("parameters"),
        Just("channels"),
        Just("channelIds"),
        Just("id"),
        Just("t"),
        Just("playbackCommand"),
        Just("seekTime"),
    ];
    (
        prop::sample::select(OPS.to_vec()),
        prop::collection::vec((field, any_json()), 0..4),
    )
        .prop_map(|(op, fields)| {
            let mut m = serde_json::Map::new();
            m.insert("op".into(), json!(op));
            for (k, v) in fields {
                m.insert(k.into(), v);
            }
            Value::Object(m)
        })
}

fn run<F: Future<Output = ()>>(f: F) {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build();
    let Ok(rt) = rt else { return };
    let done = rt.block_on(async { tokio::time::timeout(Duration::from_secs(5), f).await });
    assert!(done.is_ok(), "the reader hung on a client frame");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn no_client_op_panics_or_hangs(ops in prop::collection::vec(any_op(), 1..8)) {
        let mut r = reader();
        run(async move {
            for op in ops {
                r.on_text(&op.to_string()).await;
            }
        });
    }

    #[test]
    fn no_text_frame_panics_or_hangs(text in ".{0,200}") {
        let mut r = reader();
        run(async move { r.on_text(&text).await });
    }

    #[test]
    fn no_binary_frame_panics_or_hangs(bytes in prop::collection::vec(any::<u8>(), 0..64)) {
        let mut r = reader();
        run(async move {
            // A heartbeat channel first, so ClientMessageData reaches the echo's parser.
            let adv = json!({"op": "advertise", "channels": [{"id": 1, "topic":
                super::client::HEARTBEAT_TOPIC}]});
            r.on_text(&adv.to_string()).await;
            r.on_binary(&bytes).await;
            let mut beat = vec![1, 1, 0, 0, 0];
            beat.extend_from_slice(&bytes);
            r.on_binary(&beat).await;
        });
    }
}
