// Browser tests of the console against the real server on the sim: playwright-core drives
// Debian's Chromium headless. Each step saves a screenshot under web/artifacts/.
//
// The server binary is $WAYFASTER_BIN, else ${CARGO_TARGET_DIR:-<repo>/target}/debug/wayfaster.
import { spawn } from "node:child_process";
import { existsSync, mkdirSync, mkdtempSync, readFileSync, rmSync, writeFileSync } from "node:fs";
import { createServer } from "node:net";
import { tmpdir } from "node:os";
import { dirname, join, resolve } from "node:path";
import { fileURLToPath } from "node:url";
import { chromium } from "playwright-core";
import { png } from "./png.mjs";

const web = resolve(dirname(fileURLToPath(import.meta.url)), "..");
const repo = resolve(web, "..");
const artifacts = join(web, "artifacts");
const bin = process.env.WAYFASTER_BIN || join(process.env.CARGO_TARGET_DIR || join(repo, "target"), "debug", "wayfaster");
const chromePath = process.env.CHROMIUM || "/usr/bin/chromium";

function die(msg) {
  console.error(`e2e: ${msg}`);
  console.log("0 passed, 1 failed");
  process.exit(1);
}
if (!existsSync(bin)) die(`the server binary ${bin} is missing: run \`cargo build -p server\` first, or set WAYFASTER_BIN`);
if (!existsSync(join(web, "dist", "index.html"))) die("web/dist is missing: run `npm run build` in web/ first");
if (!existsSync(chromePath)) die(`${chromePath} is missing: apt-get install chromium`);
mkdirSync(artifacts, { recursive: true });

const freePort = () =>
  new Promise((res, rej) => {
    const s = createServer();
    s.once("error", rej);
    s.listen(0, "127.0.0.1", () => {
      const { port } = s.address();
      s.close(() => res(port));
    });
  });
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

async function waitFor(what, fn, timeoutMs = 20000, everyMs = 200) {
  if (process.env.E2E_TRACE) console.log(`  … ${what} at ${new Date().toISOString().slice(14, 23)}`);
  const t0 = Date.now();
  let last;
  while (Date.now() - t0 < timeoutMs) {
    try {
      last = await fn();
      if (last) return last;
    } catch (e) {
      last = e;
    }
    await sleep(everyMs);
  }
  throw new Error(`timed out after ${timeoutMs / 1000} s waiting for ${what}${last instanceof Error ? ` (${last.message})` : ""}`);
}

const port = await freePort();
const token = `e2e${Math.random().toString(36).slice(2, 10)}`;
const base = `http://127.0.0.1:${port}`;
// The server runs in a scratch folder, so its recordings/ do not pile up in the repository.
const work = mkdtempSync(join(tmpdir(), "wayfaster-e2e-work-"));
mkdirSync(join(work, "recordings"));
// The model store is the scratch folder's too: the suite never reads or writes the home store.
const modelStore = join(work, "model-store");
const env = { ...process.env, XDG_RUNTIME_DIR: process.env.XDG_RUNTIME_DIR || "/tmp", WAYFASTER_WEB_DIR: join(web, "dist"), WAYFASTER_MODEL_STORE: modelStore };
const FIXTURE = "e2e-fixture.mcap";
const FIXTURE_S = 20;

/** Runs a command to the end; resolves with its exit code and output. */
const run = (cmd, args, timeoutMs) =>
  new Promise((res) => {
    const p = spawn(cmd, args, { cwd: work, env, stdio: ["ignore", "pipe", "pipe"] });
    let out = "";
    p.stdout.on("data", (d) => (out += d));
    p.stderr.on("data", (d) => (out += d));
    const timer = setTimeout(() => p.kill("SIGKILL"), timeoutMs);
    p.on("exit", (code) => {
      clearTimeout(timer);
      res({ code, out });
    });
  });

/** Starts a long-running server; `exit` tells whether and how it ended. */
function startServer(cmd, args) {
  const p = spawn(cmd, args, { cwd: work, stdio: ["ignore", "pipe", "pipe"], env });
  const h = { p, log: "", exit: null };
  p.stdout.on("data", (d) => (h.log += d));
  p.stderr.on("data", (d) => (h.log += d));
  p.on("exit", (code, sig) => (h.exit = `${code ?? sig}`));
  return h;
}

async function stopServer(h) {
  if (!h || h.exit !== null) return;
  h.p.kill("SIGTERM");
  await Promise.race([new Promise((r) => h.p.once("exit", r)), sleep(5000)]);
  if (h.exit === null) h.p.kill("SIGKILL");
}

// A short headless recording to open later, when the binary can make one.
let fixtureNote = "";
const help = (await run(bin, ["--help"], 20000)).out;
const sub = /^\s+sim-record\b/m.test(help) ? ["sim-record"] : /^\s+sim\b/m.test(help) ? ["sim", "record"] : null;
if (sub) {
  const t0 = Date.now();
  const r = await run(bin, [...sub, "--duration-s", String(FIXTURE_S), "--out", join("recordings", FIXTURE)], 240000);
  fixtureNote = r.code === 0 ? `recorded ${FIXTURE} with \`wayfaster ${sub.join(" ")}\` in ${((Date.now() - t0) / 1000).toFixed(0)} s` : `\`wayfaster ${sub.join(" ")}\` failed (${r.code}): ${r.out.slice(-500)}`;
} else fixtureNote = "the binary has no sim record subcommand";
console.log(`fixture: ${fixtureNote}`);

