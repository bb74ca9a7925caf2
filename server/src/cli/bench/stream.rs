//! `wayfaster bench stream`: the live session streamed to N loopback WebSocket clients.
//!
//! Each client subscribes to every console channel (all but `/raw/…` and `/truth/…`) at the
//! default camera quality. Latency is the wall time of receipt minus the wall time of the
//! message's sim timestamp (the sim runs at real time, so sim time `t` is wall `epoch + t`).
//! The run alternates phases of `phase_s`: all clients at full speed (A), then client 0 reading
//! at 1 Mbit/s (B), A, B. `throttled_p99_change` is the relative change of the other clients'
//! p99 from the A phases to the B phases (alternating cancels slow drifts of machine load).
//! `p50_ms`/`p99_ms` are over all clients at full speed; client 0 counts only in the first A
//! phase, because in later A phases it is still draining the backlog of its throttled phase
//! (its own figures are `throttled_client_p99_ms`, and `throttled_client_by_class` splits its
//! throttled phases' latencies by the topics' link priority: state, map, image).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime};

use anyhow::Context as _;
use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

use super::{median_p99, print_summary};
use crate::cli::run;

/// A B A B.
const PHASES: u32 = 4;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Number of clients.
    #[arg(long, default_value_t = 10)]
    clients: usize,
    /// Seconds per phase (A: full speed, B: one client throttled; run A B A B).
    #[arg(long, default_value_t = 5.0)]
    phase_s: f64,
    /// Bandwidth of the throttled client, in Mbit/s.
    #[arg(long, default_value_t = 1.0)]
    throttle_mbps: f64,
    /// Receive buffer (SO_RCVBUF, KiB) of the throttled client's socket; 0 keeps the system's.
    /// The throttled client reads slowly from its socket, so by default its backlog sits in its
    /// own kernel receive buffer, which the server cannot see; a small one models a slow link
    /// with little buffering, where the backlog waits in the server's send queue instead.
    #[arg(long, default_value_t = 0)]
    throttle_rcvbuf_kib: usize,
    /// The throttled client's `map_detail` (full, compact or low); the console asks for
    /// `compact`, and `low` in its low-bandwidth mode. The other clients take `full`.
    #[arg(long, default_value = "compact")]
    throttled_detail: String,
    /// Scenario.
    #[arg(long, default_value = "belltower")]
    scenario: String,
}

/// What one client measured in one half.
#[derive(Debug, Default, Clone)]
struct Half {
    latencies_ms: Vec<f64>,
    /// The same latencies by the topic's link priority (state, map, image, raw).
    by_class_ms: [Vec<f64>; 4],
    bytes: u64,
}

/// The link priority classes' names, in `protocol::topics::Priority` order.
const CLASSES: [&str; 4] = ["state", "map", "image", "raw"];

pub fn main(args: &Args) -> anyhow::Result<()> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    rt.block_on(bench(args))
}

