//! The console's one connection to the server: subscriptions, services, parameters, the
//! heartbeat, ping, playback control, and per-topic rate and staleness for the link panel.
//!
//! Messages are decoded as they arrive and handed to listeners, which keep only the latest value;
//! drawing happens on animation frames, so a burst of frames is dropped, never queued.
//!
//! The Foxglove protocol itself is `@foxglove/ws-protocol`'s FoxgloveClient; what it lacks
//! (PlaybackState, playbackControl, ping) is in proto/extensions.ts.

import { FoxgloveClient, type Channel, type Parameter, type ServerInfo, type Service, type StatusMessage } from "@foxglove/ws-protocol";
import { decoderFor, type Decoder } from "./proto/decode";
import { ExtendedSocket, pingOp, playbackControlOp, type PlaybackState, type PlaybackStatus } from "./proto/extensions";

export type Listener = (msg: unknown, logTimeNs: number) => void;

export interface TopicStats {
  count: number;
  lastRecv_ms: number;
  /** Frames per second over the last few seconds. */
  fps: number;
  /** Decode errors on this topic. */
  errors: number;
  lastError?: string;
}

export interface PlaybackInfo {
  status: PlaybackStatus;
  currentTimeNs: number;
  speed: number;
  startNs: number | null;
  endNs: number | null;
}

export interface ServerInfoView {
  name: string;
  capabilities: string[];
  mode: string;
  scenario: string;
  robot: string;
  sessionId: string;
  startNs: number | null;
  endNs: number | null;
  /** serverInfo.metadata as sent. */
  metadata: Record<string, string>;
}

export type ConnState = "connecting" | "open" | "closed" | "unauthorized";

interface Pending {
  resolve: (v: unknown) => void;
  reject: (e: Error) => void;
  timer: ReturnType<typeof setTimeout>;
}

/** Topics the console draws; subscribing to fewer saves bandwidth on field Wi-Fi. */
export const TOPICS = [
  "/bev/grid",
  "/mppi/plan",
  "/rhe/estimate",
  "/gnss/fix",
  "/camera/color",
  "/camera/depth",
  "/mission/state",
  "/robot/state",
  "/diagnostics",
  "/link",
  "/mppi/critics",
  "/plan/route",
  "/world/grid",
  "/robot/link",
];

/** Topics the console leaves off in the default view until a panel asks for them. */
export const OPT_IN_TOPICS = ["/camera/depth"];

/**
 * Topics the low-bandwidth mode leaves off: the depth view, the plan's rollouts and critics, and
 * the world memory; state, the BEV map and the mission stay, and the camera drops to thumbnails.
 */
export const LOW_BANDWIDTH_OFF = ["/camera/depth", "/mppi/plan", "/mppi/critics", "/world/grid"];

/** The JPEG quality ceiling of the low-bandwidth mode's camera (the server's least is 10). */
export const LOW_BANDWIDTH_QUALITY = 10;

/** A nanosecond time sent as a decimal string (or number) in serverInfo metadata. */
function nsOf(v: unknown): number | null {
  const n = typeof v === "string" && v.trim() !== "" ? Number(v) : typeof v === "number" ? v : NaN;
  return Number.isFinite(n) ? n : null;
}

/** Foxglove's `{sec, nsec}` time (or a plain nanosecond number) in nanoseconds. */
function timeNs(t: unknown): number | null {
  if (typeof t === "number") return t;
  const s = t as { sec?: unknown; nsec?: unknown } | null | undefined;
  if (s && typeof s.sec === "number") return s.sec * 1e9 + (typeof s.nsec === "number" ? s.nsec : 0);
  return null;
}

/** serverInfo as our server may send it: Foxglove's fields plus a replay's data time range. */
type ServerInfoMsg = ServerInfo & { dataStartTime?: unknown; dataEndTime?: unknown };

const utf8 = new TextDecoder();
const utf8enc = new TextEncoder();

