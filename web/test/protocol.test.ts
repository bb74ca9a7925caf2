// Protocol decoding: protobuf channels by their advertised FileDescriptorSet (protobufjs), the
// typed views over the decoded messages, and our additions to the Foxglove protocol.
import protobuf from "protobufjs";
import * as descriptor from "protobufjs/ext/descriptor.js";
import { describe, expect, it } from "vitest";
import { fixView, gridView, imageView, yawOfQuaternion } from "../src/messages";
import { decoderFor } from "../src/proto/decode";
import { ExtendedSocket, parsePlaybackState, playbackControlOp, type PlaybackState } from "../src/proto/extensions";
import protocolJson from "../src/protocol.json";

/** The parts of the Foxglove schemas the console reads, in protobufjs's JSON form. */
const SCHEMAS = protobuf.Root.fromJSON({
  nested: {
    google: { nested: { protobuf: { nested: { Timestamp: { fields: { seconds: { type: "int64", id: 1 }, nanos: { type: "int32", id: 2 } } } } } } },
    foxglove: {
      nested: {
        Vector2: { fields: { x: { type: "double", id: 1 }, y: { type: "double", id: 2 } } },
        Vector3: { fields: { x: { type: "double", id: 1 }, y: { type: "double", id: 2 }, z: { type: "double", id: 3 } } },
        Quaternion: { fields: { x: { type: "double", id: 1 }, y: { type: "double", id: 2 }, z: { type: "double", id: 3 }, w: { type: "double", id: 4 } } },
        Pose: { fields: { position: { type: "Vector3", id: 1 }, orientation: { type: "Quaternion", id: 2 } } },
        PackedElementField: {
          fields: { name: { type: "string", id: 1 }, offset: { type: "fixed32", id: 2 }, type: { type: "NumericType", id: 3 } },
          nested: { NumericType: { values: { UNKNOWN: 0, UINT8: 1, INT8: 2, UINT16: 3, INT16: 4, UINT32: 5, INT32: 6, FLOAT32: 7, FLOAT64: 8 } } },
        },
        Grid: {
          fields: {
            timestamp: { type: "google.protobuf.Timestamp", id: 1 },
            frame_id: { type: "string", id: 2 },
            pose: { type: "Pose", id: 3 },
            column_count: { type: "fixed32", id: 4 },
            cell_size: { type: "Vector2", id: 5 },
            row_stride: { type: "fixed32", id: 6 },
            cell_stride: { type: "fixed32", id: 7 },
            fields: { rule: "repeated", type: "PackedElementField", id: 8 },
            data: { type: "bytes", id: 9 },
          },
        },
        LocationFix: {
          fields: {
            timestamp: { type: "google.protobuf.Timestamp", id: 6 },
            frame_id: { type: "string", id: 7 },
            latitude: { type: "double", id: 1 },
            longitude: { type: "double", id: 2 },
            altitude: { type: "double", id: 3 },
            position_covariance: { rule: "repeated", type: "double", id: 4 },
          },
        },
        CompressedImage: {
          fields: { timestamp: { type: "google.protobuf.Timestamp", id: 1 }, frame_id: { type: "string", id: 4 }, data: { type: "bytes", id: 2 }, format: { type: "string", id: 3 } },
        },
      },
    },
  },
});

/** The schemas as a channel advertises them: base64 of a FileDescriptorSet. */
const SCHEMA_B64 = btoa(String.fromCharCode(...descriptor.FileDescriptorSet.encode(SCHEMAS.toDescriptor("proto3")).finish()));
const channel = (schemaName: string) => ({ id: 1, topic: "/x", encoding: "protobuf", schemaName, schema: SCHEMA_B64 });
const encode = (name: string, m: Record<string, unknown>) => SCHEMAS.lookupType(name).encode(m).finish();

