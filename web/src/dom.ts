//! Small DOM helpers shared by the panels.

import protocol from "./protocol.json";

type Attrs = Record<string, string | number | boolean | ((ev: Event) => void) | undefined>;

/** Creates an element: `h("button", {class: "x", onclick: f}, "Text")`. */
export function h<K extends keyof HTMLElementTagNameMap>(tag: K, attrs: Attrs = {}, ...children: (Node | string | null | undefined)[]): HTMLElementTagNameMap[K] {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === undefined || v === false) continue;
    if (typeof v === "function") el.addEventListener(k.replace(/^on/, ""), v as EventListener);
    else if (k === "class") el.className = String(v);
    else if (v === true) el.setAttribute(k, "");
    else el.setAttribute(k, String(v));
  }
  for (const c of children) if (c !== null && c !== undefined) el.append(c);
  return el;
}

/** A panel: a titled section with a body and an optional toolbar. */
export function panel(id: string, title: string, ...tools: Node[]): { root: HTMLElement; body: HTMLElement; badge: HTMLElement } {
  const badge = h("span", { class: "badge" });
  const body = h("div", { class: "body" });
  const root = h("section", { id, class: "panel" }, h("header", {}, h("h2", {}, title), badge, h("div", { class: "tools" }, ...tools)), body);
  return { root, body, badge };
}

export function setBadge(el: HTMLElement, text: string, kind: "" | "ok" | "warn" | "bad" | "stale" = ""): void {
  if (el.textContent !== text) el.textContent = text;
  const cls = `badge ${kind}`.trim();
  if (el.className !== cls) el.className = cls;
}

export function setText(el: HTMLElement, text: string): void {
  if (el.textContent !== text) el.textContent = text;
}

export function fmt(v: number | null | undefined, digits = 2, unit = ""): string {
  return v === null || v === undefined || !Number.isFinite(v) ? "—" : `${v.toFixed(digits)}${unit}`;
}

/** Sizes a canvas's backing store to its CSS box times the device pixel ratio; true if changed. */
export function fitCanvas(c: HTMLCanvasElement): boolean {
  const dpr = window.devicePixelRatio || 1;
  const w = Math.max(1, Math.round(c.clientWidth * dpr));
  const hh = Math.max(1, Math.round(c.clientHeight * dpr));
  if (c.width !== w || c.height !== hh) {
    c.width = w;
    c.height = hh;
    return true;
  }
  return false;
}

/** Fits `c` to its box, sets CSS-pixel coordinates and clears it to the panels' dark ground;
 * returns the context and the size in CSS pixels. */
export function clearCanvas(c: HTMLCanvasElement): { ctx: CanvasRenderingContext2D; w: number; h: number; dpr: number } {
  fitCanvas(c);
  const ctx = c.getContext("2d")!;
  const dpr = window.devicePixelRatio || 1;
  const w = c.clientWidth,
    h = c.clientHeight;
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.fillStyle = "#15191e";
  ctx.fillRect(0, 0, w, h);
  return { ctx, w, h, dpr };
}

export function download(name: string, mime: string, text: string): void {
  const url = URL.createObjectURL(new Blob([text], { type: mime }));
  const a = h("a", { href: url, download: name });
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}

/** The colours shared with the server's report: `protocol::colours` in the contract. */
const COLOURS = protocol.colours;
type Rgb = [number, number, number];

/** The traversability ramp's stops, 0 blocked → 1 free. */
const STOPS = COLOURS.traversability as Rgb[];

/** `stops` at `t` in [0, 1], evenly spaced and linear between them: the server's rule. */
export function interpolate(stops: Rgb[], t: number): Rgb {
  const x = Math.min(1, Math.max(0, t)) * (stops.length - 1);
  const i = Math.min(stops.length - 2, Math.floor(x));
  const f = x - i;
  const a = stops[i],
    b = stops[i + 1];
  return [a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f, a[2] + (b[2] - a[2]) * f];
}

/** The traversability ramp for values in [0, 1]; dark grey where there is no value. */
export function ramp(v: number): Rgb {
  if (!Number.isFinite(v)) return [40, 40, 40];
  return interpolate(STOPS, v);
}

/** An absolute error's colour: green at 0, amber at half the scale, red from its end on. */
export function errorColour(e: number): string {
  const [r, g, b] = interpolate(COLOURS.error as Rgb[], Math.abs(e) / COLOURS.error_full_scale);
  return `rgb(${Math.round(r)},${Math.round(g)},${Math.round(b)})`;
}

/** An event kind's colour. */
export function eventColour(kind: string): string {
  return (COLOURS.events as Record<string, string>)[kind] ?? COLOURS.event_default;
}

export function rampCss(): string {
  return `linear-gradient(to right, ${STOPS.map((s, i) => `rgb(${s.join(",")}) ${(i / (STOPS.length - 1)) * 100}%`).join(", ")})`;
}
