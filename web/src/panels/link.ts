//! Link panel: round-trip time, frames/s and staleness per stream, dropped frames, and who holds
//! control, with take and release.

import { fmt, h, panel, setBadge, setText } from "../dom";
import { STALE_MS, type Store } from "../store";

export function mountLink(store: Store): { root: HTMLElement; render: () => void } {
  const take = h("button", { "data-testid": "take-control" }, "Take control");
  const release = h("button", { "data-testid": "release-control" }, "Release");
  const { root, body, badge } = panel("link", "Link", take, release);
  const summary = h("div", { class: "readout", "data-testid": "link-summary" });
  const control = h("div", { class: "readout", "data-testid": "control-holder" });
  const tbody = h("tbody");
  const table = h("table", { class: "streams" }, h("thead", {}, h("tr", {}, h("th", {}, "stream"), h("th", {}, "fps"), h("th", {}, "age"), h("th", {}, "dropped"))), tbody);
  body.append(summary, control, table);

  take.addEventListener("click", async () => {
    const held = store.link?.controller;
    const force = held !== null && held !== undefined && held !== store.link?.you;
    if (force && !confirm(`Take control from ${held}?`)) return;
    try {
      const r = await store.client.call("/control/acquire", { name: store.client.clientName, force });
      if (r.ok === false) throw new Error(String(r.message ?? "refused"));
      store.toast(0, "you have control");
    } catch (e) {
      store.toast(2, `take control: ${(e as Error).message}`);
    }
  });
  release.addEventListener("click", async () => {
    try {
      await store.client.call("/control/release", {});
      store.toast(0, "control released");
    } catch (e) {
      store.toast(2, `release: ${(e as Error).message}`);
    }
  });

  const rowsByTopic = new Map<string, HTMLTableRowElement>();
  let last = 0;
  function render(): void {
    const now = performance.now();
    if (now - last < 300) return;
    last = now;
    const c = store.client;
    const st = c.state;
    setBadge(badge, st === "open" ? `${fmt(c.rttMs, 0, " ms")} RTT` : st, st === "open" ? ((c.rttMs ?? 0) > 300 ? "warn" : "ok") : "bad");
    const l = store.link;
    setText(
      summary,
      `${st}${c.info ? ` · ${c.info.mode}` : ""} · RTT ${fmt(c.rttMs, 0, " ms")} · ${l ? `${fmt(l.sent_bytes_per_s / 1024, 0, " KiB/s")} · camera q${l.camera_quality} @ ${fmt(l.camera_fps, 1, " fps")}` : "no /link stats"}`,
    );
    const ctl = store.inControl();
    const holder = l?.controller ?? store.mission?.controller ?? null;
    setText(control, ctl ? `control: you (${l?.you})` : holder ? `control: ${holder} — you are a viewer` : "control: nobody");
    control.dataset.you = String(ctl === true);
    release.disabled = ctl !== true;
    take.disabled = ctl === true;
    const topics = [...new Set([...Object.keys(STALE_MS), ...c.stats.keys()])].filter((t) => c.stats.has(t) || [...c.channels.values()].some((ch) => ch.topic === t));
    for (const t of topics) {
      let tr = rowsByTopic.get(t);
      if (!tr) {
        tr = h("tr", {}, h("td", {}, t), h("td"), h("td"), h("td"));
        rowsByTopic.set(t, tr);
        tbody.append(tr);
      }
      const s = c.stats.get(t);
      const age = c.ageMs(t);
      const stale = store.stale(t);
      const dropped = (l?.dropped?.[t] ?? 0) + (store.dropped.get(t) ?? 0);
      const cells = tr.children as HTMLCollectionOf<HTMLElement>;
      setText(cells[1], fmt(s?.fps, 1));
      setText(cells[2], age === null ? "never" : age < 1000 ? `${age.toFixed(0)} ms` : `${(age / 1000).toFixed(1)} s`);
      setText(cells[3], `${dropped}${s?.errors ? ` · ${s.errors} bad` : ""}`);
      tr.className = stale ? "stale" : "";
      if (s?.lastError) tr.title = s.lastError;
    }
  }
  return { root, render };
}
