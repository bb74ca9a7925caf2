//! Typed views of the Foxglove and wayfaster messages the console draws: the decoded foxglove.Grid
//! as float channels, CompressedImage, LocationFix, and the shapes of our JSON channels.

import protocol from "./protocol.json";

type Obj = Record<string, unknown>;
const num = (v: unknown, d = 0): number => (typeof v === "number" ? v : d);
const obj = (v: unknown): Obj => (typeof v === "object" && v !== null ? (v as Obj) : {});

export interface GridView {
  columns: number;
  rows: number;
  cellX_m: number;
  cellY_m: number;
  /** The grid's (x min, y min) corner in its frame, and its rotation about z. */
  originX_m: number;
  originY_m: number;
  originYaw_rad: number;
  frameId: string;
  /** Channels by field name (e.g. mu, nu), row-major, x fastest. */
  fields: Map<string, Float32Array>;
}

// foxglove.PackedElementField.NumericType. A uint8 field of our grids is the light form the
// console asks for (`map_detail`): a fraction in steps of 1/u8_full_scale.
const U8_FULL_SCALE = protocol.map_detail.u8_full_scale;
const NUMERIC: Record<number, [number, (v: DataView, at: number) => number]> = {
  1: [1, (v, a) => v.getUint8(a) / U8_FULL_SCALE],
  2: [1, (v, a) => v.getInt8(a)],
  3: [2, (v, a) => v.getUint16(a, true)],
  4: [2, (v, a) => v.getInt16(a, true)],
  5: [4, (v, a) => v.getUint32(a, true)],
  6: [4, (v, a) => v.getInt32(a, true)],
  7: [4, (v, a) => v.getFloat32(a, true)],
  8: [8, (v, a) => v.getFloat64(a, true)],
};

export function yawOfQuaternion(q: Obj): number {
  const x = num(q.x),
    y = num(q.y),
    z = num(q.z),
    w = num(q.w, 1);
  return Math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z));
}

/** A decoded foxglove.Grid as float channels. Throws with the numbers when it is inconsistent. */
export function gridView(m: Obj): GridView {
  const columns = num(m.column_count);
  const rowStride = num(m.row_stride);
  const cellStride = num(m.cell_stride);
  const data = m.data instanceof Uint8Array ? m.data : new Uint8Array();
  if (columns <= 0 || rowStride <= 0 || cellStride <= 0) {
    throw new Error(`grid: column_count ${columns}, row_stride ${rowStride}, cell_stride ${cellStride} must be positive`);
  }
  if (rowStride < columns * cellStride) {
    throw new Error(`grid: row_stride ${rowStride} is below column_count ${columns} × cell_stride ${cellStride}`);
  }
  const rows = Math.floor(data.length / rowStride);
  const view = new DataView(data.buffer, data.byteOffset, data.byteLength);
  const fields = new Map<string, Float32Array>();
  for (const f of (m.fields as Obj[]) ?? []) {
    const spec = NUMERIC[num(f.type)];
    const offset = num(f.offset);
    if (!spec) throw new Error(`grid: field ${String(f.name)} has unknown numeric type ${num(f.type)}`);
    if (offset + spec[0] > cellStride) {
      throw new Error(`grid: field ${String(f.name)} at offset ${offset} does not fit cell_stride ${cellStride}`);
    }
    const out = new Float32Array(rows * columns);
    for (let r = 0; r < rows; r++) {
      for (let c = 0; c < columns; c++) out[r * columns + c] = spec[1](view, r * rowStride + c * cellStride + offset);
    }
    fields.set(String(f.name), out);
  }
  const pose = obj(m.pose);
  const pos = obj(pose.position);
  const cell = obj(m.cell_size);
  return {
    columns,
    rows,
    cellX_m: num(cell.x, 0.1),
    cellY_m: num(cell.y, 0.1),
    originX_m: num(pos.x),
    originY_m: num(pos.y),
    originYaw_rad: pose.orientation ? yawOfQuaternion(obj(pose.orientation)) : 0,
    frameId: String(m.frame_id ?? ""),
    fields,
  };
}

export interface ImageView {
  format: string;
  data: Uint8Array;
}