// A drive in the original WayFASTER layout (made by the training package's fixture script),
// imported with `wayfaster import` and labelled with `wayfaster label`, to replay in the console.
const IMPORTED = "e2e-imported-labelled.mcap";
let importNote = null;
{
  const py = process.env.WAYFASTER_VENV ? join(process.env.WAYFASTER_VENV, "bin", "python") : "python3";
  const made = await run(py, [join(repo, "models/scripts/make_fixture.py"), join(work, "layout"), "--recordings", "1", "--seconds", "12"], 120000);
  if (made.code !== 0) importNote = `the layout fixture could not be made with ${py} (${made.code}): ${made.out.slice(-400)}`;
  else {
    const imp = await run(bin, ["import", join(work, "layout"), "--out", join(work, "imported.mcap")], 120000);
    if (imp.code !== 0) throw new Error(`wayfaster import failed (${imp.code}): ${imp.out.slice(-800)}`);
    const lab = await run(bin, ["label", join(work, "imported.mcap"), "--out", join("recordings", IMPORTED)], 120000);
    if (lab.code !== 0) throw new Error(`wayfaster label failed (${lab.code}): ${lab.out.slice(-800)}`);
    console.log(`imported: ${imp.out.trim().split("\n").at(-1)}`);
  }
}

// A second model in the store for the Models panel, made by `wayfaster learn` itself: the
// shipped model fine-tuned for a few seconds on the fixture drive and one more short drive (the
// tests' budget; its card's verdict is whatever the held-out drive says). `learn` first
// installs the shipped `lite`, which stays current, so the server starts on it.
const LEARNED = "field-1";
let learnNote = "";
{
  const t0 = Date.now();
  const more = join(work, "drive-2.mcap");
  const d = await run(bin, [...(sub ?? ["sim", "record"]), "--duration-s", "12", "--seed", "2", "--out", more], 240000);
  if (d.code !== 0) throw new Error(`the second drive for learn failed (${d.code}): ${d.out.slice(-800)}`);
  const args = ["learn", join("recordings", FIXTURE), more, "--from", "lite", "--out", LEARNED, "--budget-min", "0.05", "--max-eval-samples", "6", "--val-fraction", "0.5", "--work", join(work, "learn")];
  const r = await run(bin, args, 600000);
  if (r.code !== 0) throw new Error(`wayfaster learn failed (${r.code}): ${r.out.slice(-1500)}`);
  learnNote = `${r.out.trim().split("\n").filter((l) => l.startsWith("verdict:")).join("")} (learn in ${((Date.now() - t0) / 1000).toFixed(0)} s)`;
  console.log(`learned: ${learnNote}`);
}

const live = startServer(bin, ["run", "--bind", `127.0.0.1:${port}`, "--token", token]);

const userDir = mkdtempSync(join(tmpdir(), "wayfaster-e2e-"));
let ctx = null;
const results = [];

async function cleanup() {
  try {
    await ctx?.close();
  } catch {}
  await stopServer(live);
  rmSync(userDir, { recursive: true, force: true });
  rmSync(work, { recursive: true, force: true });
}

async function step(name, fn) {
  const t0 = Date.now();
  try {
    const note = await fn();
    results.push([name, "passed", note]);
    console.log(`✓ ${name} (${((Date.now() - t0) / 1000).toFixed(1)} s)${note ? ` — ${note}` : ""}`);
  } catch (e) {
    if (e && e.skip) {
      results.push([name, "skipped", e.message]);
      console.log(`- ${name}: SKIPPED — ${e.message}`);
      return;
    }
    results.push([name, "failed", e.message]);
    console.log(`✗ ${name}: ${e.message}`);
    throw e;
  }
}
const skip = (message) => Object.assign(new Error(message), { skip: true });

let page;
const shot = (name) => page.screenshot({ path: join(artifacts, `${name}.png`) });
const state = () => page.evaluate(() => {
  const s = window.wayfaster.store;
  return { robot: s.robot && { ...s.robot.pose, speed: s.robot.speed_mps }, mission: s.mission, draft: s.draft.length, dirty: s.draftDirty, note: s.draftNote, you: s.inControl(), mode: s.client.info?.mode, pb: s.client.playback };
});

