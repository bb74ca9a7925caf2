//! Waypoint import and export: GeoJSON, GPX, KML, QGroundControl .plan and CSV (lat, lon).
//!
//! Every importer either returns a complete, validated list or throws an ImportError naming the
//! file, the format and what was wrong; the caller keeps its current waypoints on a throw.

import { child, escapeXml, findAll, parseXml, type XmlElement } from "./xml";

export interface Waypoint {
  lat_deg: number;
  lon_deg: number;
  alt_m?: number;
  name?: string;
}

export type Format = "geojson" | "gpx" | "kml" | "plan" | "csv";

export const FORMATS: { id: Format; label: string; ext: string; mime: string }[] = [
  { id: "geojson", label: "GeoJSON", ext: "geojson", mime: "application/geo+json" },
  { id: "gpx", label: "GPX route", ext: "gpx", mime: "application/gpx+xml" },
  { id: "kml", label: "KML", ext: "kml", mime: "application/vnd.google-earth.kml+xml" },
  { id: "plan", label: "QGC .plan", ext: "plan", mime: "application/json" },
  { id: "csv", label: "CSV (lat, lon)", ext: "csv", mime: "text/csv" },
];

export const MAX_WAYPOINTS = 1000;

export class ImportError extends Error {}

/** Guesses the format from the file name, then from the content. */
export function detectFormat(fileName: string, text: string): Format {
  const ext = fileName.toLowerCase().split(".").pop() ?? "";
  if (ext === "gpx") return "gpx";
  if (ext === "kml") return "kml";
  if (ext === "plan") return "plan";
  if (ext === "csv" || ext === "txt") return "csv";
  if (ext === "geojson") return "geojson";
  const head = text.trimStart().slice(0, 2000);
  if (head.startsWith("{")) return /"fileType"\s*:\s*"Plan"/.test(head) ? "plan" : "geojson";
  if (head.startsWith("<")) return /<gpx[\s>]/.test(head) ? "gpx" : "kml";
  return "csv";
}

function check(list: Waypoint[], where: string): Waypoint[] {
  if (list.length === 0) throw new ImportError(`${where}: no waypoints found`);
  if (list.length > MAX_WAYPOINTS) throw new ImportError(`${where}: ${list.length} waypoints, at most ${MAX_WAYPOINTS}`);
  list.forEach((w, i) => {
    if (!Number.isFinite(w.lat_deg) || w.lat_deg < -90 || w.lat_deg > 90) {
      throw new ImportError(`${where}: waypoint ${i + 1} has latitude ${w.lat_deg}, outside −90…90`);
    }
    if (!Number.isFinite(w.lon_deg) || w.lon_deg < -180 || w.lon_deg > 180) {
      throw new ImportError(`${where}: waypoint ${i + 1} has longitude ${w.lon_deg}, outside −180…180`);
    }
    if (w.alt_m !== undefined && !Number.isFinite(w.alt_m)) delete w.alt_m;
  });
  return list;
}

function num(s: string | undefined, what: string): number {
  const v = s === undefined || s.trim() === "" ? NaN : Number(s.trim());
  if (!Number.isFinite(v)) throw new ImportError(`${what} is "${s ?? ""}", not a number`);
  return v;
}

/** Parses a file into waypoints; throws ImportError with a clear message. */
export function importWaypoints(fileName: string, text: string, format = detectFormat(fileName, text)): Waypoint[] {
  const where = `${fileName} (${FORMATS.find((f) => f.id === format)?.label ?? format})`;
  try {
    switch (format) {
      case "geojson":
        return check(fromGeoJson(JSON.parse(text)), where);
      case "plan":
        return check(fromPlan(JSON.parse(text)), where);
      case "gpx":
        return check(fromGpx(parseXml(text)), where);
      case "kml":
        return check(fromKml(parseXml(text)), where);
      case "csv":
        return check(fromCsv(text), where);
    }
  } catch (e) {
    if (e instanceof ImportError && e.message.startsWith(where)) throw e;
    throw new ImportError(`${where}: ${(e as Error).message}`);
  }
}

export function exportWaypoints(list: Waypoint[], format: Format): string {
  switch (format) {
    case "geojson":
      return toGeoJson(list);
    case "plan":
      return toPlan(list);
    case "gpx":
      return toGpx(list);
    case "kml":
      return toKml(list);
    case "csv":
      return toCsv(list);
  }
}

