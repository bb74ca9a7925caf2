//! Link panel: round-trip time, frames/s and staleness per stream, dropped frames, and who holds
//! control, with take and release; with a live robot, one row per robot topic (rate, age, drops,
//! status, the problem as the row's title) from `/robot/link`.

import { fmt, h, panel, setBadge, setText } from "../dom";
import { STALE_MS, type Store } from "../store";

export function mountLink(store: Store): { root: HTMLElement; render: () => void } {
  const take = h("button", { "data-testid": "take-control" }, "Take control");
  const release = h("button", { "data-testid": "release-control" }, "Release");
  const { root, body, badge } = panel("link", "Link", take, release);
  const summary = h("div", { class: "readout", "data-testid": "link-summary" });
  const control = h("div", { class: "readout", "data-testid": "control-holder" });
  // The link as the robot sees it: the deadman acts on these two numbers.
  const robotSees = h("div", { class: "readout", "data-testid": "robot-sees" });
  const tbody = h("tbody");
  const table = h("table", { class: "streams" }, h("thead", {}, h("tr", {}, h("th", {}, "stream"), h("th", {}, "fps"), h("th", {}, "age"), h("th", {}, "dropped"))), tbody);
  // The live robot's topics (ROS 2): one row per sensor, from /robot/link.
  const robotBody = h("tbody");
  const robotTable = h("table", { class: "streams", "data-testid": "robot-link" }, h("thead", {}, h("tr", {}, h("th", {}, "robot topic"), h("th", {}, "Hz"), h("th", {}, "age"), h("th", {}, "dropped"), h("th", {}, "status"))), robotBody);
  robotTable.hidden = true;
  body.append(summary, control, robotSees, table, robotTable);

  take.addEventListener("click", async () => {
    const held = store.link?.controller;
    const force = held !== null && held !== undefined && held !== store.link?.you;
    if (force && !confirm(`Take control from ${held}? A running mission is paused.`)) return;
    const acquire = async (confirmCode?: string) => {
      const req: Record<string, unknown> = { name: store.client.clientName, force };
      if (confirmCode) req.confirm = confirmCode;
      const r = await store.client.call("/control/acquire", req);
      if (r.ok === false) throw new Error(String(r.message ?? "refused"));
      store.toast(0, "you have control");
    };
    try {
      await acquire();
    } catch (e) {
      const why = (e as Error).message;
      // The holder is still heard from: the server wants the code it printed on its terminal.
      const code = /confirm code/.test(why) ? prompt(`${why}\n\nConfirm code:`) : null;
      if (!code) {
        store.toast(2, `take control: ${why}`);
        return;
      }
      try {
        await acquire(code.trim());
      } catch (e2) {
        store.toast(2, `take control: ${(e2 as Error).message}`);
      }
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
  const robotRows = new Map<string, HTMLTableRowElement>();
  function renderRobot(): void {
    const rl = store.robotLink;
    robotTable.hidden = !rl || rl.topics.length === 0;
    if (!rl) return;
    for (const t of rl.topics) {
      let tr = robotRows.get(t.topic);
      if (!tr) {
        tr = h("tr", { "data-role": t.role }, h("td", {}, `${t.role} ${t.topic}${t.required ? "" : " (optional)"}`), h("td"), h("td"), h("td"), h("td"));
        robotRows.set(t.topic, tr);
        robotBody.append(tr);
      }
      const cells = tr.children as HTMLCollectionOf<HTMLElement>;
      setText(cells[1], fmt(t.rate_hz, 1));
      setText(cells[2], t.age_s === null ? "never" : t.age_s < 1 ? `${(t.age_s * 1000).toFixed(0)} ms` : `${t.age_s.toFixed(1)} s`);
      setText(cells[3], `${t.dropped}${t.refused ? ` · ${t.refused} refused` : ""}`);
      setText(cells[4], t.status);
      tr.className = t.status === "ok" ? "" : "stale";
      tr.title = t.problem ?? t.type_name;
    }
  }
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
    const ms = (v: number | null | undefined) => (v === null || v === undefined ? "—" : v < 1000 ? `${v.toFixed(0)} ms` : `${(v / 1000).toFixed(1)} s`);
    const worst = Math.max(l?.uplink_age_ms ?? 0, l?.echo_lag_ms ?? 0);
    setText(robotSees, l ? `robot sees: last op ${ms(l.uplink_age_ms)} ago · shown data ${ms(l.echo_lag_ms)} behind` : "robot sees: —");
    robotSees.className = `readout ${worst > 500 ? "stale" : ""}`;
    const ctl = store.inControl();
    const holder = l?.controller ?? store.mission?.controller ?? null;
    setText(control, ctl ? `control: you (${l?.you})` : holder ? `control: ${holder} — you are a viewer` : "control: nobody");
    control.dataset.you = String(ctl === true);
    release.disabled = ctl !== true;
    take.disabled = ctl === true;
    renderRobot();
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
