// What the console receives in Chromium: the WebSocket bytes over a window of a mission, in
// total and per topic, read from Chromium's own network events (DevTools protocol), so the
// figure is what crossed the socket, not what the page decoded.
//
// Usage: node e2e/bandwidth.mjs [--seconds 60] [--low]   (--low: the low-bandwidth mode)
// The server binary is $WAYFASTER_BIN, else ${CARGO_TARGET_DIR:-<repo>/target}/debug/wayfaster;
// web/dist must be built (`npm run build`). Prints one JSON line last.
import { spawn } from "node:child_process";
import { existsSync, mkdtempSync, rmSync } from "node:fs";
import { createServer } from "node:net";
import { tmpdir } from "node:os";
import { dirname, join, resolve } from "node:path";
import { fileURLToPath } from "node:url";
import { chromium } from "playwright-core";

const web = resolve(dirname(fileURLToPath(import.meta.url)), "..");
const repo = resolve(web, "..");
const bin = process.env.WAYFASTER_BIN || join(process.env.CARGO_TARGET_DIR || join(repo, "target"), "debug", "wayfaster");
const chromePath = process.env.CHROMIUM || "/usr/bin/chromium";
const argv = process.argv.slice(2);
const seconds = Number(argv[argv.indexOf("--seconds") + 1]) || 60;
const low = argv.includes("--low");
for (const [p, what] of [[bin, "the server binary"], [join(web, "dist", "index.html"), "web/dist"], [chromePath, "Chromium"]]) {
  if (!existsSync(p)) {
    console.error(`bandwidth: ${what} (${p}) is missing`);
    process.exit(1);
  }
}
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
async function waitFor(what, fn, timeoutMs = 30000) {
  const t0 = Date.now();
  while (Date.now() - t0 < timeoutMs) {
    try {
      const v = await fn();
      if (v) return v;
    } catch {}
    await sleep(200);
  }
  throw new Error(`timed out waiting for ${what}`);
}
const port = await new Promise((res, rej) => {
  const s = createServer();
  s.once("error", rej);
  s.listen(0, "127.0.0.1", () => {
    const { port } = s.address();
    s.close(() => res(port));
  });
});
const token = `bw${Math.random().toString(36).slice(2, 10)}`;
const work = mkdtempSync(join(tmpdir(), "wayfaster-bw-"));
const env = { ...process.env, XDG_RUNTIME_DIR: process.env.XDG_RUNTIME_DIR || "/tmp", WAYFASTER_WEB_DIR: process.env.BW_DIST || join(web, "dist") };
const server = spawn(bin, ["run", "--bind", `127.0.0.1:${port}`, "--token", token, "--no-record"], { cwd: work, env, stdio: ["ignore", "pipe", "pipe"] });
let log = "";
server.stdout.on("data", (d) => (log += d));
server.stderr.on("data", (d) => (log += d));
const userDir = mkdtempSync(join(tmpdir(), "wayfaster-bw-chrome-"));
let ctx = null;
let code = 0;
try {
  await waitFor("the server", async () => (await fetch(`http://127.0.0.1:${port}/api/health`).catch(() => null))?.ok, 90000);
  ctx = await chromium.launchPersistentContext(userDir, {
    executablePath: chromePath,
    headless: true,
    viewport: { width: 1280, height: 800 },
    args: ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking"],
  });
  const page = ctx.pages()[0] ?? (await ctx.newPage());
  const cdp = await ctx.newCDPSession(page);
  await cdp.send("Network.enable");
  // Channel id → topic (from advertise), subscription id → channel id (from subscribe).
  const topicOf = new Map();
  const channelOfSub = new Map();
  let counting = false;
  const perTopic = new Map();
  let total = 0;
  cdp.on("Network.webSocketFrameSent", ({ response }) => {
    if (response.opcode !== 1) return;
    try {
      const m = JSON.parse(response.payloadData);
      if (m.op === "subscribe") for (const s of m.subscriptions) channelOfSub.set(s.id, s.channelId);
    } catch {}
  });
  cdp.on("Network.webSocketFrameReceived", ({ response }) => {
    const bytes = response.opcode === 2 ? Buffer.from(response.payloadData, "base64") : Buffer.from(response.payloadData, "utf8");
    let key = "(text)";
    if (response.opcode === 1) {
      try {
        const m = JSON.parse(response.payloadData);
        if (m.op === "advertise") for (const c of m.channels) topicOf.set(c.id, c.topic);
        key = `(text ${m.op})`;
      } catch {}
    } else if (bytes[0] === 1 && bytes.length >= 5) key = topicOf.get(channelOfSub.get(bytes.readUInt32LE(1))) ?? "(unknown)";
    else key = `(binary op ${bytes[0]})`;
    if (!counting) return;
    total += bytes.length;
    perTopic.set(key, (perTopic.get(key) ?? 0) + bytes.length);
  });
  await page.goto(`http://127.0.0.1:${port}/?token=${token}${low ? "&lowbw=1" : ""}`);
  const state = () => page.evaluate(() => {
    const s = window.wayfaster.store;
    return { robot: s.robot && s.robot.pose, mission: s.mission, you: s.inControl() };
  });
  await waitFor("the robot state and control", async () => {
    const s = await state();
    return s.robot && s.you;
  }, 60000);
  // A loop of four waypoints ahead of the robot, clicked on the map as an operator does.
  const canvas = page.locator('[data-testid="map-canvas"]');
  await page.locator("#map input[type=checkbox]").uncheck();
  const box = await canvas.boundingBox();
  const yaw = (await state()).robot.yaw_rad;
  for (const [f, l] of [[6, 0], [12, 3], [16, 0], [12, -3]]) {
    const x = box.width / 2 + (Math.cos(yaw) * f - Math.sin(yaw) * l) * 10;
    const y = box.height / 2 - (Math.sin(yaw) * f + Math.cos(yaw) * l) * 10;
    await canvas.click({ position: { x, y } });
  }
  await waitFor("the waypoints accepted", async () => (await state()).mission?.waypoints?.length === 4, 15000);
  await page.locator('[data-testid="start"]').click();
  await waitFor("the mission to run", async () => (await state()).mission?.state === "running", 15000);
  await sleep(3000); // Past the first seconds' quality adaptation.
  counting = true;
  const t0 = Date.now();
  await sleep(seconds * 1000);
  counting = false;
  const s = (Date.now() - t0) / 1000;
  const end = await state();
  const rows = [...perTopic].sort((a, b) => b[1] - a[1]);
  console.log(`${low ? "low-bandwidth mode" : "default view"}: ${total} bytes in ${s.toFixed(1)} s = ${(total / s / 1024).toFixed(1)} KiB/s = ${((total * 8) / s / 1e6).toFixed(3)} Mbit/s (mission ${end.mission?.state})`);
  for (const [k, b] of rows) console.log(`  ${k.padEnd(18)} ${(b / s / 1024).toFixed(1).padStart(8)} KiB/s  ${((b * 8) / s / 1e3).toFixed(0).padStart(6)} kbit/s`);
  console.log(JSON.stringify({ bench: "console-bandwidth", mode: low ? "low" : "default", seconds: s, bytes: total, mbit_per_s: (total * 8) / s / 1e6, per_topic_bytes: Object.fromEntries(rows), mission: end.mission?.state }));
} catch (e) {
  console.error(`bandwidth: ${e.message}\n${log.slice(-1500)}`);
  code = 1;
} finally {
  await ctx?.close().catch(() => {});
  server.kill("SIGTERM");
  await sleep(500);
  rmSync(userDir, { recursive: true, force: true });
  rmSync(work, { recursive: true, force: true });
}
process.exit(code);
