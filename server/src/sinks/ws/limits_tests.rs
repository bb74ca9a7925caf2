//! The connection's time limits on a paused clock, without a socket: a client that goes silent
//! is closed after the read timeout and leaves (so the pipeline drops its lease), and an
//! answer that finds no room in the control queue within the reply wait closes the connection.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use axum::extract::ws::Message as WsMsg;
use serde_json::json;

use super::{deliver, serve_split};
use crate::inbox::Handle;
use crate::sinks::Registry;
use crate::sinks::ws::Hub;
use protocol::Op;
use protocol::limits::{CONTROL_QUEUE_FRAMES, READ_TIMEOUT_MS, REPLY_WAIT_MS};

fn hub() -> (Arc<Hub>, std::sync::mpsc::Receiver<crate::inbox::Request>) {
    let (handle, rx) = Handle::new();
    (
        Hub::new(Registry::default(), handle, json!({"mode": "live"})),
        rx,
    )
}

/// A sink that takes `room` frames (a socket's send buffer) and then never completes a send:
/// the link is dead and nothing acknowledges what we wrote. The frames it took go to `out`.
fn dead_after(
    room: usize,
    out: tokio::sync::mpsc::UnboundedSender<WsMsg>,
) -> impl futures_util::Sink<WsMsg, Error = std::convert::Infallible> {
    futures_util::sink::unfold((out, 0_usize), move |(tx, taken), m: WsMsg| async move {
        if taken >= room {
            std::future::pending::<()>().await;
        }
        let _ = tx.send(m);
        Ok::<_, std::convert::Infallible>((tx, taken + 1))
    })
}

#[tokio::test(start_paused = true)]
async fn a_silent_client_is_closed_after_the_read_timeout_and_leaves() {
    let (hub, pipeline) = hub();
    // What the server writes to the client, as the test sees it.
    let (out_tx, mut out_rx) = tokio::sync::mpsc::unbounded_channel::<WsMsg>();
    // A half-open link: the client never sends a frame, not even a pong, and the socket takes
    // the three hello frames and then nothing more.
    let silent = futures_util::stream::pending::<Result<WsMsg, axum::Error>>();
    let task = tokio::spawn(serve_split(
        hub.clone(),
        Box::pin(dead_after(3, out_tx)),
        silent,
        Some("ghost".into()),
    ));
    tokio::time::sleep(Duration::from_millis(READ_TIMEOUT_MS - 500)).await;
    assert!(!task.is_finished(), "closed before the read timeout");
    assert_eq!(hub.client_count(), 1);
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let ended = tokio::time::timeout(Duration::from_secs(2), task).await;
    assert!(
        ended.is_ok_and(|r| r.is_ok()),
        "still open past the read timeout"
    );
    assert_eq!(hub.client_count(), 0);
    let mut taken = 0;
    while out_rx.try_recv().is_ok() {
        taken += 1;
    }
    // The close frame cannot reach a dead link; the three hello frames did.
    assert_eq!(taken, 3);
    // The pipeline heard it come and go: `Disconnected` drops its lease
    // (pipeline::services::tests checks that part).
    let ops: Vec<Op> = pipeline.try_iter().map(|r| r.op).collect();
    assert!(
        matches!(ops.first(), Some(Op::Connected(n)) if n == "ghost"),
        "{ops:?}"
    );
    assert!(matches!(ops.last(), Some(Op::Disconnected)), "{ops:?}");
}

#[tokio::test(start_paused = true)]
async fn a_client_that_only_reads_stays_while_its_link_takes_our_frames() {
    let (hub, _pipeline) = hub();
    let (out_tx, mut out_rx) = tokio::sync::mpsc::unbounded_channel::<WsMsg>();
    // A Foxglove viewer behind a slow link: it sends nothing (its pongs wait behind the data in
    // its receive buffer), but its TCP keeps taking what we send.
    let silent = futures_util::stream::pending::<Result<WsMsg, axum::Error>>();
    let task = tokio::spawn(serve_split(
        hub.clone(),
        Box::pin(dead_after(usize::MAX, out_tx)),
        silent,
        Some("viewer".into()),
    ));
    tokio::time::sleep(Duration::from_millis(3 * READ_TIMEOUT_MS)).await;
    assert!(!task.is_finished(), "a reading client was closed as dead");
    assert_eq!(hub.client_count(), 1);
    let mut pings = 0;
    while let Ok(m) = out_rx.try_recv() {
        pings += usize::from(matches!(m, WsMsg::Ping(_)));
    }
    assert!(pings >= 3, "{pings} pings in three read timeouts");
    task.abort();
}

#[tokio::test(start_paused = true)]
async fn an_answer_not_queued_within_the_reply_wait_closes_the_connection() {
    let (hub, _pipeline) = hub();
    let (shared, _ctrl_rx, _membership) = hub.join();
    // A writer that has stopped draining: the control queue fills.
    let mut queued = 0;
    while shared.ctrl.try_send(WsMsg::text("status")).is_ok() {
        queued += 1;
    }
    assert_eq!(queued, CONTROL_QUEUE_FRAMES);
    let t0 = tokio::time::Instant::now();
    assert!(!deliver(&shared, WsMsg::text("the reply")).await);
    assert!(t0.elapsed() >= Duration::from_millis(REPLY_WAIT_MS));
    assert!(
        shared.closed.load(Ordering::SeqCst),
        "not marked for closing"
    );

    // With room the answer goes at once and nothing closes.
    let (shared, mut ctrl_rx, _membership) = hub.join();
    let t0 = tokio::time::Instant::now();
    assert!(deliver(&shared, WsMsg::text("the reply")).await);
    assert!(t0.elapsed() < Duration::from_millis(10));
    assert!(!shared.closed.load(Ordering::SeqCst));
    assert!(matches!(ctrl_rx.try_recv(), Ok(WsMsg::Text(t)) if t.as_str() == "the reply"));
}
