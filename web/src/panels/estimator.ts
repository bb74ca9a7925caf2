//! Estimator panel: time plots of μ, ν, Δθ and the RHE solve time (uPlot), over the last minute.

import uPlot from "uplot";
import "uplot/dist/uPlot.min.css";
import { fmt, h, panel, setBadge, setText } from "../dom";
import type { Estimate } from "../messages";
import type { Store } from "../store";

const WINDOW_S = 60;
const MAX_POINTS = 1200;

export function mountEstimator(store: Store): { root: HTMLElement; render: () => void } {
  const { root, body, badge } = panel("estimator", "Estimator (RHE)");
  const values = h("div", { class: "values", "data-testid": "rhe-values" });
  const plots = h("div", { class: "plots" });
  body.append(values, plots);

  const t: number[] = [],
    mu: number[] = [],
    nu: number[] = [],
    dth: number[] = [],
    solve: number[] = [];
  let t0: number | null = null;
  let changed = false;
  store.client.on("/rhe/estimate", (m) => {
    const e = m as Estimate;
    if (t0 === null || e.t_ns / 1e9 - t0 < (t.at(-1) ?? -Infinity)) {
      // First sample, or time went back (replay seek): start over.
      t0 = e.t_ns / 1e9;
      for (const a of [t, mu, nu, dth, solve]) a.length = 0;
    }
    t.push(e.t_ns / 1e9 - t0);
    mu.push(e.mu);
    nu.push(e.nu);
    dth.push((e.dtheta_rad * 180) / Math.PI);
    solve.push(e.solve_ms);
    while (t.length > MAX_POINTS || (t.length && t[t.length - 1] - t[0] > WINDOW_S)) for (const a of [t, mu, nu, dth, solve]) a.shift();
    changed = true;
  });

  type Range = [number, number] | ((u: uPlot, lo: number, hi: number) => [number, number]);
  const mk = (title: string, series: { label: string; stroke: string }[], range: Range) => {
    const el = h("div", { class: "plot" });
    plots.append(el);
    const opts: uPlot.Options = {
      title,
      width: 300,
      height: 120,
      legend: { show: true, live: false },
      cursor: { show: false },
      scales: { x: { time: false }, y: { range } },
      axes: [
        { stroke: "#9aa4b1", grid: { stroke: "#252b33" }, size: 28, values: (_u, vals) => vals.map((v) => `${v.toFixed(vals.length > 1 && Math.abs(vals[1] - vals[0]) < 1 ? 1 : 0)}s`) },
        { stroke: "#9aa4b1", grid: { stroke: "#252b33" }, size: 44 },
      ],
      series: [{}, ...series.map((s) => ({ ...s, width: 1.5 }))],
    };
    return { el, plot: new uPlot(opts, [[], ...series.map(() => [])], el) };
  };
  const pMuNu = mk("traction μ, ν", [
    { label: "μ", stroke: "#06d6a0" },
    { label: "ν", stroke: "#ffd166" },
  ], [0, 1.2]);
  // Small values keep a readable span instead of uPlot's 0–100 for a flat line.
  const pDth = mk("compass offset Δθ (°)", [{ label: "Δθ", stroke: "#118ab2" }], (_u, lo, hi) => [Math.min(-2, lo - 0.5), Math.max(2, hi + 0.5)]);
  const pSolve = mk("RHE solve time (ms)", [{ label: "solve", stroke: "#ef476f" }], (_u, _lo, hi) => [0, Math.max(5, hi * 1.2)]);
  const all = [pMuNu, pDth, pSolve];

  let last = 0;
  new ResizeObserver(() => {
    for (const p of all) p.plot.setSize({ width: Math.max(200, p.el.clientWidth), height: 120 });
  }).observe(plots);

  function render(): void {
    const now = performance.now();
    if (now - last < 250) return;
    last = now;
    const e = store.estimate;
    const stale = store.stale("/rhe/estimate");
    if (!e) setBadge(badge, "waiting for /rhe/estimate", "stale");
    else if (stale) setBadge(badge, "STALE", "stale");
    else if (!e.ok) setBadge(badge, `not ok${e.reason ? `: ${e.reason}` : ""}`, "bad");
    else setBadge(badge, `ok · quality ${fmt(e.quality, 2)}`, "ok");
    if (e)
      setText(
        values,
        `μ ${fmt(e.mu, 3)} · ν ${fmt(e.nu, 3)} · Δθ ${fmt((e.dtheta_rad * 180) / Math.PI, 1, "°")} · solve ${fmt(e.solve_ms, 1, " ms")} (${e.iterations} it)`,
      );
    values.classList.toggle("stale", stale);
    if (!changed) return;
    changed = false;
    pMuNu.plot.setData([t, mu, nu]);
    pDth.plot.setData([t, dth]);
    pSolve.plot.setData([t, solve]);
  }

  return { root, render };
}
