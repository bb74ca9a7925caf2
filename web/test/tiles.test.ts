// Web Mercator tile indices for the offline map tiles.
import { describe, expect, it } from "vitest";
import { lonLatToTile, tileToLonLat } from "../src/panels/tiles";

describe("tiles", () => {
  it("finds the z18 tile of a point and the tile's corner back", () => {
    const [x, y] = lonLatToTile(-88.2264482, 40.1142303, 18);
    expect([Math.floor(x), Math.floor(y)]).toEqual([66827, 99133]);
    const [lon, lat] = tileToLonLat(x, y, 18);
    expect(lon).toBeCloseTo(-88.2264482, 9);
    expect(lat).toBeCloseTo(40.1142303, 9);
  });
});
