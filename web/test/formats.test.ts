// Waypoint import and export: files as other tools write them, and a round trip through each format.
import { readFileSync } from "node:fs";
import { describe, expect, it } from "vitest";
import { exportWaypoints, FORMATS, ImportError, importWaypoints, type Waypoint } from "../src/waypoints/formats";

const EXPECTED: [number, number][] = [
  [40.11434512, -88.22631177],
  [40.11451023, -88.22598114],
  [40.11472209, -88.22611842],
];

function fixture(name: string): string {
  return readFileSync(new URL(`./fixtures/${name}`, import.meta.url), "utf8");
}

/** Imports a fixture, checks it holds the three reference points, and round-trips it through every format. */
function check(name: string, extra?: (w: Waypoint[]) => void): void {
  const got = importWaypoints(name, fixture(name));
  expect(got.map((w) => [w.lat_deg, w.lon_deg])).toEqual(EXPECTED);
  extra?.(got);
  for (const f of FORMATS) {
    const text = exportWaypoints(got, f.id);
    const back = importWaypoints(`again.${f.ext}`, text);
    expect(back.map((w) => [w.lat_deg, w.lon_deg]), `round trip through ${f.id}`).toEqual(EXPECTED);
  }
}

describe("import as other tools write them", () => {
  it("reads a QGroundControl rover .plan, skipping non-navigation items", () => check("qgc-rover.plan"));
  it("reads a GPX route (rte) in preference to stray wpt", () =>
    check("basecamp-route.gpx", (w) => {
      expect(w.map((x) => x.name)).toEqual(["001", "002", "003"]);
      expect(w[0].alt_m).toBeCloseTo(221.12);
    }));
  it("reads a Google Earth KML placemark list in document order", () =>
    check("google-earth-placemarks.kml", (w) => expect(w.map((x) => x.name)).toEqual(["WP A", "WP B", "WP C <north>"])));
  it("reads geojson.io points", () => check("geojson-io.geojson"));
  it("reads a spreadsheet CSV with a header and CRLF", () => check("spreadsheet.csv"));
  it("reads a bare lat,lon CSV", () => {
    const got = importWaypoints("pts.csv", "40.1,-88.2\n40.2,-88.3\n");
    expect(got).toEqual([
      { lat_deg: 40.1, lon_deg: -88.2 },
      { lat_deg: 40.2, lon_deg: -88.3 },
    ]);
  });
  it("reads a GeoJSON LineString and the server's indexed mission points", () => {
    const line = JSON.stringify({ type: "LineString", coordinates: [[-88.2, 40.1], [-88.3, 40.2]] });
    expect(importWaypoints("l.geojson", line).length).toBe(2);
    const indexed = JSON.stringify({
      type: "FeatureCollection",
      features: [
        { type: "Feature", geometry: { type: "Point", coordinates: [-88.3, 40.2] }, properties: { index: 1, reached: false } },
        { type: "Feature", geometry: { type: "Point", coordinates: [-88.2, 40.1] }, properties: { index: 0, reached: true } },
        { type: "Feature", geometry: { type: "LineString", coordinates: [[0, 0], [1, 1]] }, properties: {} },
      ],
    });
    expect(importWaypoints("m.json", indexed).map((w) => w.lat_deg)).toEqual([40.1, 40.2]);
  });
});

describe("bad input gets a clear message", () => {
  const bad: [string, string, RegExp][] = [
    ["broken.gpx", "<gpx><rte><rtept lat='1' lon='2'></rte></gpx>", /broken\.gpx \(GPX route\): XML line 1: <\/rte> does not close <rtept>/],
    ["nolat.gpx", '<gpx><rte><rtept lon="2"/></rte></gpx>', /<rtept> 1 lat is "", not a number/],
    ["far.csv", "lat,lon\n40.1,-88.2\n95,-88.2\n", /waypoint 2 has latitude 95/],
    ["words.csv", "40.1,-88.2\nforty,-88\n", /line 2 latitude is "forty"/],
    ["empty.kml", '<kml xmlns="http://www.opengis.net/kml/2.2"><Document/></kml>', /no waypoints found/],
    ["trunc.plan", '{"fileType": "Plan", "mission": {"items": [', /trunc\.plan \(QGC \.plan\): .*JSON/],
    ["other.plan", '{"fileType": "Fence"}', /fileType is "Fence"/],
    ["x.geojson", '{"type": "FeatureCollection", "features": [{"type": "Feature", "geometry": {"type": "Point", "coordinates": [1]}}]}', /feature 1 is not a \[lon, lat\] position/],
  ];
  for (const [name, text, re] of bad) {
    it(`rejects ${name}`, () => {
      expect(() => importWaypoints(name, text)).toThrow(ImportError);
      expect(() => importWaypoints(name, text)).toThrow(re);
    });
  }
});

describe("GeoJSON waypoints: the cases the server's parser reads too", () => {
  // The Point and MultiPoint features are the waypoints; only when there are none are the
  // vertices of the LineStrings the waypoints.
  const cases = JSON.parse(fixture("geojson_waypoints_cases.json")) as { name: string; input: unknown; count?: number; error?: boolean }[];
  it("has cases of both kinds", () => {
    expect(cases.some((c) => c.error)).toBe(true);
    expect(cases.some((c) => c.count !== undefined)).toBe(true);
  });
  for (const c of cases) {
    it(c.name, () => {
      const parse = () => importWaypoints("case.geojson", JSON.stringify(c.input), "geojson");
      if (c.error) expect(parse).toThrow(ImportError);
      else expect(parse().length).toBe(c.count);
    });
  }
});
