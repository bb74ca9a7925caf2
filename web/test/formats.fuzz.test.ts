// A mutation fuzzer for the waypoint file formats (GeoJSON, GPX, KML, QGC .plan, CSV) with a
// fixed budget (FUZZ_CASES raises it) and a fixed seed, so a failure repeats: every exported
// list imports back as itself, and every mutated file either imports as a valid list or
// throws an ImportError naming the file, never another error and never a hang.
import { describe, expect, it } from "vitest";

import { FORMATS, ImportError, exportWaypoints, importWaypoints, type Format, type Waypoint } from "../src/waypoints/formats";

const CASES = Number(process.env.FUZZ_CASES ?? 400);

/** mulberry32: a small seeded generator. */
function rng(seed: number): () => number {
  let a = seed >>> 0;
  return () => {
    a = (a + 0x6d2b79f5) >>> 0;
    let t = a;
    t = Math.imul(t ^ (t >>> 15), t | 1);
    t ^= t + Math.imul(t ^ (t >>> 7), t | 61);
    return ((t ^ (t >>> 14)) >>> 0) / 4294967296;
  };
}

function list(r: () => number): Waypoint[] {
  const n = 1 + Math.floor(r() * 6);
  return Array.from({ length: n }, (_, i) => ({
    lat_deg: Math.round((r() * 178 - 89) * 1e7) / 1e7,
    lon_deg: Math.round((r() * 358 - 179) * 1e7) / 1e7,
    ...(r() < 0.5 ? { alt_m: Math.round(r() * 1000) / 10 } : {}),
    ...(r() < 0.3 ? { name: `wp ${i} <&"'>` } : {}),
  }));
}

const PIECES = ["<", ">", "</", "/>", "\"", "'", "&", "&amp;", "&#x41;", "<![CDATA[", "]]>", "<!--", "-->", "{", "}", "[", "]",
  ",", ":", "\n", "\r\n", "NaN", "1e999", "-", ".", "e", "0", "lat", "lon", "<rtept", "<coordinates>", "\"coordinates\"",
  "\"type\"", "\"Point\"", "\"items\"", "\"params\"", "\u0000", "\ufeff", "🙂"];

function mutate(text: string, r: () => number): string {
  let t = text;
  const edits = 1 + Math.floor(r() * 5);
  for (let k = 0; k < edits; k++) {
    const at = Math.floor(r() * (t.length + 1));
    const kind = r();
    if (kind < 0.35) {
      t = t.slice(0, at) + PIECES[Math.floor(r() * PIECES.length)] + t.slice(at);
    } else if (kind < 0.65) {
      t = t.slice(0, at) + t.slice(at + 1 + Math.floor(r() * 12));
    } else if (kind < 0.85) {
      // A digit changed, or a number made extreme.
      t = t.slice(0, at) + String(Math.floor(r() * 10)) + t.slice(at + 1);
    } else {
      const from = Math.floor(r() * t.length);
      t = t.slice(0, at) + t.slice(from, from + Math.floor(r() * 40)) + t.slice(at);
    }
  }
  return t;
}

function valid(w: Waypoint[]) {
  expect(w.length).toBeGreaterThan(0);
  for (const p of w) {
    expect(Number.isFinite(p.lat_deg) && Math.abs(p.lat_deg) <= 90).toBe(true);
    expect(Number.isFinite(p.lon_deg) && Math.abs(p.lon_deg) <= 180).toBe(true);
  }
}

describe("waypoint formats under fuzzing", () => {
  for (const { id, ext } of FORMATS) {
    it(`${id}: exports round-trip, mutations import or throw ImportError`, () => {
      const r = rng(0x5eed + id.length);
      let imported = 0;
      let refused = 0;
      const started = Date.now();
      for (let c = 0; c < CASES; c++) {
        const original = list(r);
        const text = exportWaypoints(original, id as Format);
        const back = importWaypoints(`f.${ext}`, text);
        expect(back.map((w) => [w.lat_deg, w.lon_deg])).toEqual(original.map((w) => [w.lat_deg, w.lon_deg]));
        const bad = mutate(text, r);
        const t0 = Date.now();
        try {
          valid(importWaypoints(`f.${ext}`, bad));
          imported++;
        } catch (e) {
          if (!(e instanceof ImportError)) throw new Error(`not an ImportError on ${JSON.stringify(bad)}: ${e}`);
          expect((e as Error).message.startsWith(`f.${ext} (`)).toBe(true);
          refused++;
        }
        expect(Date.now() - t0).toBeLessThan(1000);
      }
      expect(imported + refused).toBe(CASES);
      expect(Date.now() - started).toBeLessThan(30_000);
    });
  }
});