const HEARTBEAT_MS = 200;
const PING_MS = 1000;
const CALL_TIMEOUT_MS = 5000;

export class Client {
  state: ConnState = "closed";
  info: ServerInfoView | null = null;
  rttMs: number | null = null;
  simTimeNs: number | null = null;
  playback: PlaybackInfo | null = null;
  readonly stats = new Map<string, TopicStats>();
  readonly params = new Map<string, unknown>();
  readonly channels = new Map<number, Channel>();

  private sock: ExtendedSocket | null = null;
  private fox: FoxgloveClient | null = null;
  private subs = new Map<number, { topic: string; decode: Decoder }>();
  /** Topics a panel turned on (of OPT_IN_TOPICS). */
  private optedIn = new Set<string>();
  /** Whether the low-bandwidth mode is on. */
  lowBandwidth = false;
  private byTopic = new Map<string, Channel>();
  private services = new Map<string, Service>();
  private listeners = new Map<string, Set<Listener>>();
  private pending = new Map<number, Pending>();
  private paramWaiters = new Map<string, Pending>();
  private nextCall = 1;
  private nextReq = 1;
  private heartbeatChannel: number | null = null;
  private timers: ReturnType<typeof setInterval>[] = [];
  private reconnectTimer: ReturnType<typeof setTimeout> | null = null;
  private recvTimes = new Map<string, number[]>();
  private stopped = false;
  /** The newest log time (ns) of a message decoded and handed to the panels. */
  private newestShownNs = 0;
  private heartbeatWorker: Worker | null = null;
  /** The lease token `/control/acquire` gave this connection; global HTTP actions send it. */
  leaseToken: string | null = null;
  private changeListeners = new Set<() => void>();
  private statusListeners = new Set<(level: number, message: string) => void>();

  constructor(
    readonly url: string,
    readonly token: string,
    readonly clientName = "console",
  ) {}

  /** Called on any change of connection, server info, parameters or playback. */
  onChange(f: () => void): void {
    this.changeListeners.add(f);
  }

  onStatus(f: (level: number, message: string) => void): void {
    this.statusListeners.add(f);
  }

  on(topic: string, f: Listener): void {
    if (!this.listeners.has(topic)) this.listeners.set(topic, new Set());
    this.listeners.get(topic)!.add(f);
  }

  has(capability: string): boolean {
    return this.info?.capabilities.includes(capability) ?? false;
  }

  hasService(name: string): boolean {
    return this.services.has(name);
  }

  connect(): void {
    this.stopped = false;
    this.open();
  }

  close(): void {
    this.stopped = true;
    if (this.reconnectTimer) clearTimeout(this.reconnectTimer);
    this.sock?.close();
  }

  /** Drops the socket and connects again, e.g. after the server switched into replay. */
  reconnect(): void {
    this.sock?.close();
  }

  private emitChange(): void {
    for (const f of this.changeListeners) f();
  }

  private status(level: number, message: string): void {
    for (const f of this.statusListeners) f(level, message);
  }

