//! BEV panel: the μ or ν map in the ego frame (forward up) with a legend, the MPPI rollouts
//! coloured by weight, the chosen path and the robot's footprint; hovering shows a cell's μ, ν
//! and world coordinates.

import { clearCanvas, fmt, h, panel, ramp, rampCss, setBadge, setText } from "../dom";
import { fromEnu } from "../geo";
import type { Store } from "../store";

/** A rotation and translation from the grid's own axes into the ego frame (metres). */
interface Placement {
  c: number;
  s: number;
  tx: number;
  ty: number;
}

/** Screen ← ego: the scale (px per metre), the screen point of the ego origin, and the ego
 * extent shown. */
interface Layout {
  s: number;
  cx: number;
  cy: number;
  xMin: number;
  xMax: number;
  yMax: number;
}

/** The footprint drawn before the first plan names the controller's (metres). */
const DEFAULT_FOOTPRINT_RADIUS_M = 0.3;

export function mountBev(store: Store): { root: HTMLElement; render: () => void } {
  const channel = h("select", { title: "Channel shown" }, h("option", { value: "mu" }, "μ"), h("option", { value: "nu" }, "ν"));
  const showRoll = h("input", { type: "checkbox", checked: true });
  const { root, body, badge } = panel("bev", "BEV traversability", channel, h("label", { class: "chk" }, showRoll, "Rollouts"));
  const canvas = h("canvas", { "data-testid": "bev-canvas", "data-frames": "0" });
  const legend = h(
    "div",
    { class: "legend" },
    h("span", {}, "0 blocked"),
    h("span", { class: "ramp", style: `background: ${rampCss()}` }),
    h("span", {}, "1 free"),
  );
  const hover = h("div", { class: "readout", "data-testid": "bev-hover" }, "Hover over the map for μ, ν and world coordinates");
  body.append(h("div", { class: "canvas-wrap bev-wrap" }, canvas), legend, hover);

  const off = document.createElement("canvas");
  let offSeq = -1;
  let offChannel = "";
  let frames = 0;
  let lastSeq = -1;
  let lastStale = 0;
  let mouse: [number, number] | null = null;

  channel.addEventListener("change", () => {
    offSeq = -1;
    // /bev/image follows this too; it is shared by every client, so only the controller moves
    // it. A viewer's own canvas still changes (it draws from /bev/grid).
    if (store.inControl()) store.client.setParam("bev_channel", channel.value).catch((e: Error) => store.toast(1, e.message));
  });

  // Where the grid's cells lie in the robot's frame now: ego = R(φ)·(u·cellX, v·cellY) + t
  // for column u and row v. /bev/grid is placed in `world` by its lower corner, so it is
  // brought into the ego frame through the robot's latest pose; a grid in any other frame is
  // taken as the ego frame's own.
  function placement(): Placement | null {
    const g = store.grid;
    if (!g) return null;
    if (g.frameId !== "world") {
      return { c: Math.cos(g.originYaw_rad), s: Math.sin(g.originYaw_rad), tx: g.originX_m, ty: g.originY_m };
    }
    const rb = store.robot;
    if (!rb) return null;
    const cr = Math.cos(rb.pose.yaw_rad),
      sr = Math.sin(rb.pose.yaw_rad);
    const de = g.originX_m - rb.pose.x_m,
      dn = g.originY_m - rb.pose.y_m;
    const phi = g.originYaw_rad - rb.pose.yaw_rad;
    return { c: Math.cos(phi), s: Math.sin(phi), tx: cr * de + sr * dn, ty: -sr * de + cr * dn };
  }

  // Screen ← ego: forward (x) is up, left (y) is left. The scale and centre fit the grid and
  // the robot; they are fixed for each grid, so the map slides under a moving robot between
  // updates instead of the view jumping.
  let laid: { seq: number; w: number; h: number; L: Layout } | null = null;
  function layout(P: Placement | null): Layout | null {
    const g = store.grid;
    if (!g || !P) return null;
    const w = canvas.clientWidth,
      hh = canvas.clientHeight;
    if (laid && laid.seq === store.gridSeq && laid.w === w && laid.h === hh) return laid.L;
    const X = g.columns * g.cellX_m,
      Y = g.rows * g.cellY_m;
    const pts: [number, number][] = [[0, 0]];
    for (const [u, v] of [[0, 0], [X, 0], [0, Y], [X, Y]]) pts.push([P.c * u - P.s * v + P.tx, P.s * u + P.c * v + P.ty]);
    const xMin = Math.min(...pts.map((p) => p[0])),
      xMax = Math.max(...pts.map((p) => p[0]));
    const yMin = Math.min(...pts.map((p) => p[1])),
      yMax = Math.max(...pts.map((p) => p[1]));
    const s = Math.min(hh / Math.max(1e-6, xMax - xMin), w / Math.max(1e-6, yMax - yMin));
    const L = { s, cx: w / 2 + ((yMin + yMax) / 2) * s, cy: hh / 2 + ((xMin + xMax) / 2) * s, xMin, xMax, yMax };
    laid = { seq: store.gridSeq, w, h: hh, L };
    return L;
  }

  // A tap on a phone shows the same readout as hovering with a mouse.
  canvas.addEventListener("pointerdown", (ev) => {
    const r = canvas.getBoundingClientRect();
    mouse = [ev.clientX - r.left, ev.clientY - r.top];
    showHover();
  });
  canvas.addEventListener("pointermove", (ev) => {
    const r = canvas.getBoundingClientRect();
    mouse = [ev.clientX - r.left, ev.clientY - r.top];
    showHover();
  });
  canvas.addEventListener("pointerleave", (ev) => {
    if (ev.pointerType === "mouse") mouse = null;
  });

  function showHover(): void {
    const g = store.grid,
      P = placement(),
      L = layout(P);
    if (!mouse || !g || !L || !P) return;
    const x = (L.cy - mouse[1]) / L.s;
    const y = (L.cx - mouse[0]) / L.s;
    // Ego → the grid's own axes (the inverse of the placement's rotation).
    const gx = P.c * (x - P.tx) + P.s * (y - P.ty),
      gy = -P.s * (x - P.tx) + P.c * (y - P.ty);
    const i = Math.floor(gx / g.cellX_m);
    const j = Math.floor(gy / g.cellY_m);
    if (i < 0 || j < 0 || i >= g.columns || j >= g.rows) {
      setText(hover, "outside the map");
      return;
    }
    const k = j * g.columns + i;
    const mu = g.fields.get("mu")?.[k],
      nu = g.fields.get("nu")?.[k];
    let world = "";
    const rb = store.robot;
    if (rb) {
      const c = Math.cos(rb.pose.yaw_rad),
        sn = Math.sin(rb.pose.yaw_rad);
      const e = rb.pose.x_m + c * x - sn * y,
        n = rb.pose.y_m + sn * x + c * y;
      world = ` · world E ${e.toFixed(2)} m, N ${n.toFixed(2)} m`;
      if (store.datum) {
        const [lat, lon] = fromEnu(store.datum, e, n);
        world += ` (${lat.toFixed(7)}, ${lon.toFixed(7)})`;
      }
    }
    setText(hover, `μ ${fmt(mu, 3)} · ν ${fmt(nu, 3)} · ego x ${x.toFixed(2)} m, y ${y.toFixed(2)} m${world}`);
  }

  function render(): void {
    const now = performance.now();
    if (lastSeq === store.seq && now - lastStale < 500) return;
    lastSeq = store.seq;
    lastStale = now;
    const { ctx, w, h: hh, dpr } = clearCanvas(canvas);
    const g = store.grid;
    const P = placement();
    const L = layout(P);
    if (!g || !L || !P) {
      setBadge(badge, "waiting for /bev/grid", "stale");
      ctx.fillStyle = "#7d8794";
      ctx.fillText("no map yet", 12, 20);
      return;
    }
    const field = g.fields.get(channel.value) ?? g.fields.values().next().value;
    if (field && (offSeq !== store.gridSeq || offChannel !== channel.value)) {
      offSeq = store.gridSeq;
      offChannel = channel.value;
      off.width = g.columns;
      off.height = g.rows;
      const octx = off.getContext("2d")!;
      const img = octx.createImageData(g.columns, g.rows);
      for (let k = 0; k < field.length; k++) {
        const [r, gg, b] = ramp(field[k]);
        img.data[4 * k] = r;
        img.data[4 * k + 1] = gg;
        img.data[4 * k + 2] = b;
        img.data[4 * k + 3] = 255;
      }
      octx.putImageData(img, 0, 0);
      frames++;
      canvas.dataset.frames = String(frames);
    }
    // Image pixel (u along x, v along y) → screen.
    ctx.save();
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.transform(
      -L.s * P.s * g.cellX_m,
      -L.s * P.c * g.cellX_m,
      -L.s * P.c * g.cellY_m,
      L.s * P.s * g.cellY_m,
      L.cx - L.s * P.ty,
      L.cy - L.s * P.tx,
    );
    ctx.imageSmoothingEnabled = false;
    ctx.drawImage(off, 0, 0);
    ctx.restore();

    const toS = (x: number, y: number): [number, number] => [L.cx - y * L.s, L.cy - x * L.s];
    // Rollouts and the chosen path come in the world frame; bring them into the ego frame.
    const rb = store.robot,
      plan = store.plan;
    let drawn = 0;
    if (rb && plan) {
      const c = Math.cos(rb.pose.yaw_rad),
        sn = Math.sin(rb.pose.yaw_rad);
      const ego = (e: number, n: number): [number, number] => {
        const de = e - rb.pose.x_m,
          dn = n - rb.pose.y_m;
        return toS(c * de + sn * dn, -sn * de + c * dn);
      };
      const line = (xy: [number, number][]) => {
        ctx.beginPath();
        xy.forEach(([e, n], i) => {
          const [sx, sy] = ego(e, n);
          if (sx >= 0 && sy >= 0 && sx <= w && sy <= hh) drawn++;
          if (i === 0) ctx.moveTo(sx, sy);
          else ctx.lineTo(sx, sy);
        });
        ctx.stroke();
      };
      if (showRoll.checked && plan.rollouts?.length) {
        const wMax = Math.max(1e-12, ...plan.rollouts.map((r) => r.w));
        const sorted = [...plan.rollouts].sort((a, b) => a.w - b.w);
        ctx.lineWidth = 1;
        for (const r of sorted) {
          const t = Math.sqrt(r.w / wMax);
          ctx.strokeStyle = `rgba(${Math.round(120 + 135 * t)}, ${Math.round(120 - 40 * t)}, ${Math.round(255 - 200 * t)}, ${0.25 + 0.6 * t})`;
          line(r.xy);
        }
      }
      if (plan.best?.length > 1) {
        ctx.strokeStyle = "#ffffff";
        ctx.lineWidth = 3;
        line(plan.best);
        ctx.strokeStyle = "#ef476f";
        ctx.lineWidth = 1.5;
        line(plan.best);
      }
    }
    // The footprint the controller keeps clear (a disc at the ego origin), red while no
    // rollout keeps clear and the command only turns.
    const radius_m = plan?.footprint_radius_m ?? DEFAULT_FOOTPRINT_RADIUS_M;
    const [ox, oy] = toS(0, 0);
    // For the browser suite: where the footprint is and how many plan points fall on screen.
    canvas.dataset.footprint = `${ox.toFixed(1)},${oy.toFixed(1)},${(radius_m * L.s).toFixed(1)}`;
    canvas.dataset.planPointsOnScreen = String(drawn);
    ctx.strokeStyle = plan?.footprint === "turn_only" ? "#ef476f" : "#fff";
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.arc(ox, oy, radius_m * L.s, 0, 2 * Math.PI);
    ctx.stroke();
    ctx.beginPath();
    const [ax, ay] = toS(radius_m + 0.25, 0);
    const [bx, by] = toS(radius_m, 0);
    ctx.moveTo(bx, by);
    ctx.lineTo(ax, ay);
    ctx.stroke();
    // Metre ticks on the forward axis.
    ctx.fillStyle = "rgba(255,255,255,0.75)";
    ctx.font = "11px system-ui, sans-serif";
    for (let x = Math.ceil(L.xMin); x <= L.xMax; x += 2) {
      const [sx, sy] = toS(x, L.yMax);
      ctx.fillText(`${x} m`, sx + 2, sy + 4);
    }

    const stale = store.stale("/bev/grid");
    if (stale) {
      ctx.fillStyle = "rgba(20,20,20,0.55)";
      ctx.fillRect(0, 0, w, hh);
      ctx.fillStyle = "#ffb703";
      ctx.font = "bold 16px system-ui, sans-serif";
      ctx.fillText("STALE", 12, 24);
      setBadge(badge, `STALE ${((store.client.ageMs("/bev/grid") ?? 0) / 1000).toFixed(1)} s`, "stale");
    } else {
      const mode = store.robot?.perception_mode;
      const note = store.robot?.perception_note;
      // The learned mode names its model (the store's name), which a switch changes.
      const model = mode === "learned" && store.robot?.model ? ` ${store.robot.model}` : "";
      setBadge(badge, `${channel.value === "mu" ? "μ" : "ν"}${mode ? ` · ${mode}${model}` : ""} · ${fmt(store.client.stats.get("/bev/grid")?.fps, 1, " Hz")}`, "ok");
      badge.title = note ?? "";
      if (note && mode !== "learned") {
        ctx.fillStyle = "#ffb703";
        ctx.font = "12px system-ui, sans-serif";
        ctx.fillText(note.length > 90 ? `${note.slice(0, 87)}…` : note, 12, hh - 10);
      }
    }
    showHover();
  }

  return { root, render };
}
