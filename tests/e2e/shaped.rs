//! A shaping TCP proxy for the bad-network tests: each direction is delayed, limited in
//! bandwidth and stalled now and then, the way a lossy link looks to TCP (a lost segment is a
//! stall of a retransmission timeout, not missing bytes). `tc netem` would do this in the
//! kernel, but this machine's kernel has no netem qdisc ("Specified qdisc kind is unknown" in a
//! network namespace, as root).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::time::Instant;

/// How the link behaves, each way.
#[derive(Debug, Clone, Copy)]
pub struct Shape {
    /// One-way delay.
    pub delay: Duration,
    /// Bytes per second.
    pub bytes_per_s: f64,
    /// The chance that a segment is lost (and the link stalls for `stall`).
    pub loss: f64,
    /// The stall of one loss (a retransmission timeout).
    pub stall: Duration,
}

impl Shape {
    /// 300 ms each way, 1 Mbit/s, 5 % loss as 300 ms stalls.
    pub const FIELD: Self = Self {
        delay: Duration::from_millis(300),
        bytes_per_s: 125_000.0,
        loss: 0.05,
        stall: Duration::from_millis(300),
    };
}

/// A proxy on a loopback port in front of `upstream`; `cut` makes it a black hole (nothing
/// more passes either way, queued bytes included) without closing anything.
#[derive(Debug, Clone)]
pub struct Proxy {
    /// Where clients connect.
    pub addr: String,
    cut: Arc<AtomicBool>,
}

impl Proxy {
    /// Starts the proxy on the current tokio runtime.
    pub async fn start(upstream: &str, shape: Shape) -> anyhow::Result<Self> {
        let listener = TcpListener::bind("127.0.0.1:0").await?;
        let addr = listener.local_addr()?.to_string();
        let cut = Arc::new(AtomicBool::new(false));
        let upstream = upstream.to_owned();
        let c = cut.clone();
        tokio::spawn(async move {
            let mut seed = 0x9e37_79b9_u64;
            while let Ok((client, _)) = listener.accept().await {
                let Ok(server) = TcpStream::connect(&upstream).await else {
                    continue;
                };
                let (cr, cw) = client.into_split();
                let (sr, sw) = server.into_split();
                seed = seed.wrapping_add(0x2545_f491);
                tokio::spawn(pump(cr, sw, shape, c.clone(), seed));
                tokio::spawn(pump(sr, cw, shape, c.clone(), seed ^ 0xffff));
            }
        });
        Ok(Self { addr, cut })
    }

    /// From now on nothing passes.
    pub fn cut(&self) {
        self.cut.store(true, Ordering::SeqCst);
    }
}

/// xorshift64: the proxy's own small generator (its losses repeat from run to run).
fn next(state: &mut u64) -> f64 {
    *state ^= *state << 13;
    *state ^= *state >> 7;
    *state ^= *state << 17;
    (*state >> 11) as f64 / (1_u64 << 53) as f64
}

/// One direction: a reader that stamps each segment with its delivery time, and a writer that
/// delivers in order at those times.
async fn pump(
    mut from: tokio::net::tcp::OwnedReadHalf,
    mut to: tokio::net::tcp::OwnedWriteHalf,
    shape: Shape,
    cut: Arc<AtomicBool>,
    mut seed: u64,
) {
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<(Instant, Vec<u8>)>();
    let c = cut.clone();
    let writer = tokio::spawn(async move {
        while let Some((at, bytes)) = rx.recv().await {
            tokio::time::sleep_until(at).await;
            if c.load(Ordering::SeqCst) {
                continue;
            }
            if to.write_all(&bytes).await.is_err() {
                return;
            }
        }
    });
    let mut free_at = Instant::now();
    let mut buf = vec![0_u8; 1400];
    loop {
        let n = match from.read(&mut buf).await {
            Ok(0) | Err(_) => break,
            Ok(n) => n,
        };
        if cut.load(Ordering::SeqCst) {
            continue;
        }
        let now = Instant::now();
        let mut serial = Duration::from_secs_f64(n as f64 / shape.bytes_per_s);
        if next(&mut seed) < shape.loss {
            serial += shape.stall;
        }
        free_at = free_at.max(now) + serial;
        if tx.send((free_at + shape.delay, buf[..n].to_vec())).is_err() {
            break;
        }
    }
    drop(tx);
    let _ = writer.await;
}
