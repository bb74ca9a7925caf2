// Offline map tiles: Web Mercator tile indices and reading a local PMTiles archive.
import { describe, expect, it } from "vitest";
import { zxyToTileId } from "pmtiles";
import { lonLatToTile, pmtilesSource, tileToLonLat } from "../src/panels/tiles";

describe("tiles", () => {
  it("finds the z18 tile of a point and the tile's corner back", () => {
    const [x, y] = lonLatToTile(-88.2264482, 40.1142303, 18);
    expect([Math.floor(x), Math.floor(y)]).toEqual([66827, 99133]);
    const [lon, lat] = tileToLonLat(x, y, 18);
    expect(lon).toBeCloseTo(-88.2264482, 9);
    expect(lat).toBeCloseTo(40.1142303, 9);
  });
});

/** A minimal PMTiles v3 archive with uncompressed directories: one PNG-typed tile per entry. */
function pmtilesArchive(tiles: { z: number; x: number; y: number; data: Uint8Array }[]): Uint8Array<ArrayBuffer> {
  const varint = (out: number[], v: number) => {
    while (v >= 0x80) {
      out.push((v & 0x7f) | 0x80);
      v = Math.floor(v / 128);
    }
    out.push(v);
  };
  const entries = tiles.map((t) => ({ id: zxyToTileId(t.z, t.x, t.y), data: t.data })).sort((a, b) => a.id - b.id);
  const dir: number[] = [];
  varint(dir, entries.length);
  let last = 0;
  for (const e of entries) {
    varint(dir, e.id - last);
    last = e.id;
  }
  for (const _ of entries) varint(dir, 1);
  for (const e of entries) varint(dir, e.data.length);
  let offset = 0;
  for (const e of entries) {
    varint(dir, offset + 1);
    offset += e.data.length;
  }
  const meta = new TextEncoder().encode("{}");
  const rootOff = 127,
    metaOff = rootOff + dir.length,
    dataOff = metaOff + meta.length;
  const out = new Uint8Array(dataOff + offset);
  const v = new DataView(out.buffer);
  out.set(new TextEncoder().encode("PMTiles"), 0);
  out[7] = 3;
  const u64 = (at: number, n: number) => v.setBigUint64(at, BigInt(n), true);
  u64(8, rootOff);
  u64(16, dir.length);
  u64(24, metaOff);
  u64(32, meta.length);
  u64(40, dataOff);
  u64(48, 0);
  u64(56, dataOff);
  u64(64, offset);
  u64(72, entries.length);
  u64(80, entries.length);
  u64(88, entries.length);
  out[96] = 1; // clustered
  out[97] = 1; // internal compression: none
  out[98] = 1; // tile compression: none
  out[99] = 2; // png
  out[100] = Math.min(...tiles.map((t) => t.z));
  out[101] = Math.max(...tiles.map((t) => t.z));
  out.set(dir, rootOff);
  out.set(meta, metaOff);
  let at = dataOff;
  for (const e of entries) {
    out.set(e.data, at);
    at += e.data.length;
  }
  return out;
}

describe("pmtiles", () => {
  it("reads raster tiles from a local archive and misses cleanly", async () => {
    const a = Uint8Array.from([137, 80, 78, 71, 1, 2, 3]);
    const b = Uint8Array.from([137, 80, 78, 71, 9]);
    const bytes = pmtilesArchive([
      { z: 18, x: 66827, y: 99133, data: a },
      { z: 19, x: 133654, y: 198266, data: b },
    ]);
    const src = await pmtilesSource(new File([bytes], "field.pmtiles"));
    expect([src.minZoom, src.maxZoom]).toEqual([18, 19]);
    const got = await src.get(18, 66827, 99133);
    expect(got?.type).toBe("image/png");
    expect(Array.from(new Uint8Array(await got!.arrayBuffer()))).toEqual(Array.from(a));
    expect(Array.from(new Uint8Array(await (await src.get(19, 133654, 198266))!.arrayBuffer()))).toEqual(Array.from(b));
    expect(await src.get(18, 1, 1)).toBeNull();
  });

  it("refuses vector tiles with a reason", async () => {
    const bytes = pmtilesArchive([{ z: 10, x: 1, y: 1, data: Uint8Array.from([1]) }]);
    bytes[99] = 1; // mvt
    await expect(pmtilesSource(new File([bytes], "vector.pmtiles"))).rejects.toThrow(/not a raster image/);
  });
});
