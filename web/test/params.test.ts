// The server's protocol table (src/protocol.json) and the parameters panel built from it: every
// parameter gets a row whose bounds, step and options are the table's.
import { describe, expect, it } from "vitest";
import { TOPICS } from "../src/client";
import { paramRows, PARAMETERS } from "../src/panels/params";
import protocol from "../src/protocol.json";

const KEYS = ["name", "type", "options", "min", "min_exclusive", "max", "step", "default", "unit", "lease", "label", "description"];

describe("protocol table", () => {
  it("has the 15 parameters of docs/protocol.md, each with only the known keys", () => {
    expect(PARAMETERS.map((p) => p.name)).toEqual([
      "clearance_k",
      "w_mu",
      "w_nu",
      "q_pos",
      "q_yaw",
      "r_v",
      "r_omega",
      "qn_pos",
      "lambda",
      "max_speed_mps",
      "camera_quality",
      "perception_mode",
      "unseen_ground",
      "bev_channel",
      "map_detail",
    ]);
    for (const p of protocol.parameters) {
      for (const k of Object.keys(p)) expect(KEYS, `${p.name}.${k}`).toContain(k);
      for (const k of ["name", "type", "default", "unit", "lease", "label", "description"]) expect(p, p.name).toHaveProperty(k);
    }
  });

  it("gives defaults inside their own ranges and options", () => {
    for (const p of PARAMETERS) {
      if (p.default === null) continue;
      if (p.options) expect(p.options, p.name).toContain(p.default);
      if (typeof p.default !== "number") continue;
      if (p.min !== undefined) expect(p.min_exclusive ? p.default > p.min : p.default >= p.min, p.name).toBe(true);
      if (p.max !== undefined) expect(p.default, p.name).toBeLessThanOrEqual(p.max);
      if (p.type === "integer") expect(Number.isInteger(p.default), p.name).toBe(true);
    }
  });

  it("names the 9 services and every topic the console subscribes to", () => {
    expect(protocol.services.map((s) => s.name).sort()).toEqual(
      ["/control/acquire", "/control/release", "/estop", "/mission/abort", "/mission/pause", "/mission/resume", "/mission/set_waypoints", "/mission/start", "/mission/use_scenario_waypoints"].sort(),
    );
    const topics = new Set(protocol.topics.map((t) => t.topic));
    for (const t of TOPICS) expect(topics, t).toContain(t);
  });
});

describe("parameters panel", () => {
  const rows = paramRows();

  it("has a row for every parameter of the table, in its order", () => {
    expect(rows.map((r) => r.spec.name)).toEqual(protocol.parameters.map((p) => p.name));
  });

  it("takes bounds, step and options from the table", () => {
    for (const r of rows) {
      const p = r.spec;
      if (p.type === "string") {
        expect([r.control, p.options?.length]).toEqual(["select", expect.any(Number)]);
        continue;
      }
      expect(r.control, p.name).not.toBe("select");
      expect([r.max, r.step], p.name).toEqual([p.max, p.step]);
      // An exclusive minimum is kept off the control: it starts one step above.
      expect(r.min, p.name).toBe(p.min_exclusive ? p.min! + p.step! : p.min);
    }
  });

  it("shows short ranges as sliders and sends integer sliders as they move", () => {
    const by = Object.fromEntries(rows.map((r) => [r.spec.name, r]));
    expect([by.clearance_k.control, by.clearance_k.live]).toEqual(["slider", true]);
    expect([by.camera_quality.control, by.camera_quality.live]).toEqual(["slider", true]);
    expect([by.max_speed_mps.control, by.max_speed_mps.live, by.max_speed_mps.min]).toEqual(["slider", false, 0.05]);
    expect([by.w_mu.control, by.lambda.control]).toEqual(["number", "number"]);
  });
});