  private open(): void {
    const u = new URL(this.url, location.href);
    u.protocol = u.protocol === "https:" ? "wss:" : u.protocol === "http:" ? "ws:" : u.protocol;
    u.searchParams.set("token", this.token);
    u.searchParams.set("name", this.clientName);
    this.state = "connecting";
    this.emitChange();
    const sock = new ExtendedSocket(new WebSocket(u.toString(), ["foxglove.sdk.v1", "foxglove.websocket.v1"]), {
      pong: (t) => (this.rttMs = performance.now() - t),
      playbackState: (b) => this.onPlaybackState(b),
      badFrame: (message) => this.status(2, `bad binary frame from server: ${message}`),
    });
    const fox = new FoxgloveClient({ ws: sock });
    this.sock = sock;
    this.fox = fox;
    let opened = false;
    fox.on("open", () => {
      opened = true;
      this.state = "open";
      this.emitChange();
      this.timers.push(setInterval(() => this.ping(), PING_MS));
      this.startHeartbeat();
    });
    fox.on("close", async () => {
      for (const t of this.timers) clearInterval(t);
      this.timers = [];
      this.heartbeatWorker?.terminate();
      this.heartbeatWorker = null;
      this.resetSession();
      if (!opened) {
        // A refused upgrade (401) looks like any failed connection in the browser; ask the API.
        const ok = await this.tokenAccepted();
        this.state = ok ? "closed" : "unauthorized";
      } else this.state = "closed";
      this.emitChange();
      if (!this.stopped && this.state !== "unauthorized") {
        this.reconnectTimer = setTimeout(() => this.open(), 1000);
      }
    });
    fox.on("error", (e) => this.status(2, `bad frame from server: ${e.message}`));
    fox.on("serverInfo", (m) => this.onServerInfo(m));
    fox.on("advertise", (channels) => this.onAdvertise(channels));
    fox.on("unadvertise", (ids) => this.onUnadvertise(ids));
    fox.on("advertiseServices", (services) => {
      for (const s of services) this.services.set(s.name, s);
      this.emitChange();
    });
    fox.on("unadvertiseServices", (ids) => {
      const gone = new Set(ids);
      for (const [name, s] of this.services) if (gone.has(s.id)) this.services.delete(name);
    });
    fox.on("parameterValues", (m) => this.onParameterValues(m.parameters, m.id));
    fox.on("status", (m) => this.onStatusMsg(m));
    fox.on("message", (m) => this.onData(m.subscriptionId, Number(m.timestamp), new Uint8Array(m.data.buffer, m.data.byteOffset, m.data.byteLength)));
    fox.on("time", (m) => (this.simTimeNs = Number(m.timestamp)));
    fox.on("serviceCallResponse", (r) => {
      const p = this.settle(r.callId);
      if (!p) return;
      try {
        if (r.encoding !== "json") throw new Error(`service response encoding ${r.encoding} is not json`);
        const text = utf8.decode(r.data);
        p.resolve(text.length ? JSON.parse(text) : {});
      } catch (e) {
        p.reject(e as Error);
      }
    });
    fox.on("serviceCallFailure", (m) => this.settle(m.callId)?.reject(new Error(m.message)));
  }

  private async tokenAccepted(): Promise<boolean> {
    try {
      const r = await fetch(this.httpUrl("/api/recordings"), { headers: this.authHeaders() });
      return r.status !== 401 && r.status !== 403;
    } catch {
      return true;
    }
  }

  private resetSession(): void {
    // The server drops a connection's lease when it closes.
    this.leaseToken = null;
    this.subs.clear();
    this.byTopic.clear();
    this.channels.clear();
    this.services.clear();
    this.heartbeatChannel = null;
    for (const [, p] of this.pending) {
      clearTimeout(p.timer);
      p.reject(new Error("connection closed"));
    }
    this.pending.clear();
    for (const [, p] of this.paramWaiters) {
      clearTimeout(p.timer);
      p.reject(new Error("connection closed"));
    }
    this.paramWaiters.clear();
  }

  httpUrl(path: string): string {
    return new URL(path, new URL(this.url, location.href)).toString().replace(/^ws/, "http");
  }

  authHeaders(): Record<string, string> {
    const h: Record<string, string> = { Authorization: `Bearer ${this.token}` };
    if (this.leaseToken) h["X-Lease-Token"] = this.leaseToken;
    return h;
  }

  /** The FoxgloveClient of the open connection, or null while there is none. */
  private connected(): FoxgloveClient | null {
    return this.sock?.isOpen ? this.fox : null;
  }

