//! Camera panel: the colour image and the colour-mapped depth. Images decode with
//! createImageBitmap (off the main thread); while one decodes, a newer frame replaces any waiting
//! one, so a slow device drops frames instead of queueing them.

import { fitCanvas, fmt, h, panel, setBadge } from "../dom";
import { imageView, mimeOf } from "../messages";
import protocol from "../protocol.json";
import type { Store } from "../store";

/** The depth view's colour map, from the server's contract (log depth, near to far). */
const DEPTH = protocol.depth_view;

/** Where `depth_m` lies on the depth ramp (0 near, 1 far): the server's own rule. */
export function depthPosition(depth_m: number): number {
  const d = Math.min(DEPTH.far_m, Math.max(DEPTH.near_m, depth_m));
  return Math.log(d / DEPTH.near_m) / Math.log(DEPTH.far_m / DEPTH.near_m);
}

/** A legend in metres under the depth view: the ramp with ticks where the depths fall. */
function depthLegend(): HTMLElement {
  const stops = DEPTH.stops.map((c, i) => `rgb(${c.join(",")}) ${((i / (DEPTH.stops.length - 1)) * 100).toFixed(1)}%`);
  const bar = h("div", { class: "depth-ramp", style: `background: linear-gradient(to right, ${stops.join(", ")})` });
  const ticks = [DEPTH.near_m, 0.5, 1, 2, 4, DEPTH.far_m].map((m) =>
    h("span", { style: `left: ${(depthPosition(m) * 100).toFixed(1)}%` }, `${m} m`),
  );
  return h("div", { class: "depth-legend", "data-testid": "depth-legend", title: "Depth, log scale; black: no depth" }, bar, h("div", { class: "depth-ticks" }, ...ticks));
}

interface Stream {
  topic: string;
  canvas: HTMLCanvasElement;
  label: HTMLElement;
  busy: boolean;
  waiting: Blob | null;
  bitmap: ImageBitmap | null;
  drawn: number;
  fresh: boolean;
}

export function mountCamera(store: Store): { root: HTMLElement; render: () => void } {
  const { root, body, badge } = panel("camera", "Camera");
  const mk = (topic: string, name: string): Stream => {
    const canvas = h("canvas", { "data-testid": `cam-${name}` });
    const label = h("div", { class: "cam-label" }, name);
    body.append(h("div", { class: "cam" }, canvas, label));
    return { topic, canvas, label, busy: false, waiting: null, bitmap: null, drawn: 0, fresh: false };
  };
  const streams = [mk("/camera/color", "colour"), mk("/camera/depth", "depth")];
  const legend = depthLegend();
  body.append(legend);
  // The depth view is opt-in: the console subscribes to it only while it is shown.
  const depthOn = h("input", { type: "checkbox", "data-testid": "cam-depth-on" });
  body.append(h("label", { class: "cam-opt" }, depthOn, " depth view"));
  const showDepth = () => {
    const on = depthOn.checked && !store.client.lowBandwidth;
    streams[1].canvas.parentElement!.hidden = !on;
    legend.hidden = !on;
    depthOn.disabled = store.client.lowBandwidth;
    store.client.optIn("/camera/depth", depthOn.checked);
  };
  depthOn.addEventListener("change", showDepth);
  showDepth();
  store.client.onChange(() => {
    if (depthOn.disabled !== store.client.lowBandwidth) showDepth();
  });

  const decode = (s: Stream, blob: Blob) => {
    s.busy = true;
    createImageBitmap(blob).then(
      (bmp) => {
        s.bitmap?.close();
        s.bitmap = bmp;
        s.fresh = true;
        s.busy = false;
        const next = s.waiting;
        s.waiting = null;
        if (next) decode(s, next);
      },
      () => {
        s.busy = false;
        store.dropFrame(s.topic);
        const next = s.waiting;
        s.waiting = null;
        if (next) decode(s, next);
      },
    );
  };

  for (const s of streams) {
    store.client.on(s.topic, (m) => {
      const img = imageView(m as Record<string, unknown>);
      if (!img.data.length) return;
      const blob = new Blob([img.data as BlobPart], { type: mimeOf(img.format) });
      if (s.busy) {
        if (s.waiting) store.dropFrame(s.topic);
        s.waiting = blob;
      } else decode(s, blob);
    });
  }

  let lastBadge = 0;
  function render(): void {
    for (const s of streams) {
      const resized = fitCanvas(s.canvas);
      if ((s.fresh || resized) && s.bitmap) {
        s.fresh = false;
        const ctx = s.canvas.getContext("2d")!;
        const cw = s.canvas.width,
          ch = s.canvas.height;
        const k = Math.min(cw / s.bitmap.width, ch / s.bitmap.height);
        const w = s.bitmap.width * k,
          hh = s.bitmap.height * k;
        ctx.fillStyle = "#0b0d10";
        ctx.fillRect(0, 0, cw, ch);
        ctx.drawImage(s.bitmap, (cw - w) / 2, (ch - hh) / 2, w, hh);
        s.drawn++;
        s.canvas.dataset.frames = String(s.drawn);
      }
      const stale = store.stale(s.topic);
      s.canvas.classList.toggle("stale", stale);
      const st = store.client.stats.get(s.topic);
      const name = s.topic.endsWith("color") ? "colour" : "depth";
      const text = !st ? `${name} · no frames` : stale ? `${name} · STALE ${((store.client.ageMs(s.topic) ?? 0) / 1000).toFixed(1)} s` : `${name} · ${fmt(st.fps, 1, " fps")}`;
      if (s.label.textContent !== text) s.label.textContent = text;
      s.label.classList.toggle("stale", stale);
    }
    const now = performance.now();
    if (now - lastBadge > 500) {
      lastBadge = now;
      const q = store.link?.camera_quality;
      const stale = streams.every((s) => store.stale(s.topic));
      setBadge(badge, stale ? "STALE" : q ? `JPEG q${q}` : "live", stale ? "stale" : "ok");
    }
  }

  return { root, render };
}