describe("protobuf channels", () => {
  it("decodes a 3×2 μ/ν grid with its origin and heading", () => {
    const cols = 3,
      rows = 2;
    const data = new Uint8Array(cols * rows * 8);
    const dv = new DataView(data.buffer);
    for (let i = 0; i < cols * rows; i++) {
      dv.setFloat32(i * 8, i / 10, true);
      dv.setFloat32(i * 8 + 4, 1 - i / 10, true);
    }
    const yaw = 0.3;
    const grid = encode("foxglove.Grid", {
      timestamp: { seconds: 12, nanos: 500 },
      frame_id: "ego",
      pose: { position: { x: -2, y: -5, z: 0 }, orientation: { z: Math.sin(yaw / 2), w: Math.cos(yaw / 2) } },
      column_count: cols,
      cell_size: { x: 0.1, y: 0.1 },
      row_stride: cols * 8,
      cell_stride: 8,
      fields: [
        { name: "mu", offset: 0, type: 7 },
        { name: "nu", offset: 4, type: 7 },
      ],
      data,
    });
    const m = decoderFor(channel("foxglove.Grid"))(grid) as Record<string, unknown>;
    // 64-bit seconds come as a plain number; bytes stay bytes.
    expect(m.timestamp).toEqual({ seconds: 12, nanos: 500 });
    expect(m.data).toBeInstanceOf(Uint8Array);
    const g = gridView(m);
    expect([g.columns, g.rows, g.cellX_m, g.originX_m, g.originY_m, g.frameId]).toEqual([3, 2, 0.1, -2, -5, "ego"]);
    expect(g.originYaw_rad).toBeCloseTo(yaw);
    expect(Array.from(g.fields.get("mu")!)).toEqual(Array.from(Float32Array.from([0, 0.1, 0.2, 0.3, 0.4, 0.5])));
    expect(g.fields.get("nu")![5]).toBeCloseTo(0.5);
  });

  it("reads the light form's uint8 fields as fractions of the contract's full scale", () => {
    const full = protocolJson.map_detail.u8_full_scale;
    const grid = encode("foxglove.Grid", {
      frame_id: "world",
      column_count: 2,
      cell_size: { x: 0.2, y: 0.2 },
      row_stride: 4,
      cell_stride: 2,
      fields: [
        { name: "mu", offset: 0, type: 1 },
        { name: "nu", offset: 1, type: 1 },
      ],
      data: Uint8Array.from([0, full, 128, 51]),
    });
    const g = gridView(decoderFor(channel("foxglove.Grid"))(grid) as Record<string, unknown>);
    expect([g.columns, g.rows, g.cellX_m]).toEqual([2, 1, 0.2]);
    expect(Array.from(g.fields.get("mu")!)).toEqual([0, 128 / full].map(Math.fround));
    expect(g.fields.get("nu")![0]).toBe(1);
    expect(g.fields.get("nu")![1]).toBeCloseTo(0.2, 6);
  });

  it("rejects a grid whose strides do not fit", () => {
    expect(() => gridView({ column_count: 4, row_stride: 8, cell_stride: 4, fields: [], data: new Uint8Array(8) })).toThrow(
      /row_stride 8 is below column_count 4 × cell_stride 4/,
    );
  });

  it("decodes a LocationFix and a CompressedImage, and an empty repeated field as []", () => {
    const fix = decoderFor(channel("foxglove.LocationFix"))(encode("foxglove.LocationFix", { latitude: 40.1, longitude: -88.2, altitude: 221 })) as Record<string, unknown>;
    expect(fixView(fix)).toEqual({ lat_deg: 40.1, lon_deg: -88.2, alt_m: 221 });
    expect(fix.position_covariance).toEqual([]);
    const img = imageView(decoderFor(channel("foxglove.CompressedImage"))(encode("foxglove.CompressedImage", { data: Uint8Array.from([0xff, 0xd8]), format: "jpeg" })) as never);
    expect([img.format, Array.from(img.data)]).toEqual(["jpeg", [0xff, 0xd8]]);
  });

  it("names the problem in a truncated message and in a schema the set lacks", () => {
    const msg = encode("foxglove.CompressedImage", { format: "jpeg", frame_id: "camera" });
    expect(() => decoderFor(channel("foxglove.CompressedImage"))(msg.subarray(0, 3))).toThrow(/index out of range/);
    expect(() => decoderFor(channel("foxglove.Nope"))).toThrow(/schema foxglove\.Nope is not in its descriptor set/);
  });

  it("decodes JSON channels and refuses unknown encodings", () => {
    const dec = decoderFor({ id: 2, topic: "/mission/state", encoding: "json", schemaName: "wayfaster.MissionState", schema: "{}" });
    expect(dec(new TextEncoder().encode('{"state":"idle","estop":false}'))).toEqual({ state: "idle", estop: false });
    expect(() => decoderFor({ id: 3, topic: "/c", encoding: "cdr", schemaName: "x", schema: "" })).toThrow(/encoding cdr/);
  });

  it("turns a quaternion into a yaw", () => {
    expect(yawOfQuaternion({ x: 0, y: 0, z: Math.sin(-1), w: Math.cos(-1) })).toBeCloseTo(-2);
  });
});

