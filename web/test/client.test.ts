// The connection logic against a scripted WebSocket: subscriptions, services, parameters, ping.
import { afterEach, beforeEach, describe, expect, it, vi } from "vitest";
import { Client } from "../src/client";

class FakeSocket {
  static OPEN = 1;
  static last: FakeSocket;
  readyState = 0;
  binaryType = "";
  sent: (string | Uint8Array)[] = [];
  onopen: (() => void) | null = null;
  onmessage: ((ev: { data: unknown }) => void) | null = null;
  onclose: (() => void) | null = null;
  constructor(
    readonly url: string,
    readonly protocols: string[],
  ) {
    FakeSocket.last = this;
  }
  send(d: string | Uint8Array) {
    this.sent.push(d);
  }
  close() {
    this.onclose?.();
  }
  open() {
    this.readyState = 1;
    this.onopen?.();
  }
  text(v: unknown) {
    this.onmessage?.({ data: JSON.stringify(v) });
  }
  binary(b: Uint8Array) {
    this.onmessage?.({ data: b.buffer.slice(b.byteOffset, b.byteOffset + b.byteLength) });
  }
  json(): Record<string, unknown>[] {
    return this.sent.filter((s): s is string => typeof s === "string").map((s) => JSON.parse(s));
  }
}

function serviceResponse(serviceId: number, callId: number, body: unknown): Uint8Array {
  const enc = new TextEncoder();
  const p = enc.encode(JSON.stringify(body));
  const b = new Uint8Array(17 + p.length);
  const v = new DataView(b.buffer);
  b[0] = 3;
  v.setUint32(1, serviceId, true);
  v.setUint32(5, callId, true);
  v.setUint32(9, 4, true);
  b.set(enc.encode("json"), 13);
  b.set(p, 17);
  return b;
}

function connected(): { c: Client; ws: FakeSocket } {
  const c = new Client("/ws", "tok", "tester");
  c.connect();
  const ws = FakeSocket.last;
  ws.open();
  ws.text({
    op: "serverInfo",
    name: "wayfaster",
    capabilities: ["clientPublish", "parameters", "parametersSubscribe", "services", "time"],
    metadata: { mode: "live", scenario: "belltower", robot: "terrasentia", session_id: "s1" },
  });
  ws.text({ op: "advertiseServices", services: [{ id: 7, name: "/estop" }] });
  return { c, ws };
}

beforeEach(() => {
  vi.useFakeTimers();
  vi.stubGlobal("WebSocket", FakeSocket);
  vi.stubGlobal("location", { href: "http://127.0.0.1:8080/?token=tok" });
});
afterEach(() => {
  vi.useRealTimers();
  vi.unstubAllGlobals();
});