async fn bench(args: &Args) -> anyhow::Result<()> {
    let run_args = run::Args {
        bind: "127.0.0.1:0".parse()?,
        scenario: args.scenario.clone(),
        robot: "terrasentia".into(),
        robot_config: None,
        token: Some("bench".into()),
        perception: Some("geometric".into()),
        model: Some(crate::perception::default_model()),
        speed: 1.0,
        seed: 1,
        deadman_s: 1.0,
        duration_s: None,
        recordings: None,
        no_record: true,
        no_realtime: true,
        control_threads: 1,
        min_free_mib: 0,
        faults: Vec::new(),
        rerun: None,
    };
    if !["full", "compact", "low"].contains(&args.throttled_detail.as_str()) {
        anyhow::bail!(
            "--throttled-detail {:?}: must be full, compact or low",
            args.throttled_detail
        );
    }
    let session = run::start(&run_args, Vec::new()).await?;
    let addr = session.addr;
    let throttled = Arc::new(AtomicBool::new(false));
    let half = Duration::from_secs_f64(args.phase_s);
    let warmup = Duration::from_secs(2);
    let t0 = Instant::now();
    let mut tasks = Vec::new();
    for i in 0..args.clients {
        let throttled = throttled.clone();
        let handle = session.handle.clone();
        let bps = args.throttle_mbps * 1e6 / 8.0;
        let (rcvbuf, detail) = if i == 0 {
            (
                args.throttle_rcvbuf_kib * 1024,
                args.throttled_detail.clone(),
            )
        } else {
            (0, "full".to_owned())
        };
        let link = Link {
            throttled,
            throttle_bytes_per_s: bps,
            rcvbuf_bytes: rcvbuf,
            detail,
        };
        tasks.push(tokio::spawn(async move {
            client(i, addr, handle, link, t0, warmup, half).await
        }));
    }
    tokio::time::sleep(warmup).await;
    for phase in 0..PHASES {
        throttled.store(phase % 2 == 1, Ordering::SeqCst);
        tokio::time::sleep(half).await;
    }
    let mut results = Vec::new();
    for t in tasks {
        results.push(t.await.context("client task")??);
    }
    session.handle.stop();
    // The pipeline thread ends before the process does: one still ticking while the process
    // exits calls into libraries already unloaded (a segfault at exit, seen once in a dozen
    // runs).
    let pipeline = session.pipeline;
    match tokio::task::spawn_blocking(move || pipeline.join())
        .await
        .context("waiting for the pipeline")?
    {
        Ok(r) => r?,
        Err(_) => anyhow::bail!("the pipeline thread panicked"),
    }
    let (mut first, mut second, mut bytes) = (Vec::new(), Vec::new(), Vec::new());
    for (i, (a, b)) in results.iter().enumerate() {
        bytes.push(a.bytes as f64 / (args.phase_s * f64::from(PHASES / 2)));
        if i > 0 || args.clients == 1 {
            first.extend_from_slice(&a.latencies_ms);
            second.extend_from_slice(&b.latencies_ms);
        }
    }
    let mut all_first: Vec<f64> = results
        .iter()
        .flat_map(|(a, _)| a.latencies_ms.iter().copied())
        .collect();
    let (p50, p99) = median_p99(&mut all_first);
    let (_, p99_others_before) = median_p99(&mut first);
    let (_, p99_others_after) = median_p99(&mut second);
    let throttled_after = results.first().map(|r| r.1.clone()).unwrap_or_default();
    let mut tl = throttled_after.latencies_ms.clone();
    let (tp50, tp99) = median_p99(&mut tl);
    let mut by_class = serde_json::Map::new();
    let mut by_class_text = Vec::new();
    for (name, lat) in CLASSES.iter().zip(&throttled_after.by_class_ms) {
        if lat.is_empty() {
            continue;
        }
        let mut lat = lat.clone();
        let (p50, p99) = median_p99(&mut lat);
        by_class_text.push(format!(
            "{name} {} messages p50 {p50:.1} ms p99 {p99:.1} ms",
            lat.len()
        ));
        by_class.insert(
            (*name).to_owned(),
            json!({"messages": lat.len(), "p50_ms": p50, "p99_ms": p99}),
        );
    }
    let bytes_per_s = bytes.iter().sum::<f64>() / bytes.len().max(1) as f64;
    let change = (p99_others_after - p99_others_before) / p99_others_before;
    eprintln!(
        "A phases, all {} clients: {} messages, p50 {p50:.2} ms, p99 {p99:.2} ms, \
         {:.0} B/s ({:.2} Mbit/s) per client",
        args.clients,
        all_first.len(),
        bytes_per_s,
        bytes_per_s * 8e-6
    );
    eprintln!(
        "others' p99: {p99_others_before:.2} ms before, {p99_others_after:.2} ms with client 0 \
         throttled ({:+.1}%); throttled client: {} messages, {:.0} B/s, p50 {tp50:.1} ms, \
         p99 {tp99:.1} ms",
        change * 100.0,
        throttled_after.latencies_ms.len(),
        throttled_after.bytes as f64 / (args.phase_s * f64::from(PHASES / 2))
    );
    eprintln!("throttled client by class: {}", by_class_text.join("; "));
    print_summary(&json!({
        "bench": "stream",
        "clients": args.clients,
        "p50_ms": p50,
        "p99_ms": p99,
        "bytes_per_s_per_client": bytes_per_s,
        "throttled_p99_change": change,
        "throttled_client_p99_ms": tp99,
        "throttled_client_by_class": by_class,
    }));
    Ok(())
}

/// How one client's link behaves.
struct Link {
    /// Whether it reads at `throttle_bytes_per_s` now.
    throttled: Arc<AtomicBool>,
    throttle_bytes_per_s: f64,
    /// Its socket's receive buffer; 0 keeps the system's.
    rcvbuf_bytes: usize,
    /// The `map_detail` it asks for.
    detail: String,
}

