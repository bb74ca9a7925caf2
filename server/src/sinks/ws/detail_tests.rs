//! `map_detail` on a paused clock, without a socket: a client that asks for `compact` gets the
//! grids' light form and the plan at most every `PLAN_MIN_INTERVAL_MS` (the newest one last,
//! none lost at the end), while a client that asks for nothing gets what was published. (The
//! light form itself is `schemas::compact`'s, tested there; here a stand-in names the detail.)
//! Both clients answer pings as a browser does, and one that does not gets no more than the
//! in-flight bound.

use std::sync::Arc;
use std::time::Duration;

use axum::extract::ws::Message as WsMsg;
use bytes::Bytes;
use serde_json::json;

use super::client::serve_split;
use crate::inbox::Handle;
use crate::sinks::ws::Hub;
use crate::sinks::{Message, Priority, Reencode, Registry};
use protocol::map_detail::{MapDetail, PLAN_MIN_INTERVAL_MS};

/// A grid's stand-in: 40 kB published, its light forms named by their detail.
#[derive(Debug)]
struct Forms;

impl Reencode for Forms {
    fn at_quality(&self, _quality: u8) -> Bytes {
        Bytes::from(vec![7; 40_000])
    }

    fn at_detail(&self, detail: MapDetail) -> Option<Bytes> {
        (detail != MapDetail::Full).then(|| Bytes::from(detail.as_str()))
    }
}

struct Client {
    to_server: tokio::sync::mpsc::UnboundedSender<Result<WsMsg, axum::Error>>,
    from_server: tokio::sync::mpsc::UnboundedReceiver<WsMsg>,
    /// The text frames received so far.
    texts: Vec<String>,
}

impl Client {
    /// A client; one that `pongs` answers each ping at once.
    fn connect(hub: &Arc<Hub>, pongs: bool) -> Self {
        let (to_server, mut rx) = tokio::sync::mpsc::unbounded_channel();
        let (tx, from_server) = tokio::sync::mpsc::unbounded_channel::<WsMsg>();
        let back = to_server.clone();
        let sink = futures_util::sink::unfold((tx, back), move |(tx, back), m: WsMsg| async move {
            if let (WsMsg::Ping(p), true) = (&m, pongs) {
                let _ = back.send(Ok(WsMsg::Pong(p.clone())));
            }
            let _ = tx.send(m);
            Ok::<_, std::convert::Infallible>((tx, back))
        });
        let stream = futures_util::stream::poll_fn(move |cx| rx.poll_recv(cx));
        tokio::spawn(serve_split(hub.clone(), Box::pin(sink), stream, None));
        Self {
            to_server,
            from_server,
            texts: Vec::new(),
        }
    }

    fn say(&self, v: &serde_json::Value) {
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

fn grid_message(channel: u32, log_time_ns: u64) -> Message {
    Message {
        channel,
        log_time_ns,
        data: Forms.at_quality(70),
        variants: Some(Arc::new(Forms)),
    }
}

/// A hub of two map channels, `/bev/grid` and `/mppi/plan`, and their ids.
fn hub() -> (Arc<Hub>, u32, u32) {
    let mut registry = Registry::default();
    let mut add = |topic: &str| registry.add(topic, "", "", Bytes::new(), "", Priority::Map);
    let (grid, plan) = (add("/bev/grid"), add("/mppi/plan"));
    let (handle, _pipeline) = Handle::new();
    (
        Hub::new(registry, handle, json!({"mode": "live"})),
        grid,
        plan,
    )
}

#[tokio::test(start_paused = true)]
async fn a_compact_client_gets_uint8_grids_and_a_paced_plan_and_a_full_one_the_published_form() {
    let (hub, grid, plan) = hub();
    let mut light = Client::connect(&hub, true);
    let mut full = Client::connect(&hub, true);
    for c in [&light, &full] {
        c.say(&json!({"op": "subscribe", "subscriptions": [
            {"id": 1, "channelId": grid}, {"id": 2, "channelId": plan}]}));
    }
    light.say(&json!({"op": "setParameters", "id": "d",
        "parameters": [{"name": "map_detail", "value": "compact"}]}));
    // A bad value is refused by name, and changes nothing.
    full.say(&json!({"op": "setParameters",
        "parameters": [{"name": "map_detail", "value": "tiny"}]}));
    tokio::time::sleep(Duration::from_millis(50)).await;

    hub.fanout(&grid_message(grid, 1));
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
    assert_eq!(grids[0].1, b"compact");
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
    assert_eq!(g.1.len(), 40_000, "the published form");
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

#[tokio::test(start_paused = true)]
async fn a_client_that_acknowledges_nothing_gets_no_more_than_the_in_flight_bound() {
    let (hub, grid, _) = hub();
    let mut deaf = Client::connect(&hub, false);
    let mut answering = Client::connect(&hub, true);
    for c in [&deaf, &answering] {
        c.say(&json!({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": grid}]}));
    }
    tokio::time::sleep(Duration::from_millis(50)).await;
    // 10 grids of 40 kB over a second: 400 kB.
    for i in 0..10 {
        hub.fanout(&grid_message(grid, 10 + i));
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let deaf_bytes: usize = deaf.messages().iter().map(|m| m.1.len()).sum();
    let answered: usize = answering.messages().iter().map(|m| m.1.len()).sum();
    // The first frame goes (the bound is checked before a frame), then nothing: 40 kB is past
    // the 16 KiB floor.
    assert_eq!(deaf_bytes, 40_000);
    assert_eq!(answered, 400_000);
    // Its pongs come late: the newest value goes, not the backlog.
    deaf.to_server
        .send(Ok(WsMsg::Pong(Bytes::copy_from_slice(
            &1_u64.to_le_bytes(),
        ))))
        .ok();
    tokio::time::sleep(Duration::from_millis(50)).await;
    let late = deaf.messages();
    assert_eq!(late.len(), 1, "one newest grid, not nine");
}
