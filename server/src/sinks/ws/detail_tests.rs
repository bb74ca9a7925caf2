//! `map_detail` on a paused clock, without a socket: a client that asks for `compact` gets the
//! grids as uint8 and the plan at most every `PLAN_MIN_INTERVAL_MS` (the newest one last, none
//! lost at the end), while a client that asks for nothing gets what was published.

use std::sync::Arc;
use std::time::Duration;

use axum::extract::ws::Message as WsMsg;
use bytes::Bytes;
use prost::Message as _;
use serde_json::json;

use super::client::serve_split;
use crate::inbox::Handle;
use crate::schemas::{compact::GridVariants, fg};
use crate::sinks::ws::Hub;
use crate::sinks::{Message, Priority, Registry};
use protocol::map_detail::PLAN_MIN_INTERVAL_MS;

struct Client {
    to_server: tokio::sync::mpsc::UnboundedSender<Result<WsMsg, axum::Error>>,
    from_server: tokio::sync::mpsc::UnboundedReceiver<WsMsg>,
    /// The text frames received so far.
    texts: Vec<String>,
}

impl Client {
    fn connect(hub: &Arc<Hub>) -> Self {
        let (to_server, mut rx) = tokio::sync::mpsc::unbounded_channel();
        let (tx, from_server) = tokio::sync::mpsc::unbounded_channel::<WsMsg>();
        let sink = futures_util::sink::unfold(tx, |tx, m: WsMsg| async move {
            let _ = tx.send(m);
            Ok::<_, std::convert::Infallible>(tx)
        });
        let stream = futures_util::stream::poll_fn(move |cx| rx.poll_recv(cx));
        tokio::spawn(serve_split(hub.clone(), Box::pin(sink), stream, None));
        Self {
            to_server,
            from_server,
            texts: Vec::new(),
        }
    }

    fn say(&self, v: serde_json::Value) {
        let _ = self.to_server.send(Ok(WsMsg::text(v.to_string())));
    }

    /// The data messages received so far: (subscription id, payload).
    fn messages(&mut self) -> Vec<(u32, Vec<u8>)> {
        let mut out = Vec::new();
        while let Ok(m) = self.from_server.try_recv() {
            match m {
                WsMsg::Binary(b) if b.first() == Some(&1) && b.len() >= 13 => {
                    let sub = u32::from_le_bytes([b[1], b[2], b[3], b[4]]);
                    out.push((sub, b[13..].to_vec()));
                }
                WsMsg::Text(t) => self.texts.push(t.as_str().to_owned()),
                _ => {}
            }
        }
        out
    }
}

fn grid_message(channel: u32) -> Message {
    let bev = nav::map::BevGrid::PAPER;
    let mu = vec![0.5_f32; bev.cells()];
    let g = crate::schemas::float_grid(
        1,
        "world",
        crate::schemas::pose(0.0, 0.0, 0.0),
        &bev,
        &[("mu", &mu), ("nu", &mu)],
    );
    let data = crate::schemas::encode_proto(&g);
    Message {
        channel,
        log_time_ns: 1,
        data: data.clone(),
        variants: Some(Arc::new(GridVariants::new(data, 2))),
    }
}

#[tokio::test(start_paused = true)]
async fn a_compact_client_gets_uint8_grids_and_a_paced_plan_and_a_full_one_the_published_form() {
    let mut registry = Registry::default();
    let grid = registry.add(
        "/bev/grid",
        "foxglove.Grid",
        "protobuf",
        Bytes::new(),
        "protobuf",
        Priority::Map,
    );
    let plan = registry.add(
        "/mppi/plan",
        "wayfaster.Plan",
        "jsonschema",
        Bytes::new(),
        "json",
        Priority::Map,
    );
    let (handle, _pipeline) = Handle::new();
    let hub = Hub::new(registry, handle, json!({"mode": "live"}));
    let mut light = Client::connect(&hub);
    let mut full = Client::connect(&hub);
    for c in [&light, &full] {
        c.say(json!({"op": "subscribe", "subscriptions": [
            {"id": 1, "channelId": grid}, {"id": 2, "channelId": plan}]}));
    }
    light.say(json!({"op": "setParameters", "id": "d",
        "parameters": [{"name": "map_detail", "value": "compact"}]}));
    // A bad value is refused by name, and changes nothing.
    full.say(json!({"op": "setParameters",
        "parameters": [{"name": "map_detail", "value": "tiny"}]}));
    tokio::time::sleep(Duration::from_millis(50)).await;

    hub.fanout(&grid_message(grid));
    // 20 plans at the control rate (20 Hz) over 1 s.
    for i in 0..20_u32 {
        hub.fanout(&Message {
            channel: plan,
            log_time_ns: 2 + u64::from(i),
            data: Bytes::from(format!("{{\"n\": {i}}}")),
            variants: None,
        });
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    tokio::time::sleep(Duration::from_millis(2 * PLAN_MIN_INTERVAL_MS)).await;

    let got = light.messages();
    let grids: Vec<_> = got.iter().filter(|(s, _)| *s == 1).collect();
    assert_eq!(grids.len(), 1);
    let g = fg::Grid::decode(grids[0].1.as_slice()).expect("a grid");
    assert!(g.fields.iter().all(|f| f.r#type == 1), "uint8 fields");
    assert_eq!(g.data.len(), 100 * 100 * 2);
    assert!(g.data.iter().all(|&v| v == 128));
    let plans: Vec<String> = got
        .iter()
        .filter(|(s, _)| *s == 2)
        .map(|(_, p)| String::from_utf8_lossy(p).into_owned())
        .collect();
    // 1 s at one plan per 200 ms, and the newest one last.
    assert!((5..=7).contains(&plans.len()), "{plans:?}");
    assert_eq!(plans.last().map(String::as_str), Some("{\"n\": 19}"));

    let got = full.messages();
    let g = got.iter().find(|(s, _)| *s == 1).expect("a grid");
    let g = fg::Grid::decode(g.1.as_slice()).expect("a grid");
    assert!(g.fields.iter().all(|f| f.r#type == 7), "float32 fields");
    assert_eq!(got.iter().filter(|(s, _)| *s == 2).count(), 20);
    assert!(
        full.texts
            .iter()
            .any(|t| t.contains("map_detail") && t.contains("full, compact, low")),
        "the bad value was not refused by name: {:?}",
        full.texts
    );
    // The light client's own value is what it reads back; the other's is the default.
    assert!(light.texts.iter().any(|t| t.contains("\"compact\"")));
}
