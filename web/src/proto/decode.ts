//! Message decoding per advertised channel: JSON channels parse as JSON, protobuf channels are
//! decoded by protobufjs from the FileDescriptorSet that the channel advertises (base64 in its
//! `schema`), so no message type is compiled into the console.

import protobuf from "protobufjs/light.js";
import "protobufjs/ext/descriptor.js";
import type { Channel } from "@foxglove/ws-protocol";

export type Decoder = (payload: Uint8Array) => unknown;

/**
 * How decoded protobuf messages become plain objects for the panels: 64-bit integers as
 * numbers (exact below 2^53, which covers every timestamp we use), repeated fields as arrays
 * even when empty, `bytes` left as Uint8Array views, and absent scalars left out so that the
 * views' own defaults apply.
 */
const TO_OBJECT: protobuf.IConversionOptions = { longs: Number, arrays: true };

/** One protobufjs root per distinct descriptor set: channels of one schema share it. */
const roots = new Map<string, protobuf.Root>();
const utf8 = new TextDecoder();

function base64ToBytes(b64: string): Uint8Array {
  const bin = atob(b64);
  const out = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
  return out;
}

function rootOf(schema: string): protobuf.Root {
  let root = roots.get(schema);
  if (!root) {
    // keepCase: the panels read the proto field names (column_count, frame_id), not camelCase.
    root = protobuf.Root.fromDescriptor(base64ToBytes(schema), { keepCase: true });
    root.resolveAll();
    roots.set(schema, root);
  }
  return root;
}

/** A decoder for one advertised channel; throws with the reason when it cannot decode it. */
export function decoderFor(ch: Channel): Decoder {
  if (ch.encoding === "json") return (p) => JSON.parse(utf8.decode(p));
  if (ch.encoding === "protobuf") {
    let type: protobuf.Type;
    try {
      type = rootOf(ch.schema).lookupType(ch.schemaName);
    } catch (e) {
      throw new Error(`channel ${ch.topic}: schema ${ch.schemaName} is not in its descriptor set (${(e as Error).message})`);
    }
    return (payload) => type.toObject(type.decode(payload), TO_OBJECT);
  }
  throw new Error(`channel ${ch.topic}: encoding ${ch.encoding} is not supported`);
}