// GeoJSON (RFC 7946): positions are [lon, lat, alt?]. One rule, the server's too (its test reads
// test/fixtures/geojson_waypoints_cases.json as ours does): the Point and MultiPoint features are
// the waypoints; only when there are none are the vertices of the LineStrings the waypoints. So
// /mission/geojson, which carries the waypoint Points and the driven track as a LineString, reads
// back as its waypoints. The service's own `{waypoints: [{lat_deg, lon_deg}]}` is read as well.

function position(p: unknown, what: string): Waypoint {
  if (!Array.isArray(p) || p.length < 2 || typeof p[0] !== "number" || typeof p[1] !== "number") {
    throw new ImportError(`${what} is not a [lon, lat] position`);
  }
  const w: Waypoint = { lon_deg: p[0], lat_deg: p[1] };
  if (p.length > 2 && typeof p[2] === "number") w.alt_m = p[2];
  return w;
}

type Geometry = { type?: string; coordinates?: unknown };
type Feature = { geometry?: Geometry | null; properties?: Record<string, unknown> | null };

function fromWaypointList(list: unknown): Waypoint[] {
  if (!Array.isArray(list)) throw new ImportError("`waypoints` is not a list");
  return list.map((raw, i) => {
    const w = raw as { lat_deg?: unknown; lon_deg?: unknown; alt_m?: unknown; name?: unknown } | null;
    if (typeof w?.lat_deg !== "number" || typeof w.lon_deg !== "number") throw new ImportError(`waypoint ${i + 1} needs numbers lat_deg and lon_deg`);
    const out: Waypoint = { lat_deg: w.lat_deg, lon_deg: w.lon_deg };
    if (typeof w.alt_m === "number") out.alt_m = w.alt_m;
    if (typeof w.name === "string") out.name = w.name;
    return out;
  });
}

function fromGeoJson(doc: unknown): Waypoint[] {
  if (!doc || typeof doc !== "object" || Array.isArray(doc)) throw new ImportError("not a GeoJSON object");
  const d = doc as { type?: unknown; features?: unknown; waypoints?: unknown };
  if (d.type === undefined && "waypoints" in d) return fromWaypointList(d.waypoints);
  if (typeof d.type !== "string") throw new ImportError("no GeoJSON type");
  let features: Feature[];
  if (d.type === "FeatureCollection") {
    if (!Array.isArray(d.features)) throw new ImportError("FeatureCollection without a features list");
    features = d.features as Feature[];
  } else if (d.type === "Feature") features = [d as Feature];
  else features = [{ geometry: d as Geometry }];
  const points: (Waypoint & { _index?: number })[] = [];
  // The LineStrings' positions, read only when there are no points (a track beside them is not
  // looked at).
  const lines: [unknown[], string][] = [];
  features.forEach((f, i) => {
    const g = f?.geometry;
    if (!g) return;
    const what = `feature ${i + 1}`;
    const list = (kind: string): unknown[] => {
      if (!Array.isArray(g.coordinates)) throw new ImportError(`${what}: ${kind} without coordinates`);
      return g.coordinates;
    };
    if (g.type === "Point") {
      const w: Waypoint & { _index?: number } = position(g.coordinates, what);
      const props = f.properties ?? {};
      if (typeof props.name === "string") w.name = props.name;
      if (typeof props.index === "number") w._index = props.index;
      points.push(w);
    } else if (g.type === "MultiPoint") {
      list("MultiPoint").forEach((p, j) => points.push(position(p, `${what} point ${j + 1}`)));
    } else if (g.type === "LineString") {
      lines.push([list("LineString"), what]);
    }
  });
  if (points.length === 0) return lines.flatMap(([ps, what]) => ps.map((p, j) => position(p, `${what} vertex ${j + 1}`)));
  // Points that all carry an index (as /mission/geojson's do) keep that order.
  if (points.every((p) => p._index !== undefined)) points.sort((a, b) => (a._index ?? 0) - (b._index ?? 0));
  return points.map(({ _index: _, ...w }) => w);
}

function toGeoJson(list: Waypoint[]): string {
  const pos = (w: Waypoint) => (w.alt_m === undefined ? [w.lon_deg, w.lat_deg] : [w.lon_deg, w.lat_deg, w.alt_m]);
  return JSON.stringify(
    {
      type: "FeatureCollection",
      features: list.map((w, i) => ({
        type: "Feature",
        geometry: { type: "Point", coordinates: pos(w) },
        properties: { index: i, name: w.name ?? `WP${i + 1}` },
      })),
    },
    null,
    2,
  );
}

// QGroundControl .plan (JSON). Mission items are MAVLink commands; params[4..6] are lat, lon, alt.