async fn client(
    i: usize,
    addr: std::net::SocketAddr,
    handle: crate::inbox::Handle,
    link: Link,
    t0: Instant,
    warmup: Duration,
    half: Duration,
) -> anyhow::Result<(Half, Half)> {
    let Link {
        throttled,
        throttle_bytes_per_s,
        rcvbuf_bytes,
        detail,
    } = link;
    let mut req = format!("ws://{addr}/ws?token=bench&name=bench-{i}").into_client_request()?;
    req.headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse()?);
    let socket = tokio::net::TcpSocket::new_v4()?;
    if rcvbuf_bytes > 0 {
        socket.set_recv_buffer_size(rcvbuf_bytes as u32)?;
    }
    let stream = socket.connect(addr).await?;
    let (mut ws, _) = tokio_tungstenite::client_async(req, stream).await?;
    let mut subscribed = false;
    let mut link_sub = None;
    // Subscription id (= channel id) → the channel's link priority class.
    let mut class_of = std::collections::HashMap::<u64, usize>::new();
    let (mut a, mut b) = (Half::default(), Half::default());
    let end = warmup + half * PHASES;
    while t0.elapsed() < end {
        let Ok(Some(m)) = tokio::time::timeout(Duration::from_secs(1), ws.next()).await else {
            continue;
        };
        let m = m?;
        let now = SystemTime::now();
        match m {
            Message::Text(t) if !subscribed => {
                let v: Value = serde_json::from_str(t.as_str())?;
                if v["op"] == "advertise" {
                    link_sub = v["channels"]
                        .as_array()
                        .into_iter()
                        .flatten()
                        .find(|c| c["topic"] == "/link")
                        .and_then(|c| c["id"].as_u64());
                    for c in v["channels"].as_array().into_iter().flatten() {
                        if let (Some(id), Some(topic)) = (c["id"].as_u64(), c["topic"].as_str()) {
                            class_of.insert(id, protocol::topics::priority_of(topic) as usize);
                        }
                    }
                    let subs: Vec<Value> = v["channels"]
                        .as_array()
                        .into_iter()
                        .flatten()
                        .filter(|c| {
                            let t = c["topic"].as_str().unwrap_or("");
                            !t.starts_with("/raw/") && !t.starts_with("/truth/")
                        })
                        .map(|c| json!({"id": c["id"], "channelId": c["id"]}))
                        .collect();
                    ws.send(Message::text(
                        json!({"op": "subscribe", "subscriptions": subs}).to_string(),
                    ))
                    .await?;
                    if detail != "full" {
                        let set = json!({"op": "setParameters",
                            "parameters": [{"name": "map_detail", "value": detail}]});
                        ws.send(Message::text(set.to_string())).await?;
                    }
                    subscribed = true;
                }
            }
            Message::Binary(data) if data.first() == Some(&1) && data.len() >= 13 => {
                let mut t = [0_u8; 8];
                t.copy_from_slice(&data[5..13]);
                let log_ns = u64::from_le_bytes(t);
                // Phase of the receipt; the first 0.5 s after a switch belongs to neither.
                let since = t0.elapsed().saturating_sub(warmup);
                let phase = (since.as_secs_f64() / half.as_secs_f64()) as u32;
                let settled = since.as_secs_f64() % half.as_secs_f64() > 0.5;
                let in_first = t0.elapsed() > warmup && settled && phase.is_multiple_of(2);
                let in_second = t0.elapsed() > warmup && settled && phase % 2 == 1;
                if let Some(epoch) = handle.epoch() {
                    let sent = epoch + Duration::from_nanos(log_ns);
                    let lat_ms = now
                        .duration_since(sent)
                        .map_or(0.0, |d| d.as_secs_f64() * 1e3);
                    // The per-client /link channel carries the latest time, not a fresh one.
                    let sub = u32::from_le_bytes([data[1], data[2], data[3], data[4]]);
                    let is_link = link_sub == Some(u64::from(sub));
                    // Client 0 drains its throttled backlog in the A phases after a B phase, so
                    // only its first A phase (never throttled yet) counts as full speed.
                    if !is_link {
                        if in_first && (i != 0 || phase == 0) {
                            a.latencies_ms.push(lat_ms);
                        } else if in_second {
                            b.latencies_ms.push(lat_ms);
                            if let Some(&c) = class_of.get(&u64::from(sub)) {
                                b.by_class_ms[c.min(3)].push(lat_ms);
                            }
                        }
                    }
                }
                if in_first {
                    a.bytes += data.len() as u64;
                } else if in_second {
                    b.bytes += data.len() as u64;
                }
                if i == 0 && throttled.load(Ordering::SeqCst) {
                    let secs = data.len() as f64 / throttle_bytes_per_s;
                    tokio::time::sleep(Duration::from_secs_f64(secs)).await;
                }
            }
            _ => {}
        }
    }
    let _ = ws.close(None).await;
    Ok((a, b))
}
