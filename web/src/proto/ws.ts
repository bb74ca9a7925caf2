//! The Foxglove WebSocket framing as docs/protocol.md states it: JSON text ops and binary ops.

export interface Channel {
  id: number;
  topic: string;
  encoding: string;
  schemaName: string;
  schema: string;
  schemaEncoding?: string;
}

export interface Service {
  id: number;
  name: string;
  type?: string;
}

export interface Param {
  name: string;
  value: unknown;
  type?: string;
}

export interface Timestamp {
  sec: number;
  nsec: number;
}

export type ServerText =
  | {
      op: "serverInfo";
      name: string;
      capabilities: string[];
      supportedEncodings?: string[];
      metadata?: Record<string, string>;
      sessionId?: string;
      dataStartTime?: Timestamp | number;
      dataEndTime?: Timestamp | number;
    }
  | { op: "advertise"; channels: Channel[] }
  | { op: "unadvertise"; channelIds: number[] }
  | { op: "status"; level: number; message: string; id?: string }
  | { op: "removeStatus"; statusIds: string[] }
  | { op: "parameterValues"; parameters: Param[]; id?: string }
  | { op: "advertiseServices"; services: Service[] }
  | { op: "unadvertiseServices"; serviceIds: number[] }
  | { op: "serviceCallFailure"; serviceId: number; callId: number; message: string }
  | { op: "pong"; t: number };

export type PlaybackStatus = "playing" | "paused" | "buffering" | "ended";

export type ServerBinary =
  | { op: "messageData"; subscriptionId: number; logTimeNs: number; payload: Uint8Array }
  | { op: "time"; timestampNs: number }
  | { op: "serviceCallResponse"; serviceId: number; callId: number; encoding: string; payload: Uint8Array }
  | {
      op: "playbackState";
      status: PlaybackStatus;
      currentTimeNs: number;
      speed: number;
      didSeek: boolean;
      requestId: string | null;
    };

const utf8 = new TextDecoder();
const utf8enc = new TextEncoder();

/** Parses a text frame; throws with a reason when it is not a JSON object with a string `op`. */
export function parseText(text: string): ServerText {
  let v: unknown;
  try {
    v = JSON.parse(text);
  } catch (e) {
    throw new Error(`text frame is not JSON: ${(e as Error).message}`);
  }
  if (typeof v !== "object" || v === null || typeof (v as { op?: unknown }).op !== "string") {
    throw new Error("text frame has no string op");
  }
  return v as ServerText;
}

function u64(view: DataView, at: number): number {
  return Number(view.getBigUint64(at, true));
}

function need(buf: Uint8Array, n: number, what: string): void {
  if (buf.length < n) throw new Error(`binary ${what} frame is ${buf.length} bytes, needs at least ${n}`);
}

const PLAYBACK: PlaybackStatus[] = ["playing", "paused", "buffering", "ended"];

/** Parses a binary frame by its opcode. Returns null for opcodes the console does not use. */
export function parseBinary(data: ArrayBuffer | Uint8Array): ServerBinary | null {
  const buf = data instanceof Uint8Array ? data : new Uint8Array(data);
  need(buf, 1, "empty");
  const view = new DataView(buf.buffer, buf.byteOffset, buf.byteLength);
  switch (buf[0]) {
    case 0x01:
      need(buf, 13, "MessageData");
      return {
        op: "messageData",
        subscriptionId: view.getUint32(1, true),
        logTimeNs: u64(view, 5),
        payload: buf.subarray(13),
      };
    case 0x02:
      need(buf, 9, "Time");
      return { op: "time", timestampNs: u64(view, 1) };
    case 0x03: {
      need(buf, 13, "ServiceCallResponse");
      const encLen = view.getUint32(9, true);
      need(buf, 13 + encLen, "ServiceCallResponse");
      return {
        op: "serviceCallResponse",
        serviceId: view.getUint32(1, true),
        callId: view.getUint32(5, true),
        encoding: utf8.decode(buf.subarray(13, 13 + encLen)),
        payload: buf.subarray(13 + encLen),
      };
    }
    // docs/protocol.md names 0x04 for PlaybackState; upstream Foxglove uses 0x05 (0x04 there is
    // FetchAssetResponse, which the console never asks for). Both decode the same.
    case 0x04:
    case 0x05: {
      need(buf, 19, "PlaybackState");
      const idLen = view.getUint32(15, true);
      need(buf, 19 + idLen, "PlaybackState");
      const status = PLAYBACK[buf[1]];
      if (!status) throw new Error(`PlaybackState has unknown status ${buf[1]}`);
      return {
        op: "playbackState",
        status,
        currentTimeNs: u64(view, 2),
        speed: view.getFloat32(10, true),
        didSeek: buf[14] !== 0,
        requestId: idLen > 0 ? utf8.decode(buf.subarray(19, 19 + idLen)) : null,
      };
    }
    default:
      return null;
  }
}

/** Binary 0x02 ServiceCallRequest with a JSON payload. */
export function encodeServiceCall(serviceId: number, callId: number, request: unknown): Uint8Array {
  const enc = utf8enc.encode("json");
  const payload = utf8enc.encode(JSON.stringify(request));
  const out = new Uint8Array(13 + enc.length + payload.length);
  const view = new DataView(out.buffer);
  out[0] = 0x02;
  view.setUint32(1, serviceId, true);
  view.setUint32(5, callId, true);
  view.setUint32(9, enc.length, true);
  out.set(enc, 13);
  out.set(payload, 13 + enc.length);
  return out;
}

/** Binary 0x01 ClientMessageData: `u8 op | u32 channelId | payload`. */
export function encodeClientMessage(channelId: number, payload: Uint8Array): Uint8Array {
  const out = new Uint8Array(5 + payload.length);
  out[0] = 0x01;
  new DataView(out.buffer).setUint32(1, channelId, true);
  out.set(payload, 5);
  return out;
}

/** Nanoseconds from a Foxglove `{sec, nsec}` or a plain nanosecond number. */
export function timeNs(t: Timestamp | number | undefined | null): number | null {
  if (t === undefined || t === null) return null;
  if (typeof t === "number") return t;
  if (typeof t.sec === "number") return t.sec * 1e9 + (t.nsec ?? 0);
  return null;
}

/** Decodes a ServiceCallResponse payload as JSON. */
export function responseJson(r: { encoding: string; payload: Uint8Array }): unknown {
  const text = utf8.decode(r.payload);
  if (r.encoding !== "json") throw new Error(`service response encoding ${r.encoding} is not json`);
  return text.length ? JSON.parse(text) : {};
}
