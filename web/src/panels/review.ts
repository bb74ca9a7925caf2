//! Mission review panel (while replaying a recording): the whole mission's timeline from the
//! server's story (`GET /api/recordings/{name}/story`, series decimated to min–max buckets per
//! pixel), its events with their reasons as markers and as a list, the driven track coloured by
//! μ with the events' places, a summary line, and the report (`/report`) as a download. A click
//! on the timeline or on an event seeks the replay there, so the map, camera and BEV follow;
//! the wheel zooms the time axis and a double click shows the whole mission again.

import { clearCanvas, errorColour, eventColour, fmt, h, panel, ramp, setBadge, setText } from "../dom";
import { size } from "./recordings";
import type { Store } from "../store";

interface Band {
  label: string;
  unit: string;
  samples: number;
  t_s: number[];
  min: number[];
  max: number[];
}

interface StoryEvent {
  t_s: number;
  kind: string;
  text: string;
  x_m: number | null;
  y_m: number | null;
}

export interface Story {
  name: string;
  t0_ns: number;
  summary: {
    duration_s: number;
    distance_m: number;
    mean_speed_mps: number;
    moving_speed_mps: number;
    stopped_s: number;
    interventions: number;
    waypoints_total: number;
    waypoints_reached: number;
    final_state: string;
    success: boolean;
    collisions: number;
  };
  events: StoryEvent[];
  track: { t_s: number; x_m: number; y_m: number; speed_mps: number; mu: number | null; nu: number | null }[];
  waypoints: [number, number][];
  series: Record<string, Band>;
  missing: string[];
  /** Where the map was wrong (a labelled recording with maps). */
  map_errors?: {
    labels: number;
    matched: number;
    lead_s: number;
    mae_mu: number;
    mae_nu: number;
    true_mae_mu: number | null;
    true_mae_nu: number | null;
    points: { t_s: number; x_m: number; y_m: number; predicted_mu: number; label_mu: number; predicted_nu: number; label_nu: number }[];
  };
}

/** The strips of the timeline, top to bottom: the series each draws and their colours. */
const STRIPS: { title: string; keys: [string, string][] }[] = [
  { title: "μ, ν (RHE; faint: the truth, in the sim)", keys: [["mu", "#ffd166"], ["nu", "#06d6a0"], ["true_mu", "#ffd16688"], ["true_nu", "#06d6a088"]] },
  { title: "speed, m/s (commanded, achieved)", keys: [["speed_cmd_mps", "#8ecae6"], ["speed_mps", "#ffffff"]] },
  { title: "MPPI total cost", keys: [["mppi_cost", "#f4a261"]] },
  { title: "MPPI effective samples", keys: [["mppi_ess", "#c77dff"]] },
  { title: "GNSS σ, m · RHE Δθ, °", keys: [["gnss_sigma_m", "#90be6d"], ["dtheta_deg", "#ef476f"]] },
  { title: "robot link: oldest required sensor, s", keys: [["link_age_s", "#ff9f1c"]] },
];


function clock(s: number): string {
  const m = Math.floor(s / 60);
  return `${m}:${(s - m * 60).toFixed(1).padStart(4, "0")}`;
}

export interface ReviewHooks {
  /** The recording being replayed, if known. */
  opened(): string | null;
  /** Seeks the replay to a log time (ns). */
  seek(t_ns: number): void;
  /** The recording a live session is writing, if any. */
  writing(): string | null;
  /** A listed recording's size in bytes. */
  sizeOf(name: string): number | null;
}