  private onData(subscriptionId: number, logTimeNs: number, payload: Uint8Array): void {
    const sub = this.subs.get(subscriptionId);
    if (!sub) return;
    this.noteRecv(sub.topic);
    let msg: unknown;
    try {
      msg = sub.decode(payload);
    } catch (e) {
      const st = this.stats.get(sub.topic)!;
      st.errors++;
      st.lastError = (e as Error).message;
      return;
    }
    for (const f of this.listeners.get(sub.topic) ?? []) f(msg, logTimeNs);
    // The newest server stamp shown so far, echoed by the heartbeat (the end-to-end deadman).
    if (logTimeNs > this.newestShownNs) this.newestShownNs = logTimeNs;
  }

  private onPlaybackState(b: PlaybackState): void {
    this.playback = {
      status: b.status,
      currentTimeNs: b.currentTimeNs,
      speed: b.speed,
      startNs: this.info?.startNs ?? this.playback?.startNs ?? null,
      endNs: this.info?.endNs ?? this.playback?.endNs ?? null,
    };
    this.emitChange();
  }

  /** Takes a pending service call out of the table and stops its timeout. */
  private settle(callId: number): Pending | undefined {
    const p = this.pending.get(callId);
    if (!p) return undefined;
    this.pending.delete(callId);
    clearTimeout(p.timer);
    return p;
  }

  private onServerInfo(m: ServerInfoMsg): void {
    // A new view (live or a replay) has its own clock: echo only what this one showed.
    this.newestShownNs = 0;
    const md = m.metadata ?? {};
    this.info = {
      name: m.name,
      capabilities: m.capabilities ?? [],
      mode: md.mode ?? "live",
      scenario: md.scenario ?? "",
      robot: md.robot ?? "",
      sessionId: md.session_id ?? m.sessionId ?? "",
      // Foxglove's dataStartTime/dataEndTime, else our metadata's start_ns/end_ns strings.
      startNs: timeNs(m.dataStartTime) ?? nsOf(md.start_ns),
      endNs: timeNs(m.dataEndTime) ?? nsOf(md.end_ns),
      metadata: md,
    };
    if (this.info.mode !== "replay") this.playback = null;
    const fox = this.connected();
    if (this.has("clientPublish") && fox) {
      this.heartbeatChannel = fox.advertise({ topic: "/console/heartbeat", encoding: "json", schemaName: "wayfaster.Heartbeat" });
    }
    if (this.has("parameters")) fox?.getParameters([], "init");
    if (this.has("parametersSubscribe")) fox?.subscribeParameterUpdates([]);
    this.emitChange();
  }

  private onAdvertise(channels: Channel[]): void {
    const fox = this.connected();
    for (const ch of channels) {
      this.channels.set(ch.id, ch);
      if (!fox || !this.wants(ch.topic) || this.byTopic.has(ch.topic)) continue;
      let decode: Decoder;
      try {
        decode = decoderFor(ch);
      } catch (e) {
        this.status(1, (e as Error).message);
        continue;
      }
      this.byTopic.set(ch.topic, ch);
      this.subs.set(fox.subscribe(ch.id), { topic: ch.topic, decode });
    }
    this.emitChange();
  }

  /** Whether the console subscribes to `topic` now (the visible panels and the mode decide). */
  wants(topic: string): boolean {
    if (!TOPICS.includes(topic)) return false;
    if (this.lowBandwidth && LOW_BANDWIDTH_OFF.includes(topic)) return false;
    return !OPT_IN_TOPICS.includes(topic) || this.optedIn.has(topic);
  }

  /** A panel turns an opt-in topic on or off; the subscription follows. */
  optIn(topic: string, on: boolean): void {
    if (on) this.optedIn.add(topic);
    else this.optedIn.delete(topic);
    this.resubscribe();
  }

  /** Turns the low-bandwidth mode on or off: the subscriptions and the camera's quality follow. */
  setLowBandwidth(on: boolean): void {
    if (this.lowBandwidth === on) return;
    this.lowBandwidth = on;
    this.resubscribe();
    if (this.connected() && this.has("parameters")) {
      const q = on ? LOW_BANDWIDTH_QUALITY : (this.defaultQuality ?? 70);
      this.setParam("camera_quality", q).catch((e: Error) => this.status(1, `camera quality: ${e.message}`));
      if (this.params.has("map_detail")) this.askMapDetail();
    }
    this.emitChange();
  }