function playbackFrame(op: number, status: number, requestId: string): Uint8Array {
  const id = new TextEncoder().encode(requestId);
  const b = new Uint8Array(19 + id.length);
  const v = new DataView(b.buffer);
  b[0] = op;
  v.setUint8(1, status);
  v.setBigUint64(2, 2_000_000_000n, true);
  v.setFloat32(10, 2, true);
  v.setUint8(14, 1);
  v.setUint32(15, id.length, true);
  b.set(id, 19);
  return b;
}

describe("our additions to the Foxglove protocol", () => {
  it("parses PlaybackState and says why a frame is bad", () => {
    expect(parsePlaybackState(playbackFrame(5, 1, "seek-1"))).toEqual({ status: "paused", currentTimeNs: 2e9, speed: 2, didSeek: true, requestId: "seek-1" });
    expect(() => parsePlaybackState(Uint8Array.from([5, 0, 0]))).toThrow(/3 bytes, needs at least 19/);
    expect(() => parsePlaybackState(playbackFrame(5, 9, ""))).toThrow(/unknown status 9/);
  });

  it("writes playbackControl as docs/protocol.md gives it", () => {
    expect(playbackControlOp(false, 1, "pb-1")).toEqual({ op: "playbackControl", playbackCommand: 1, playbackSpeed: 1, requestId: "pb-1" });
    expect(playbackControlOp(true, 2, "pb-2", 1.5e9 + 0.4)).toEqual({ op: "playbackControl", playbackCommand: 0, playbackSpeed: 2, requestId: "pb-2", seekTime: 1.5e9 });
  });

  it("takes pong and PlaybackState frames out of the stream and passes every other frame on", () => {
    const raw = { readyState: 1, binaryType: "blob", protocol: "foxglove.websocket.v1", onmessage: null as ((ev: { data: unknown }) => void) | null };
    const got = { pong: [] as number[], playback: [] as PlaybackState[], bad: [] as string[], passed: [] as unknown[] };
    const sock = new ExtendedSocket(raw as unknown as WebSocket, {
      pong: (t) => got.pong.push(t),
      playbackState: (s) => got.playback.push(s),
      badFrame: (m) => got.bad.push(m),
    });
    sock.onmessage = (ev) => got.passed.push(ev.data);
    const deliver = (data: unknown) => raw.onmessage!({ data });
    deliver('{"op":"pong","t":12.5}');
    deliver('{"op":"status","level":0,"message":"pong"}');
    deliver(playbackFrame(5, 0, "").buffer);
    deliver(Uint8Array.from([5, 1]).buffer);
    // Opcode 0x04 is the spec's FetchAssetResponse: passed on, not read as PlaybackState.
    const asset = Uint8Array.from([4, 0, 0, 0, 0, 0]).buffer;
    deliver(asset);
    const msg = Uint8Array.from([1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]).buffer;
    deliver(msg);
    expect(got.pong).toEqual([12.5]);
    expect(got.playback.map((s) => s.status)).toEqual(["playing"]);
    expect(got.bad).toEqual(["binary PlaybackState frame is 2 bytes, needs at least 19"]);
    expect(got.passed).toEqual(['{"op":"status","level":0,"message":"pong"}', asset, msg]);
    sock.binaryType = "arraybuffer";
    expect(raw.binaryType).toBe("arraybuffer");
  });
});
