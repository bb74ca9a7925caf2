import { describe, expect, it } from "vitest";
import { depthPosition } from "../src/panels/camera";
import { size } from "../src/panels/recordings";
import protocol from "../src/protocol.json";

describe("the depth legend", () => {
  it("places depths where the server's colour map puts them (log over the contract's range)", () => {
    const { near_m, far_m } = protocol.depth_view;
    expect(depthPosition(near_m)).toBeCloseTo(0, 9);
    expect(depthPosition(far_m)).toBeCloseTo(1, 9);
    expect(depthPosition(0.01)).toBeCloseTo(0, 9);
    expect(depthPosition(40)).toBeCloseTo(1, 9);
    // protocol::depth_view::position(1.0) in the server: ln(1/0.3) / ln(8/0.3).
    expect(depthPosition(1)).toBeCloseTo(Math.log(1 / 0.3) / Math.log(8 / 0.3), 6);
    expect(depthPosition(1)).toBeGreaterThan(0.35);
    expect(depthPosition(1)).toBeLessThan(0.38);
  });
});

describe("a recording's size", () => {
  it("reads as a person reads it", () => {
    expect(size(0)).toBe("0 B");
    expect(size(999)).toBe("999 B");
    expect(size(12_345)).toBe("12.3 kB");
    expect(size(923_388_650)).toBe("923 MB");
    expect(size(2_100_000_000)).toBe("2.1 GB");
    expect(size(Number.NaN)).toBe("—");
  });
});
