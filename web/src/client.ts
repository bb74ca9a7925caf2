//! The console's one connection to the server: subscriptions, services, parameters, the
//! heartbeat, ping, playback control, and per-topic rate and staleness for the link panel.
//!
//! Messages are decoded as they arrive and handed to listeners, which keep only the latest value;
//! drawing happens on animation frames, so a burst of frames is dropped, never queued.

import { decoderFor, type Decoder } from "./proto/foxglove";
import {
  encodeClientMessage,
  encodeServiceCall,
  parseBinary,
  parseText,
  responseJson,
  timeNs,
  type Channel,
  type Param,
  type PlaybackStatus,
  type Service,
} from "./proto/ws";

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
];

/** A nanosecond time sent as a decimal string (or number) in serverInfo metadata. */
function nsOf(v: unknown): number | null {
  const n = typeof v === "string" && v.trim() !== "" ? Number(v) : typeof v === "number" ? v : NaN;
  return Number.isFinite(n) ? n : null;
}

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

  private ws: WebSocket | null = null;
  private subs = new Map<number, { topic: string; decode: Decoder }>();
  private byTopic = new Map<string, Channel>();
  private services = new Map<string, Service>();
  private listeners = new Map<string, Set<Listener>>();
  private pending = new Map<number, Pending>();
  private paramWaiters = new Map<string, Pending>();
  private nextSub = 1;
  private nextCall = 1;
  private nextReq = 1;
  private heartbeatChannel: number | null = null;
  private timers: ReturnType<typeof setInterval>[] = [];
  private reconnectTimer: ReturnType<typeof setTimeout> | null = null;
  private recvTimes = new Map<string, number[]>();
  private stopped = false;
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
    this.ws?.close();
  }

  /** Drops the socket and connects again, e.g. after the server switched into replay. */
  reconnect(): void {
    this.ws?.close();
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
    const ws = new WebSocket(u.toString(), ["foxglove.sdk.v1", "foxglove.websocket.v1"]);
    ws.binaryType = "arraybuffer";
    this.ws = ws;
    let opened = false;
    ws.onopen = () => {
      opened = true;
      this.state = "open";
      this.emitChange();
      this.timers.push(setInterval(() => this.ping(), PING_MS));
      this.timers.push(setInterval(() => this.heartbeat(), HEARTBEAT_MS));
    };
    ws.onmessage = (ev) => this.onMessage(ev.data);
    ws.onclose = async () => {
      for (const t of this.timers) clearInterval(t);
      this.timers = [];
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
    };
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
    return { Authorization: `Bearer ${this.token}` };
  }

  private send(data: string | Uint8Array): boolean {
    if (!this.ws || this.ws.readyState !== WebSocket.OPEN) return false;
    this.ws.send(data as string | Uint8Array<ArrayBuffer>);
    return true;
  }

  private sendJson(v: unknown): boolean {
    return this.send(JSON.stringify(v));
  }

  private onMessage(data: unknown): void {
    if (typeof data === "string") {
      let m;
      try {
        m = parseText(data);
      } catch (e) {
        this.status(2, `bad frame from server: ${(e as Error).message}`);
        return;
      }
      this.onText(m);
      return;
    }
    let b;
    try {
      b = parseBinary(data as ArrayBuffer);
    } catch (e) {
      this.status(2, `bad binary frame from server: ${(e as Error).message}`);
      return;
    }
    if (!b) return;
    switch (b.op) {
      case "messageData": {
        const sub = this.subs.get(b.subscriptionId);
        if (!sub) return;
        this.noteRecv(sub.topic);
        let msg: unknown;
        try {
          msg = sub.decode(b.payload);
        } catch (e) {
          const st = this.stats.get(sub.topic)!;
          st.errors++;
          st.lastError = (e as Error).message;
          return;
        }
        for (const f of this.listeners.get(sub.topic) ?? []) f(msg, b.logTimeNs);
        return;
      }
      case "time":
        this.simTimeNs = b.timestampNs;
        return;
      case "serviceCallResponse": {
        const p = this.settle(b.callId);
        if (!p) return;
        try {
          p.resolve(responseJson(b));
        } catch (e) {
          p.reject(e as Error);
        }
        return;
      }
      case "playbackState":
        this.playback = {
          status: b.status,
          currentTimeNs: b.currentTimeNs,
          speed: b.speed,
          startNs: this.info?.startNs ?? this.playback?.startNs ?? null,
          endNs: this.info?.endNs ?? this.playback?.endNs ?? null,
        };
        this.emitChange();
        return;
    }
  }

  /** Takes a pending service call out of the table and stops its timeout. */
  private settle(callId: number): Pending | undefined {
    const p = this.pending.get(callId);
    if (!p) return undefined;
    this.pending.delete(callId);
    clearTimeout(p.timer);
    return p;
  }

  private onText(m: ReturnType<typeof parseText>): void {
    switch (m.op) {
      case "serverInfo": {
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
        if (this.has("clientPublish")) {
          this.heartbeatChannel = 1;
          this.sendJson({
            op: "clientAdvertise",
            channels: [{ id: 1, topic: "/console/heartbeat", encoding: "json", schemaName: "wayfaster.Heartbeat", schema: "" }],
          });
        }
        if (this.has("parameters")) this.sendJson({ op: "getParameters", parameterNames: [], id: "init" });
        if (this.has("parametersSubscribe")) {
          this.sendJson({ op: "subscribeParameterUpdates", parameterNames: [] });
        }
        this.emitChange();
        return;
      }
      case "advertise": {
        const subscriptions: { id: number; channelId: number }[] = [];
        for (const ch of m.channels) {
          this.channels.set(ch.id, ch);
          if (!TOPICS.includes(ch.topic) || this.byTopic.has(ch.topic)) continue;
          let decode: Decoder;
          try {
            decode = decoderFor(ch);
          } catch (e) {
            this.status(1, (e as Error).message);
            continue;
          }
          const id = this.nextSub++;
          this.byTopic.set(ch.topic, ch);
          this.subs.set(id, { topic: ch.topic, decode });
          subscriptions.push({ id, channelId: ch.id });
        }
        if (subscriptions.length) this.sendJson({ op: "subscribe", subscriptions });
        this.emitChange();
        return;
      }
      case "unadvertise": {
        const gone = new Set(m.channelIds);
        for (const [id, sub] of this.subs) {
          const ch = this.byTopic.get(sub.topic);
          if (ch && gone.has(ch.id)) {
            this.subs.delete(id);
            this.byTopic.delete(sub.topic);
          }
        }
        for (const id of gone) this.channels.delete(id);
        return;
      }
      case "advertiseServices":
        for (const s of m.services) this.services.set(s.name, s);
        this.emitChange();
        return;
      case "unadvertiseServices": {
        const gone = new Set(m.serviceIds);
        for (const [name, s] of this.services) if (gone.has(s.id)) this.services.delete(name);
        return;
      }
      case "parameterValues": {
        for (const p of m.parameters) this.params.set(p.name, p.value);
        if (m.id) {
          const w = this.paramWaiters.get(m.id);
          if (w) {
            this.paramWaiters.delete(m.id);
            clearTimeout(w.timer);
            w.resolve(m.parameters);
          }
        }
        this.emitChange();
        return;
      }
      case "status": {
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
        return;
      }
      case "serviceCallFailure": {
        this.settle(m.callId)?.reject(new Error(m.message));
        return;
      }
      case "pong":
        if (typeof m.t === "number") this.rttMs = performance.now() - m.t;
        return;
    }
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
    this.sendJson({ op: "ping", t: performance.now() });
  }

  private heartbeat(): void {
    if (this.heartbeatChannel === null) return;
    const payload = new TextEncoder().encode(JSON.stringify({ t_ms: Date.now() }));
    this.send(encodeClientMessage(this.heartbeatChannel, payload));
  }

  /** Calls a service with a JSON request; rejects with the server's message on failure. */
  call(name: string, request: unknown): Promise<Record<string, unknown>> {
    const s = this.services.get(name);
    if (!s) return Promise.reject(new Error(`service ${name} is not offered by the server`));
    const callId = this.nextCall++;
    return new Promise((resolve, reject) => {
      const timer = setTimeout(() => {
        this.pending.delete(callId);
        reject(new Error(`${name}: no answer within ${CALL_TIMEOUT_MS / 1000} s`));
      }, CALL_TIMEOUT_MS);
      this.pending.set(callId, { resolve: resolve as (v: unknown) => void, reject, timer });
      if (!this.send(encodeServiceCall(s.id, callId, request))) {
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
          const p = (ps as Param[]).find((x) => x.name === name);
          resolve(p ? p.value : value);
        },
        reject,
        timer,
      });
      if (!this.sendJson({ op: "setParameters", parameters: [{ name, value }], id })) {
        clearTimeout(timer);
        this.paramWaiters.delete(id);
        reject(new Error("not connected"));
      }
    });
  }

  /** Replay only: play or pause, at a speed, optionally seeking to an absolute time (ns). */
  playbackControl(play: boolean, speed: number, seekTimeNs?: number): void {
    const msg: Record<string, unknown> = {
      op: "playbackControl",
      playbackCommand: play ? 0 : 1,
      playbackSpeed: speed,
      requestId: `pb-${this.nextReq++}`,
    };
    if (seekTimeNs !== undefined) msg.seekTime = Math.round(seekTimeNs);
    this.sendJson(msg);
  }
}
