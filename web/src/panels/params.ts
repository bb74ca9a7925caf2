//! Parameters panel: the clearance kernel (odd 1–9, sent as the slider moves), the MPPI weights,
//! the speed limit and the view settings; each change shows whether the server took it.

import { h, panel, setBadge } from "../dom";
import type { Store } from "../store";

interface Spec {
  name: string;
  label: string;
  kind: "slider" | "number" | "select";
  min?: number;
  max?: number;
  step?: number;
  options?: string[];
  integer?: boolean;
  hint?: string;
}

const SPECS: Spec[] = [
  { name: "clearance_k", label: "Clearance kernel k", kind: "slider", min: 1, max: 9, step: 2, integer: true, hint: "odd, cells" },
  { name: "max_speed_mps", label: "Speed limit", kind: "slider", min: 0.1, max: 2, step: 0.05, hint: "m/s" },
  { name: "w_mu", label: "W μ", kind: "number", min: 0, step: 0.1, hint: "reward weight" },
  { name: "w_nu", label: "W ν", kind: "number", min: 0, step: 0.1, hint: "reward weight" },
  { name: "q_pos", label: "Q position", kind: "number", min: 0, step: 0.1 },
  { name: "q_yaw", label: "Q yaw", kind: "number", min: 0, step: 0.1 },
  { name: "qn_pos", label: "Q terminal", kind: "number", min: 0, step: 0.1 },
  { name: "r_v", label: "R v", kind: "number", min: 0, step: 0.01 },
  { name: "r_omega", label: "R ω", kind: "number", min: 0, step: 0.01 },
  { name: "lambda", label: "λ temperature", kind: "number", min: 0, step: 0.01 },
  { name: "perception_mode", label: "Perception", kind: "select", options: ["geometric", "oracle", "learned"] },
  { name: "camera_quality", label: "Camera quality", kind: "slider", min: 10, max: 95, step: 5, integer: true, hint: "JPEG, this client" },
];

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

  for (const s of SPECS) {
    const input: HTMLInputElement | HTMLSelectElement =
      s.kind === "select"
        ? h("select", { "data-param": s.name }, ...(s.options ?? []).map((o) => h("option", { value: o }, o)))
        : h("input", {
            type: s.kind === "slider" ? "range" : "number",
            min: s.min,
            max: s.max,
            step: s.step,
            "data-param": s.name,
          });
    const value = h("span", { class: "pval" });
    const ack = h("span", { class: "ack", "data-ack": s.name });
    const row = { input, value, ack, busy: false, touched: 0 };
    rows.set(s.name, row);
    table.append(h("label", { class: "prow" }, h("span", { class: "plabel" }, s.label, s.hint ? h("small", {}, ` ${s.hint}`) : null), input, value, ack));

    const send = () => {
      const raw = input.value;
      const v = s.kind === "select" ? raw : s.integer ? Math.round(Number(raw)) : Number(raw);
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
    if (s.kind === "slider") {
      input.addEventListener("input", () => {
        value.textContent = input.value;
        if (s.name === "clearance_k") send();
      });
      if (s.name !== "clearance_k") input.addEventListener("change", send);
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
