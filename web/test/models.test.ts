import { describe, expect, it } from "vitest";
import { errorText, keyFigures, switchBlocked, verdictBadge } from "../src/panels/models";

describe("the Models panel's switch button", () => {
  const ok = { running: "lite", inControl: true, mission: "paused", replay: false };
  it("is on with the lease and no mission running", () => {
    expect(switchBlocked("field-1", ok)).toBeNull();
    expect(switchBlocked("field-1", { ...ok, mission: null })).toBeNull();
    expect(switchBlocked("field-1", { ...ok, mission: "reached" })).toBeNull();
  });
  it("says why it is off", () => {
    expect(switchBlocked("lite", ok)).toBe("lite is running");
    expect(switchBlocked("field-1", { ...ok, inControl: false })).toMatch(/take control/);
    expect(switchBlocked("field-1", { ...ok, inControl: null })).toMatch(/take control/);
    expect(switchBlocked("field-1", { ...ok, mission: "running" })).toMatch(/mission is running: pause it/);
    expect(switchBlocked("field-1", { ...ok, replay: true })).toMatch(/replay/);
  });
});

describe("a model's row", () => {
  it("shows the verdict as a badge", () => {
    expect(verdictBadge("better")).toEqual({ text: "better", kind: "ok" });
    expect(verdictBadge("worse")).toEqual({ text: "worse", kind: "bad" });
    expect(verdictBadge("not shown")).toEqual({ text: "not shown", kind: "warn" });
    expect(verdictBadge(null)).toEqual({ text: "no card", kind: "" });
    expect(verdictBadge(null, true)).toEqual({ text: "no verdict", kind: "" });
  });
  it("shows the key figures with the interval of the difference", () => {
    expect(keyFigures({ mae: 0.07, mae_vs_truth: 0.081, diff: -0.012, lo: -0.018, hi: 0.0015 })).toBe("MAE 0.070 · vs truth 0.081 · Δ −0.012 [−0.018, +0.002]");
    expect(keyFigures({ mae: null, mae_vs_truth: null, diff: null, lo: null, hi: null })).toBe("—");
    expect(keyFigures(undefined)).toBe("—");
  });
  it("shows the server's reason for a refusal", () => {
    expect(errorText(409, JSON.stringify({ ok: false, error: "a mission is running" }))).toBe("a mission is running");
    expect(errorText(502, "<html>bad gateway</html>")).toBe("HTTP 502 <html>bad gateway</html>");
  });
});
