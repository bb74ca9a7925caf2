// The protobuf wire format and a decoder driven by the FileDescriptorSet the server advertises.
//
// Foxglove channels carry `schema` = base64 of a FileDescriptorSet, so the console decodes every
// message by field name without generated code: the descriptor says which number is which field.

/** Reads protobuf wire data from a byte view. */
export class Reader {
  pos = 0;
  constructor(
    readonly buf: Uint8Array,
    readonly end = buf.length,
  ) {}

  private view(): DataView {
    return new DataView(this.buf.buffer, this.buf.byteOffset, this.buf.byteLength);
  }

  done(): boolean {
    return this.pos >= this.end;
  }

  /** A varint as a Number (exact below 2^53, which covers every timestamp we use). */
  varint(): number {
    let result = 0;
    let scale = 1;
    for (let i = 0; i < 10; i++) {
      if (this.pos >= this.end) throw new Error(`protobuf: varint runs past the end at byte ${this.pos}`);
      const b = this.buf[this.pos++];
      result += (b & 0x7f) * scale;
      if ((b & 0x80) === 0) return result;
      scale *= 128;
    }
    throw new Error(`protobuf: varint longer than 10 bytes at byte ${this.pos}`);
  }

  /** A varint read as a signed 64-bit two's-complement value. */
  int64(): number {
    const start = this.pos;
    const v = this.varint();
    if (v >= 2 ** 63) {
      // Negative: re-read with BigInt for the exact two's complement.
      this.pos = start;
      let big = 0n;
      let shift = 0n;
      for (;;) {
        const b = this.buf[this.pos++];
        big |= BigInt(b & 0x7f) << shift;
        shift += 7n;
        if ((b & 0x80) === 0) break;
      }
      return Number(BigInt.asIntN(64, big));
    }
    return v;
  }

  int32(): number {
    return this.int64() | 0;
  }

  sint(): number {
    const v = this.varint();
    // Zig-zag: even values are non-negative.
    return v % 2 === 0 ? v / 2 : -(v + 1) / 2;
  }

  fixed32(): number {
    const v = this.view().getUint32(this.take(4), true);
    return v;
  }

  sfixed32(): number {
    return this.view().getInt32(this.take(4), true);
  }

  fixed64(): number {
    return Number(this.view().getBigUint64(this.take(8), true));
  }

  sfixed64(): number {
    return Number(this.view().getBigInt64(this.take(8), true));
  }

  float(): number {
    return this.view().getFloat32(this.take(4), true);
  }

  double(): number {
    return this.view().getFloat64(this.take(8), true);
  }

  bytes(): Uint8Array {
    const len = this.varint();
    const start = this.take(len);
    return this.buf.subarray(start, start + len);
  }

  string(): string {
    return new TextDecoder().decode(this.bytes());
  }

  /** Returns [fieldNumber, wireType]. */
  tag(): [number, number] {
    const t = this.varint();
    return [Math.floor(t / 8), t & 7];
  }

  skip(wireType: number): void {
    switch (wireType) {
      case 0:
        this.varint();
        return;
      case 1:
        this.take(8);
        return;
      case 2:
        this.take(this.varint());
        return;
      case 5:
        this.take(4);
        return;
      default:
        throw new Error(`protobuf: unsupported wire type ${wireType} at byte ${this.pos}`);
    }
  }

  private take(n: number): number {
    const start = this.pos;
    if (start + n > this.end) throw new Error(`protobuf: field of ${n} bytes runs past the end at byte ${start}`);
    this.pos += n;
    return start;
  }
}

/** Writes protobuf wire data; the tests use it to build messages and descriptors. */
export class Writer {
  private parts: number[] = [];

  varint(v: number): this {
    let n = BigInt.asUintN(64, BigInt(Math.trunc(v)));
    do {
      let b = Number(n & 0x7fn);
      n >>= 7n;
      if (n > 0n) b |= 0x80;
      this.parts.push(b);
    } while (n > 0n);
    return this;
  }

  tag(field: number, wire: number): this {
    return this.varint(field * 8 + wire);
  }

