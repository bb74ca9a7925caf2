//! Map panel: the robot with its heading, the GNSS track, the waypoints (click to add, drag to
//! move, right-click to delete), the planned route and the chosen path over the world memory's
//! μ, on an ENU grid with a scale bar, or over offline raster tiles when the operator picks a
//! PMTiles file or a tile folder.

import { fitCanvas, fmt, h, panel, setBadge, setText } from "../dom";
import { fromEnu, toEnu } from "../geo";
import type { Store } from "../store";
import { folderSource, lonLatToTile, pmtilesSource, TileCache, tileToLonLat } from "./tiles";

const HIT_PX = 14;

export function mountMap(store: Store): { root: HTMLElement; render: () => void } {
  const follow = h("input", { type: "checkbox", checked: true, title: "Keep the robot in the centre" });
  const fileIn = h("input", { type: "file", accept: ".pmtiles", hidden: true });
  const dirIn = h("input", { type: "file", hidden: true, webkitdirectory: true, multiple: true });
  const fitBtn = h("button", { title: "Fit the robot and the waypoints" }, "Fit");
  const tilesBtn = h("button", { title: "Offline tiles from a .pmtiles file on this device" }, "Tiles…");
  const dirBtn = h("button", { title: "Offline tiles from a z/x/y folder on this device" }, "Tile folder…");
  const { root, body, badge } = panel("map", "Map", h("label", { class: "chk" }, follow, "Follow"), fitBtn, tilesBtn, dirBtn, fileIn, dirIn);
  const canvas = h("canvas", { "data-testid": "map-canvas" });
  const hint = h("div", { class: "hint" }, "Click to add a waypoint · drag to move · right-click to delete · wheel to zoom");
  const readout = h("div", { class: "readout", "data-testid": "map-readout" });
  const routeLine = h("div", { class: "readout", "data-testid": "map-route" });
  const cursor = h("div", { class: "readout dim" });
  body.append(h("div", { class: "canvas-wrap map-wrap" }, canvas, hint), readout, routeLine, cursor);

  // The world memory as an image of μ (dark = slow or blocked), redrawn when a new one comes.
  let worldSeq = -1;
  let worldImg: HTMLCanvasElement | null = null;
  function worldLayer(): HTMLCanvasElement | null {
    const g = store.world;
    if (!g) return null;
    if (worldSeq === store.worldSeq && worldImg) return worldImg;
    worldSeq = store.worldSeq;
    const mu = g.fields.get("mu");
    const conf = g.fields.get("confidence");
    if (!mu || !conf) return null;
    const c = document.createElement("canvas");
    c.width = g.columns;
    c.height = g.rows;
    const ctx = c.getContext("2d");
    if (!ctx) return null;
    const img = ctx.createImageData(g.columns, g.rows);
    for (let iy = 0; iy < g.rows; iy++) {
      for (let ix = 0; ix < g.columns; ix++) {
        const i = iy * g.columns + ix;
        // Image rows go north (high y) first.
        const o = ((g.rows - 1 - iy) * g.columns + ix) * 4;
        const m = mu[i];
        img.data[o] = Math.round(40 + 60 * m);
        img.data[o + 1] = Math.round(30 + 150 * m);
        img.data[o + 2] = Math.round(60 + 40 * m);
        img.data[o + 3] = conf[i] > 0 ? 150 : 0;
      }
    }
    ctx.putImageData(img, 0, 0);
    worldImg = c;
    return c;
  }

  let centerE = 0,
    centerN = 0,
    scale = 10; // px per metre (CSS px)
  let dirty = true;
  let tiles: TileCache | null = null;
  let selected = -1;
  const mark = () => (dirty = true);
  store.onDraft(mark);

  const dpr = () => window.devicePixelRatio || 1;
  const toScreen = (e: number, n: number): [number, number] => [canvas.clientWidth / 2 + (e - centerE) * scale, canvas.clientHeight / 2 - (n - centerN) * scale];
  const toWorld = (x: number, y: number): [number, number] => [centerE + (x - canvas.clientWidth / 2) / scale, centerN - (y - canvas.clientHeight / 2) / scale];

  const wpEnu = (): [number, number][] => (store.datum ? store.draft.map((w) => toEnu(store.datum!, w.lat_deg, w.lon_deg).slice(0, 2) as [number, number]) : []);

  function hit(x: number, y: number): number {
    const pts = wpEnu();
    let best = -1,
      bestD = HIT_PX;
    pts.forEach(([e, n], i) => {
      const [sx, sy] = toScreen(e, n);
      const d = Math.hypot(sx - x, sy - y);
      if (d < bestD) {
        bestD = d;
        best = i;
      }
    });
    return best;
  }

  function fit(): void {
    const pts = wpEnu();
    if (store.robot) pts.push([store.robot.pose.x_m, store.robot.pose.y_m]);
    if (!pts.length) return;
    const es = pts.map((p) => p[0]),
      ns = pts.map((p) => p[1]);
    const e0 = Math.min(...es),
      e1 = Math.max(...es),
      n0 = Math.min(...ns),
      n1 = Math.max(...ns);
    centerE = (e0 + e1) / 2;
    centerN = (n0 + n1) / 2;
    scale = Math.max(0.5, Math.min(60, 0.8 * Math.min(canvas.clientWidth / Math.max(5, e1 - e0), canvas.clientHeight / Math.max(5, n1 - n0))));
    follow.checked = false;
    mark();
  }
  fitBtn.addEventListener("click", fit);
  follow.addEventListener("change", mark);

  tilesBtn.addEventListener("click", () => fileIn.click());
  dirBtn.addEventListener("click", () => dirIn.click());
  fileIn.addEventListener("change", async () => {
    const f = fileIn.files?.[0];
    if (!f) return;
    try {
      tiles = new TileCache(await pmtilesSource(f), mark);
      store.toast(0, `map tiles from ${f.name}`);
    } catch (e) {
      store.toast(2, `tiles: ${(e as Error).message}`);
    }
    fileIn.value = "";
    mark();
  });
  dirIn.addEventListener("change", () => {
    if (!dirIn.files?.length) return;
    try {
      tiles = new TileCache(folderSource(dirIn.files), mark);
      store.toast(0, `map tiles from ${tiles.source.name}`);
    } catch (e) {
      store.toast(2, `tiles: ${(e as Error).message}`);
    }
    dirIn.value = "";
    mark();
  });

  // Pointer interaction: drag a waypoint, pan, pinch, or click to add.
  const pointers = new Map<number, [number, number]>();
  let drag: { index: number; moved: boolean; startX: number; startY: number; panE: number; panN: number } | null = null;
  let pinch: { d: number; scale: number } | null = null;
  const local = (ev: PointerEvent | MouseEvent): [number, number] => {
    const r = canvas.getBoundingClientRect();
    return [ev.clientX - r.left, ev.clientY - r.top];
  };
  canvas.addEventListener("pointerdown", (ev) => {
    if (ev.button !== 0) return;
    canvas.setPointerCapture(ev.pointerId);
    const [x, y] = local(ev);
    pointers.set(ev.pointerId, [x, y]);
    if (pointers.size === 2) {
      const [a, b] = [...pointers.values()];
      pinch = { d: Math.hypot(a[0] - b[0], a[1] - b[1]), scale };
      drag = null;
      return;
    }
    drag = { index: hit(x, y), moved: false, startX: x, startY: y, panE: centerE, panN: centerN };
  });
  canvas.addEventListener("pointermove", (ev) => {
    const [x, y] = local(ev);
    if (store.datum) {
      const [e, n] = toWorld(x, y);
      const [lat, lon] = fromEnu(store.datum, e, n);
      setText(cursor, `cursor E ${e.toFixed(1)} m, N ${n.toFixed(1)} m · ${lat.toFixed(7)}, ${lon.toFixed(7)}`);
    }
    if (!pointers.has(ev.pointerId)) return;
    pointers.set(ev.pointerId, [x, y]);
    if (pinch && pointers.size === 2) {
      const [a, b] = [...pointers.values()];
      scale = Math.max(0.2, Math.min(200, (pinch.scale * Math.hypot(a[0] - b[0], a[1] - b[1])) / Math.max(1, pinch.d)));
      mark();
      return;
    }
    if (!drag) return;
    if (!drag.moved && Math.hypot(x - drag.startX, y - drag.startY) < 4) return;
    drag.moved = true;
    if (drag.index >= 0 && store.datum) {
      const [e, n] = toWorld(x, y);
      const [lat, lon] = fromEnu(store.datum, e, n);
      store.draft[drag.index] = { ...store.draft[drag.index], lat_deg: lat, lon_deg: lon };
    } else {
      follow.checked = false;
      centerE = drag.panE - (x - drag.startX) / scale;
      centerN = drag.panN + (y - drag.startY) / scale;
    }
    mark();
  });
  const up = (ev: PointerEvent) => {
    pointers.delete(ev.pointerId);
    if (pointers.size < 2) pinch = null;
    if (!drag) return;
    const d = drag;
    drag = null;
    const [x, y] = local(ev);
    if (d.index >= 0) {
      selected = d.index;
      if (d.moved) store.setDraft([...store.draft]);
      mark();
      return;
    }
    if (d.moved) return;
    if (!store.datum) {
      store.toast(1, "waypoints need the datum: waiting for the robot state");
      return;
    }
    const [e, n] = toWorld(x, y);
    const [lat, lon] = fromEnu(store.datum, e, n);
    store.setDraft([...store.draft, { lat_deg: lat, lon_deg: lon }]);
    selected = store.draft.length - 1;
  };
  canvas.addEventListener("pointerup", up);
  canvas.addEventListener("pointercancel", (ev) => {
    pointers.delete(ev.pointerId);
    drag = null;
    pinch = null;
  });
  canvas.addEventListener("contextmenu", (ev) => {
    ev.preventDefault();
    const [x, y] = local(ev);
    const i = hit(x, y);
    if (i >= 0) store.setDraft(store.draft.filter((_, j) => j !== i));
  });
  canvas.addEventListener(
    "wheel",
    (ev) => {
      ev.preventDefault();
      const [x, y] = local(ev);
      const [e, n] = toWorld(x, y);
      scale = Math.max(0.2, Math.min(200, scale * Math.exp(-ev.deltaY * 0.0015)));
      // Keep the point under the cursor where it is.
      centerE = e - (x - canvas.clientWidth / 2) / scale;
      centerN = n + (y - canvas.clientHeight / 2) / scale;
      mark();
    },
    { passive: false },
  );
  window.addEventListener("keydown", (ev) => {
    if ((ev.key === "Delete" || ev.key === "Backspace") && selected >= 0 && selected < store.draft.length && document.activeElement === document.body) {
      store.setDraft(store.draft.filter((_, j) => j !== selected));
      selected = -1;
    }
  });

  let lastSeq = -1;
  let lastStaleCheck = 0;

  function drawGrid(ctx: CanvasRenderingContext2D, w: number, hh: number): void {
    // Grid spacing: a round number of metres that lands 60–150 px apart.
    const steps = [0.5, 1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000];
    const step = steps.find((s) => s * scale >= 60) ?? 5000;
    const [e0, n1] = toWorld(0, 0);
    const [e1, n0] = toWorld(w, hh);
    ctx.lineWidth = 1;
    ctx.font = "11px system-ui, sans-serif";
    ctx.fillStyle = "#7d8794";
    for (let e = Math.ceil(e0 / step) * step; e <= e1; e += step) {
      const [x] = toScreen(e, 0);
      ctx.strokeStyle = Math.abs(e) < 1e-9 ? "#5b6673" : "#2a3038";
      ctx.beginPath();
      ctx.moveTo(x + 0.5, 0);
      ctx.lineTo(x + 0.5, hh);
      ctx.stroke();
      ctx.fillText(`${e}`, x + 3, hh - 4);
    }
    for (let n = Math.ceil(n0 / step) * step; n <= n1; n += step) {
      const [, y] = toScreen(0, n);
      ctx.strokeStyle = Math.abs(n) < 1e-9 ? "#5b6673" : "#2a3038";
      ctx.beginPath();
      ctx.moveTo(0, y + 0.5);
      ctx.lineTo(w, y + 0.5);
      ctx.stroke();
      ctx.fillText(`${n}`, 3, y - 3);
    }
  }

  function drawTiles(ctx: CanvasRenderingContext2D, w: number, hh: number): void {
    if (!tiles || !store.datum) return;
    const d = store.datum;
    const mPerPxZ0 = (156543.03392 * Math.cos((d.lat_deg * Math.PI) / 180)) / 1;
    const z = Math.max(tiles.source.minZoom, Math.min(tiles.source.maxZoom, Math.round(Math.log2(mPerPxZ0 * scale))));
    const corners = [toWorld(0, 0), toWorld(w, hh)].map(([e, n]) => fromEnu(d, e, n));
    const [x0, y0] = lonLatToTile(corners[0][1], corners[0][0], z);
    const [x1, y1] = lonLatToTile(corners[1][1], corners[1][0], z);
    const n = 2 ** z;
    if ((Math.floor(x1) - Math.floor(x0) + 1) * (Math.floor(y1) - Math.floor(y0) + 1) > 400) return;
    for (let tx = Math.max(0, Math.floor(x0)); tx <= Math.min(n - 1, Math.floor(x1)); tx++) {
      for (let ty = Math.max(0, Math.floor(y0)); ty <= Math.min(n - 1, Math.floor(y1)); ty++) {
        const bmp = tiles.get(z, tx, ty);
        if (!bmp) continue;
        const [lonA, latA] = tileToLonLat(tx, ty, z);
        const [lonB, latB] = tileToLonLat(tx + 1, ty + 1, z);
        const [eA, nA] = toEnu(d, latA, lonA);
        const [eB, nB] = toEnu(d, latB, lonB);
        const [sx0, sy0] = toScreen(eA, nA);
        const [sx1, sy1] = toScreen(eB, nB);
        ctx.drawImage(bmp, sx0, sy0, sx1 - sx0, sy1 - sy0);
      }
    }
  }

  function render(): void {
    const now = performance.now();
    if (store.seq === lastSeq && !dirty && now - lastStaleCheck < 500) return;
    lastSeq = store.seq;
    lastStaleCheck = now;
    dirty = false;
    fitCanvas(canvas);
    const ctx = canvas.getContext("2d")!;
    const w = canvas.clientWidth,
      hh = canvas.clientHeight;
    ctx.setTransform(dpr(), 0, 0, dpr(), 0, 0);
    ctx.fillStyle = "#15191e";
    ctx.fillRect(0, 0, w, hh);
    const r = store.robot;
    if (follow.checked && r && !drag) {
      centerE = r.pose.x_m;
      centerN = r.pose.y_m;
    }
    drawTiles(ctx, w, hh);
    const layer = worldLayer();
    const g = store.world;
    if (layer && g) {
      const [x0, y0] = toScreen(g.originX_m, g.originY_m + g.rows * g.cellY_m);
      const [x1, y1] = toScreen(g.originX_m + g.columns * g.cellX_m, g.originY_m);
      ctx.imageSmoothingEnabled = false;
      ctx.drawImage(layer, x0, y0, x1 - x0, y1 - y0);
    }
    drawGrid(ctx, w, hh);

    const d = store.datum;
    // GNSS track.
    if (d && store.track.length > 1) {
      ctx.strokeStyle = "rgba(120, 190, 255, 0.8)";
      ctx.lineWidth = 2;
      ctx.beginPath();
      store.track.forEach(([lat, lon], i) => {
        const [e, n] = toEnu(d, lat, lon);
        const [x, y] = toScreen(e, n);
        if (i === 0) ctx.moveTo(x, y);
        else ctx.lineTo(x, y);
      });
      ctx.stroke();
    }
    // The planned route to the active waypoint, and where a missing route ends.
    // A route not replanned for a while belongs to a mission that stopped.
    const route = store.stale("/plan/route") ? null : store.route;
    if (route && route.status === "planned" && route.points.length > 1) {
      ctx.strokeStyle = "rgba(72, 202, 228, 0.9)";
      ctx.lineWidth = 3;
      ctx.setLineDash([10, 6]);
      ctx.beginPath();
      route.points.forEach(([e, n], i) => {
        const [x, y] = toScreen(e, n);
        if (i === 0) ctx.moveTo(x, y);
        else ctx.lineTo(x, y);
      });
      ctx.stroke();
      ctx.setLineDash([]);
    }
    if (route?.status === "no_route" && route.nearest_reachable) {
      const [x, y] = toScreen(route.nearest_reachable[0], route.nearest_reachable[1]);
      ctx.strokeStyle = "#ef476f";
      ctx.lineWidth = 3;
      ctx.beginPath();
      ctx.moveTo(x - 9, y - 9);
      ctx.lineTo(x + 9, y + 9);
      ctx.moveTo(x + 9, y - 9);
      ctx.lineTo(x - 9, y + 9);
      ctx.stroke();
    }
    if (!route) setText(routeLine, "");
    else if (route.status === "planned")
      setText(
        routeLine,
        `route to waypoint ${(route.waypoint_index ?? 0) + 1}: ${fmt(route.length_m ?? NaN, 0, " m")}, ${fmt(route.expected_time_s ?? NaN, 0, " s")} expected (replan ${route.replan_ms.toFixed(1)} ms)`,
      );
    else setText(routeLine, `route: ${route.reason ?? route.status}`);
    routeLine.className = `readout ${route && route.status !== "planned" ? "bad" : "dim"}`;
    // Chosen path.
    const plan = store.plan;
    if (plan && plan.best?.length > 1) {
      ctx.strokeStyle = "#ffd166";
      ctx.lineWidth = 2.5;
      ctx.beginPath();
      plan.best.forEach(([e, n], i) => {
        const [x, y] = toScreen(e, n);
        if (i === 0) ctx.moveTo(x, y);
        else ctx.lineTo(x, y);
      });
      ctx.stroke();
    }
    // Waypoints and the legs between them.
    const pts = wpEnu();
    const ms = store.mission;
    const active = ms?.active_index ?? -1;
    if (pts.length) {
      ctx.setLineDash([6, 5]);
      ctx.strokeStyle = "rgba(255,255,255,0.55)";
      ctx.lineWidth = 1.5;
      ctx.beginPath();
      if (r && ms?.state === "running" && active >= 0) {
        const [x, y] = toScreen(r.pose.x_m, r.pose.y_m);
        ctx.moveTo(x, y);
        for (const [e, n] of pts.slice(active)) ctx.lineTo(...toScreen(e, n));
      } else
        pts.forEach(([e, n], i) => {
          const [x, y] = toScreen(e, n);
          if (i === 0) ctx.moveTo(x, y);
          else ctx.lineTo(x, y);
        });
      ctx.stroke();
      ctx.setLineDash([]);
    }
    ctx.font = "bold 12px system-ui, sans-serif";
    ctx.textAlign = "center";
    ctx.textBaseline = "middle";
    pts.forEach(([e, n], i) => {
      const [x, y] = toScreen(e, n);
      const reached = !store.draftDirty && ms?.waypoints?.[i]?.reached;
      ctx.beginPath();
      ctx.arc(x, y, i === selected ? 12 : 10, 0, 2 * Math.PI);
      ctx.fillStyle = reached ? "#4a5360" : i === active ? "#ef476f" : "#118ab2";
      ctx.fill();
      ctx.lineWidth = 2;
      ctx.strokeStyle = i === selected ? "#ffd166" : "#fff";
      ctx.stroke();
      ctx.fillStyle = "#fff";
      ctx.fillText(String(i + 1), x, y + 0.5);
    });
    ctx.textAlign = "start";
    ctx.textBaseline = "alphabetic";
    // Robot with heading.
    const robotStale = store.stale("/robot/state");
    if (r) {
      const [x, y] = toScreen(r.pose.x_m, r.pose.y_m);
      const s = Math.max(13, Math.min(28, 0.6 * scale));
      ctx.save();
      ctx.translate(x, y);
      ctx.rotate(-r.pose.yaw_rad);
      ctx.beginPath();
      ctx.moveTo(s, 0);
      ctx.lineTo(-s * 0.7, s * 0.6);
      ctx.lineTo(-s * 0.4, 0);
      ctx.lineTo(-s * 0.7, -s * 0.6);
      ctx.closePath();
      ctx.fillStyle = robotStale ? "#6c757d" : "#06d6a0";
      ctx.fill();
      ctx.strokeStyle = "#0b0d10";
      ctx.lineWidth = 1.5;
      ctx.stroke();
      ctx.restore();
    }
    // Scale bar and north arrow.
    const steps = [1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000];
    const bar = steps.find((s) => s * scale >= 80) ?? 10000;
    // Bottom right, clear of the grid's labels along the bottom and left edges.
    const bx = w - bar * scale - 60,
      by = hh - 26;
    ctx.fillStyle = "rgba(0,0,0,0.55)";
    ctx.fillRect(bx - 6, by - 16, bar * scale + 50, 28);
    ctx.strokeStyle = "#fff";
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.moveTo(bx, by);
    ctx.lineTo(bx + bar * scale, by);
    ctx.moveTo(bx, by - 5);
    ctx.lineTo(bx, by + 5);
    ctx.moveTo(bx + bar * scale, by - 5);
    ctx.lineTo(bx + bar * scale, by + 5);
    ctx.stroke();
    ctx.fillStyle = "#fff";
    ctx.font = "12px system-ui, sans-serif";
    ctx.fillText(bar >= 1000 ? `${bar / 1000} km` : `${bar} m`, bx + bar * scale + 6, by + 4);
    ctx.fillText("N ↑", w - 34, 18);
    if (!tiles) {
      ctx.fillStyle = "#7d8794";
      ctx.fillText("ENU grid (m)", w - 90, 34);
    }

    if (!r) setBadge(badge, "no robot state", "stale");
    else if (robotStale) setBadge(badge, `STALE ${((store.client.ageMs("/robot/state") ?? 0) / 1000).toFixed(1)} s`, "stale");
    else setBadge(badge, tiles ? tiles.source.name : "live", "ok");
    if (r) {
      const deg = ((r.pose.yaw_rad * 180) / Math.PI + 360) % 360;
      setText(
        readout,
        `robot E ${r.pose.x_m.toFixed(1)} m, N ${r.pose.y_m.toFixed(1)} m · heading ${deg.toFixed(0)}° (ENU) · ${fmt(r.speed_mps, 2, " m/s")} · ${r.lat_deg.toFixed(7)}, ${r.lon_deg.toFixed(7)}`,
      );
      readout.dataset.x = r.pose.x_m.toFixed(3);
      readout.dataset.y = r.pose.y_m.toFixed(3);
      readout.dataset.speed = r.speed_mps.toFixed(3);
    }
    canvas.dataset.waypoints = String(pts.length);
  }

  new ResizeObserver(mark).observe(canvas);
  return { root, render };
}