const NAV_WITH_POSITION = new Set([16, 17, 18, 19, 21, 31, 82]);

function fromPlan(doc: unknown): Waypoint[] {
  const d = doc as { fileType?: string; mission?: { items?: unknown[] } };
  if (d?.fileType !== "Plan") throw new ImportError(`fileType is "${String(d?.fileType)}", expected "Plan"`);
  const items = d.mission?.items;
  if (!Array.isArray(items)) throw new ImportError("mission.items is missing");
  const out: Waypoint[] = [];
  const walk = (list: unknown[]) =>
    list.forEach((raw, i) => {
      const it = raw as { type?: string; command?: number; params?: unknown[]; coordinate?: unknown[]; TransectStyleComplexItem?: { Items?: unknown[] } };
      if (it.type === "ComplexItem") {
        if (Array.isArray(it.TransectStyleComplexItem?.Items)) walk(it.TransectStyleComplexItem.Items);
        return;
      }
      if (it.type !== "SimpleItem" || !NAV_WITH_POSITION.has(Number(it.command))) return;
      const p = it.params ?? [];
      const lat = Array.isArray(it.coordinate) ? it.coordinate[0] : p[4];
      const lon = Array.isArray(it.coordinate) ? it.coordinate[1] : p[5];
      const alt = Array.isArray(it.coordinate) ? it.coordinate[2] : p[6];
      if (lat === 0 && lon === 0) return; // QGC writes 0, 0 for items that use the current position.
      const w: Waypoint = { lat_deg: num(String(lat), `item ${i + 1} latitude`), lon_deg: num(String(lon), `item ${i + 1} longitude`) };
      if (typeof alt === "number") w.alt_m = alt;
      out.push(w);
    });
  walk(items);
  return out;
}

function toPlan(list: Waypoint[]): string {
  const home = list[0] ?? { lat_deg: 0, lon_deg: 0 };
  return JSON.stringify(
    {
      fileType: "Plan",
      geoFence: { circles: [], polygons: [], version: 2 },
      groundStation: "QGroundControl",
      mission: {
        cruiseSpeed: 1,
        firmwareType: 12,
        globalPlanAltitudeMode: 1,
        hoverSpeed: 5,
        items: list.map((w, i) => ({
          AMSLAltAboveTerrain: null,
          Altitude: w.alt_m ?? 0,
          AltitudeMode: 1,
          autoContinue: true,
          command: 16,
          doJumpId: i + 1,
          frame: 3,
          params: [0, 0, 0, null, w.lat_deg, w.lon_deg, w.alt_m ?? 0],
          type: "SimpleItem",
        })),
        plannedHomePosition: [home.lat_deg, home.lon_deg, home.alt_m ?? 0],
        vehicleType: 10,
        version: 2,
      },
      rallyPoints: { points: [], version: 2 },
      version: 1,
    },
    null,
    4,
  );
}

// GPX 1.1: a route (rte/rtept) first, else waypoints (wpt), else a track (trkpt).

function gpxPoint(el: XmlElement, what: string): Waypoint {
  const w: Waypoint = { lat_deg: num(el.attrs.lat, `${what} lat`), lon_deg: num(el.attrs.lon, `${what} lon`) };
  const ele = child(el, "ele");
  if (ele && ele.text.trim()) w.alt_m = num(ele.text, `${what} ele`);
  const name = child(el, "name");
  if (name && name.text.trim()) w.name = name.text.trim();
  return w;
}

function fromGpx(doc: XmlElement): Waypoint[] {
  if (doc.name !== "gpx") throw new ImportError(`root element is <${doc.name}>, expected <gpx>`);
  for (const tag of ["rtept", "wpt", "trkpt"]) {
    const pts = findAll(doc, tag);
    if (pts.length) return pts.map((p, i) => gpxPoint(p, `<${tag}> ${i + 1}`));
  }
  return [];
}

function toGpx(list: Waypoint[]): string {
  const pts = list
    .map((w, i) => {
      const ele = w.alt_m === undefined ? "" : `<ele>${w.alt_m}</ele>`;
      return `    <rtept lat="${w.lat_deg}" lon="${w.lon_deg}">${ele}<name>${escapeXml(w.name ?? `WP${i + 1}`)}</name></rtept>`;
    })
    .join("\n");
  return `<?xml version="1.0" encoding="UTF-8"?>
<gpx version="1.1" creator="WayFASTER console" xmlns="http://www.topografix.com/GPX/1/1">
  <rte>
    <name>WayFASTER mission</name>
${pts}
  </rte>
</gpx>
`;
}

