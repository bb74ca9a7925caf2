// WGS84 ↔ ENU: a known offset and the round trip.
import { describe, expect, it } from "vitest";
import { fromEnu, toEnu } from "../src/geo";

describe("geo", () => {
  const d = { lat_deg: 40.1142303, lon_deg: -88.2264482, alt_m: 221.4 };
  it("one arc-second of latitude is about 30.87 m north here", () => {
    const [e, n] = toEnu(d, d.lat_deg + 1 / 3600, d.lon_deg);
    expect(Math.abs(e)).toBeLessThan(1e-6);
    expect(n).toBeCloseTo(30.853, 1);
  });
  it("round-trips to well under a millimetre at 5 km", () => {
    const [lat, lon] = fromEnu(d, 3000, -4000);
    const [e, n] = toEnu(d, lat, lon);
    expect(Math.abs(e - 3000)).toBeLessThan(1e-3);
    expect(Math.abs(n + 4000)).toBeLessThan(1e-3);
  });
});
