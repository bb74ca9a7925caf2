// A stand-in for `wayfaster run`, for developing the console without the Rust server: it speaks
// docs/protocol.md over WebSocket with a toy robot that drives to its waypoints. The browser tests
// use the real server; this is only for `npm run mock` (WAYFASTER_E2E_MOCK=1 points e2e at it).
import { createServer } from "node:http";
import { readFileSync, existsSync, statSync } from "node:fs";
import { join, extname } from "node:path";
import { WebSocketServer } from "ws";
import { png } from "./png.mjs";

const args = Object.fromEntries(process.argv.slice(2).map((a, i, all) => (a.startsWith("--") ? [a.slice(2), all[i + 1]] : null)).filter(Boolean));
const [host, port] = (args.bind ?? "127.0.0.1:8091").split(":");
const TOKEN = args.token ?? "dev";
const DIST = new URL("../dist/", import.meta.url).pathname;
const DATUM = { lat_deg: 40.1142303, lon_deg: -88.2264482, alt_m: 221.4 };

// Protobuf writing, just enough for the descriptors and messages below.
class W {
  b = [];
  v(n) { n = BigInt.asUintN(64, BigInt(Math.trunc(n))); do { let x = Number(n & 0x7fn); n >>= 7n; if (n) x |= 0x80; this.b.push(x); } while (n); return this; }
  t(f, w) { return this.v(f * 8 + w); }
  u(f, n) { return this.t(f, 0).v(n); }
  d(f, x) { const a = Buffer.alloc(8); a.writeDoubleLE(x); this.t(f, 1).b.push(...a); return this; }
  x32(f, x) { const a = Buffer.alloc(4); a.writeUInt32LE(x); this.t(f, 5).b.push(...a); return this; }
  by(f, a) { this.t(f, 2).v(a.length); for (const c of a) this.b.push(c); return this; }
  s(f, str) { return this.by(f, Buffer.from(str)); }
  m(f, w) { return this.by(f, w.done()); }
  done() { return Buffer.from(this.b); }
}
const MSG = 11, DBL = 1, STR = 9, BYTES = 12, FX32 = 7, ENUM = 14, I64 = 3, I32 = 5;
function desc(name, fields) {
  const w = new W().s(1, name);
  for (const [n, no, type, tn, rep] of fields) { const f = new W().s(1, n).u(3, no).u(4, rep ? 3 : 1).u(5, type); if (tn) f.s(6, tn); w.m(2, f); }
  return w;
}
const ts = new W().s(1, "google/protobuf/timestamp.proto").s(2, "google.protobuf").m(4, desc("Timestamp", [["seconds", 1, I64], ["nanos", 2, I32]]));
const fox = new W().s(1, "foxglove.proto").s(2, "foxglove")
  .m(4, desc("Vector2", [["x", 1, DBL], ["y", 2, DBL]]))
  .m(4, desc("Vector3", [["x", 1, DBL], ["y", 2, DBL], ["z", 3, DBL]]))
  .m(4, desc("Quaternion", [["x", 1, DBL], ["y", 2, DBL], ["z", 3, DBL], ["w", 4, DBL]]))
  .m(4, desc("Pose", [["position", 1, MSG, ".foxglove.Vector3"], ["orientation", 2, MSG, ".foxglove.Quaternion"]]))
  .m(4, desc("PackedElementField", [["name", 1, STR], ["offset", 2, FX32], ["type", 3, ENUM, ".foxglove.PackedElementField.NumericType"]]))
  .m(4, desc("Grid", [["timestamp", 1, MSG, ".google.protobuf.Timestamp"], ["frame_id", 2, STR], ["pose", 3, MSG, ".foxglove.Pose"], ["column_count", 4, FX32], ["cell_size", 5, MSG, ".foxglove.Vector2"], ["row_stride", 6, FX32], ["cell_stride", 7, FX32], ["fields", 8, MSG, ".foxglove.PackedElementField", true], ["data", 9, BYTES]]))
  .m(4, desc("LocationFix", [["latitude", 1, DBL], ["longitude", 2, DBL], ["altitude", 3, DBL]]))
  .m(4, desc("CompressedImage", [["timestamp", 1, MSG, ".google.protobuf.Timestamp"], ["data", 2, BYTES], ["format", 3, STR], ["frame_id", 4, STR]]));
