// Screenshots the Rerun web viewer (headless Debian Chromium, WebGL through SwiftShader) for
// the README: `node scripts/rerun-screenshot.mjs VIEWER_URL OUT.png [WAIT_S]`, where VIEWER_URL
// is what `wayfaster run --rerun serve` prints (or a `rerun --serve-web FILE.rrd` viewer's).
import { mkdtempSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";
import { chromium } from "playwright-core";

const [url, out, waitS = "40"] = process.argv.slice(2);
if (!url || !out) {
  console.error("usage: rerun-screenshot.mjs VIEWER_URL OUT.png [WAIT_S]");
  process.exit(2);
}
const ctx = await chromium.launchPersistentContext(mkdtempSync(join(tmpdir(), "rerun-shot-")), {
  executablePath: process.env.CHROMIUM ?? "/usr/bin/chromium",
  headless: true,
  viewport: { width: 1600, height: 900 },
  args: ["--no-sandbox", "--disable-quic", "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"],
});
const page = ctx.pages()[0] ?? (await ctx.newPage());
page.on("console", (m) => m.type() === "error" && console.error(`console: ${m.text()}`));
await page.goto(url);
// The viewer loads its wasm, connects, and receives the recording; then it draws.
await page.waitForTimeout(Number(waitS) * 1000);
await page.screenshot({ path: out });
await ctx.close();
console.log(`wrote ${out}`);