  uint(field: number, v: number): this {
    return this.tag(field, 0).varint(v);
  }

  fixed32(field: number, v: number): this {
    const b = new Uint8Array(4);
    new DataView(b.buffer).setUint32(0, v, true);
    this.tag(field, 5).parts.push(...b);
    return this;
  }

  double(field: number, v: number): this {
    const b = new Uint8Array(8);
    new DataView(b.buffer).setFloat64(0, v, true);
    this.tag(field, 1).parts.push(...b);
    return this;
  }

  float(field: number, v: number): this {
    const b = new Uint8Array(4);
    new DataView(b.buffer).setFloat32(0, v, true);
    this.tag(field, 5).parts.push(...b);
    return this;
  }

  bytes(field: number, v: Uint8Array): this {
    this.tag(field, 2).varint(v.length);
    for (const x of v) this.parts.push(x);
    return this;
  }

  string(field: number, v: string): this {
    return this.bytes(field, new TextEncoder().encode(v));
  }

  message(field: number, w: Writer): this {
    return this.bytes(field, w.finish());
  }

  finish(): Uint8Array {
    return Uint8Array.from(this.parts);
  }
}

// FieldDescriptorProto.Type values.
export const T = {
  double: 1,
  float: 2,
  int64: 3,
  uint64: 4,
  int32: 5,
  fixed64: 6,
  fixed32: 7,
  bool: 8,
  string: 9,
  group: 10,
  message: 11,
  bytes: 12,
  uint32: 13,
  enum: 14,
  sfixed32: 15,
  sfixed64: 16,
  sint32: 17,
  sint64: 18,
} as const;

export interface FieldDesc {
  name: string;
  number: number;
  repeated: boolean;
  type: number;
  typeName: string;
}

export interface MessageDesc {
  fullName: string;
  byNumber: Map<number, FieldDesc>;
}

function parseField(bytes: Uint8Array): FieldDesc {
  const r = new Reader(bytes);
  const f: FieldDesc = { name: "", number: 0, repeated: false, type: 0, typeName: "" };
  while (!r.done()) {
    const [no, wt] = r.tag();
    if (no === 1 && wt === 2) f.name = r.string();
    else if (no === 3 && wt === 0) f.number = r.varint();
    else if (no === 4 && wt === 0) f.repeated = r.varint() === 3;
    else if (no === 5 && wt === 0) f.type = r.varint();
    else if (no === 6 && wt === 2) f.typeName = r.string().replace(/^\./, "");
    else r.skip(wt);
  }
  return f;
}

function parseMessage(bytes: Uint8Array, scope: string, out: Map<string, MessageDesc>): void {
  const r = new Reader(bytes);
  let name = "";
  const fields: FieldDesc[] = [];
  const nested: Uint8Array[] = [];
  while (!r.done()) {
    const [no, wt] = r.tag();
    if (no === 1 && wt === 2) name = r.string();
    else if (no === 2 && wt === 2) fields.push(parseField(r.bytes()));
    else if (no === 3 && wt === 2) nested.push(r.bytes());
    else r.skip(wt);
  }
  const fullName = scope ? `${scope}.${name}` : name;
  out.set(fullName, { fullName, byNumber: new Map(fields.map((f) => [f.number, f])) });
  for (const n of nested) parseMessage(n, fullName, out);
}

/** Messages the server may leave out of its descriptor set because every client knows them. */
function builtins(): Map<string, MessageDesc> {
  const m = new Map<string, MessageDesc>();
  const mk = (fullName: string, fields: [string, number, number][]) =>
    m.set(fullName, {
      fullName,
      byNumber: new Map(fields.map(([name, number, type]) => [number, { name, number, type, repeated: false, typeName: "" }])),
    });
  mk("google.protobuf.Timestamp", [
    ["seconds", 1, T.int64],
    ["nanos", 2, T.int32],
  ]);
  mk("google.protobuf.Duration", [
    ["seconds", 1, T.int64],
    ["nanos", 2, T.int32],
  ]);
  return m;
}