const SCHEMA = new W().m(1, ts).m(1, fox).done().toString("base64");

// The toy world: obstacles are discs; μ is low in a mud patch.
const obstacles = [[8, 4, 1.5], [-6, 10, 2], [15, -5, 2.5]];
const traction = (e, n) => { for (const [oe, on, r] of obstacles) if (Math.hypot(e - oe, n - on) < r) return [0, 0]; const mud = Math.hypot(e - 4, n - 12) < 4; return mud ? [0.35, 0.5] : [0.9, 0.85]; };
const toEnu = (lat, lon) => [(lon - DATUM.lon_deg) * 111320 * Math.cos((DATUM.lat_deg * Math.PI) / 180), (lat - DATUM.lat_deg) * 110574];
const fromEnu = (e, n) => [DATUM.lat_deg + n / 110574, DATUM.lon_deg + e / (111320 * Math.cos((DATUM.lat_deg * Math.PI) / 180))];

const S = { t: 0, x: 0, y: 0, yaw: 0.3, v: 0, w: 0, state: "idle", reason: null, wps: [], active: null, estop: false, controller: null, params: { clearance_k: 3, w_mu: 1, w_nu: 1, q_pos: 1, q_yaw: 0.2, r_v: 0.1, r_omega: 0.1, qn_pos: 2, lambda: 0.5, max_speed_mps: 1, camera_quality: 70, perception_mode: "geometric", bev_channel: "mu" }, mode: "replay" in args || process.argv.includes("--replay") ? "replay" : "live", replay: null, pb: { status: 0, t: 1000e9, speed: 1 } };
const CHANNELS = [
  ["/bev/grid", "protobuf", "foxglove.Grid"], ["/mppi/plan", "json", "wayfaster.Plan"], ["/rhe/estimate", "json", "wayfaster.RheEstimate"], ["/gnss/fix", "protobuf", "foxglove.LocationFix"],
  ["/camera/color", "protobuf", "foxglove.CompressedImage"], ["/camera/depth", "protobuf", "foxglove.CompressedImage"], ["/mission/state", "json", "wayfaster.MissionState"],
  ["/robot/state", "json", "wayfaster.RobotState"], ["/diagnostics", "json", "wayfaster.Diagnostics"], ["/link", "json", "wayfaster.Link"], ["/mppi/critics", "json", "wayfaster.CriticCosts"],
].map(([topic, encoding, schemaName], i) => ({ id: i + 1, topic, encoding, schemaName, schema: encoding === "protobuf" ? SCHEMA : "{}", schemaEncoding: encoding === "protobuf" ? "protobuf" : "jsonschema" }));
const SERVICES = ["/mission/set_waypoints", "/mission/start", "/mission/pause", "/mission/resume", "/mission/abort", "/estop", "/control/acquire", "/control/release"].map((name, i) => ({ id: i + 1, name, type: name }));
const RECORDINGS = [{ name: "20261213T060000Z-belltower.mcap", size_bytes: 12345678, duration_s: 95.5, distance_m: 41.2, scenario: "belltower", start_utc: "2026-12-13T06:00:00Z" }];

