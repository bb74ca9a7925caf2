//! Models panel: the model store's models with their verdicts and key figures, a model's
//! evaluation card (its Markdown shown as text, its training curve), and switching the running
//! model (with the control lease, not while a mission runs unpaused). The server checks all of
//! this again; the panel only says in advance why the button is off.

import { fmt, h, panel, setBadge, setText } from "../dom";
import type { Store } from "../store";

export interface ModelFigures {
  mae: number | null;
  mae_vs_truth: number | null;
  diff: number | null;
  lo: number | null;
  hi: number | null;
}

/** One row of `GET /api/models`. */
export interface ModelInfo {
  name: string;
  config: string | null;
  created: string;
  from: string | null;
  has_card: boolean;
  has_curve: boolean;
  verdict: "better" | "worse" | "not shown" | null;
  summary: string | null;
  figures: ModelFigures;
  current: boolean;
  running: boolean;
}

export interface ModelList {
  store: string;
  current: string | null;
  running: string | null;
  models: ModelInfo[];
}

/** Why a switch to `name` is not possible now, or null when it is. */
export function switchBlocked(name: string, o: { running: string | null; inControl: boolean | null; mission: string | null; replay: boolean }): string | null {
  if (o.running === name) return `${name} is running`;
  if (o.replay) return "the console shows a replay: go back to live first";
  if (o.inControl !== true) return "take control (the lease) to switch the model";
  if (o.mission === "running") return "a mission is running: pause it to switch the model";
  return null;
}

/** The verdict as a badge's text and kind; a model with a card but no verdict (a card written
 * before `learn`, as the shipped model's) says so rather than "no card". */
export function verdictBadge(v: ModelInfo["verdict"], hasCard = false): { text: string; kind: "" | "ok" | "warn" | "bad" } {
  switch (v) {
    case "better":
      return { text: "better", kind: "ok" };
    case "worse":
      return { text: "worse", kind: "bad" };
    case "not shown":
      return { text: "not shown", kind: "warn" };
    default:
      return { text: hasCard ? "no verdict" : "no card", kind: "" };
  }
}

/** The key figures of a row, e.g. `MAE 0.070 · Δ −0.012 [−0.018, −0.006]`. */
export function keyFigures(f: ModelFigures | undefined): string {
  if (!f) return "—";
  const parts: string[] = [];
  if (f.mae !== null && f.mae !== undefined) parts.push(`MAE ${fmt(f.mae, 3)}`);
  if (f.mae_vs_truth !== null && f.mae_vs_truth !== undefined) parts.push(`vs truth ${fmt(f.mae_vs_truth, 3)}`);
  if (f.diff !== null && f.diff !== undefined) {
    const s = (v: number | null) => (v === null || !Number.isFinite(v) ? "—" : `${v >= 0 ? "+" : "−"}${Math.abs(v).toFixed(3)}`);
    parts.push(`Δ ${s(f.diff)} [${s(f.lo)}, ${s(f.hi)}]`);
  }
  return parts.length ? parts.join(" · ") : "—";
}

/** The error text of a refused request: the server's `{error}` when it sent one. */
export function errorText(status: number, body: string): string {
  try {
    const v = JSON.parse(body) as { error?: unknown };
    if (typeof v.error === "string") return v.error;
  } catch {
    // Not JSON: the text itself.
  }
  return `HTTP ${status} ${body.slice(0, 200)}`;
}

