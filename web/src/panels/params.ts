//! Parameters panel: one row per parameter of the server's table (src/protocol.json, which the
//! server generates), each change showing whether the server took it. Below, the MPPI critics'
//! weights and costs from /mppi/critics.

import { h, panel, setBadge } from "../dom";
import protocol from "../protocol.json";
import type { Store } from "../store";

/** One parameter as the server's table gives it. */
export interface ParamSpec {
  name: string;
  type: "integer" | "float" | "string";
  min?: number;
  /** The value must be above `min`, not equal to it. */
  min_exclusive?: boolean;
  /** For floats a magnitude limit, so a row can offer a range. */
  max?: number;
  step?: number;
  options?: string[];
  default: number | string | null;
  unit: string | null;
  /** Who may set it: the controller, each client for itself, or anyone. */
  lease: "required" | "per_client" | "none";
  label: string;
  description: string;
}

export const PARAMETERS = protocol.parameters as ParamSpec[];

/** How the panel shows one parameter: only presentation is decided here, the rest is the table's. */
export interface ParamRow {
  spec: ParamSpec;
  control: "slider" | "number" | "select";
  /** The input's bounds; an exclusive minimum starts one step above it. */
  min?: number;
  max?: number;
  step?: number;
  /** Whether a value goes out while the control moves (else when it is released or left). */
  live: boolean;
}

/** A slider for a bounded range of at most this many steps, a number box for a wider one. */
const MAX_SLIDER_STEPS = 100;

export function rowOf(spec: ParamSpec): ParamRow {
  if (spec.type === "string") return { spec, control: "select", live: false };
  const step = spec.step ?? (spec.type === "integer" ? 1 : undefined);
  const min = spec.min !== undefined && spec.min_exclusive && step !== undefined ? spec.min + step : spec.min;
  const bounded = min !== undefined && spec.max !== undefined && step !== undefined;
  const slider = bounded && (spec.max! - min!) / step! <= MAX_SLIDER_STEPS;
  // An integer slider has few positions, each one a value worth seeing applied as it is passed.
  return { spec, control: slider ? "slider" : "number", min, max: spec.max, step, live: slider && spec.type === "integer" };
}

/** The panel's rows: one per parameter of the table, in its order. */
export function paramRows(): ParamRow[] {
  return PARAMETERS.map(rowOf);
}

export function mountParams(store: Store): { root: HTMLElement; render: () => void } {
  const { root, body, badge } = panel("params", "Parameters");
  const rows = new Map<string, { input: HTMLInputElement | HTMLSelectElement; value: HTMLElement; ack: HTMLElement; busy: boolean; touched: number }>();
  const table = h("div", { class: "params" });
  const critics = h("tbody");
  const criticTable = h("table", { class: "critics", hidden: true }, h("thead", {}, h("tr", {}, h("th", {}, "critic"), h("th", {}, "weight"), h("th", {}, "cost"))), critics);
  body.append(table, criticTable);
  let criticMsg: { critics: { name: string; enabled?: boolean; weight?: number; cost: number }[]; total: number } | null = null;
  let criticShown = 0;
  store.client.on("/mppi/critics", (m) => (criticMsg = m as typeof criticMsg));

  for (const r of paramRows()) {
    const s = r.spec;
    const input: HTMLInputElement | HTMLSelectElement =
      r.control === "select"
        ? h("select", { "data-param": s.name }, ...(s.options ?? []).map((o) => h("option", { value: o }, o)))
        : h("input", {
            type: r.control === "slider" ? "range" : "number",
            min: r.min,
            max: r.max,
            step: r.step,
            "data-param": s.name,
          });
    const value = h("span", { class: "pval" });
    const ack = h("span", { class: "ack", "data-ack": s.name });
    const row = { input, value, ack, busy: false, touched: 0 };
    rows.set(s.name, row);
    table.append(h("label", { class: "prow", title: s.description }, h("span", { class: "plabel" }, s.label, s.unit ? h("small", {}, ` ${s.unit}`) : null), input, value, ack));

    const send = () => {
      const raw = input.value;
      const v = s.type === "string" ? raw : s.type === "integer" ? Math.round(Number(raw)) : Number(raw);
      if (typeof v === "number" && !Number.isFinite(v)) {
        ack.textContent = "✗ not a number";
        ack.className = "ack bad";
        return;
      }
      row.touched = performance.now();
      ack.textContent = "… sending";
      ack.className = "ack";
      ack.dataset.state = "pending";
      store.client.setParam(s.name, v).then(
        (accepted) => {
          ack.textContent = `✓ acknowledged${accepted !== undefined && accepted !== v ? ` as ${String(accepted)}` : ""}`;
          ack.className = "ack ok";
          ack.dataset.state = "ok";
          ack.dataset.value = String(accepted);
        },
        (e: Error) => {
          ack.textContent = `✗ refused: ${e.message}`;
          ack.className = "ack bad";
          ack.dataset.state = "refused";
          // Show the value the server kept.
          row.touched = 0;
          const kept = store.client.params.get(s.name);
          if (kept !== undefined) {
            input.value = String(kept);
            value.textContent = String(kept);
          }
        },
      );
    };
    if (r.control === "slider") {
      input.addEventListener("input", () => {
        value.textContent = input.value;
        if (r.live) send();
      });
      if (!r.live) input.addEventListener("change", send);
    } else input.addEventListener("change", send);
  }

  function render(): void {
    const now = performance.now();
    if (criticMsg && now - criticShown > 500) {
      criticShown = now;
      criticTable.hidden = false;
      const c = criticMsg;
      critics.replaceChildren(
        ...c.critics.map((k) =>
          h("tr", { class: k.enabled === false ? "off" : "" }, h("td", {}, k.name), h("td", {}, k.weight === undefined ? "" : k.weight.toFixed(2)), h("td", {}, k.cost.toFixed(3))),
        ),
        h("tr", { class: "total" }, h("td", {}, "total"), h("td"), h("td", {}, c.total.toFixed(3))),
      );
    }
    const p = store.client.params;
    const ctl = store.inControl();
    setBadge(badge, p.size === 0 ? "no parameters yet" : ctl === false ? "view only" : `${p.size} parameters`, p.size === 0 ? "stale" : ctl === false ? "warn" : "ok");
    for (const [name, row] of rows) {
      const v = p.get(name);
      row.input.closest("label")?.classList.toggle("missing", v === undefined);
      // Don't fight the operator: leave a control alone for a moment after it was moved.
      if (v === undefined || document.activeElement === row.input || performance.now() - row.touched < 2000) continue;
      const text = String(v);
      if (row.input.value !== text) row.input.value = text;
      const shown = typeof v === "number" && !Number.isInteger(v) ? v.toFixed(2) : text;
      if (row.value.textContent !== shown) row.value.textContent = shown;
    }
  }
  return { root, render };
}