describe("client", () => {
  it("connects with the token and both subprotocols, then advertises its heartbeat and asks for parameters", () => {
    const { c, ws } = connected();
    expect(ws.url).toBe("ws://127.0.0.1:8080/ws?token=tok&name=tester");
    expect(ws.protocols).toEqual(["foxglove.sdk.v1", "foxglove.websocket.v1"]);
    expect(c.info?.scenario).toBe("belltower");
    const ops = ws.json().map((m) => m.op);
    expect(ops).toEqual(["advertise", "getParameters", "subscribeParameterUpdates"]);
    expect(ws.json()[0].channels).toEqual([{ id: 1, topic: "/console/heartbeat", encoding: "json", schemaName: "wayfaster.Heartbeat" }]);
    vi.advanceTimersByTime(1000);
    // ClientMessageData on the advertised channel 1, carrying JSON {t_ms}.
    const beats = ws.sent.filter((s): s is Uint8Array => typeof s !== "string" && s[0] === 1);
    expect(beats.length).toBe(5);
    expect(Array.from(beats[0].subarray(1, 5))).toEqual([1, 0, 0, 0]);
    expect(Object.keys(JSON.parse(new TextDecoder().decode(beats[0].subarray(5))))).toEqual(["t_ms"]);
    expect(ws.json().some((m) => m.op === "ping")).toBe(true);
  });

  it("subscribes to the topics it draws and hands decoded messages to listeners", () => {
    const { c, ws } = connected();
    ws.text({
      op: "advertise",
      channels: [
        { id: 10, topic: "/mission/state", encoding: "json", schemaName: "wayfaster.MissionState", schema: "{}" },
        { id: 11, topic: "/raw/imu", encoding: "json", schemaName: "wayfaster.RawImu", schema: "{}" },
      ],
    });
    const sub = ws.json().find((m) => m.op === "subscribe") as { subscriptions: { id: number; channelId: number }[] };
    // FoxgloveClient numbers subscriptions from 0.
    expect(sub.subscriptions).toEqual([{ id: 0, channelId: 10 }]);
    const got: unknown[] = [];
    c.on("/mission/state", (m) => got.push(m));
    const payload = new TextEncoder().encode('{"state":"running","estop":false}');
    const frame = new Uint8Array(13 + payload.length);
    frame[0] = 1;
    new DataView(frame.buffer).setUint32(1, 0, true);
    frame.set(payload, 13);
    ws.binary(frame);
    expect(got).toEqual([{ state: "running", estop: false }]);
    expect(c.stats.get("/mission/state")?.count).toBe(1);
  });

  it("subscribes to the depth view only when opted in, and the low-bandwidth mode drops the heavy topics and lowers the camera quality", () => {
    const { c, ws } = connected();
    const topics = ["/camera/color", "/camera/depth", "/mppi/plan", "/bev/grid", "/robot/state", "/world/grid"];
    ws.text({ op: "advertise", channels: topics.map((t, i) => ({ id: 20 + i, topic: t, encoding: "json", schemaName: "x", schema: "{}" })) });
    const subscribed = () => {
      const on = new Map<number, number>();
      for (const m of ws.json()) {
        if (m.op === "subscribe") for (const s of m.subscriptions as { id: number; channelId: number }[]) on.set(s.id, s.channelId);
        if (m.op === "unsubscribe") for (const id of m.subscriptionIds as number[]) on.delete(id);
      }
      return [...on.values()].map((ch) => topics[ch - 20]).sort();
    };
    expect(subscribed()).toEqual(["/bev/grid", "/camera/color", "/mppi/plan", "/robot/state", "/world/grid"]);
    c.optIn("/camera/depth", true);
    expect(subscribed()).toContain("/camera/depth");
    c.setLowBandwidth(true);
    expect(subscribed()).toEqual(["/bev/grid", "/camera/color", "/robot/state"]);
    const q = ws.json().filter((m) => m.op === "setParameters").at(-1) as { parameters: { name: string; value: number }[] };
    expect(q.parameters).toEqual([{ name: "camera_quality", value: 10 }]);
    c.setLowBandwidth(false);
    expect(subscribed()).toEqual(["/bev/grid", "/camera/color", "/camera/depth", "/mppi/plan", "/robot/state", "/world/grid"]);
  });

  it("echoes the newest stamp it has shown in the heartbeat (the end-to-end deadman)", () => {
    const { ws } = connected();
    ws.text({ op: "advertise", channels: [{ id: 10, topic: "/mission/state", encoding: "json", schemaName: "wayfaster.MissionState", schema: "{}" }] });
    const payload = new TextEncoder().encode('{"state":"running"}');
    const frame = new Uint8Array(13 + payload.length);
    frame[0] = 1;
    new DataView(frame.buffer).setUint32(1, 0, true);
    new DataView(frame.buffer).setBigUint64(5, 1_500_000_000n, true);
    frame.set(payload, 13);
    ws.binary(frame);
    ws.sent.length = 0;
    vi.advanceTimersByTime(250);
    const beats = ws.sent.filter((s): s is Uint8Array => typeof s !== "string" && s[0] === 1);
    expect(JSON.parse(new TextDecoder().decode(beats[0].subarray(5))).seen_ns).toBe("1500000000");
  });

  it("resolves a service call from its response and rejects on serviceCallFailure", async () => {
    const { c, ws } = connected();
    const ok = c.call("/estop", { engaged: true });
    const req = ws.sent.at(-1) as Uint8Array;
    expect(req[0]).toBe(2);
    ws.binary(serviceResponse(7, 1, { ok: true, estop: true }));
    await expect(ok).resolves.toEqual({ ok: true, estop: true });
    const bad = c.call("/estop", { engaged: false });
    ws.text({ op: "serviceCallFailure", serviceId: 7, callId: 2, message: "not the controller: releasing needs the lease" });
    await expect(bad).rejects.toThrow(/not the controller/);
    await expect(c.call("/nope", {})).rejects.toThrow(/not offered/);
  });

  it("matches parameter answers and refusals to the request", async () => {
    const { c, ws } = connected();
    const ok = c.setParam("clearance_k", 5);
    const req = ws.json().at(-1) as { id: string; parameters: unknown };
    expect(req.parameters).toEqual([{ name: "clearance_k", value: 5 }]);
    ws.text({ op: "parameterValues", parameters: [{ name: "clearance_k", value: 5 }], id: req.id });
    await expect(ok).resolves.toBe(5);
    expect(c.params.get("clearance_k")).toBe(5);
    const refused = c.setParam("clearance_k", 4);
    const id = (ws.json().at(-1) as { id: string }).id;
    ws.text({ op: "status", level: 2, message: "clearance_k must be odd, got 4", id });
    await expect(refused).rejects.toThrow(/must be odd/);
    // A refusal without an id still finds the change by the parameter it names.
    const refused2 = c.setParam("max_speed_mps", 9);
    ws.text({ op: "status", level: 2, message: "max_speed_mps must be in (0, 2], got 9" });
    await expect(refused2).rejects.toThrow(/max_speed_mps/);
  });

  it("reads a replay's time range from dataStartTime/dataEndTime or from metadata", () => {
    const { c, ws } = connected();
    ws.text({ op: "serverInfo", name: "wayfaster", capabilities: ["playbackControl"], metadata: { mode: "replay", recording: "a.mcap", start_ns: "1000000000", end_ns: "21000000000" } });
    expect([c.info?.mode, c.info?.startNs, c.info?.endNs, c.info?.metadata.recording]).toEqual(["replay", 1e9, 21e9, "a.mcap"]);
    ws.text({ op: "serverInfo", name: "wayfaster", capabilities: ["playbackControl"], metadata: { mode: "replay" }, dataStartTime: { sec: 2, nsec: 0 }, dataEndTime: { sec: 3, nsec: 5 } });
    expect([c.info?.startNs, c.info?.endNs]).toEqual([2e9, 3e9 + 5]);
  });

  it("follows PlaybackState frames and sends playbackControl", () => {
    const { c, ws } = connected();
    ws.text({ op: "serverInfo", name: "wayfaster", capabilities: ["playbackControl"], metadata: { mode: "replay", start_ns: "1000000000", end_ns: "21000000000" } });
    const id = new TextEncoder().encode("pb-1");
    const b = new Uint8Array(19 + id.length);
    const v = new DataView(b.buffer);
    b[0] = 5;
    v.setUint8(1, 1);
    v.setBigUint64(2, 5_000_000_000n, true);
    v.setFloat32(10, 0.5, true);
    v.setUint32(15, id.length, true);
    b.set(id, 19);
    ws.binary(b);
    expect(c.playback).toEqual({ status: "paused", currentTimeNs: 5e9, speed: 0.5, startNs: 1e9, endNs: 21e9 });
    c.playbackControl(true, 2, 11e9);
    expect(ws.json().at(-1)).toEqual({ op: "playbackControl", playbackCommand: 0, playbackSpeed: 2, seekTime: 11e9, requestId: "pb-1" });
  });

  it("measures the round trip from pong", () => {
    const { c, ws } = connected();
    vi.advanceTimersByTime(1000);
    const ping = ws.json().find((m) => m.op === "ping") as { t: number };
    ws.text({ op: "pong", t: ping.t });
    expect(c.rttMs).not.toBeNull();
    expect(c.rttMs!).toBeGreaterThanOrEqual(0);
  });
});
