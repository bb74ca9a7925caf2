import { describe, expect, it } from "vitest";
import { wsEndpoint } from "../src/endpoint";

describe("?ws= is limited to the page's own origin", () => {
  const page = "http://robot:8080/?token=t";
  it("takes a path or the same host", () => {
    expect(wsEndpoint("/ws", page)).toBe("/ws");
    expect(wsEndpoint("ws://robot:8080/ws", page)).toBe("/ws");
    expect(wsEndpoint("/other/ws?x=1", page)).toBe("/other/ws?x=1");
    expect(wsEndpoint("wss://robot/ws", "https://robot/")).toBe("/ws");
  });
  it("refuses another host, port or scheme", () => {
    expect(wsEndpoint("wss://elsewhere/x", page)).toBeNull();
    expect(wsEndpoint("ws://robot:9999/ws", page)).toBeNull();
    expect(wsEndpoint("//elsewhere/ws", page)).toBeNull();
    expect(wsEndpoint("ws://robot:8080/ws", "https://robot:8080/")).toBeNull();
    expect(wsEndpoint("ws://user:pw@robot:8080/ws", page)).toBeNull();
    expect(wsEndpoint("javascript:alert(1)", page)).toBeNull();
    expect(wsEndpoint(null, page)).toBeNull();
  });
});