const clients = new Set();
let nextClient = 1;
function info(c) {
  const caps = ["clientPublish", "parameters", "parametersSubscribe", "services", "time"];
  const m = { op: "serverInfo", name: "wayfaster", capabilities: S.mode === "replay" ? [...caps, "playbackControl"] : caps, supportedEncodings: ["json"], metadata: { mode: S.mode, scenario: "belltower", robot: "terrasentia", session_id: "mock" }, sessionId: "mock-" + S.mode };
  if (S.mode === "replay") { m.dataStartTime = { sec: 1000, nsec: 0 }; m.dataEndTime = { sec: 1095, nsec: 500000000 }; }
  c.ws.send(JSON.stringify(m));
  c.ws.send(JSON.stringify({ op: "advertise", channels: CHANNELS }));
  c.ws.send(JSON.stringify({ op: "advertiseServices", services: SERVICES }));
}
function data(c, topic, payload) {
  const ch = CHANNELS.find((x) => x.topic === topic);
  const sub = c.subs.get(ch.id);
  if (sub === undefined || c.ws.bufferedAmount > 2e6) return;
  const buf = Buffer.alloc(13 + payload.length);
  buf[0] = 1; buf.writeUInt32LE(sub, 1); buf.writeBigUInt64LE(BigInt(Math.round(S.t * 1e9)), 5); payload.copy(buf, 13);
  c.ws.send(buf);
}
const json = (o) => Buffer.from(JSON.stringify(o));
function respond(c, sid, cid, body) {
  const p = Buffer.from(JSON.stringify(body)); const b = Buffer.alloc(17 + p.length);
  b[0] = 3; b.writeUInt32LE(sid, 1); b.writeUInt32LE(cid, 5); b.writeUInt32LE(4, 9); b.write("json", 13); p.copy(b, 17); c.ws.send(b);
}
function fail(c, sid, cid, message) { c.ws.send(JSON.stringify({ op: "serviceCallFailure", serviceId: sid, callId: cid, message })); }
function mission() { return { state: S.state, reason: S.reason, waypoints: S.wps.map((w) => ({ ...w })), active_index: S.active, distance_to_next_m: S.active === null ? null : Math.hypot(S.wps[S.active].x_m - S.x, S.wps[S.active].y_m - S.y), controller: S.controller?.name ?? null, estop: S.estop }; }

function service(c, sid, cid, req) {
  const name = SERVICES.find((s) => s.id === sid)?.name;
  const lease = S.controller === c;
  if (name === "/control/acquire") { if (S.controller && S.controller !== c && !req.force) return fail(c, sid, cid, `not the controller: ${S.controller.name} holds control`); S.controller = c; c.name = req.name ?? c.name; return respond(c, sid, cid, { ok: true, controller: c.name }); }
  if (name === "/estop") { if (req.engaged) { S.estop = true; S.v = 0; S.w = 0; if (S.state === "running") { S.state = "paused"; S.reason = "e-stop"; } return respond(c, sid, cid, { ok: true, estop: true }); } if (!lease) return fail(c, sid, cid, "not the controller: releasing the e-stop needs control"); S.estop = false; return respond(c, sid, cid, { ok: true, estop: false }); }
  if (!lease) return fail(c, sid, cid, `not the controller: ${S.controller?.name ?? "nobody"} holds control`);
  if (name === "/control/release") { S.controller = null; return respond(c, sid, cid, { ok: true }); }
  if (name === "/mission/set_waypoints") { const w = req.waypoints ?? []; if (w.some((p) => !Number.isFinite(p.lat_deg) || Math.abs(p.lat_deg) > 90)) return fail(c, sid, cid, "invalid waypoints: latitude out of range"); S.wps = w.map((p) => { const [x, y] = toEnu(p.lat_deg, p.lon_deg); return { lat_deg: p.lat_deg, lon_deg: p.lon_deg, x_m: x, y_m: y, reached: false }; }); S.state = "idle"; S.active = null; return respond(c, sid, cid, { ok: true, count: w.length }); }
  if (name === "/mission/start") { if (!S.wps.length) return respond(c, sid, cid, { ok: false, state: S.state, message: "no waypoints" }); if (S.estop) return respond(c, sid, cid, { ok: false, state: S.state, message: "e-stop engaged" }); S.state = "running"; S.reason = null; S.wps.forEach((w) => (w.reached = false)); S.active = 0; return respond(c, sid, cid, { ok: true, state: S.state }); }
  if (name === "/mission/pause") { S.state = "paused"; S.reason = "operator"; return respond(c, sid, cid, { ok: true, state: S.state }); }
  if (name === "/mission/resume") { if (S.estop) return respond(c, sid, cid, { ok: false, state: S.state, message: "e-stop engaged" }); S.state = "running"; S.reason = null; return respond(c, sid, cid, { ok: true, state: S.state }); }
  if (name === "/mission/abort") { S.state = "aborted"; S.reason = "operator"; S.active = null; return respond(c, sid, cid, { ok: true, state: S.state }); }
}

