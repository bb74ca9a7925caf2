// Protocol decoding: binary framing, protobuf by advertised descriptors, and the typed views.
import { describe, expect, it } from "vitest";
import { decoderFor, fixView, gridView, imageView, yawOfQuaternion } from "../src/proto/foxglove";
import { DescriptorPool, T, Writer } from "../src/proto/pb";
import { encodeClientMessage, encodeServiceCall, parseBinary, parseText, responseJson, timeNs } from "../src/proto/ws";

type F = [name: string, number: number, type: number, typeName?: string, repeated?: boolean];

function message(name: string, fields: F[]): Writer {
  const w = new Writer().string(1, name);
  for (const [fname, no, type, typeName, repeated] of fields) {
    const f = new Writer().string(1, fname).uint(3, no).uint(4, repeated ? 3 : 1).uint(5, type);
    if (typeName) f.string(6, typeName);
    w.message(2, f);
  }
  return w;
}

function file(name: string, pkg: string, msgs: Writer[]): Writer {
  const w = new Writer().string(1, name).string(2, pkg);
  for (const m of msgs) w.message(4, m);
  return w;
}

/** The foxglove.Grid schema as a FileDescriptorSet, written field by field. */
function gridSchema(): Uint8Array {
  const ts = file("google/protobuf/timestamp.proto", "google.protobuf", [
    message("Timestamp", [
      ["seconds", 1, T.int64],
      ["nanos", 2, T.int32],
    ]),
  ]);
  const fox = file("foxglove/Grid.proto", "foxglove", [
    message("Vector2", [
      ["x", 1, T.double],
      ["y", 2, T.double],
    ]),
    message("Vector3", [
      ["x", 1, T.double],
      ["y", 2, T.double],
      ["z", 3, T.double],
    ]),
    message("Quaternion", [
      ["x", 1, T.double],
      ["y", 2, T.double],
      ["z", 3, T.double],
      ["w", 4, T.double],
    ]),
    message("Pose", [
      ["position", 1, T.message, ".foxglove.Vector3"],
      ["orientation", 2, T.message, ".foxglove.Quaternion"],
    ]),
    message("PackedElementField", [
      ["name", 1, T.string],
      ["offset", 2, T.fixed32],
      ["type", 3, T.enum, ".foxglove.PackedElementField.NumericType"],
    ]),
    message("Grid", [
      ["timestamp", 1, T.message, ".google.protobuf.Timestamp"],
      ["frame_id", 2, T.string],
      ["pose", 3, T.message, ".foxglove.Pose"],
      ["column_count", 4, T.fixed32],
      ["cell_size", 5, T.message, ".foxglove.Vector2"],
      ["row_stride", 6, T.fixed32],
      ["cell_stride", 7, T.fixed32],
      ["fields", 8, T.message, ".foxglove.PackedElementField", true],
      ["data", 9, T.bytes],
    ]),
    message("LocationFix", [
      ["latitude", 1, T.double],
      ["longitude", 2, T.double],
      ["altitude", 3, T.double],
      ["position_covariance", 4, T.double, undefined, true],
      ["timestamp", 6, T.message, ".google.protobuf.Timestamp"],
      ["frame_id", 7, T.string],
    ]),
    message("CompressedImage", [
      ["timestamp", 1, T.message, ".google.protobuf.Timestamp"],
      ["data", 2, T.bytes],
      ["format", 3, T.string],
      ["frame_id", 4, T.string],
    ]),
  ]);
  return new Writer().message(1, ts).message(1, fox).finish();
}

const b64 = (b: Uint8Array) => btoa(String.fromCharCode(...b));

function check<T>(got: T, want: T): void {
  expect(got).toEqual(want);
}

describe("protobuf wire", () => {
  it("decodes varints, negatives, zig-zag, packed and unknown fields", () => {
    const fd = new Writer()
      .message(
        1,
        file("t.proto", "t", [
          message("M", [
            ["a", 1, T.int64],
            ["b", 2, T.int32],
            ["c", 3, T.sint32],
            ["d", 4, T.float, undefined, true],
            ["e", 5, T.bool],
          ]),
        ]),
      )
      .finish();
    const pool = new DescriptorPool();
    pool.addFileDescriptorSet(fd);
    const floats = new Uint8Array(8);
    new DataView(floats.buffer).setFloat32(0, 1.5, true);
    new DataView(floats.buffer).setFloat32(4, -2, true);
    const msg = new Writer()
      .uint(1, 1_700_000_000_123)
      .uint(2, -5)
      .uint(3, 9) // zig-zag 9 → −5
      .bytes(4, floats)
      .uint(5, 1)
      .string(99, "ignored")
      .finish();
    check(pool.decode("t.M", msg), { a: 1_700_000_000_123, b: -5, c: -5, d: [1.5, -2], e: true });
  });

  it("names the problem in a truncated message", () => {
    const pool = new DescriptorPool();
    pool.addFileDescriptorSet(gridSchema());
    const msg = new Writer().string(2, "ego").finish();
    expect(() => pool.decode("foxglove.Grid", msg.subarray(0, 3))).toThrow(/runs past the end/);
    expect(() => pool.decode("foxglove.Nope", msg)).toThrow(/foxglove\.Nope is not in the advertised descriptors/);
  });
});