try {
  await waitFor("the server to answer /api/health", async () => {
    if (live.exit !== null) throw new Error(`the server exited with ${live.exit}:\n${live.log.slice(-2000)}`);
    const r = await fetch(`${base}/api/health`).catch(() => null);
    return r && r.ok;
  }, 90000, 250);

  ctx = await chromium.launchPersistentContext(userDir, {
    executablePath: chromePath,
    headless: true,
    viewport: { width: 1280, height: 800 },
    args: ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync"],
  });
  page = ctx.pages()[0] ?? (await ctx.newPage());
  // Every uncaught exception, console error and failed request of the page fails the suite
  // (checked before the server is stopped on purpose at the end).
  const pageErrors = [];
  page.on("pageerror", (e) => pageErrors.push(`exception: ${e.message}`));
  page.on("console", (m) => m.type() === "error" && pageErrors.push(`console: ${m.text()} (${m.location()?.url ?? ""})`));
  page.on("response", (r) => r.status() >= 400 && pageErrors.push(`HTTP ${r.status()} ${r.request().method()} ${r.url().replace(/token=[^&]+/, "token=…")}`));

  await step("load the page with the token and see the BEV canvas update", async () => {
    await page.goto(`${base}/?token=${token}`);
    const bev = page.locator('[data-testid="bev-canvas"]');
    const f0 = Number(await waitFor("a first BEV frame", async () => Number(await bev.getAttribute("data-frames")) >= 1 && bev.getAttribute("data-frames"), 60000));
    const f1 = await waitFor("the BEV canvas to update", async () => {
      const f = Number(await bev.getAttribute("data-frames"));
      return f > f0 && f;
    });
    await waitFor("the robot state", async () => (await state()).robot);
    await sleep(1500);
    const bb = await bev.boundingBox();
    await page.mouse.move(bb.x + bb.width / 2, bb.y + bb.height * 0.3);
    await waitFor("the hover readout", async () => (await page.locator('[data-testid="bev-hover"]').textContent()).startsWith("μ"), 5000);
    await shot("01-loaded");
    return `BEV frames ${f0} → ${f1}`;
  });

  await step("add three waypoints by clicking the map, start, and see the robot move toward them", async () => {
    await waitFor("control of the robot", async () => (await state()).you === true, 15000);
    const canvas = page.locator('[data-testid="map-canvas"]');
    await page.locator("#map input[type=checkbox]").uncheck(); // Stop following, so the clicks land where aimed.
    const box = await canvas.boundingBox();
    const cx = box.width / 2,
      cy = box.height / 2;
    const st0 = await state();
    // 10 px per metre by default: points 5–9 m ahead of the robot's current heading, on the grid.
    const yaw = st0.robot.yaw_rad;
    const ahead = [[6, 0], [9, 3], [6, 6]].map(([f, l]) => [cx + (Math.cos(yaw) * f - Math.sin(yaw) * l) * 10, cy - (Math.sin(yaw) * f + Math.cos(yaw) * l) * 10]);
    for (const [x, y] of ahead) await canvas.click({ position: { x, y } });
    await waitFor("three waypoints in the list", async () => (await page.locator('[data-testid="waypoint-list"] li:not(.empty)').count()) === 3);
    await waitFor("the server to accept the waypoints", async () => {
      const s = await state();
      if (s.note.startsWith("not sent")) throw new Error(s.note);
      return !s.dirty && s.mission?.waypoints?.length === 3;
    }, 10000);
    await shot("02-waypoints");
    const dist = (s) => Math.hypot(s.mission.waypoints[0].x_m - s.robot.x_m, s.mission.waypoints[0].y_m - s.robot.y_m);
    const d0 = dist(await state());
    await page.locator('[data-testid="start"]').click();
    await waitFor("the mission to run", async () => (await state()).mission?.state === "running", 10000);
    const d1 = await waitFor("the robot to close 1 m on waypoint 1", async () => {
      const s = await state();
      if (["failed", "aborted"].includes(s.mission?.state)) throw new Error(`mission ${s.mission.state}: ${s.mission.reason}`);
      const d = s.mission?.active_index === 0 ? dist(s) : 0;
      return (d0 - d >= 1 || s.mission?.active_index > 0) && { d, s };
    }, 45000, 250);
    await shot("03-moving");
    // The BEV panel draws the robot and the plan where they are, not only the map: the
    // footprint's ring is on the canvas in white (or red) and the rollouts and the chosen path
    // cover pixels of colours the μ ramp (viridis) never has.
    const bev = await waitFor("the footprint and the rollouts on the BEV canvas", async () => {
      const d = await page.evaluate(() => {
        const c = document.querySelector('[data-testid="bev-canvas"]');
        const [ox, oy, r] = (c.dataset.footprint ?? "").split(",").map(Number);
        const k = c.width / c.clientWidth;
        const img = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
        const at = (x, y) => {
          const i = 4 * (Math.round(y * k) * c.width + Math.round(x * k));
          return [img[i], img[i + 1], img[i + 2]];
        };
        const white = ([r0, g0, b0]) => r0 > 200 && g0 > 200 && b0 > 200;
        const red = ([r0, g0, b0]) => r0 > 150 && r0 > g0 + 60 && r0 > b0 + 40;
        const lilac = ([r0, g0, b0]) => b0 > 180 && b0 > r0 + 40 && g0 < 160;
        let ring = 0;
        for (let a = 0; a < 72; a++) {
          const p = at(ox + r * Math.cos((a * Math.PI) / 36), oy + r * Math.sin((a * Math.PI) / 36));
          if (white(p) || red(p)) ring++;
        }
        let plan = 0;
        for (let i = 0; i < img.length; i += 4) {
          const p = [img[i], img[i + 1], img[i + 2]];
          if (red(p) || lilac(p)) plan++;
        }
        const inside = ox > 0 && oy > 0 && ox < c.clientWidth && oy < c.clientHeight;
        return { ring, plan, inside, onScreen: Number(c.dataset.planPointsOnScreen) };
      });
      return d.inside && d.ring >= 36 && d.plan >= 150 && d.onScreen > 0 && d;
    }, 10000, 250);
    return `distance to waypoint 1: ${d0.toFixed(2)} m → ${d1.d.toFixed(2)} m; BEV: footprint ring ${bev.ring}/72 px, ${bev.plan} plan pixels, ${bev.onScreen} plan points on screen`;
  });

  await step("change the clearance kernel and see it acknowledged", async () => {
    const slider = page.locator('input[data-param="clearance_k"]');
    const before = Number(await slider.inputValue());
    await slider.focus();
    await page.keyboard.press(before >= 9 ? "ArrowLeft" : "ArrowRight");
    const ack = page.locator('[data-ack="clearance_k"]');
    await waitFor("the acknowledgement", async () => {
      const s = await ack.getAttribute("data-state");
      if (s === "refused") throw new Error(await ack.textContent());
      return s === "ok";
    }, 10000);
    const after = await ack.getAttribute("data-value");
    await page.evaluate(() => document.activeElement?.blur());
    await shot("04-kernel");
    return `clearance_k ${before} → ${after}: ${await ack.textContent()}`;
  });

  await step("press e-stop and see the robot stop", async () => {
    await page.locator('[data-testid="estop"]').click();
    await waitFor("the e-stop to show engaged", async () => (await page.locator('[data-testid="estop"]').getAttribute("data-engaged")) === "true", 5000);
    const p = await waitFor("the robot to stop", async () => {
      const a = await state();
      await sleep(1000);
      const b = await state();
      const moved = Math.hypot(b.robot.x_m - a.robot.x_m, b.robot.y_m - a.robot.y_m);
      return Math.abs(b.robot.speed) < 0.05 && moved < 0.05 && { moved, speed: b.robot.speed, state: b.mission?.state };
    }, 10000, 100);
    await shot("05-estop");
    return `speed ${p.speed.toFixed(3)} m/s, moved ${p.moved.toFixed(3)} m in 1 s, mission ${p.state}`;
  });

  await step("the Models panel lists the store's models; switch the running model and see its name change", async () => {
    const row = (name) => page.locator(`#models tr[data-name="${name}"]`);
    await waitFor("both models in the Models panel", async () => (await row("lite").count()) === 1 && (await row(LEARNED).count()) === 1, 20000);
    const running = () => page.evaluate(() => window.wayfaster.store.robot?.model ?? null);
    const before = await waitFor("the running model's name in /robot/state", running, 20000);
    if (before !== "lite") throw new Error(`the console says ${before} runs; expected lite (the store's current model)`);
    const verdict = (await row(LEARNED).locator("td").nth(2).textContent()).trim();
    const figures = (await row(LEARNED).locator("td").nth(3).textContent()).trim();
    if (!["better", "worse", "not shown"].includes(verdict) || !/MAE \d\.\d{3}/.test(figures)) throw new Error(`${LEARNED}'s row: ${verdict} / ${figures}`);
    await row(LEARNED).locator('[data-testid="model-card-open"]').click();
    await waitFor("the learned model's card", async () => (await page.locator('[data-testid="model-card"]').textContent()).includes(`\`${LEARNED}\`: ${verdict}`), 10000);
    await waitFor("the training curve", async () => page.locator('[data-testid="model-curve"]').evaluate((img) => img.complete && img.naturalWidth > 100), 10000);
    const sw = row(LEARNED).locator('[data-testid="model-switch"]');
    await waitFor("Switch on (the lease held, the mission paused by the e-stop)", async () => sw.isEnabled(), 10000);
    await page.locator("#models").screenshot({ path: join(artifacts, "05b-models.png") });
    await sw.click();
    await waitFor(`the running model to become ${LEARNED}`, async () => (await running()) === LEARNED, 30000);
    await waitFor(`the panel to mark ${LEARNED} running`, async () => (await row(LEARNED).locator('[data-testid="model-running"]').count()) === 1, 10000);
    await waitFor(`the BEV panel's badge to name ${LEARNED}`, async () => (await page.locator("#bev .badge").first().textContent()).includes(`learned ${LEARNED}`), 10000);
    const title = await row(LEARNED).locator('[data-testid="model-switch"]').getAttribute("title");
    if (!(await row(LEARNED).locator('[data-testid="model-switch"]').isDisabled()) || !title.includes("is running")) throw new Error(`${LEARNED}'s Switch after the switch: ${title}`);
    const r = await fetch(`${base}/api/models?token=${token}`).then((x) => x.json());
    if (r.current !== LEARNED || r.running !== LEARNED) throw new Error(`GET /api/models after the switch: current ${r.current}, running ${r.running}`);
    await page.locator("#models").screenshot({ path: join(artifacts, "05c-models-switched.png") });
    return `${before} → ${await running()}; ${learnNote}; ${await page.locator('[data-testid="models-msg"]').textContent()}`;
  });

  await step("review the live run so far: its own recording, read up to its last chunk", async () => {
    await page.locator('[data-testid="recordings-refresh"]').click();
    const btn = page.locator('[data-testid="review-sofar"]');
    await waitFor("the review's button for the run in progress", async () => btn.isVisible(), 15000);
    await btn.click();
    const summary = page.locator('[data-testid="review-summary"]');
    const text = await waitFor("the run's story", async () => {
      const t = (await summary.textContent()) ?? "";
      if (t.startsWith("could not")) throw new Error(t);
      return / m in \d+:\d/.test(t) && t;
    }, 30000);
    const events = Number(await page.locator('[data-testid="review-timeline"]').getAttribute("data-events"));
    if (!(events >= 3)) throw new Error(`only ${events} events in the live run's story`);
    return `${text.slice(0, 90)}…; ${events} events`;
  });

  await step("offline map tiles from a tile folder on the device", async () => {
    // A z/x/y folder of made-up tiles around the robot: fields in two greens with a grid.
    const { datum, robot } = await page.evaluate(() => ({ datum: window.wayfaster.store.datum, robot: window.wayfaster.store.robot }));
    if (!datum) throw new Error("no datum yet");
    const dir = join(userDir, "tiles");
    let n = 0;
    for (const z of [19, 20]) {
      const k = 2 ** z;
      const x0 = ((robot.lon_deg + 180) / 360) * k;
      const r = (robot.lat_deg * Math.PI) / 180;
      const y0 = ((1 - Math.log(Math.tan(r) + 1 / Math.cos(r)) / Math.PI) / 2) * k;
      for (let tx = Math.floor(x0) - 3; tx <= Math.floor(x0) + 3; tx++) {
        for (let ty = Math.floor(y0) - 3; ty <= Math.floor(y0) + 3; ty++) {
          mkdirSync(join(dir, String(z), String(tx)), { recursive: true });
          const shade = (tx + ty) % 2 ? 0 : 18;
          writeFileSync(join(dir, String(z), String(tx), `${ty}.png`), png(256, 256, (x, y) => (x < 2 || y < 2 ? [200, 190, 120] : [70 + shade, 110 + shade, 60])));
          n++;
        }
      }
    }
    await page.locator("#map input[webkitdirectory]").setInputFiles(dir);
    await waitFor("the map to name the tile folder", async () => (await page.locator("#map .badge").textContent()).includes("tiles"), 10000);
    await sleep(1000);
    await shot("06-tiles");
    return `${n} tiles; map badge: ${await page.locator("#map .badge").textContent()}`;
  });

  await step("a bad waypoint file gets a clear message and the waypoints stay; export round-trips", async () => {
    const before = await state();
    await page.locator('[data-testid="import-file"]').setInputFiles({ name: "broken.gpx", mimeType: "application/gpx+xml", buffer: Buffer.from('<gpx><rte><rtept lat="40.1" lon="-88.2"></rte></gpx>') });
    const note = page.locator('[data-testid="waypoint-note"]');
    await waitFor("the import error", async () => (await note.textContent()).includes("import failed"), 5000);
    const after = await state();
    if (after.draft !== before.draft || after.draft !== 3) throw new Error(`waypoints changed from ${before.draft} to ${after.draft}`);
    await shot("07-bad-import");
    await page.locator('[data-testid="export-format"]').selectOption("kml");
    const [dl] = await Promise.all([page.waitForEvent("download"), page.locator('[data-testid="export"]').click()]);
    const kml = await (await import("node:fs/promises")).readFile(await dl.path(), "utf8");
    const marks = (kml.match(/<Placemark>/g) ?? []).length;
    if (marks !== 3) throw new Error(`the exported KML has ${marks} placemarks`);
    return `${await note.textContent()} · exported ${dl.suggestedFilename()} with ${marks} placemarks`;
  });

  let reviewNote = "";
  await step("open a recording and seek in it, and review the mission", async () => {
    // The live server opens the recording in place (POST /api/replay): this page keeps its
    // connection and gets the recording's channels and the playback controls.
    await page.locator('[data-testid="recordings-refresh"]').click();
    const rows = page.locator('[data-testid="recordings-table"] tbody tr');
    const note = page.locator("#recordings .note");
    const listed = await waitFor("a recording in the list", async () => (await rows.count()) > 0, 10000).catch(() => false);
    if (!listed) {
      const text = (await note.textContent()) || "GET /api/recordings is an empty list";
      throw new Error(`no recording to open: ${text}; ${fixtureNote}`);
    }
    let row = page.locator(`[data-testid="recordings-table"] tbody tr[data-name="${FIXTURE}"]`);
    if ((await row.count()) === 0) row = rows.filter({ hasNot: page.locator("td.recording") });
    const name = await row.first().getAttribute("data-name");
    // The row offers the file as a download with its size shown first; the link streams it.
    const dlLink = row.first().locator('[data-testid="recording-download"]');
    const dlText = await dlLink.textContent();
    const listedSize = (await (await fetch(`${base}/api/recordings?token=${token}`)).json()).find((r) => r.name === name)?.size_bytes;
    const got = await fetch(await dlLink.getAttribute("href"));
    const len = Number(got.headers.get("content-length"));
    await got.body?.cancel();
    if (!got.ok || len !== listedSize || !/^⬇ [\d.]+ [kMG]?B$/.test(dlText)) throw new Error(`download link ${dlText}: HTTP ${got.status}, ${len} bytes against ${listedSize} listed`);
    // "Export to Rerun" downloads the recording as an .rrd (Rerun's stream header "RRF2").
    const rrLink = row.first().locator('[data-testid="recording-rerun"]');
    const rr = await fetch(await rrLink.getAttribute("href"));
    const rrHead = new Uint8Array(await rr.arrayBuffer()).slice(0, 4);
    if (!rr.ok || String.fromCharCode(...rrHead) !== "RRF2" || !(await rrLink.getAttribute("download"))?.endsWith(".rrd")) throw new Error(`Export to Rerun: HTTP ${rr.status}, starts ${[...rrHead]}`);
    // Count new sockets from here on: the switch must not open one.
    await page.evaluate(() => {
      const W = window.WebSocket;
      window.__newSockets = 0;
      window.WebSocket = class extends W {
        constructor(...a) {
          super(...a);
          window.__newSockets++;
        }
      };
    });
    await row.first().locator("button").click();
    const pstate = () => page.evaluate(() => ({ mode: window.wayfaster.store.client.info?.mode, pb: window.wayfaster.store.client.playback, state: window.wayfaster.store.client.state }));
    await waitFor("replay mode and a playback state", async () => {
      const s = await pstate();
      const text = (await note.textContent()) ?? "";
      if (/could not open/.test(text)) throw new Error(text);
      return s.mode === "replay" && s.pb;
    }, 20000);
    // Pause first, so the seek lands and stays.
    if ((await pstate()).pb.status === "playing") await page.locator('[data-testid="replay-play"]').click();
    await waitFor("paused playback", async () => (await pstate()).pb.status !== "playing", 10000);
    const seek = page.locator('[data-testid="replay-seek"]');
    await seek.evaluate((el) => {
      el.value = "500";
      el.dispatchEvent(new Event("input", { bubbles: true }));
      el.dispatchEvent(new Event("change", { bubbles: true }));
    });
    const t = await waitFor("the playback time to reach the middle", async () => {
      const frac = await page.evaluate(() => {
        const c = window.wayfaster.store.client;
        const [t, t0, t1] = [c.playback?.currentTimeNs, c.info?.startNs, c.info?.endNs].map((x) => (x === null || x === undefined ? NaN : Number(x)));
        return (t - t0) / (t1 - t0);
      });
      return Math.abs(frac - 0.5) <= 0.04 && Math.abs(Number(await seek.inputValue()) - 500) <= 40 && (await page.locator('[data-testid="replay-time"]').textContent());
    }, 15000);
    await sleep(800);
    await page.screenshot({ path: join(artifacts, "08-replay-seek.png") });

    // The mission review: the whole mission's timeline with its events; a click on an event
    // seeks the replay there (the camera redraws); the report button downloads the HTML page,
    // whose summary is the server's JSON report of the same file.
    const review = page.locator("#review");
    const timeline = page.locator('[data-testid="review-timeline"]');
    const events = Number(await waitFor("the review's timeline with events", async () => (await review.isVisible()) && Number(await timeline.getAttribute("data-events")) > 0 && timeline.getAttribute("data-events"), 30000));
    const duration = Number(await timeline.getAttribute("data-duration"));
    if (!(duration > 10)) throw new Error(`the timeline covers ${duration} s of a ${FIXTURE_S} s recording`);
    const frames0 = Number(await page.locator('[data-testid="cam-colour"]').getAttribute("data-frames"));
    const first = page.locator('[data-testid="review-events"] li').first();
    const eventText = await first.textContent();
    await first.click();
    const cursor = await waitFor("the replay to seek to the event", async () => {
      const c = Number(await timeline.getAttribute("data-cursor-s"));
      return Number.isFinite(c) && c < 0.15 * duration && c;
    }, 15000);
    await waitFor("the camera to redraw at the event", async () => Number(await page.locator('[data-testid="cam-colour"]').getAttribute("data-frames")) > frames0, 15000);
    // A click on the timeline at 75 % seeks there too.
    const tb = await timeline.boundingBox();
    await timeline.click({ position: { x: 8 + 0.75 * (tb.width - 16), y: tb.height / 2 } });
    const later = await waitFor("the replay to seek to 75 %", async () => {
      const c = Number(await timeline.getAttribute("data-cursor-s"));
      return Math.abs(c / duration - 0.75) < 0.08 && c;
    }, 15000);
    // Zoomed in, the shown range downloads as a recording of its own.
    await timeline.hover({ position: { x: tb.width / 2, y: tb.height / 2 } });
    for (let i = 0; i < 4; i++) await page.mouse.wheel(0, -200);
    const range = page.locator('[data-testid="review-range"]');
    await waitFor("the range download", async () => range.isVisible(), 10000);
    const rangeText = await range.textContent();
    const clipResp = await fetch(await range.getAttribute("href"));
    const clipBytes = new Uint8Array(await clipResp.arrayBuffer());
    if (!clipResp.ok || clipBytes.length < 100 || clipBytes[0] !== 0x89 || String.fromCharCode(...clipBytes.slice(1, 5)) !== "MCAP") {
      throw new Error(`range download ${rangeText}: HTTP ${clipResp.status}, ${clipBytes.length} bytes, not an MCAP file`);
    }
    await review.scrollIntoViewIfNeeded();
    await review.screenshot({ path: join(artifacts, "08b-review.png") });
    const [dl] = await Promise.all([page.waitForEvent("download", { timeout: 30000 }), page.locator('[data-testid="review-report"]').click()]);
    const reportPath = join(artifacts, "08c-report.html");
    await dl.saveAs(reportPath);
    const html = readFileSync(reportPath, "utf8");
    const jr = await fetch(`${base}/api/recordings/${name}/report?json&token=${token}`);
    const js = await jr.json();
    const distance = js.summary.distance_m.toFixed(1);
    if (!html.startsWith("<!doctype html>") || !html.includes(`<th>distance (m)</th><td class="n">${distance}</td>`)) {
      throw new Error(`the downloaded report does not show the JSON report's distance ${distance} m`);
    }
    if (/<script|https?:\/\//.test(html.replace(/http:\/\/www\.w3\.org\/2000\/svg/g, ""))) throw new Error("the report needs a script or a link outside itself");
    reviewNote = `review: ${events} events over ${duration.toFixed(1)} s; range ${rangeText} → ${(clipBytes.length / 1e6).toFixed(1)} MB MCAP; "${eventText.trim().slice(0, 40)}" → ${cursor.toFixed(1)} s; timeline click → ${later.toFixed(1)} s; report ${dl.suggestedFilename()} (${(html.length / 1024).toFixed(0)} kB, distance ${distance} m as in /report?json)`;
    // And back to the live sim on the same connection.
    await page.locator('[data-testid="back-live"]').click();
    await waitFor("live mode again", async () => (await pstate()).mode === "live", 15000);
    await waitFor("live robot states", async () => (await state()).robot, 15000);
    const reopened = await page.evaluate(() => window.__newSockets);
    if (reopened) throw new Error(`the console opened ${reopened} new WebSocket(s) during the switches`);
    return `${name} (download ${dlText}): seeked to ${t} (opened from the list through POST /api/replay), back to live through POST /api/live, on the same WebSocket; ${reviewNote}`;
  });

  await step("replay an imported WayFASTER-layout drive: the map and the camera move", async () => {
    if (importNote) throw skip(importNote);
    await page.locator('[data-testid="recordings-refresh"]').click();
    const row = page.locator(`[data-testid="recordings-table"] tbody tr[data-name="${IMPORTED}"]`);
    await waitFor(`${IMPORTED} in the list`, async () => (await row.count()) === 1, 10000);
    const cells = await row.locator("td").allTextContents();
    const distance = parseFloat(cells[2]);
    if (!(distance > 1)) throw new Error(`the listing gives the imported drive ${cells[2]} (cells: ${cells.join(" | ")})`);
    const pstate = () => page.evaluate(() => ({ mode: window.wayfaster.store.client.info?.mode, pb: window.wayfaster.store.client.playback }));
    await row.locator("button").click();
    await waitFor("replay mode", async () => {
      const s = await pstate();
      return s.mode === "replay" && s.pb;
    }, 20000);
    if ((await pstate()).pb.status !== "playing") await page.locator('[data-testid="replay-play"]').click();
    const frames = () => page.locator('[data-testid="cam-colour"]').evaluate((c) => Number(c.dataset.frames || 0));
    const pose = () => page.evaluate(() => window.wayfaster.store.robot?.pose ?? null);
    const p0 = await waitFor("a robot pose from the imported drive", pose, 15000);
    const f0 = await frames();
    await sleep(800);
    await shot("08b-imported-replay-start");
    const moved = await waitFor("the robot to move on the map and new camera frames", async () => {
      const p = await pose();
      const f = await frames();
      const d = p ? Math.hypot(p.x_m - p0.x_m, p.y_m - p0.y_m) : 0;
      return d > 1 && f >= f0 + 2 && { d, f: f - f0 };
    }, 20000);
    await shot("08c-imported-replay-moving");
    await page.locator('[data-testid="back-live"]').click();
    await waitFor("live mode again", async () => (await pstate()).mode === "live", 15000);
    return `${IMPORTED}: listed with ${cells[2]}; in replay the robot moved ${moved.d.toFixed(1)} m and ${moved.f} new colour frames were drawn`;
  });

  await step("compare two recordings side by side: both tracks on one map", async () => {
    await page.locator('[data-testid="recordings-refresh"]').click();
    const pick = (name) => page.locator(`[data-testid="recordings-table"] tbody tr[data-name="${name}"] [data-testid="compare-pick"]`);
    await waitFor("both recordings in the list", async () => (await pick(FIXTURE).count()) === 1 && (await pick(IMPORTED).count()) === 1, 10000);
    await pick(FIXTURE).check();
    await pick(IMPORTED).check();
    const [tab] = await Promise.all([ctx.waitForEvent("page", { timeout: 30000 }), page.locator('[data-testid="recordings-compare"]').click()]);
    await tab.waitForLoadState();
    const tracks = await tab.locator("svg.map polyline").count();
    const heading = await tab.locator("h1").textContent();
    const rowsAB = await tab.locator("table tr th:text-is('B − A')").count();
    await tab.screenshot({ path: join(artifacts, "09b-compare.png"), fullPage: false });
    await tab.close();
    if (tracks !== 2 || rowsAB !== 1) throw new Error(`the comparison shows ${tracks} tracks and ${rowsAB} difference columns (${heading})`);
    return `${FIXTURE} (A) against ${IMPORTED} (B): ${tracks} tracks on one map, summaries with B − A`;
  });

  await step("phone layout (390×844)", async () => {
    const phone = await ctx.newPage();
    await phone.setViewportSize({ width: 390, height: 844 });
    await phone.goto(`${base}/?token=${token}`);
    await waitFor("the phone page to draw the map", async () => (await phone.locator('[data-testid="map-readout"]').textContent())?.includes("robot"), 20000);
    await sleep(1500);
    await phone.screenshot({ path: join(artifacts, "09-phone.png") });
    await phone.screenshot({ path: join(artifacts, "10-phone-full.png"), fullPage: true });
    await phone.close();
  });
  await page.screenshot({ path: join(artifacts, "11-laptop-full.png"), fullPage: true });

  await step("a ROS 2 robot whose sensors are silent: the banner names what is missing", async () => {
    // `wayfaster run --robot ros2` on a DDS domain of its own where nobody publishes: the console
    // must say that GNSS, heading and camera are missing, and show one silent row per topic.
    const robotPort = await freePort();
    const robotFile = join(work, "silent-robot.toml");
    writeFileSync(robotFile, [
      '[robot]', 'name = "silent"', 'profile = "terrasentia"',
      '[topics]', 'gnss = "/silent/fix"', 'imu = "/silent/imu"', 'color = "/silent/color"',
      'camera_info = "/silent/camera_info"', 'depth = "/silent/depth"', 'command = "/silent/cmd_vel"',
      '[datum]', 'lat_deg = 40.1106', 'lon_deg = -88.2073', '',
    ].join("\n"));
    const domain = String(180 + (process.pid % 40));
    const p = spawn(bin, ["run", "--robot", "ros2", "--robot-config", robotFile, "--perception", "geometric", "--no-record", "--bind", `127.0.0.1:${robotPort}`, "--token", token], { cwd: work, stdio: ["ignore", "pipe", "pipe"], env: { ...env, ROS_DOMAIN_ID: domain } });
    const robot = { p, log: "", exit: null };
    p.stdout.on("data", (d) => (robot.log += d));
    p.stderr.on("data", (d) => (robot.log += d));
    p.on("exit", (code, sig) => (robot.exit = `${code ?? sig}`));
    const rpage = await ctx.newPage();
    try {
      await waitFor("the ROS 2 console to listen", async () => {
        if (robot.exit !== null) throw new Error(`it exited: ${robot.log.slice(-800)}`);
        return robot.log.includes("listening on");
      }, 30000);
      await rpage.goto(`http://127.0.0.1:${robotPort}/?token=${token}`);
      const banner = rpage.locator('[data-testid="robot-banner"]');
      const text = await waitFor("the robot banner", async () => {
        if (!(await banner.isVisible())) return false;
        const t = await banner.textContent();
        return t.includes("GNSS missing") && t.includes("heading missing") && t.includes("camera missing") && t;
      }, 20000);
      const rows = await waitFor("one robot-link row per topic", async () => {
        const n = await rpage.locator('[data-testid="robot-link"] tbody tr').count();
        return n >= 7 && n;
      }, 10000);
      const silent = await rpage.locator('[data-testid="robot-link"] tbody tr.stale').count();
      if (silent < 5) throw new Error(`only ${silent} of ${rows} rows marked silent`);
      await rpage.screenshot({ path: join(artifacts, "11b-robot-link-silent.png"), fullPage: true });
      return `banner: ${text.slice(0, 160)}…; ${rows} rows, ${silent} silent`;
    } finally {
      await rpage.close();
      await stopServer(robot);
    }
  });

  await step("the page had no uncaught exception, console error or failed request", async () => {
    if (pageErrors.length) throw new Error(`${pageErrors.length}: ${pageErrors.slice(0, 5).join(" | ")}`);
    return "none";
  });

  await step("stop the server and see the console mark its data stale", async () => {
    await stopServer(live);
    const badge = page.locator("#map .badge");
    await waitFor("the map to say STALE", async () => (await badge.textContent()).startsWith("STALE"), 10000);
    await waitFor("the header to say disconnected", async () => (await page.locator('[data-testid="conn"]').textContent()).includes("disconnected"), 10000);
    await waitFor("the BEV to say STALE", async () => (await page.locator("#bev .badge").textContent()).startsWith("STALE"), 10000);
    await page.evaluate(() => window.scrollTo(0, 0));
    await sleep(600);
    await shot("12-stale");
    return `map badge: ${await badge.textContent()}`;
  });
} catch (e) {
  if (!results.length || results.at(-1)[1] !== "failed") results.push(["setup", "failed", e.message]);
  try {
    await page?.screenshot({ path: join(artifacts, "failure.png") });
  } catch {}
  console.log(`--- server log (tail) ---\n${live.log.slice(-3000)}`);
} finally {
  await cleanup();
}
const n = (k) => results.filter((r) => r[1] === k).length;
console.log(`screenshots in ${artifacts}`);
console.log(`${n("passed")} passed, ${n("failed")} failed${n("skipped") ? `, ${n("skipped")} skipped` : ""}`);
process.exit(n("failed") ? 1 : 0);