  /** Asks for the maps in the console's light form (`map_detail`): uint8 grids and a plan at the
   * camera's rate; in the low-bandwidth mode, the BEV in cells twice as large too. */
  private askMapDetail(): void {
    this.setParam("map_detail", this.lowBandwidth ? "low" : "compact").catch((e: Error) => this.status(1, `map detail: ${e.message}`));
  }

  /** The camera quality ceiling before the low-bandwidth mode lowered it. */
  private defaultQuality: number | null = null;

  /** Brings the subscriptions in line with `wants`. */
  private resubscribe(): void {
    const fox = this.connected();
    if (!fox) return;
    for (const [id, sub] of [...this.subs]) {
      if (this.wants(sub.topic)) continue;
      fox.unsubscribe(id);
      this.subs.delete(id);
      this.byTopic.delete(sub.topic);
      this.stats.delete(sub.topic);
    }
    this.onAdvertise([...this.channels.values()]);
  }

  private onUnadvertise(channelIds: number[]): void {
    const gone = new Set(channelIds);
    for (const [id, sub] of this.subs) {
      const ch = this.byTopic.get(sub.topic);
      if (ch && gone.has(ch.id)) {
        this.subs.delete(id);
        this.byTopic.delete(sub.topic);
      }
    }
    for (const id of gone) this.channels.delete(id);
  }

  private onParameterValues(parameters: Parameter[], id?: string): void {
    for (const p of parameters) {
      this.params.set(p.name, p.value);
      // The init read gives the quality the low-bandwidth mode returns to.
      if (p.name === "camera_quality" && id === "init" && typeof p.value === "number") {
        this.defaultQuality = p.value;
        if (this.lowBandwidth) this.setParam("camera_quality", LOW_BANDWIDTH_QUALITY).catch((e: Error) => this.status(1, `camera quality: ${e.message}`));
      }
      // A server that offers the light maps gets asked for them at once.
      if (p.name === "map_detail" && id === "init") this.askMapDetail();
    }
    if (id) {
      const w = this.paramWaiters.get(id);
      if (w) {
        this.paramWaiters.delete(id);
        clearTimeout(w.timer);
        w.resolve(parameters);
      }
    }
    this.emitChange();
  }

  private onStatusMsg(m: StatusMessage): void {
    if (m.id) {
      const w = this.paramWaiters.get(m.id);
      if (w && m.level >= 2) {
        this.paramWaiters.delete(m.id);
        clearTimeout(w.timer);
        w.reject(new Error(m.message));
        return;
      }
    }
    // Without an id, an error that names a pending parameter refuses that change.
    if (m.level >= 2) {
      for (const [id, w] of this.paramWaiters) {
        const name = id.split("#")[0];
        if (m.message.includes(name)) {
          this.paramWaiters.delete(id);
          clearTimeout(w.timer);
          w.reject(new Error(m.message));
          return;
        }
      }
    }
    this.status(m.level, m.message);
  }

  private noteRecv(topic: string): void {
    const now = performance.now();
    let st = this.stats.get(topic);
    if (!st) {
      st = { count: 0, lastRecv_ms: now, fps: 0, errors: 0 };
      this.stats.set(topic, st);
    }
    st.count++;
    st.lastRecv_ms = now;
    let times = this.recvTimes.get(topic);
    if (!times) this.recvTimes.set(topic, (times = []));
    times.push(now);
    while (times.length && times[0] < now - 3000) times.shift();
    st.fps = times.length > 1 ? ((times.length - 1) * 1000) / Math.max(1, now - times[0]) : 0;
  }

  /** Milliseconds since the last message on a topic, or null if none came. */
  ageMs(topic: string): number | null {
    const st = this.stats.get(topic);
    return st ? performance.now() - st.lastRecv_ms : null;
  }

