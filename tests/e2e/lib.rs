//! Helpers for the end-to-end tests: start the real `wayfaster` binary on a random loopback
//! port, and talk to it as a Foxglove WebSocket client.

pub mod shaped;

use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use anyhow::{Context, bail};
use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

/// The `wayfaster` binary: `WAYFASTER_BIN`, else `target/<profile>/wayfaster` next to this
/// test's own executable, built first with cargo if it is missing.
pub fn binary() -> anyhow::Result<PathBuf> {
    if let Some(p) = std::env::var_os("WAYFASTER_BIN") {
        return Ok(PathBuf::from(p));
    }
    let exe = std::env::current_exe()?;
    let profile_dir = exe
        .parent()
        .and_then(|d| d.parent())
        .context("locating the target folder")?;
    let bin = profile_dir.join("wayfaster");
    let status = Command::new(env!("CARGO"))
        // The test profile (opt-level 1 for our crates) keeps MPPI and the perception
        // near real time; its binary lands in target/debug like the dev one.
        .args([
            "build",
            "--profile",
            "test",
            "-p",
            "server",
            "--bin",
            "wayfaster",
        ])
        .env(
            "CARGO_TARGET_DIR",
            profile_dir.parent().unwrap_or(profile_dir),
        )
        .status()
        .context("running cargo build for the wayfaster binary")?;
    if !status.success() {
        bail!("cargo build -p server failed");
    }
    Ok(bin)
}

/// The model store every `wayfaster run` of these tests uses (`WAYFASTER_MODEL_STORE`): a
/// folder in the target folder beside the test executables (else in the temporary folder), so
/// no test reads or writes the home store. The first run installs the shipped model there.
pub fn model_store() -> PathBuf {
    std::env::current_exe()
        .ok()
        .and_then(|exe| exe.parent()?.parent().map(|d| d.join("e2e-model-store")))
        .unwrap_or_else(|| std::env::temp_dir().join("wayfaster-e2e-model-store"))
}

/// Numbers the servers this test process starts.
static NEXT_SERVER: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);