export function mountReview(store: Store, hooks: ReviewHooks): { root: HTMLElement; render: () => void } {
  const colourBy = h(
    "select",
    { "data-testid": "review-colour", title: "What the track's colour shows" },
    h("option", { value: "mu" }, "track: μ"),
    h("option", { value: "nu" }, "track: ν"),
    h("option", { value: "speed" }, "track: speed"),
    h("option", { value: "error" }, "track: map μ error"),
  );
  const reportBtn = h("button", { "data-testid": "review-report", title: "Download the mission report (one HTML file that opens offline)" }, "Report");
  const sofar = h("button", { "data-testid": "review-sofar", title: "Read the recording of this run up to now" }, "Review this run");
  // Zoomed in, the shown range can be downloaded as a recording of its own (its size, in
  // proportion to the whole file's, is shown first).
  const rangeLink = h("a", { class: "small dl", "data-testid": "review-range", hidden: true }, "");
  const { root, body, badge } = panel("review", "Mission review", rangeLink, sofar, colourBy, reportBtn);
  const summary = h("div", { class: "note", "data-testid": "review-summary" });
  const canvas = h("canvas", { "data-testid": "review-timeline", class: "review-timeline" });
  const trackCanvas = h("canvas", { "data-testid": "review-track", class: "review-track" });
  const list = h("ul", { class: "review-events", "data-testid": "review-events" });
  const missing = h("div", { class: "note warn", "data-testid": "review-missing" });
  body.append(summary, missing, h("div", { class: "canvas-wrap" }, canvas), h("div", { class: "review-row" }, h("div", { class: "canvas-wrap review-map" }, trackCanvas), h("div", { class: "scroll review-list" }, list)));
  root.hidden = true;

  let story: Story | null = null;
  let loading = "";
  let view: [number, number] = [0, 1];
  let lastDraw = "";

  const api = async (path: string) => {
    const r = await fetch(store.client.httpUrl(path), { headers: store.client.authHeaders() });
    if (!r.ok) throw new Error(`GET ${path}: HTTP ${r.status} ${(await r.text()).slice(0, 200)}`);
    return r;
  };

  async function load(name: string): Promise<void> {
    loading = name;
    story = null;
    setText(summary, `reading ${name}…`);
    try {
      const buckets = Math.max(200, Math.min(4000, Math.round(canvas.clientWidth || 800)));
      const s = (await (await api(`/api/recordings/${encodeURIComponent(name)}/story?buckets=${buckets}`)).json()) as Story;
      if (loading !== name) return;
      story = s;
      view = [0, Math.max(1e-3, s.summary.duration_s)];
      const m = s.summary;
      setText(
        summary,
        `${fmt(m.distance_m, 1, " m")} in ${clock(m.duration_s)} · mean ${fmt(m.mean_speed_mps, 2, " m/s")}, moving ${fmt(m.moving_speed_mps, 2, " m/s")} · stopped ${fmt(m.stopped_s, 0, " s")} · waypoints ${m.waypoints_reached}/${m.waypoints_total} · ${m.success ? "success" : m.final_state} · ${m.interventions} interventions · ${m.collisions} collisions`,
      );
      const me = s.map_errors;
      const errorOption = colourBy.querySelector<HTMLOptionElement>('option[value="error"]');
      if (errorOption) errorOption.disabled = !me;
      if (!me && colourBy.value === "error") colourBy.value = "mu";
      const mapLine = me
        ? ` · map against labels: MAE μ ${fmt(me.mae_mu, 3)}, ν ${fmt(me.mae_nu, 3)} at ${me.matched} of ${me.labels} places${me.true_mae_mu !== null ? ` (against the truth μ ${fmt(me.true_mae_mu, 3)}, ν ${fmt(me.true_mae_nu, 3)})` : ""}`
        : "";
      summary.textContent += mapLine;
      setText(missing, s.missing.join(" · "));
      missing.hidden = !s.missing.length;
      list.replaceChildren(
        ...s.events.map((e, i) =>
          h(
            "li",
            { "data-index": String(i), "data-kind": e.kind, title: "Seek the replay here" },
            h("span", { class: "dot", style: `background:${eventColour(e.kind)}` }),
            h("span", { class: "t" }, clock(e.t_s)),
            ` ${e.kind}: ${e.text}`,
          ),
        ),
      );
      canvas.dataset.events = String(s.events.length);
      canvas.dataset.duration = String(m.duration_s);
      lastDraw = "";
    } catch (e) {
      if (loading === name) setText(summary, `could not read the mission: ${(e as Error).message}`);
    }
  }

  const seekTo = (t_s: number) => {
    if (!story || store.client.info?.mode !== "replay") return;
    hooks.seek(story.t0_ns + t_s * 1e9);
  };
  list.addEventListener("click", (ev) => {
    const li = (ev.target as HTMLElement).closest("li");
    const i = Number(li?.dataset.index);
    if (story && li && Number.isFinite(i)) seekTo(story.events[i].t_s);
  });
  const timeAt = (clientX: number) => {
    const r = canvas.getBoundingClientRect();
    return view[0] + ((clientX - r.left - LEFT) / Math.max(1, r.width - LEFT - 8)) * (view[1] - view[0]);
  };
  canvas.addEventListener("click", (ev) => seekTo(Math.max(0, timeAt(ev.clientX))));
  canvas.addEventListener("wheel", (ev) => {
    if (!story) return;
    ev.preventDefault();
    const t = timeAt(ev.clientX);
    const k = ev.deltaY > 0 ? 1.25 : 0.8;
    const whole = story.summary.duration_s;
    const a = Math.max(0, t - (t - view[0]) * k),
      b = Math.min(whole, t + (view[1] - t) * k);
    if (b - a > 0.5) view = [a, b];
    lastDraw = "";
  });
  colourBy.addEventListener("change", () => (lastDraw = ""));
  canvas.addEventListener("dblclick", () => {
    if (story) view = [0, story.summary.duration_s];
    lastDraw = "";
  });
  reportBtn.addEventListener("click", async () => {
    const name = hooks.opened();
    if (!name) return;
    try {
      const r = await api(`/api/recordings/${encodeURIComponent(name)}/report`);
      const url = URL.createObjectURL(await r.blob());
      const a = h("a", { href: url, download: `${name.replace(/\.mcap$/, "")}.html` });
      document.body.append(a);
      a.click();
      a.remove();
      setTimeout(() => URL.revokeObjectURL(url), 10000);
    } catch (e) {
      store.toast(2, `report: ${(e as Error).message}`);
    }
  });

  const LEFT = 8;
  function drawTimeline(cursor_s: number | null): void {
    const { ctx, w, h: hh } = clearCanvas(canvas);
    if (!story) return;
    const strips = STRIPS.filter((s) => s.keys.some(([k]) => story!.series[k]?.t_s.length));
    const sh = (hh - 14) / Math.max(1, strips.length);
    const sx = (t: number) => LEFT + ((t - view[0]) / (view[1] - view[0])) * (w - LEFT - 8);
    ctx.font = "10px system-ui, sans-serif";
    strips.forEach((strip, i) => {
      const y0 = i * sh + 2,
        y1 = (i + 1) * sh - 2;
      const bands = strip.keys.map(([k, c]) => [story!.series[k], c] as const).filter(([b]) => b?.t_s.length);
      let lo = Infinity,
        hi = -Infinity;
      for (const [b] of bands)
        for (let j = 0; j < b.t_s.length; j++) {
          if (b.t_s[j] < view[0] || b.t_s[j] > view[1]) continue;
          lo = Math.min(lo, b.min[j]);
          hi = Math.max(hi, b.max[j]);
        }
      if (!(hi > lo)) [lo, hi] = [lo - 0.5, lo + 0.5];
      const sy = (v: number) => y1 - ((v - lo) / (hi - lo)) * (y1 - y0 - 10);
      ctx.strokeStyle = "#2a2f36";
      ctx.strokeRect(LEFT, y0, w - LEFT - 8, y1 - y0);
      for (const [b, c] of bands) {
        // The min–max band of each bucket, and its upper edge as a line.
        const idx: number[] = [];
        for (let j = 0; j < b.t_s.length; j++) if (b.t_s[j] >= view[0] && b.t_s[j] <= view[1]) idx.push(j);
        if (!idx.length) continue;
        ctx.beginPath();
        idx.forEach((j, n) => (n === 0 ? ctx.moveTo(sx(b.t_s[j]), sy(b.max[j])) : ctx.lineTo(sx(b.t_s[j]), sy(b.max[j]))));
        for (let n = idx.length - 1; n >= 0; n--) ctx.lineTo(sx(b.t_s[idx[n]]), sy(b.min[idx[n]]));
        ctx.closePath();
        ctx.fillStyle = c;
        ctx.globalAlpha = 0.35;
        ctx.fill();
        ctx.globalAlpha = 1;
        ctx.strokeStyle = c;
        ctx.beginPath();
        idx.forEach((j, n) => (n === 0 ? ctx.moveTo(sx(b.t_s[j]), sy(b.max[j])) : ctx.lineTo(sx(b.t_s[j]), sy(b.max[j]))));
        ctx.stroke();
      }
      ctx.fillStyle = "#aab";
      ctx.fillText(`${strip.title}  [${fmt(lo, 2)} – ${fmt(hi, 2)}]`, LEFT + 4, y0 + 10);
    });
    for (const e of story.events) {
      const x = sx(e.t_s);
      if (x < LEFT || x > w - 8) continue;
      ctx.strokeStyle = eventColour(e.kind);
      ctx.globalAlpha = 0.7;
      ctx.beginPath();
      ctx.moveTo(x, 0);
      ctx.lineTo(x, hh - 12);
      ctx.stroke();
      ctx.globalAlpha = 1;
    }
    ctx.fillStyle = "#99a";
    ctx.fillText(clock(view[0]), LEFT, hh - 2);
    ctx.textAlign = "right";
    ctx.fillText(clock(view[1]), w - 8, hh - 2);
    ctx.textAlign = "left";
    if (cursor_s !== null) {
      const x = sx(cursor_s);
      ctx.strokeStyle = "#fff";
      ctx.lineWidth = 2;
      ctx.beginPath();
      ctx.moveTo(x, 0);
      ctx.lineTo(x, hh - 12);
      ctx.stroke();
      ctx.lineWidth = 1;
      canvas.dataset.cursorS = cursor_s.toFixed(2);
    }
  }

  function drawTrack(cursor_s: number | null): void {
    const { ctx, w, h: hh } = clearCanvas(trackCanvas);
    if (!story || !story.track.length) return;
    const xs = story.track.map((p) => p.x_m).concat(story.waypoints.map((p) => p[0]));
    const ys = story.track.map((p) => p.y_m).concat(story.waypoints.map((p) => p[1]));
    const [x0, x1, y0, y1] = [Math.min(...xs), Math.max(...xs), Math.min(...ys), Math.max(...ys)];
    const k = Math.min((w - 20) / Math.max(1, x1 - x0), (hh - 20) / Math.max(1, y1 - y0));
    const at = (x: number, y: number): [number, number] => [w / 2 + (x - (x0 + x1) / 2) * k, hh / 2 - (y - (y0 + y1) / 2) * k];
    const byError = colourBy.value === "error" && story.map_errors;
    ctx.lineWidth = byError ? 1.5 : 3;
    for (let i = 1; i < story.track.length; i++) {
      const a = story.track[i - 1],
        b = story.track[i];
      // μ and ν on the maps' ramp; speed on the same ramp over 0–1 m/s.
      const v = colourBy.value === "nu" ? b.nu : colourBy.value === "speed" ? Math.min(1, b.speed_mps) : b.mu;
      const [r, g, bb] = ramp(v ?? NaN);
      ctx.strokeStyle = byError ? "#555" : v === null ? "#777" : `rgb(${r},${g},${bb})`;
      ctx.beginPath();
      ctx.moveTo(...at(a.x_m, a.y_m));
      ctx.lineTo(...at(b.x_m, b.y_m));
      ctx.stroke();
    }
    ctx.lineWidth = 1;
    if (byError && story.map_errors) {
      for (const p of story.map_errors.points) {
        const [x, y] = at(p.x_m, p.y_m);
        ctx.fillStyle = errorColour(p.predicted_mu - p.label_mu);
        ctx.fillRect(x - 1.5, y - 1.5, 3, 3);
      }
    }
    // A lap route repeats its waypoints: each place is drawn once, with its first number.
    const drawn = new Set<string>();
    story.waypoints.forEach((p, i) => {
      const key = `${p[0].toFixed(1)},${p[1].toFixed(1)}`;
      if (drawn.has(key)) return;
      drawn.add(key);
      const [x, y] = at(p[0], p[1]);
      ctx.strokeStyle = "#fff";
      ctx.beginPath();
      ctx.arc(x, y, 6, 0, 2 * Math.PI);
      ctx.stroke();
      ctx.fillStyle = "#fff";
      ctx.fillText(String(i + 1), x - 3, y + 3);
    });
    for (const e of story.events) {
      if (e.x_m === null || e.y_m === null || e.kind === "mission" || e.kind === "lease") continue;
      const [x, y] = at(e.x_m, e.y_m);
      ctx.fillStyle = eventColour(e.kind);
      ctx.beginPath();
      ctx.arc(x, y, 3.5, 0, 2 * Math.PI);
      ctx.fill();
    }
    if (cursor_s !== null) {
      const i = Math.min(story.track.length - 1, story.track.findIndex((p) => p.t_s >= cursor_s));
      const p = story.track[i < 0 ? story.track.length - 1 : i];
      const [x, y] = at(p.x_m, p.y_m);
      ctx.strokeStyle = "#fff";
      ctx.lineWidth = 2;
      ctx.beginPath();
      ctx.arc(x, y, 7, 0, 2 * Math.PI);
      ctx.stroke();
      ctx.lineWidth = 1;
    }
  }

  // Live, the run's own recording is reviewed on request and once when a mission ends (the file
  // is read up to its last complete chunk); a replay is reviewed as soon as it opens.
  let liveAsked = false;
  let lastMission = "";
  sofar.addEventListener("click", () => {
    liveAsked = true;
    const name = hooks.writing();
    if (name) load(name);
  });
  const current = (): string | null => {
    if (store.client.info?.mode === "replay") return hooks.opened();
    const state = store.mission?.state ?? "";
    if (state !== lastMission) {
      if (lastMission === "running" && ["reached", "failed", "aborted"].includes(state)) liveAsked = true;
      lastMission = state;
      if (liveAsked && hooks.writing()) loading = "";
    }
    return liveAsked ? hooks.writing() : null;
  };

  function render(): void {
    const replay = store.client.info?.mode === "replay";
    sofar.hidden = replay;
    const name = current();
    // Live, the panel stays (folded to its header) so that the run can be reviewed.
    root.hidden = replay ? !name : !hooks.writing();
    body.hidden = !name;
    if (!name) {
      loading = "";
      story = null;
      return;
    }
    if (loading !== name) load(name);
    const pb = store.client.playback;
    const cursor = story && pb ? (pb.currentTimeNs - story.t0_ns) / 1e9 : null;
    const key = `${canvas.clientWidth}x${canvas.clientHeight}:${view.join(",")}:${cursor?.toFixed(1)}:${story ? story.name : ""}`;
    if (key === lastDraw) return;
    lastDraw = key;
    drawTimeline(cursor);
    drawTrack(cursor);
    const whole = story?.summary.duration_s ?? 0;
    const zoomed = !!story && view[1] - view[0] < 0.98 * whole;
    rangeLink.hidden = !zoomed;
    if (story && zoomed) {
      const bytes = hooks.sizeOf(name);
      const [a, b] = [story.t0_ns + view[0] * 1e9, story.t0_ns + view[1] * 1e9].map(Math.round);
      const u = new URL(store.client.httpUrl(`/api/recordings/${encodeURIComponent(name)}/clip`));
      u.searchParams.set("from_ns", String(a));
      u.searchParams.set("to_ns", String(b));
      u.searchParams.set("token", store.client.token);
      rangeLink.setAttribute("href", u.toString());
      rangeLink.setAttribute("download", "");
      setText(rangeLink, `⬇ ${clock(view[0])}–${clock(view[1])}${bytes ? ` (≈ ${size((bytes * (view[1] - view[0])) / whole)})` : ""}`);
    }
    setBadge(badge, story ? `${story.events.length} events · ${cursor !== null ? clock(Math.max(0, cursor)) : "—"}` : "reading…", story ? "ok" : "");
  }

  return { root, render };
}