function setParams(c, m) {
  for (const { name, value } of m.parameters ?? []) {
    if (!(name in S.params)) return c.ws.send(JSON.stringify({ op: "status", level: 2, message: `unknown parameter ${name}`, id: m.id }));
    if (name === "clearance_k" && (!Number.isInteger(value) || value % 2 === 0 || value < 1 || value > 9)) return c.ws.send(JSON.stringify({ op: "status", level: 2, message: `clearance_k must be odd in 1..9, got ${value}`, id: m.id }));
    if (typeof value === "number" && !Number.isFinite(value)) return c.ws.send(JSON.stringify({ op: "status", level: 2, message: `${name} must be finite`, id: m.id }));
    if (!["camera_quality", "bev_channel"].includes(name) && S.controller !== c) return c.ws.send(JSON.stringify({ op: "status", level: 2, message: `not the controller: setting ${name} needs control`, id: m.id }));
  }
  for (const { name, value } of m.parameters) S.params[name] = value;
  const out = JSON.stringify({ op: "parameterValues", parameters: m.parameters.map((p) => ({ name: p.name, value: S.params[p.name] })), id: m.id });
  for (const o of clients) if (o === c || o.paramSubs) o.ws.send(out);
}

const server = createServer((req, res) => {
  const u = new URL(req.url, "http://x");
  const authed = u.searchParams.get("token") === TOKEN || req.headers.authorization === `Bearer ${TOKEN}`;
  if (u.pathname === "/api/health") return res.end(JSON.stringify({ ok: true, version: "mock", mode: S.mode, uptime_s: S.t }));
  if (u.pathname.startsWith("/api/")) {
    res.setHeader("Content-Type", "application/json");
    if (!authed) { res.statusCode = 401; return res.end("token required"); }
    if (u.pathname === "/api/recordings") return res.end(JSON.stringify(RECORDINGS));
    if (u.pathname === "/api/replay" && req.method === "POST" && !process.argv.includes("--no-replay-api")) { S.mode = "replay"; S.pb = { status: 0, t: 1000e9, speed: 1 }; for (const c of clients) info(c); return res.end('{"ok":true}'); }
    if (u.pathname === "/api/live" && req.method === "POST") { S.mode = "live"; for (const c of clients) info(c); return res.end('{"ok":true}'); }
    res.statusCode = 404; return res.end("not found");
  }
  let p = join(DIST, u.pathname === "/" ? "index.html" : u.pathname);
  if (!existsSync(p) || statSync(p).isDirectory()) p = join(DIST, "index.html");
  const types = { ".html": "text/html", ".js": "text/javascript", ".css": "text/css" };
  res.setHeader("Content-Type", types[extname(p)] ?? "application/octet-stream");
  res.end(readFileSync(p));
});
const wss = new WebSocketServer({ noServer: true, handleProtocols: (ps) => (ps.has("foxglove.sdk.v1") ? "foxglove.sdk.v1" : [...ps][0]) });
server.on("upgrade", (req, sock, head) => {
  const u = new URL(req.url, "http://x");
  if (u.searchParams.get("token") !== TOKEN) { sock.write("HTTP/1.1 401 Unauthorized\r\n\r\n"); return sock.destroy(); }
  wss.handleUpgrade(req, sock, head, (ws) => {
    const c = { ws, id: `client-${nextClient++}`, name: u.searchParams.get("name") || undefined, subs: new Map(), paramSubs: false, lastHeard: Date.now() };
    c.name ??= c.id;
    clients.add(c);
    info(c);
    ws.on("message", (raw, isBinary) => {
      c.lastHeard = Date.now();
      if (isBinary) { if (raw[0] === 2) { const sid = raw.readUInt32LE(1), cid = raw.readUInt32LE(5), el = raw.readUInt32LE(9); service(c, sid, cid, JSON.parse(raw.subarray(13 + el).toString() || "{}")); } return; }
      let m; try { m = JSON.parse(raw.toString()); } catch { return ws.send(JSON.stringify({ op: "status", level: 2, message: "malformed JSON" })); }
      if (m.op === "subscribe") for (const s of m.subscriptions) c.subs.set(s.channelId, s.id);
      else if (m.op === "ping") ws.send(JSON.stringify({ op: "pong", t: m.t }));
      else if (m.op === "getParameters") ws.send(JSON.stringify({ op: "parameterValues", parameters: Object.entries(S.params).map(([name, value]) => ({ name, value })), id: m.id }));
      else if (m.op === "setParameters") setParams(c, m);
      else if (m.op === "subscribeParameterUpdates") c.paramSubs = true;
      else if (m.op === "playbackControl") { S.pb.status = m.playbackCommand === 0 ? 0 : 1; S.pb.speed = m.playbackSpeed; if (m.seekTime !== undefined) S.pb.t = m.seekTime; playback(m.requestId, m.seekTime !== undefined); }
    });
    ws.on("close", () => { clients.delete(c); if (S.controller === c) { S.controller = null; if (S.state === "running") { S.state = "paused"; S.reason = "deadman: controller disconnected"; } } });
  });
});
function playback(requestId, didSeek) {
  const id = Buffer.from(requestId ?? "");
  const b = Buffer.alloc(19 + id.length);
  b[0] = 4; b[1] = S.pb.status; b.writeBigUInt64LE(BigInt(Math.round(S.pb.t)), 2); b.writeFloatLE(S.pb.speed, 10); b[14] = didSeek ? 1 : 0; b.writeUInt32LE(id.length, 15); id.copy(b, 19);
  for (const c of clients) c.ws.send(b);
}