// KML: Placemarks with Points, in document order; else the first LineString.

function kmlCoords(text: string, what: string): Waypoint[] {
  return text
    .trim()
    .split(/\s+/)
    .filter(Boolean)
    .map((tuple, i) => {
      const [lon, lat, alt] = tuple.split(",");
      const w: Waypoint = { lon_deg: num(lon, `${what} tuple ${i + 1} longitude`), lat_deg: num(lat, `${what} tuple ${i + 1} latitude`) };
      if (alt !== undefined && alt.trim() !== "") w.alt_m = num(alt, `${what} tuple ${i + 1} altitude`);
      return w;
    });
}

function fromKml(doc: XmlElement): Waypoint[] {
  if (doc.name !== "kml") throw new ImportError(`root element is <${doc.name}>, expected <kml>`);
  const points: Waypoint[] = [];
  let line: Waypoint[] | null = null;
  findAll(doc, "Placemark").forEach((pm, i) => {
    const name = child(pm, "name")?.text.trim();
    for (const pt of findAll(pm, "Point")) {
      const c = child(pt, "coordinates");
      if (!c) throw new ImportError(`Placemark ${i + 1}: <Point> without <coordinates>`);
      const [w] = kmlCoords(c.text, `Placemark ${i + 1}`);
      if (!w) throw new ImportError(`Placemark ${i + 1}: empty <coordinates>`);
      if (name) w.name = name;
      points.push(w);
    }
    const ls = findAll(pm, "LineString")[0];
    const c = ls && child(ls, "coordinates");
    if (c && line === null) line = kmlCoords(c.text, `Placemark ${i + 1} LineString`);
  });
  return points.length ? points : (line ?? []);
}

function toKml(list: Waypoint[]): string {
  const coord = (w: Waypoint) => `${w.lon_deg},${w.lat_deg},${w.alt_m ?? 0}`;
  const marks = list
    .map(
      (w, i) => `    <Placemark>
      <name>${escapeXml(w.name ?? `WP${i + 1}`)}</name>
      <Point><coordinates>${coord(w)}</coordinates></Point>
    </Placemark>`,
    )
    .join("\n");
  return `<?xml version="1.0" encoding="UTF-8"?>
<kml xmlns="http://www.opengis.net/kml/2.2">
  <Document>
    <name>WayFASTER mission</name>
${marks}
  </Document>
</kml>
`;
}

// CSV: lat, lon in that order unless a header names the columns; comma, semicolon or tab.

function fromCsv(text: string): Waypoint[] {
  const lines = text.split(/\r?\n/).map((l, i) => ({ l: l.trim(), n: i + 1 })).filter((x) => x.l && !x.l.startsWith("#"));
  if (!lines.length) return [];
  const sep = [",", ";", "\t"].find((s) => lines[0].l.includes(s)) ?? ",";
  const split = (l: string) => l.split(sep).map((c) => c.trim().replace(/^"(.*)"$/, "$1"));
  let latCol = 0,
    lonCol = 1,
    altCol = -1,
    nameCol = -1;
  const head = split(lines[0].l).map((h) => h.toLowerCase());
  if (head.some((h) => /[a-z]/.test(h) && !/^[-+0-9.e]+$/.test(h))) {
    latCol = head.findIndex((h) => h === "lat" || h === "latitude" || h === "lat_deg");
    lonCol = head.findIndex((h) => h === "lon" || h === "lng" || h === "long" || h === "longitude" || h === "lon_deg");
    altCol = head.findIndex((h) => h === "alt" || h === "altitude" || h === "ele" || h === "alt_m");
    nameCol = head.findIndex((h) => h === "name");
    if (latCol < 0 || lonCol < 0) throw new ImportError(`line ${lines[0].n}: header "${lines[0].l}" names no lat and lon columns`);
    lines.shift();
  }
  return lines.map(({ l, n }) => {
    const c = split(l);
    const w: Waypoint = { lat_deg: num(c[latCol], `line ${n} latitude`), lon_deg: num(c[lonCol], `line ${n} longitude`) };
    if (altCol >= 0 && c[altCol]) w.alt_m = num(c[altCol], `line ${n} altitude`);
    if (nameCol >= 0 && c[nameCol]) w.name = c[nameCol];
    return w;
  });
}

function toCsv(list: Waypoint[]): string {
  return "lat,lon\n" + list.map((w) => `${w.lat_deg},${w.lon_deg}`).join("\n") + "\n";
}
