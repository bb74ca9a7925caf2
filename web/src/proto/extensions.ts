//! The parts of our protocol (docs/protocol.md) that `@foxglove/ws-protocol`'s FoxgloveClient
//! lacks: replay's PlaybackState frame and playbackControl op, and our ping/pong.
//!
//! FoxgloveClient owns the handlers of the socket it is given and reports every frame it does
//! not know as an error (it has no PlaybackState or pong), and it offers no way to send an op of
//! our own. So the console hands it an
//! ExtendedSocket: a wrapper around a WebSocket that the console opens itself, which takes
//! PlaybackState and pong frames out before FoxgloveClient sees them and sends our ops directly.

import type { IWebSocket } from "@foxglove/ws-protocol";

export type PlaybackStatus = "playing" | "paused" | "buffering" | "ended";

export interface PlaybackState {
  status: PlaybackStatus;
  currentTimeNs: number;
  speed: number;
  didSeek: boolean;
  requestId: string | null;
}

const PLAYBACK: PlaybackStatus[] = ["playing", "paused", "buffering", "ended"];
const utf8 = new TextDecoder();

/**
 * Binary PlaybackState: `u8 op | u8 status | u64 current_time_ns | f32 speed | u8 didSeek |
 * u32 requestIdLength | requestId`, opcode 0x05 as in the Foxglove spec (0x04 there is
 * FetchAssetResponse).
 */
export function parsePlaybackState(buf: Uint8Array): PlaybackState {
  if (buf.length < 19) throw new Error(`binary PlaybackState frame is ${buf.length} bytes, needs at least 19`);
  const view = new DataView(buf.buffer, buf.byteOffset, buf.byteLength);
  const idLen = view.getUint32(15, true);
  if (buf.length < 19 + idLen) throw new Error(`binary PlaybackState frame is ${buf.length} bytes, needs ${19 + idLen}`);
  const status = PLAYBACK[buf[1]];
  if (!status) throw new Error(`PlaybackState has unknown status ${buf[1]}`);
  return {
    status,
    currentTimeNs: Number(view.getBigUint64(2, true)),
    speed: view.getFloat32(10, true),
    didSeek: buf[14] !== 0,
    requestId: idLen > 0 ? utf8.decode(buf.subarray(19, 19 + idLen)) : null,
  };
}

/** Receivers of the frames that the wrapper takes out of the stream. */
export interface ExtraHandlers {
  pong(t: number): void;
  playbackState(s: PlaybackState): void;
  /** A frame of ours that could not be read. */
  badFrame(message: string): void;
}

/**
 * The socket FoxgloveClient talks through. Handlers and sends go to the wrapped WebSocket,
 * except that incoming PlaybackState and pong frames go to `extra` instead, and that `onerror`
 * is not wired to the socket: a failed connection always ends in a close, which the console
 * handles, so FoxgloveClient's `error` event stays for frames it could not parse.
 */
export class ExtendedSocket implements IWebSocket {
  onerror: ((event: unknown) => void) | null | undefined = null;

  constructor(
    readonly raw: WebSocket,
    private readonly extra: ExtraHandlers,
  ) {}

  get binaryType(): string {
    return this.raw.binaryType;
  }
  set binaryType(t: string) {
    this.raw.binaryType = t as BinaryType;
  }
  get protocol(): string {
    return this.raw.protocol;
  }
  // Handlers are set only: FoxgloveClient assigns them once and never reads them back.
  set onopen(f: ((event: Event) => void) | null | undefined) {
    this.raw.onopen = f ?? null;
  }
  set onclose(f: ((event: CloseEvent) => void) | null | undefined) {
    this.raw.onclose = f ?? null;
  }
  set onmessage(f: ((event: MessageEvent) => void) | null | undefined) {
    this.raw.onmessage = f
      ? (ev: MessageEvent) => {
          if (!this.takeOwn(ev.data)) f(ev);
        }
      : null;
  }

  get isOpen(): boolean {
    return this.raw.readyState === WebSocket.OPEN;
  }

  send(data: string | ArrayBuffer | ArrayBufferView): void {
    this.raw.send(data as string | ArrayBuffer);
  }

  close(): void {
    this.raw.close();
  }

  /** Sends one of our text ops; false when the socket is not open. */
  sendOp(op: Record<string, unknown>): boolean {
    if (!this.isOpen) return false;
    this.raw.send(JSON.stringify(op));
    return true;
  }

  /** Handles a frame of ours and returns true; returns false for any other frame. */
  private takeOwn(data: unknown): boolean {
    if (typeof data === "string") {
      // Only pong is ours among text frames; a cheap look first spares parsing the rest twice.
      if (!data.includes('"pong"')) return false;
      let m: { op?: unknown; t?: unknown };
      try {
        m = JSON.parse(data);
      } catch {
        return false; // FoxgloveClient reports the bad JSON.
      }
      if (m.op !== "pong") return false;
      if (typeof m.t === "number") this.extra.pong(m.t);
      return true;
    }
    const buf = data instanceof ArrayBuffer ? new Uint8Array(data) : ArrayBuffer.isView(data) ? new Uint8Array(data.buffer, data.byteOffset, data.byteLength) : null;
    if (!buf || buf[0] !== 0x05) return false;
    try {
      this.extra.playbackState(parsePlaybackState(buf));
    } catch (e) {
      this.extra.badFrame((e as Error).message);
    }
    return true;
  }
}

/** `playbackControl` (replay only): play or pause at a speed, optionally seeking to a time (ns). */
export function playbackControlOp(play: boolean, speed: number, requestId: string, seekTimeNs?: number): Record<string, unknown> {
  const op: Record<string, unknown> = { op: "playbackControl", playbackCommand: play ? 0 : 1, playbackSpeed: speed, requestId };
  if (seekTimeNs !== undefined) op.seekTime = Math.round(seekTimeNs);
  return op;
}

/** Our `ping`; the server answers `pong` with the same `t`. */
export function pingOp(t: number): Record<string, unknown> {
  return { op: "ping", t };
}