  private ping(): void {
    this.sock?.sendOp(pingOp(performance.now()));
  }

  /** Beats from a Web Worker where there is one: a hidden tab throttles its own timers to about
   * 1 Hz, a dedicated worker's are not, so a backgrounded console keeps the robot's deadman
   * fed. Without workers (tests, old browsers) a timer does it. */
  private startHeartbeat(): void {
    if (typeof Worker !== "undefined" && typeof Blob !== "undefined" && typeof URL.createObjectURL === "function") {
      try {
        const src = `setInterval(() => postMessage(0), ${HEARTBEAT_MS});`;
        const url = URL.createObjectURL(new Blob([src], { type: "text/javascript" }));
        const w = new Worker(url);
        URL.revokeObjectURL(url);
        w.onmessage = () => this.heartbeat();
        this.heartbeatWorker = w;
        return;
      } catch {
        // Fall through to a timer (a Content-Security-Policy may forbid blob: workers).
      }
    }
    this.timers.push(setInterval(() => this.heartbeat(), HEARTBEAT_MS));
  }

  private heartbeat(): void {
    if (this.heartbeatChannel === null) return;
    const beat: Record<string, unknown> = { t_ms: Date.now() };
    if (this.newestShownNs > 0) beat.seen_ns = String(this.newestShownNs);
    this.connected()?.sendMessage(this.heartbeatChannel, utf8enc.encode(JSON.stringify(beat)));
  }

  /** Calls a service with a JSON request; rejects with the server's message on failure. */
  async call(name: string, request: unknown): Promise<Record<string, unknown>> {
    const r = await this.rawCall(name, request);
    if (name === "/control/acquire" && typeof r.lease_token === "string") this.leaseToken = r.lease_token;
    if (name === "/control/release") this.leaseToken = null;
    return r;
  }

  private rawCall(name: string, request: unknown): Promise<Record<string, unknown>> {
    const s = this.services.get(name);
    if (!s) return Promise.reject(new Error(`service ${name} is not offered by the server`));
    const callId = this.nextCall++;
    return new Promise((resolve, reject) => {
      const timer = setTimeout(() => {
        this.pending.delete(callId);
        reject(new Error(`${name}: no answer within ${CALL_TIMEOUT_MS / 1000} s`));
      }, CALL_TIMEOUT_MS);
      this.pending.set(callId, { resolve: resolve as (v: unknown) => void, reject, timer });
      const fox = this.connected();
      fox?.sendServiceCallRequest({ serviceId: s.id, callId, encoding: "json", data: utf8enc.encode(JSON.stringify(request)) });
      if (!fox) {
        clearTimeout(timer);
        this.pending.delete(callId);
        reject(new Error("not connected"));
      }
    });
  }

  /** Sets one parameter; resolves with the accepted value, rejects with the server's reason. */
  setParam(name: string, value: unknown): Promise<unknown> {
    const id = `${name}#${this.nextReq++}`;
    return new Promise((resolve, reject) => {
      const timer = setTimeout(() => {
        this.paramWaiters.delete(id);
        reject(new Error(`no answer within ${CALL_TIMEOUT_MS / 1000} s`));
      }, CALL_TIMEOUT_MS);
      this.paramWaiters.set(id, {
        resolve: (ps) => {
          const p = (ps as Parameter[]).find((x) => x.name === name);
          resolve(p ? p.value : value);
        },
        reject,
        timer,
      });
      const fox = this.connected();
      fox?.setParameters([{ name, value: value as Parameter["value"] }], id);
      if (!fox) {
        clearTimeout(timer);
        this.paramWaiters.delete(id);
        reject(new Error("not connected"));
      }
    });
  }

  /** Replay only: play or pause, at a speed, optionally seeking to an absolute time (ns). */
  playbackControl(play: boolean, speed: number, seekTimeNs?: number): void {
    this.sock?.sendOp(playbackControlOp(play, speed, `pb-${this.nextReq++}`, seekTimeNs));
  }
}
