//! WGS84 geodetic ↔ local ENU about a datum, the same convention as nav::geo.

export interface Datum {
  lat_deg: number;
  lon_deg: number;
  alt_m: number;
}

const A = 6378137.0;
const F = 1 / 298.257223563;
const E2 = F * (2 - F);
const RAD = Math.PI / 180;

function ecef(lat_deg: number, lon_deg: number, alt_m: number): [number, number, number] {
  const lat = lat_deg * RAD,
    lon = lon_deg * RAD;
  const s = Math.sin(lat),
    c = Math.cos(lat);
  const n = A / Math.sqrt(1 - E2 * s * s);
  return [(n + alt_m) * c * Math.cos(lon), (n + alt_m) * c * Math.sin(lon), (n * (1 - E2) + alt_m) * s];
}

/** The datum's ECEF origin and the sines and cosines of its latitude and longitude. */
function basis(d: Datum): { o: [number, number, number]; sl: number; cl: number; so: number; co: number } {
  const lat = d.lat_deg * RAD,
    lon = d.lon_deg * RAD;
  return { o: ecef(d.lat_deg, d.lon_deg, d.alt_m), sl: Math.sin(lat), cl: Math.cos(lat), so: Math.sin(lon), co: Math.cos(lon) };
}

/** East, north (and up) metres of a point about the datum. */
export function toEnu(d: Datum, lat_deg: number, lon_deg: number, alt_m = d.alt_m): [number, number, number] {
  const {
    o: [x0, y0, z0],
    sl,
    cl,
    so,
    co,
  } = basis(d);
  const [x, y, z] = ecef(lat_deg, lon_deg, alt_m);
  const dx = x - x0,
    dy = y - y0,
    dz = z - z0;
  const e = -so * dx + co * dy;
  const n = -sl * co * dx - sl * so * dy + cl * dz;
  const u = cl * co * dx + cl * so * dy + sl * dz;
  return [e, n, u];
}

/** The geodetic point that lies on the tangent plane at ENU (e, n, u). */
function fromEnuExact(d: Datum, e: number, n: number, u: number): [number, number] {
  const {
    o: [x0, y0, z0],
    sl,
    cl,
    so,
    co,
  } = basis(d);
  const x = x0 - so * e - sl * co * n + cl * co * u;
  const y = y0 + co * e - sl * so * n + cl * so * u;
  const z = z0 + cl * n + sl * u;
  const p = Math.hypot(x, y);
  const lon = Math.atan2(y, x);
  let lat = Math.atan2(z, p * (1 - E2));
  for (let i = 0; i < 6; i++) {
    const s = Math.sin(lat);
    const nn = A / Math.sqrt(1 - E2 * s * s);
    const h = p / Math.cos(lat) - nn;
    lat = Math.atan2(z, p * (1 - (E2 * nn) / (nn + h)));
  }
  return [lat / RAD, lon / RAD];
}

/**
 * Latitude and longitude of the ground point at ENU (e, n) whose height is the datum's: the
 * inverse of `toEnu(d, lat, lon)` as the map uses it, refined by Newton steps on the residual.
 */
export function fromEnu(d: Datum, e: number, n: number): [number, number] {
  let [lat, lon] = fromEnuExact(d, e, n, 0);
  for (let i = 0; i < 3; i++) {
    const [ge, gn] = toEnu(d, lat, lon);
    const mPerDegLat = 111132.954 - 559.822 * Math.cos(2 * lat * RAD);
    const mPerDegLon = (Math.PI / 180) * A * Math.cos(lat * RAD) / Math.sqrt(1 - E2 * Math.sin(lat * RAD) ** 2);
    lat += (n - gn) / mPerDegLat;
    lon += (e - ge) / mPerDegLon;
  }
  return [lat, lon];
}