// The loop: 20 Hz dynamics and state, 5 Hz maps and images.
let tick = 0;
setInterval(() => {
  tick++;
  const dt = 0.05;
  S.t += dt;
  if (S.mode === "replay") { if (S.pb.status === 0) S.pb.t = Math.min(1095.5e9, S.pb.t + dt * 1e9 * S.pb.speed); if (tick % 4 === 0) playback("", false); }
  if (S.state === "running" && !S.estop && S.active !== null) {
    const wp = S.wps[S.active];
    const dx = wp.x_m - S.x, dy = wp.y_m - S.y, d = Math.hypot(dx, dy);
    if (d < 0.7) { wp.reached = true; S.active++; if (S.active >= S.wps.length) { S.state = "reached"; S.active = null; } }
    let err = Math.atan2(dy, dx) - S.yaw; err = Math.atan2(Math.sin(err), Math.cos(err));
    S.w = Math.max(-1, Math.min(1, 2 * err)); S.v = Math.min(S.params.max_speed_mps, 0.8 * d) * Math.max(0, Math.cos(err));
  } else { S.v = 0; S.w = 0; }
  const [mu, nu] = traction(S.x, S.y);
  S.yaw += S.w * (0.3 + 0.7 * nu) * dt; S.x += S.v * (0.3 + 0.7 * mu) * Math.cos(S.yaw) * dt; S.y += S.v * (0.3 + 0.7 * mu) * Math.sin(S.yaw) * dt;
  const [lat, lon] = fromEnu(S.x, S.y);
  const pose = { x_m: S.x, y_m: S.y, yaw_rad: S.yaw };
  for (const c of clients) {
    data(c, "/robot/state", json({ t_ns: S.t * 1e9, pose, lat_deg: lat, lon_deg: lon, speed_mps: S.v, command: { v_mps: S.v, omega_radps: S.w }, collisions: 0, perception_mode: S.params.perception_mode, datum: DATUM }));
    if (tick % 2 === 0) {
      const rollouts = Array.from({ length: 12 }, (_, k) => { const om = S.w + (k - 6) * 0.12; let x = S.x, y = S.y, th = S.yaw; const xy = []; for (let i = 0; i < 20; i++) { th += om * 0.15; x += Math.max(0.3, S.v) * Math.cos(th) * 0.15 * 2; y += Math.max(0.3, S.v) * Math.sin(th) * 0.15 * 2; xy.push([x, y]); } return { w: Math.exp(-Math.abs(k - 6)), xy }; });
      data(c, "/mppi/plan", json({ t_ns: S.t * 1e9, command: { v_mps: S.v, omega_radps: S.w }, best: rollouts[6].xy, rollouts, timing_ms: 4.2, stop_reason: S.estop ? "e-stop" : null }));
      data(c, "/rhe/estimate", json({ t_ns: S.t * 1e9, pose, lat_deg: lat, lon_deg: lon, mu: mu + 0.02 * Math.sin(S.t), nu: nu + 0.02 * Math.cos(S.t), dtheta_rad: 0.05 * Math.sin(S.t / 5), quality: 0.9, solve_ms: 2 + Math.random(), iterations: 6, ok: true }));
      data(c, "/mission/state", json(mission()));
      const crit = [["goal", S.params.q_pos, 1.2], ["traversability_mu", S.params.w_mu, 0.4], ["traversability_nu", S.params.w_nu, 0.3], ["control", S.params.r_v, 0.05]].map(([name, weight, cost]) => ({ name, enabled: true, weight, cost: cost * weight }));
      data(c, "/mppi/critics", json({ t_ns: S.t * 1e9, critics: crit, total: crit.reduce((a, k) => a + k.cost, 0) }));
    }
    if (tick % 4 === 0) {
      data(c, "/gnss/fix", new W().d(1, lat + 2e-6 * Math.sin(S.t)).d(2, lon).d(3, DATUM.alt_m).done());
      const cols = 100, rows = 100, k = S.params.clearance_k, buf = Buffer.alloc(cols * rows * 8);
      for (let j = 0; j < rows; j++) for (let i = 0; i < cols; i++) {
        const ex = -2 + (i + 0.5) * 0.1, ey = -5 + (j + 0.5) * 0.1;
        let m = 1, n = 1;
        for (let dj = -(k >> 1); dj <= k >> 1; dj += Math.max(1, k >> 1)) for (let di = -(k >> 1); di <= k >> 1; di += Math.max(1, k >> 1)) { const px = ex + di * 0.1, py = ey + dj * 0.1; const [a, b] = traction(S.x + Math.cos(S.yaw) * px - Math.sin(S.yaw) * py, S.y + Math.sin(S.yaw) * px + Math.cos(S.yaw) * py); m = Math.min(m, a); n = Math.min(n, b); }
        buf.writeFloatLE(m, (j * cols + i) * 8); buf.writeFloatLE(n, (j * cols + i) * 8 + 4);
      }
      data(c, "/bev/grid", new W().s(2, "ego").m(3, new W().m(1, new W().d(1, -2).d(2, -5).d(3, 0)).m(2, new W().d(4, 1))).x32(4, cols).m(5, new W().d(1, 0.1).d(2, 0.1)).x32(6, cols * 8).x32(7, 8).m(8, new W().s(1, "mu").x32(2, 0).u(3, 7)).m(8, new W().s(1, "nu").x32(2, 4).u(3, 7)).by(9, buf).done());
      const sky = Math.round(120 + 40 * Math.sin(S.t));
      data(c, "/camera/color", new W().by(2, png(160, 120, (x, y) => (y < 50 ? [sky, 170, 230] : [60 + ((x + Math.round(S.x * 20)) % 40), 120, 50]))).s(3, "png").done());
      data(c, "/camera/depth", new W().by(2, png(160, 120, (x, y) => { const v = Math.max(0, Math.min(255, (y - 40) * 3)); return [v, 60, 255 - v]; })).s(3, "png").done());
    }
    if (tick % 20 === 0) {
      data(c, "/diagnostics", json({ t_ns: S.t * 1e9, items: [{ name: "sim", level: 0, message: "ok" }], stop_reason: S.estop ? "e-stop engaged" : null, map_age_ms: 80, estimate_ok: true }));
      data(c, "/link", json({ you: c.name, client_id: c.id, sent_bytes_per_s: 180000, dropped: { "/camera/color": 0 }, camera_quality: S.params.camera_quality, camera_fps: 5 }));
    }
    if (tick % 2 === 0) { const b = Buffer.alloc(9); b[0] = 2; b.writeBigUInt64LE(BigInt(Math.round(S.t * 1e9)), 1); c.ws.send(b); }
  }
}, 50);
server.listen(Number(port), host, () => console.log(`mock console server on http://${host}:${port}/?token=${TOKEN}`));