/** All message types of one or more FileDescriptorSets, by full name without the leading dot. */
export class DescriptorPool {
  readonly messages = builtins();

  addFileDescriptorSet(bytes: Uint8Array): void {
    const set = new Reader(bytes);
    while (!set.done()) {
      const [no, wt] = set.tag();
      if (no !== 1 || wt !== 2) {
        set.skip(wt);
        continue;
      }
      const file = new Reader(set.bytes());
      let pkg = "";
      const msgs: Uint8Array[] = [];
      while (!file.done()) {
        const [fno, fwt] = file.tag();
        if (fno === 2 && fwt === 2) pkg = file.string();
        else if (fno === 4 && fwt === 2) msgs.push(file.bytes());
        else file.skip(fwt);
      }
      for (const msg of msgs) parseMessage(msg, pkg, this.messages);
    }
  }

  has(typeName: string): boolean {
    return this.messages.has(typeName);
  }

  /** Decodes `bytes` as message `typeName` into a plain object keyed by the proto field names. */
  decode(typeName: string, bytes: Uint8Array): Record<string, unknown> {
    const desc = this.messages.get(typeName);
    if (!desc) throw new Error(`protobuf: schema ${typeName} is not in the advertised descriptors`);
    const out: Record<string, unknown> = {};
    for (const f of desc.byNumber.values()) if (f.repeated) out[f.name] = [];
    const r = new Reader(bytes);
    while (!r.done()) {
      const [no, wt] = r.tag();
      const f = desc.byNumber.get(no);
      if (!f) {
        r.skip(wt);
        continue;
      }
      if (f.repeated && wt === 2 && isPackable(f.type)) {
        const len = r.varint();
        const end = r.pos + len;
        if (end > r.end) throw new Error(`protobuf: packed field ${f.name} runs past the end`);
        const packed = new Reader(r.buf, end);
        packed.pos = r.pos;
        const arr = out[f.name] as unknown[];
        while (!packed.done()) arr.push(this.scalar(packed, f.type));
        r.pos = end;
        continue;
      }
      const v = this.value(r, f, wt);
      if (f.repeated) (out[f.name] as unknown[]).push(v);
      else out[f.name] = v;
    }
    return out;
  }

  private value(r: Reader, f: FieldDesc, wt: number): unknown {
    if (f.type === T.message) return this.decode(f.typeName, r.bytes());
    if (f.type === T.bytes) return r.bytes();
    if (f.type === T.string) return r.string();
    if (f.type === T.group) throw new Error(`protobuf: groups are not supported (field ${f.name})`);
    if (wireTypeOf(f.type) !== wt) {
      throw new Error(`protobuf: field ${f.name} has wire type ${wt}, expected ${wireTypeOf(f.type)}`);
    }
    return this.scalar(r, f.type);
  }

  private scalar(r: Reader, type: number): number | boolean {
    switch (type) {
      case T.double:
        return r.double();
      case T.float:
        return r.float();
      case T.int64:
        return r.int64();
      case T.uint64:
      case T.uint32:
        return r.varint();
      case T.int32:
      case T.enum:
        return r.int32();
      case T.fixed64:
        return r.fixed64();
      case T.fixed32:
        return r.fixed32();
      case T.sfixed32:
        return r.sfixed32();
      case T.sfixed64:
        return r.sfixed64();
      case T.bool:
        return r.varint() !== 0;
      case T.sint32:
      case T.sint64:
        return r.sint();
      default:
        throw new Error(`protobuf: unknown field type ${type}`);
    }
  }
}

function isPackable(type: number): boolean {
  return type !== T.string && type !== T.bytes && type !== T.message && type !== T.group;
}

function wireTypeOf(type: number): number {
  switch (type) {
    case T.double:
    case T.fixed64:
    case T.sfixed64:
      return 1;
    case T.float:
    case T.fixed32:
    case T.sfixed32:
      return 5;
    default:
      return 0;
  }
}

export function base64ToBytes(b64: string): Uint8Array {
  const bin = atob(b64);
  const out = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
  return out;
}