describe("foxglove messages", () => {
  const channel = (schemaName: string) => ({ id: 1, topic: "/x", encoding: "protobuf", schemaName, schema: b64(gridSchema()) });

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
    const grid = new Writer()
      .message(1, new Writer().uint(1, 12).uint(2, 500))
      .string(2, "ego")
      .message(
        3,
        new Writer()
          .message(1, new Writer().double(1, -2).double(2, -5).double(3, 0))
          .message(2, new Writer().double(3, Math.sin(yaw / 2)).double(4, Math.cos(yaw / 2))),
      )
      .fixed32(4, cols)
      .message(5, new Writer().double(1, 0.1).double(2, 0.1))
      .fixed32(6, cols * 8)
      .fixed32(7, 8)
      .message(8, new Writer().string(1, "mu").fixed32(2, 0).uint(3, 7))
      .message(8, new Writer().string(1, "nu").fixed32(2, 4).uint(3, 7))
      .bytes(9, data)
      .finish();
    const m = decoderFor(channel("foxglove.Grid"))(grid) as Record<string, unknown>;
    check(m.timestamp, { seconds: 12, nanos: 500 });
    const g = gridView(m);
    check([g.columns, g.rows, g.cellX_m, g.originX_m, g.originY_m, g.frameId], [3, 2, 0.1, -2, -5, "ego"]);
    expect(g.originYaw_rad).toBeCloseTo(yaw);
    expect(Array.from(g.fields.get("mu")!)).toEqual(Array.from(Float32Array.from([0, 0.1, 0.2, 0.3, 0.4, 0.5])));
    expect(g.fields.get("nu")![5]).toBeCloseTo(0.5);
  });

  it("rejects a grid whose strides do not fit", () => {
    expect(() => gridView({ column_count: 4, row_stride: 8, cell_stride: 4, fields: [], data: new Uint8Array(8) })).toThrow(
      /row_stride 8 is below column_count 4 × cell_stride 4/,
    );
  });

  it("decodes a LocationFix and a CompressedImage", () => {
    const fix = new Writer().double(1, 40.1).double(2, -88.2).double(3, 221).finish();
    check(fixView(decoderFor(channel("foxglove.LocationFix"))(fix) as never), { lat_deg: 40.1, lon_deg: -88.2, alt_m: 221 });
    const img = new Writer().bytes(2, Uint8Array.from([0xff, 0xd8])).string(3, "jpeg").finish();
    const v = imageView(decoderFor(channel("foxglove.CompressedImage"))(img) as never);
    check([v.format, Array.from(v.data)], ["jpeg", [0xff, 0xd8]]);
  });

  it("decodes JSON channels and refuses unknown encodings", () => {
    const dec = decoderFor({ id: 2, topic: "/mission/state", encoding: "json", schemaName: "wayfaster.MissionState", schema: "{}" });
    check(dec(new TextEncoder().encode('{"state":"idle","estop":false}')), { state: "idle", estop: false });
    expect(() => decoderFor({ id: 3, topic: "/c", encoding: "cdr", schemaName: "x", schema: "" })).toThrow(/encoding cdr/);
  });

  it("turns a quaternion into a yaw", () => {
    expect(yawOfQuaternion({ x: 0, y: 0, z: Math.sin(-1), w: Math.cos(-1) })).toBeCloseTo(-2);
  });
});

describe("framing", () => {
  function frame(op: number, build: (v: DataView) => void, len: number): Uint8Array {
    const b = new Uint8Array(len);
    b[0] = op;
    build(new DataView(b.buffer));
    return b;
  }

  it("parses MessageData and Time", () => {
    const m = frame(1, (v) => (v.setUint32(1, 7, true), v.setBigUint64(5, 123456789012n, true), v.setUint8(13, 42)), 14);
    check(parseBinary(m), { op: "messageData", subscriptionId: 7, logTimeNs: 123456789012, payload: Uint8Array.from([42]) });
    check(parseBinary(frame(2, (v) => v.setBigUint64(1, 5n, true), 9)), { op: "time", timestampNs: 5 });
    expect(() => parseBinary(Uint8Array.from([1, 0, 0]))).toThrow(/MessageData frame is 3 bytes, needs at least 13/);
    check(parseBinary(Uint8Array.from([0x7f])), null);
  });

  it("parses a ServiceCallResponse and round-trips a ServiceCallRequest", () => {
    const req = encodeServiceCall(3, 9, { engaged: true });
    expect(req[0]).toBe(2);
    const resp = Uint8Array.from(req);
    resp[0] = 3;
    const r = parseBinary(resp);
    expect(r?.op).toBe("serviceCallResponse");
    if (r?.op !== "serviceCallResponse") return;
    check([r.serviceId, r.callId, r.encoding, responseJson(r)], [3, 9, "json", { engaged: true }]);
  });

  it("parses PlaybackState under either opcode", () => {
    for (const op of [4, 5]) {
      const id = new TextEncoder().encode("seek-1");
      const b = frame(
        op,
        (v) => {
          v.setUint8(1, 1);
          v.setBigUint64(2, 2_000_000_000n, true);
          v.setFloat32(10, 2, true);
          v.setUint8(14, 1);
          v.setUint32(15, id.length, true);
        },
        19 + id.length,
      );
      b.set(id, 19);
      check(parseBinary(b), { op: "playbackState", status: "paused", currentTimeNs: 2e9, speed: 2, didSeek: true, requestId: "seek-1" });
    }
  });

  it("encodes ClientMessageData", () => {
    check(Array.from(encodeClientMessage(258, Uint8Array.from([9]))), [1, 2, 1, 0, 0, 9]);
  });

  it("parses text ops and says why a frame is bad", () => {
    check(parseText('{"op":"pong","t":1}'), { op: "pong", t: 1 });
    expect(() => parseText("{nope")).toThrow(/not JSON/);
    expect(() => parseText("[1]")).toThrow(/no string op/);
    check([timeNs({ sec: 2, nsec: 5 }), timeNs(7), timeNs(undefined)], [2_000_000_005, 7, null]);
  });
});