/// A running server; killed on drop.
#[derive(Debug)]
pub struct Server {
    child: Child,
    /// `127.0.0.1:PORT`.
    pub addr: String,
    /// The access token.
    pub token: String,
    /// Its recordings folder.
    pub recordings: PathBuf,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Server {
    /// The server's process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Sends SIGTERM (what `docker stop` sends) and waits up to `within` for the server to exit;
    /// returns whether it exited with success.
    pub fn terminate(&mut self, within: Duration) -> anyhow::Result<bool> {
        let pid = self.child.id().to_string();
        let sent = Command::new("kill").args(["-TERM", &pid]).status()?;
        anyhow::ensure!(sent.success(), "kill -TERM {pid} failed");
        let started = std::time::Instant::now();
        loop {
            if let Some(status) = self.child.try_wait()? {
                return Ok(status.success());
            }
            anyhow::ensure!(
                started.elapsed() < within,
                "the server did not exit within {within:?} of SIGTERM"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Starts `wayfaster run` on port 0 with these extra arguments and waits for its address.
    pub fn start(extra: &[&str]) -> anyhow::Result<Self> {
        // One folder per server: tests start servers in the same second, and the file names
        // have one-second resolution.
        let recordings = std::env::temp_dir().join(format!(
            "wayfaster-e2e-{}-{}",
            std::process::id(),
            NEXT_SERVER.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
        ));
        Self::start_in(&recordings, extra)
    }

    /// Starts `wayfaster run` with `recordings` as its recordings folder.
    pub fn start_in(recordings: &std::path::Path, extra: &[&str]) -> anyhow::Result<Self> {
        Self::start_in_env(recordings, extra, &[])
    }

    /// Starts `wayfaster run` with these extra arguments and environment variables (e.g. the
    /// `ROS_DOMAIN_ID` of a test's own DDS domain).
    pub fn start_env(extra: &[&str], env: &[(&str, &str)]) -> anyhow::Result<Self> {
        let recordings = std::env::temp_dir().join(format!(
            "wayfaster-e2e-{}-{}",
            std::process::id(),
            NEXT_SERVER.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
        ));
        Self::start_in_env(&recordings, extra, env)
    }

    /// Starts `wayfaster run` with a recordings folder and environment variables.
    pub fn start_in_env(
        recordings: &std::path::Path,
        extra: &[&str],
        env: &[(&str, &str)],
    ) -> anyhow::Result<Self> {
        let token = format!("e2e-{}", std::process::id());
        let mut child = Command::new(binary()?)
            .args(["run", "--bind", "127.0.0.1:0", "--token", &token])
            .args(extra)
            .envs(env.iter().copied())
            .env("WAYFASTER_WEB_DIR", "/nonexistent")
            // wgpu (the sim's camera) wants a runtime folder.
            .env(
                "XDG_RUNTIME_DIR",
                std::env::var_os("XDG_RUNTIME_DIR").unwrap_or_else(|| "/tmp".into()),
            )
            .env("WAYFASTER_RECORDINGS", recordings)
            .env("WAYFASTER_MODEL_STORE", model_store())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .context("starting wayfaster run")?;
        let stdout = child.stdout.take().context("no stdout")?;
        let mut lines = BufReader::new(stdout).lines();
        let mut addr = None;
        for line in lines.by_ref() {
            let line = line?;
            if let Some(a) = line.strip_prefix("listening on ") {
                addr = Some(a.trim().to_owned());
                break;
            }
        }
        // Keep draining stdout so the server never blocks on a full pipe.
        std::thread::spawn(move || for _ in lines {});
        let addr = addr.context("the server never said where it listens")?;
        Ok(Self {
            child,
            addr,
            token,
            recordings: recordings.to_path_buf(),
        })
    }
}

/// Another `wayfaster` process (e.g. `wayfaster sim serve`), stopped with SIGTERM and killed
/// on drop if it lingers.
#[derive(Debug)]
pub struct Process {
    child: Child,
}

impl Process {
    /// Starts `wayfaster ARGS` with these environment variables; returns it with the rest of
    /// the first stdout line that starts with `prefix` (waiting for it), and drains the rest.
    pub fn start_until(
        args: &[&str],
        env: &[(&str, &str)],
        prefix: &str,
    ) -> anyhow::Result<(Self, String)> {
        let mut child = Command::new(binary()?)
            .args(args)
            .envs(env.iter().copied())
            .env(
                "XDG_RUNTIME_DIR",
                std::env::var_os("XDG_RUNTIME_DIR").unwrap_or_else(|| "/tmp".into()),
            )
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("starting wayfaster {}", args.join(" ")))?;
        let out = child.stdout.take().context("no stdout")?;
        let mut lines = BufReader::new(out).lines();
        let mut found = None;
        for line in lines.by_ref() {
            if let Some(rest) = line?.strip_prefix(prefix) {
                found = Some(rest.to_owned());
                break;
            }
        }
        std::thread::spawn(move || for _ in lines {});
        let p = Self { child };
        let found = found
            .with_context(|| format!("wayfaster {} never printed {prefix}", args.join(" ")))?;
        Ok((p, found))
    }

    /// Starts `wayfaster ARGS` with these environment variables; its stdout is drained.
    pub fn start(args: &[&str], env: &[(&str, &str)]) -> anyhow::Result<Self> {
        let mut child = Command::new(binary()?)
            .args(args)
            .envs(env.iter().copied())
            .env(
                "XDG_RUNTIME_DIR",
                std::env::var_os("XDG_RUNTIME_DIR").unwrap_or_else(|| "/tmp".into()),
            )
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("starting wayfaster {}", args.join(" ")))?;
        if let Some(out) = child.stdout.take() {
            std::thread::spawn(move || for _ in BufReader::new(out).lines() {});
        }
        Ok(Self { child })
    }

    /// Whether it is still running.
    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        let pid = self.child.id().to_string();
        let _ = Command::new("kill").args(["-TERM", &pid]).status();
        for _ in 0..50 {
            if !self.running() {
                return;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The repository's root (where `robots/` is).
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A DDS domain for one test process, so tests running at once do not hear each other.
pub fn test_domain_id(offset: u32) -> String {
    (100 + (std::process::id() * 7 + offset) % 120).to_string()
}

/// A Foxglove WebSocket client.
#[allow(missing_debug_implementations)] // The stream type has no Debug.
pub struct Client {
    ws: tokio_tungstenite::WebSocketStream<
        tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>,
    >,
    /// Channel id → topic.
    pub topics: HashMap<u64, String>,
    /// Subscription id → topic.
    pub subs: HashMap<u32, String>,
    /// The latest JSON message per topic.
    pub latest: HashMap<String, Value>,
    /// Messages received per topic.
    pub counts: HashMap<String, u64>,
    /// Service name → id.
    pub services: HashMap<String, u32>,
    /// Status messages received.
    pub statuses: Vec<Value>,
    /// Latest Time (sim ns).
    pub time_ns: u64,
    /// The subprotocol the server chose.
    pub protocol: Option<String>,
    /// The latest replay PlaybackState: (status 0 playing … 3 ended, current time ns, didSeek).
    pub playback: Option<(u8, u64, bool)>,
    /// The size of the last frame received, in bytes.
    pub last_len: usize,
    /// The log time (source ns) of the last message received.
    pub last_log_ns: u64,
    next_call: u32,
}

/// What one received frame was.
#[derive(Debug)]
pub enum Got {
    /// A JSON text op.
    Text(Value),
    /// A message on a topic.
    Data(String),
    /// A service response (call id, JSON).
    Response(u32, Value),
    /// Time or other binary.
    Other,
    /// The connection closed (code, reason).
    Closed(Option<(u16, String)>),
}

impl Client {
    /// Connects with the Foxglove subprotocol; `token` goes in the query.
    pub async fn connect(addr: &str, token: Option<&str>, name: &str) -> anyhow::Result<Self> {
        let url = match token {
            Some(t) => format!("ws://{addr}/ws?token={t}&name={name}"),
            None => format!("ws://{addr}/ws?name={name}"),
        };
        let mut req = url.into_client_request()?;
        req.headers_mut()
            .insert("Sec-WebSocket-Protocol", "foxglove.websocket.v1".parse()?);
        let (ws, resp) = tokio_tungstenite::connect_async(req).await?;
        let protocol = resp
            .headers()
            .get("sec-websocket-protocol")
            .and_then(|h| h.to_str().ok())
            .map(str::to_owned);
        let mut c = Self {
            ws,
            topics: HashMap::new(),
            subs: HashMap::new(),
            latest: HashMap::new(),
            counts: HashMap::new(),
            services: HashMap::new(),
            statuses: Vec::new(),
            time_ns: 0,
            protocol,
            playback: None,
            last_len: 0,
            last_log_ns: 0,
            next_call: 1,
        };
        // serverInfo, advertise, advertiseServices.
        while c.topics.is_empty() || c.services.is_empty() {
            c.recv().await?;
        }
        Ok(c)
    }

    /// Receives and digests one frame.
    pub async fn recv(&mut self) -> anyhow::Result<Got> {
        let m = tokio::time::timeout(Duration::from_secs(20), self.ws.next())
            .await
            .context("no frame from the server for 20 s")?;
        let m = match m {
            None => return Ok(Got::Closed(None)),
            Some(Err(e)) => return Err(e.into()),
            Some(Ok(m)) => m,
        };
        self.last_len = m.len();
        Ok(match m {
            Message::Text(t) => {
                let v: Value = serde_json::from_str(t.as_str())?;
                match v["op"].as_str() {
                    Some("advertise") => {
                        for ch in v["channels"].as_array().into_iter().flatten() {
                            let id = ch["id"].as_u64().unwrap_or(u64::MAX);
                            self.topics
                                .insert(id, ch["topic"].as_str().unwrap_or("").to_owned());
                        }
                    }
                    Some("unadvertise") => {
                        for id in v["channelIds"].as_array().into_iter().flatten() {
                            if let Some(id) = id.as_u64() {
                                self.topics.remove(&id);
                            }
                        }
                    }
                    Some("advertiseServices") => {
                        for s in v["services"].as_array().into_iter().flatten() {
                            self.services.insert(
                                s["name"].as_str().unwrap_or("").to_owned(),
                                s["id"].as_u64().unwrap_or(0) as u32,
                            );
                        }
                    }
                    Some("status") => self.statuses.push(v.clone()),
                    _ => {}
                }
                Got::Text(v)
            }
            Message::Binary(b) => match b.first() {
                Some(1) if b.len() >= 13 => {
                    let sub = u32::from_le_bytes([b[1], b[2], b[3], b[4]]);
                    let mut t = [0_u8; 8];
                    t.copy_from_slice(&b[5..13]);
                    self.last_log_ns = u64::from_le_bytes(t);
                    let topic = self.subs.get(&sub).cloned().unwrap_or_default();
                    *self.counts.entry(topic.clone()).or_default() += 1;
                    if let Ok(v) = serde_json::from_slice::<Value>(&b[13..]) {
                        self.latest.insert(topic.clone(), v);
                    }
                    Got::Data(topic)
                }
                Some(2) if b.len() >= 9 => {
                    let mut t = [0_u8; 8];
                    t.copy_from_slice(&b[1..9]);
                    self.time_ns = u64::from_le_bytes(t);
                    Got::Other
                }
                Some(5) if b.len() >= 15 => {
                    let mut t = [0_u8; 8];
                    t.copy_from_slice(&b[2..10]);
                    self.playback = Some((b[1], u64::from_le_bytes(t), b[14] == 1));
                    Got::Other
                }
                Some(3) if b.len() >= 13 => {
                    let call = u32::from_le_bytes([b[5], b[6], b[7], b[8]]);
                    let n = u32::from_le_bytes([b[9], b[10], b[11], b[12]]) as usize;
                    let v = serde_json::from_slice(&b[13 + n..]).unwrap_or(Value::Null);
                    Got::Response(call, v)
                }
                _ => Got::Other,
            },
            Message::Close(f) => Got::Closed(f.map(|f| (u16::from(f.code), f.reason.to_string()))),
            _ => Got::Other,
        })
    }

    /// Sends a JSON op.
    pub async fn send_json(&mut self, v: &Value) -> anyhow::Result<()> {
        self.ws.send(Message::text(v.to_string())).await?;
        Ok(())
    }

    /// Sends raw text.
    pub async fn send_text(&mut self, t: &str) -> anyhow::Result<()> {
        self.ws.send(Message::text(t.to_owned())).await?;
        Ok(())
    }

    /// Sends a binary frame.
    pub async fn send_binary(&mut self, b: Vec<u8>) -> anyhow::Result<()> {
        self.ws.send(Message::binary(b)).await?;
        Ok(())
    }

    /// Subscribes to every advertised channel.
    pub async fn subscribe_all(&mut self) -> anyhow::Result<()> {
        let mut subs = Vec::new();
        let mut ids: Vec<_> = self.topics.iter().map(|(k, v)| (*k, v.clone())).collect();
        ids.sort();
        for (i, (ch, topic)) in ids.into_iter().enumerate() {
            let sub = i as u32 + 100;
            self.subs.insert(sub, topic);
            subs.push(json!({"id": sub, "channelId": ch}));
        }
        self.send_json(&json!({"op": "subscribe", "subscriptions": subs}))
            .await
    }

    /// Subscribes to the named topics only.
    pub async fn subscribe(&mut self, topics: &[&str]) -> anyhow::Result<()> {
        let mut subs = Vec::new();
        for (ch, topic) in self.topics.clone() {
            if topics.contains(&topic.as_str()) {
                let sub = ch as u32 + 1000;
                self.subs.insert(sub, topic);
                subs.push(json!({"id": sub, "channelId": ch}));
            }
        }
        self.send_json(&json!({"op": "subscribe", "subscriptions": subs}))
            .await
    }

    /// Calls a service and waits for its response: `Ok(json)` or `Err(failure message)`.
    pub async fn call(
        &mut self,
        service: &str,
        req: &Value,
    ) -> anyhow::Result<Result<Value, String>> {
        let sid = *self
            .services
            .get(service)
            .with_context(|| format!("service {service} not advertised"))?;
        let call = self.next_call;
        self.next_call += 1;
        let mut f = vec![2_u8];
        f.extend(sid.to_le_bytes());
        f.extend(call.to_le_bytes());
        f.extend(4_u32.to_le_bytes());
        f.extend(b"json");
        f.extend(req.to_string().as_bytes());
        self.send_binary(f).await?;
        loop {
            match self.recv().await? {
                Got::Response(c, v) if c == call => return Ok(Ok(v)),
                Got::Text(v)
                    if v["op"] == "serviceCallFailure"
                        && v["callId"].as_u64() == Some(call.into()) =>
                {
                    return Ok(Err(v["message"].as_str().unwrap_or("").to_owned()));
                }
                Got::Closed(c) => bail!("closed while waiting for {service}: {c:?}"),
                _ => {}
            }
        }
    }

    /// Waits for the next `status` op (skipping data), up to `frames` frames.
    pub async fn next_status(&mut self, frames: usize) -> anyhow::Result<Value> {
        let seen = self.statuses.len();
        for _ in 0..frames {
            self.recv().await?;
            if self.statuses.len() > seen {
                return Ok(self.statuses[seen].clone());
            }
        }
        bail!("no status within {frames} frames")
    }

    /// Takes control, sets one waypoint at (`lat_deg`, `lon_deg`) and starts the mission;
    /// returns the `/control/acquire` answer (with the `lease_token`).
    pub async fn start_mission_to(&mut self, lat_deg: f64, lon_deg: f64) -> anyhow::Result<Value> {
        let acquired = self
            .call("/control/acquire", &json!({}))
            .await?
            .map_err(anyhow::Error::msg)?;
        self.call(
            "/mission/set_waypoints",
            &json!({"waypoints": [{"lat_deg": lat_deg, "lon_deg": lon_deg}]}),
        )
        .await?
        .map_err(anyhow::Error::msg)?;
        self.call("/mission/start", &json!({}))
            .await?
            .map_err(anyhow::Error::msg)?;
        Ok(acquired)
    }

    /// Sends a ping and waits for the pong: the connection is still usable.
    pub async fn ping(&mut self) -> anyhow::Result<()> {
        self.send_json(&json!({"op": "ping", "t": 42})).await?;
        for _ in 0..10_000 {
            if let Got::Text(v) = self.recv().await?
                && v["op"] == "pong"
            {
                return Ok(());
            }
        }
        bail!("no pong")
    }

    /// Closes the connection.
    pub async fn close(mut self) {
        let _ = self.ws.close(None).await;
    }
}

/// One HTTP/1.1 request to `addr` (blocking, on loopback): returns the status code and the body
/// as JSON (`Null` when it is not JSON).
pub fn http(
    addr: &str,
    method: &str,
    target: &str,
    headers: &[(&str, &str)],
    body: &str,
) -> anyhow::Result<(u16, Value)> {
    let (status, body) = http_bytes(addr, method, target, headers, body)?;
    Ok((status, serde_json::from_slice(&body).unwrap_or(Value::Null)))
}

/// As [`http`], with the body as bytes (a downloaded file). The body is taken as sent: an
/// answer without a length comes in HTTP/1.1 chunks, which are not joined here.
pub fn http_bytes(
    addr: &str,
    method: &str,
    target: &str,
    headers: &[(&str, &str)],
    body: &str,
) -> anyhow::Result<(u16, Vec<u8>)> {
    use std::io::{Read as _, Write as _};
    let mut s = std::net::TcpStream::connect(addr)?;
    s.set_read_timeout(Some(Duration::from_secs(30)))?;
    let mut req = format!("{method} {target} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n");
    for (k, v) in headers {
        req.push_str(&format!("{k}: {v}\r\n"));
    }
    req.push_str(&format!(
        "Content-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    ));
    s.write_all(req.as_bytes())?;
    let mut resp = Vec::new();
    s.read_to_end(&mut resp)?;
    let split = resp
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .with_context(|| format!("not an HTTP answer: {}", String::from_utf8_lossy(&resp)))?;
    let head = String::from_utf8_lossy(&resp[..split]);
    let status = head
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .with_context(|| format!("not an HTTP answer: {head}"))?;
    Ok((status, resp[split + 4..].to_vec()))
}

/// Latitude/longitude of a point `east_m`, `north_m` from a datum (local flat-earth, fine for
/// tens of metres).
pub fn offset(lat_deg: f64, lon_deg: f64, east_m: f64, north_m: f64) -> (f64, f64) {
    let m_per_deg = 111_320.0;
    (
        lat_deg + north_m / m_per_deg,
        lon_deg + east_m / (m_per_deg * lat_deg.to_radians().cos()),
    )
}

/// The Python of the project's venv (`$WAYFASTER_VENV/bin/python`), else `python3`.
/// Runs scripts/check_recording.py (the official Python `mcap` reader) on `file` and returns its
/// JSON line: the channels with their message counts, the metadata names.
pub fn check_recording(file: &std::path::Path) -> anyhow::Result<Value> {
    let script = repo_root().join("scripts/check_recording.py");
    let out = Command::new(python())
        .arg(&script)
        .arg(file)
        .output()
        .with_context(|| format!("running {} (set WAYFASTER_VENV)", python().display()))?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    if stderr.contains("No module named") {
        bail!(
            "{} lacks the mcap packages: pip install mcap mcap-protobuf-support, or set \
             WAYFASTER_VENV ({stderr})",
            python().display()
        );
    }
    let v: Value = serde_json::from_str(stdout.trim())
        .with_context(|| format!("check_recording.py said: {stdout}{stderr}"))?;
    anyhow::ensure!(out.status.success(), "check_recording.py failed: {v}");
    Ok(v)
}

pub fn python() -> PathBuf {
    std::env::var_os("WAYFASTER_VENV").map_or_else(
        || PathBuf::from("python3"),
        |v| PathBuf::from(v).join("bin/python"),
    )
}