export function mountModels(store: Store): { root: HTMLElement; render: () => void } {
  const refresh = h("button", { "data-testid": "models-refresh" }, "Refresh");
  const { root, body, badge } = panel("models", "Models", refresh);
  const msg = h("div", { class: "note", "data-testid": "models-msg" });
  const tbody = h("tbody");
  const table = h(
    "table",
    { class: "recs", "data-testid": "models-table" },
    h("thead", {}, h("tr", {}, h("th", {}, "model"), h("th", {}, "config"), h("th", {}, "verdict"), h("th", {}, "figures"), h("th"))),
    tbody,
  );
  const cardTitle = h("strong", {}, "");
  const cardText = h("pre", { class: "card-md", "data-testid": "model-card" });
  const curve = h("img", { class: "card-curve", alt: "training curve", "data-testid": "model-curve" });
  curve.hidden = true;
  const closeCard = h("button", { class: "small" }, "Close");
  const cardBox = h("div", { class: "model-card", hidden: true }, h("div", { class: "card-head" }, cardTitle, closeCard), curve, cardText);
  // Why Switch is off, shown as text (a button's title is out of reach on a phone).
  const hint = h("div", { class: "note warn", "data-testid": "models-hint" });
  body.append(msg, hint, h("div", { class: "scroll" }, table), cardBox);

  let list: ModelList | null = null;
  let busy = false;
  const buttons = new Map<string, HTMLButtonElement>();

  const url = (path: string) => store.client.httpUrl(path);
  const get = async (path: string): Promise<Response> => {
    const r = await fetch(url(path), { headers: store.client.authHeaders() });
    if (!r.ok) throw new Error(errorText(r.status, await r.text()));
    return r;
  };

  function blocked(name: string): string | null {
    if (busy) return "a switch is in progress";
    return switchBlocked(name, {
      running: list?.running ?? null,
      inControl: store.inControl(),
      mission: store.mission?.state ?? null,
      replay: store.client.info?.mode === "replay",
    });
  }

  async function load(): Promise<void> {
    try {
      const r = await get("/api/models");
      list = (await r.json()) as ModelList;
      if (/^could not list/.test(msg.textContent ?? "")) setText(msg, "");
    } catch (e) {
      setText(msg, `could not list models: ${(e as Error).message}`);
      return;
    }
    buttons.clear();
    tbody.replaceChildren(
      ...list.models.map((m) => {
        const v = verdictBadge(m.verdict, m.has_card);
        const sw = h("button", { class: "small", "data-testid": "model-switch", onclick: () => switchTo(m.name) }, "Switch");
        buttons.set(m.name, sw);
        return h(
          "tr",
          { "data-name": m.name, class: m.running ? "running" : "" },
          h("td", { class: "name", title: `${m.created}${m.from ? ` · from ${m.from}` : ""}` }, m.name, m.running ? h("span", { class: "badge ok", "data-testid": "model-running" }, "running") : "", m.current ? h("span", { class: "badge" }, "current") : ""),
          h("td", {}, m.config ?? "—"),
          h("td", { title: m.summary ?? "" }, h("span", { class: `badge ${v.kind}`.trim() }, v.text)),
          h("td", {}, keyFigures(m.figures)),
          h("td", {}, m.has_card ? h("button", { class: "small", "data-testid": "model-card-open", onclick: () => openCard(m) }, "Card") : "", " ", sw),
        );
      }),
    );
    render();
  }

  async function openCard(m: ModelInfo): Promise<void> {
    try {
      const r = await get(`/api/models/${encodeURIComponent(m.name)}/card`);
      setText(cardTitle, `${m.name}: evaluation card`);
      setText(cardText, await r.text());
      if (m.has_curve) {
        const u = new URL(url(`/api/models/${encodeURIComponent(m.name)}/curve.png`));
        u.searchParams.set("token", store.client.token);
        curve.src = u.toString();
        curve.hidden = false;
      } else {
        curve.hidden = true;
        curve.removeAttribute("src");
      }
      cardBox.hidden = false;
    } catch (e) {
      setText(msg, `could not open the card of ${m.name}: ${(e as Error).message}`);
    }
  }
  closeCard.addEventListener("click", () => {
    cardBox.hidden = true;
  });

  async function switchTo(name: string): Promise<void> {
    const why = blocked(name);
    if (why) {
      setText(msg, `cannot switch to ${name}: ${why}`);
      return;
    }
    busy = true;
    setText(msg, `switching to ${name}…`);
    try {
      const r = await fetch(url("/api/models/switch"), {
        method: "POST",
        headers: { ...store.client.authHeaders(), "Content-Type": "application/json" },
        body: JSON.stringify({ name }),
      });
      const text = await r.text();
      if (!r.ok) throw new Error(errorText(r.status, text));
      const v = JSON.parse(text) as { warning?: string };
      setText(msg, v.warning ? `switched to ${name}; ${v.warning}` : `switched to ${name}`);
    } catch (e) {
      setText(msg, `switch to ${name} refused: ${(e as Error).message}`);
    } finally {
      busy = false;
      await load();
    }
  }

  refresh.addEventListener("click", () => void load());
  let loadedFor = "";

  function render(): void {
    // The list is fetched once per connection (and on Refresh or a switch).
    const session = `${store.client.info?.sessionId ?? ""}-${store.client.state}`;
    if (store.client.state === "open" && loadedFor !== session) {
      loadedFor = session;
      void load();
    }
    const running = store.robot?.model ?? list?.running ?? null;
    setBadge(badge, running ? `running ${running}` : "no model", running ? "ok" : "");
    const general = busy ? "a switch is in progress" : switchBlocked("", { running: null, inControl: store.inControl(), mission: store.mission?.state ?? null, replay: store.client.info?.mode === "replay" });
    setText(hint, general ? `Switch is off: ${general}.` : "");
    for (const [name, b] of buttons) {
      const why = blocked(name);
      b.disabled = why !== null;
      const title = why ?? `run ${name} from the next camera frame`;
      if (b.title !== title) b.title = title;
    }
  }

  return { root, render };
}