export function imageView(m: Obj): ImageView {
  return { format: String(m.format ?? ""), data: m.data instanceof Uint8Array ? m.data : new Uint8Array() };
}

export function mimeOf(format: string): string {
  const f = format.toLowerCase();
  if (f.includes("png")) return "image/png";
  if (f.includes("webp")) return "image/webp";
  return "image/jpeg";
}

export interface FixView {
  lat_deg: number;
  lon_deg: number;
  alt_m: number;
}

export function fixView(m: Obj): FixView {
  return { lat_deg: num(m.latitude), lon_deg: num(m.longitude), alt_m: num(m.altitude) };
}

/** The messages of the JSON channels, as docs/protocol.md gives them. */
export interface XY {
  x_m: number;
  y_m: number;
  yaw_rad: number;
}

export interface RobotState {
  t_ns: number;
  pose: XY;
  lat_deg: number;
  lon_deg: number;
  speed_mps: number;
  command: { v_mps: number; omega_radps: number };
  collisions: number;
  perception_mode: string;
  /** Why the learned mode is unavailable; null when it is available. */
  perception_note?: string | null;
  /** The learned mode's model (its name in the model store); null when none is loaded. */
  model?: string | null;
  datum: { lat_deg: number; lon_deg: number; alt_m: number };
}

export interface Plan {
  t_ns: number;
  command: { v_mps: number; omega_radps: number };
  best: [number, number][];
  rollouts: { w: number; xy: [number, number][] }[];
  timing_ms: number;
  stop_reason?: string | null;
  /** The disc the controller keeps clear of obstacles (the robot profile's radius). */
  footprint_radius_m?: number;
  footprint?: "clear" | "cheapest_clear" | "turn_only" | string;
}

/** `/plan/route`: the route planner's route to the active waypoint (world frame). */
export interface RoutePlan {
  t_ns: number;
  status: "planned" | "no_route" | "unavailable" | "idle" | string;
  reason?: string | null;
  waypoint_index?: number | null;
  points: [number, number][];
  expected_time_s?: number | null;
  length_m?: number | null;
  nearest_reachable?: [number, number] | null;
  replan_ms: number;
  expansions: number;
}

export interface Estimate {
  t_ns: number;
  pose: XY;
  lat_deg: number;
  lon_deg: number;
  mu: number;
  nu: number;
  dtheta_rad: number;
  quality: number;
  solve_ms: number;
  iterations: number;
  ok: boolean;
  reason?: string | null;
}

export interface MissionWaypoint {
  lat_deg: number;
  lon_deg: number;
  x_m?: number;
  y_m?: number;
  reached?: boolean;
}

export interface MissionState {
  state: "idle" | "running" | "paused" | "reached" | "failed" | "aborted";
  reason?: string | null;
  waypoints: MissionWaypoint[];
  active_index: number | null;
  distance_to_next_m: number | null;
  controller: string | null;
  estop: boolean;
}

export interface Diagnostics {
  t_ns: number;
  items: { name: string; level: number; message: string }[];
  stop_reason?: string | null;
  map_age_ms: number;
  estimate_ok: boolean;
}

/** One topic of the robot link (`/robot/link`, wayfaster.RobotLink). */
export interface LinkTopic {
  role: string;
  topic: string;
  type_name: string;
  required: boolean;
  rate_hz: number;
  age_s: number | null;
  received: number;
  dropped: number;
  refused: number;
  status: "ok" | "silent" | "stale" | "error";
  problem: string | null;
}

/** A live robot's link: per topic figures, and whether a mission may start. */
export interface RobotLink {
  t_ns: number;
  source: string;
  ready: boolean;
  missing: string[];
  hold: string | null;
  topics: LinkTopic[];
}

export interface LinkStats {
  you: string;
  controller: string | null;
  sent_bytes_per_s: number;
  dropped: Record<string, number>;
  camera_quality: number;
  camera_fps: number;
  /** ms since this client's last op reached the server (the uplink as the robot sees it). */
  uplink_age_ms?: number | null;
  /** How far the newest stamp this console echoed lies behind the server's (the downlink). */
  echo_lag_ms?: number | null;
}
