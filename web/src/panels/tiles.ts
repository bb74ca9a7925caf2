//! Offline raster tiles for the map: a local PMTiles file or a local z/x/y tile folder.
//! Both come from the operator's own device through a file picker; nothing is fetched from the net.

import { FileSource, PMTiles, TileType } from "pmtiles";

export interface TileSource {
  name: string;
  minZoom: number;
  maxZoom: number;
  get(z: number, x: number, y: number): Promise<Blob | null>;
}

const MIME: Record<number, string> = { [TileType.Png]: "image/png", [TileType.Jpeg]: "image/jpeg", [TileType.Webp]: "image/webp", [TileType.Avif]: "image/avif" };

export async function pmtilesSource(file: File): Promise<TileSource> {
  const p = new PMTiles(new FileSource(file));
  const header = await p.getHeader();
  const mime = MIME[header.tileType];
  if (!mime) throw new Error(`${file.name}: tile type ${header.tileType} is not a raster image (vector tiles are not drawn)`);
  return {
    name: file.name,
    minZoom: header.minZoom,
    maxZoom: header.maxZoom,
    async get(z, x, y) {
      const r = await p.getZxy(z, x, y);
      return r ? new Blob([r.data], { type: mime }) : null;
    },
  };
}

/** A folder picked with `webkitdirectory`: files at …/z/x/y.png (or .jpg, .webp). */
export function folderSource(files: FileList): TileSource {
  const byKey = new Map<string, File>();
  let minZoom = 99,
    maxZoom = -1;
  for (const f of Array.from(files)) {
    const m = /(?:^|\/)(\d+)\/(\d+)\/(\d+)\.(png|jpe?g|webp)$/i.exec(f.webkitRelativePath || f.name);
    if (!m) continue;
    const z = Number(m[1]);
    byKey.set(`${z}/${m[2]}/${m[3]}`, f);
    minZoom = Math.min(minZoom, z);
    maxZoom = Math.max(maxZoom, z);
  }
  if (byKey.size === 0) throw new Error("that folder holds no z/x/y.png, .jpg or .webp tiles");
  const root = (files[0].webkitRelativePath || "tiles").split("/")[0];
  return {
    name: `${root}/ (${byKey.size} tiles)`,
    minZoom,
    maxZoom,
    async get(z, x, y) {
      return byKey.get(`${z}/${x}/${y}`) ?? null;
    },
  };
}

/** Web Mercator tile indices of a point at zoom z (fractional). */
export function lonLatToTile(lon: number, lat: number, z: number): [number, number] {
  const n = 2 ** z;
  const x = ((lon + 180) / 360) * n;
  const r = (lat * Math.PI) / 180;
  const y = ((1 - Math.log(Math.tan(r) + 1 / Math.cos(r)) / Math.PI) / 2) * n;
  return [x, y];
}

export function tileToLonLat(x: number, y: number, z: number): [number, number] {
  const n = 2 ** z;
  const lon = (x / n) * 360 - 180;
  const lat = (Math.atan(Math.sinh(Math.PI * (1 - (2 * y) / n))) * 180) / Math.PI;
  return [lon, lat];
}

/** Decoded tiles, kept to a bounded number; a missing tile is remembered as null. */
export class TileCache {
  private cache = new Map<string, ImageBitmap | null | "loading">();
  constructor(
    readonly source: TileSource,
    private onLoad: () => void,
    private limit = 256,
  ) {}

  get(z: number, x: number, y: number): ImageBitmap | null {
    const key = `${z}/${x}/${y}`;
    const v = this.cache.get(key);
    if (v === undefined) {
      this.cache.set(key, "loading");
      this.source
        .get(z, x, y)
        .then((b) => (b ? createImageBitmap(b) : null))
        .then(
          (bmp) => {
            this.cache.set(key, bmp);
            this.trim();
            this.onLoad();
          },
          () => this.cache.set(key, null),
        );
      return null;
    }
    if (v === "loading" || v === null) return null;
    // Refresh its place for the LRU.
    this.cache.delete(key);
    this.cache.set(key, v);
    return v;
  }

  private trim(): void {
    while (this.cache.size > this.limit) {
      const [k, v] = this.cache.entries().next().value as [string, ImageBitmap | null | "loading"];
      if (v && v !== "loading") v.close();
      this.cache.delete(k);
    }
  }
}
