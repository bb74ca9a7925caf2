//! Mission panel and the always-visible controls: start, pause, resume, abort and the e-stop;
//! the waypoint list (reorder, delete), and import/export in GeoJSON, GPX, KML, QGC .plan, CSV.
//!
//! The draft waypoints go to the server (debounced) as soon as they change; a refusal is shown
//! and the draft stays as the operator left it.

import { download, fmt, h, panel, setBadge, setText } from "../dom";
import type { Store } from "../store";
import { exportWaypoints, FORMATS, importWaypoints, type Format } from "../waypoints/formats";

const SEND_DEBOUNCE_MS = 400;

export function waypointSync(store: Store): { flush: () => Promise<boolean> } {
  let timer: ReturnType<typeof setTimeout> | null = null;
  let lastSent = -Infinity;
  let inflight: Promise<boolean> | null = null;

  const send = async (): Promise<boolean> => {
    timer = null;
    const list = store.draft.map((w) => ({ lat_deg: w.lat_deg, lon_deg: w.lon_deg }));
    const sent = store.draft;
    try {
      const r = await store.client.call("/mission/set_waypoints", { waypoints: list });
      if (r.ok === false) throw new Error(String(r.message ?? "refused"));
      lastSent = performance.now();
      if (store.draft === sent) store.draftDirty = false;
      store.draftNote = `${list.length} waypoint${list.length === 1 ? "" : "s"} sent ✓`;
      store.draftNoteKind = "ok";
      store.seq++;
      return true;
    } catch (e) {
      store.draftNote = `not sent: ${(e as Error).message}`;
      store.draftNoteKind = "bad";
      store.seq++;
      return false;
    }
  };

  store.onDraft(() => {
    if (!store.draftDirty) return;
    store.draftNote = "sending…";
    store.draftNoteKind = "";
    if (timer) clearTimeout(timer);
    timer = setTimeout(() => (inflight = send()), SEND_DEBOUNCE_MS);
  });

  store.client.on("/mission/state", () => {
    const ms = store.mission;
    if (!ms || store.draftDirty || performance.now() - lastSent < 1500) return;
    const same =
      ms.waypoints.length === store.draft.length &&
      ms.waypoints.every((w, i) => Math.abs(w.lat_deg - store.draft[i].lat_deg) < 1e-9 && Math.abs(w.lon_deg - store.draft[i].lon_deg) < 1e-9);
    if (!same) store.setDraft(ms.waypoints.map((w) => ({ lat_deg: w.lat_deg, lon_deg: w.lon_deg })), true);
  });

  return {
    async flush() {
      if (timer) {
        clearTimeout(timer);
        return send();
      }
      if (inflight) await inflight;
      return !store.draftDirty || send();
    },
  };
}

async function command(store: Store, name: string, req: unknown = {}): Promise<Record<string, unknown> | null> {
  try {
    const r = await store.client.call(name, req);
    if (r.ok === false) throw new Error(String(r.message ?? "refused"));
    return r;
  } catch (e) {
    store.toast(2, `${name}: ${(e as Error).message}`);
    return null;
  }
}

/** The header bar's controls: mission buttons and the e-stop. */
export function missionControls(store: Store, sync: { flush: () => Promise<boolean> }): { root: HTMLElement; estop: HTMLElement; render: () => void } {
  const start = h("button", { class: "go", "data-testid": "start" }, "▶ Start");
  const pause = h("button", { "data-testid": "pause" }, "❚❚ Pause");
  const resume = h("button", { "data-testid": "resume" }, "▶ Resume");
  const abort = h("button", { class: "warn", "data-testid": "abort" }, "■ Abort");
  const estop = h("button", { class: "estop", "data-testid": "estop", title: "Emergency stop (Esc)" }, "E-STOP");
  const release = h("button", { class: "small", "data-testid": "estop-release", title: "Release the e-stop (needs control)" }, "release");
  const state = h("span", { class: "mstate", "data-testid": "mission-state" }, "—");

  start.addEventListener("click", async () => {
    if (!(await sync.flush())) {
      store.toast(2, `start: the waypoints were not accepted (${store.draftNote})`);
      return;
    }
    await command(store, "/mission/start");
  });
  pause.addEventListener("click", () => command(store, "/mission/pause"));
  resume.addEventListener("click", () => command(store, "/mission/resume"));
  abort.addEventListener("click", () => command(store, "/mission/abort"));
  const engage = () => command(store, "/estop", { engaged: true });
  estop.addEventListener("click", engage);
  window.addEventListener("keydown", (ev) => {
    if (ev.key === "Escape") engage();
  });
  release.addEventListener("click", () => command(store, "/estop", { engaged: false }));

  const root = h("div", { class: "controls" }, state, start, pause, resume, abort);
  const estopBox = h("div", { class: "estop-box" }, estop, release);

  function render(): void {
    const ms = store.mission;
    const s = ms?.state ?? "unknown";
    const stale = store.stale("/mission/state");
    const reason = ms?.reason ? ` · ${ms.reason}` : "";
    setText(state, `${s}${reason}${stale ? " (stale)" : ""}`);
    state.title = state.textContent ?? "";
    state.className = `mstate ${s}${stale ? " stale" : ""}`;
    state.dataset.state = s;
    const replay = store.client.info?.mode === "replay";
    start.disabled = replay || s === "running";
    pause.disabled = replay || s !== "running";
    resume.disabled = replay || s !== "paused";
    abort.disabled = replay || !(s === "running" || s === "paused");
    const on = ms?.estop ?? false;
    estop.classList.toggle("engaged", on);
    setText(estop, on ? "E-STOP ENGAGED" : "E-STOP");
    estop.dataset.engaged = String(on);
    release.hidden = !on;
  }
  return { root, estop: estopBox, render };
}

export function mountMission(store: Store): { root: HTMLElement; render: () => void } {
  const fileIn = h("input", { type: "file", accept: ".geojson,.json,.gpx,.kml,.plan,.csv,.txt", hidden: true, "data-testid": "import-file" });
  const importBtn = h("button", {}, "Import…");
  const fmtSel = h("select", { "data-testid": "export-format" }, ...FORMATS.map((f) => h("option", { value: f.id }, f.label)));
  const exportBtn = h("button", { "data-testid": "export" }, "Export");
  const clear = h("button", {}, "Clear");
  const scenario = h("button", { title: "Load the scenario's own waypoints on the server", hidden: true }, "Scenario route");
  const { root, body, badge } = panel("mission", "Mission", scenario, importBtn, fmtSel, exportBtn, clear, fileIn);
  scenario.addEventListener("click", async () => {
    if (await command(store, "/mission/use_scenario_waypoints")) {
      // Take the server's new list when the next mission state brings it.
      store.draftDirty = false;
      store.draftNote = "scenario waypoints loaded";
      store.draftNoteKind = "ok";
    }
  });
  const status = h("div", { class: "readout", "data-testid": "mission-status" });
  const why = h("div", { class: "why", "data-testid": "stop-reason" });
  const note = h("div", { class: "note", "data-testid": "waypoint-note" });
  const revert = h("button", { class: "small", title: "Drop the unsent edits and show the server's waypoints" }, "Revert to the server's list");
  const list = h("ol", { class: "wps", "data-testid": "waypoint-list" });
  body.append(status, why, h("div", { class: "noterow" }, note, revert), list);
  revert.addEventListener("click", () => {
    store.draftDirty = false;
    store.draftNote = "";
    store.setDraft((store.mission?.waypoints ?? []).map((w) => ({ lat_deg: w.lat_deg, lon_deg: w.lon_deg })), true);
  });

  importBtn.addEventListener("click", () => fileIn.click());
  fileIn.addEventListener("change", async () => {
    const f = fileIn.files?.[0];
    fileIn.value = "";
    if (!f) return;
    try {
      const wps = importWaypoints(f.name, await f.text());
      store.setDraft(wps);
      store.toast(0, `imported ${wps.length} waypoints from ${f.name}`);
    } catch (e) {
      // The current waypoints stay as they are.
      store.draftNote = `import failed — ${(e as Error).message}; the current waypoints are unchanged`;
      store.draftNoteKind = "bad";
      store.toast(2, `import failed: ${(e as Error).message}`);
      store.seq++;
    }
  });
  exportBtn.addEventListener("click", () => {
    const f = FORMATS.find((x) => x.id === fmtSel.value)!;
    if (!store.draft.length) {
      store.toast(1, "export: there are no waypoints");
      return;
    }
    download(`wayfaster-mission.${f.ext}`, f.mime, exportWaypoints(store.draft, f.id as Format));
  });
  clear.addEventListener("click", () => store.setDraft([]));

  let shown = "";
  const rebuild = () => {
    const ms = store.mission;
    const key = JSON.stringify([store.draft, ms?.active_index, ms?.waypoints?.map((w) => w.reached), store.draftDirty]);
    if (key === shown) return;
    shown = key;
    list.replaceChildren(
      ...store.draft.map((w, i) => {
        const reached = !store.draftDirty && ms?.waypoints?.[i]?.reached;
        const move = (d: number) => {
          const j = i + d;
          if (j < 0 || j >= store.draft.length) return;
          const next = [...store.draft];
          [next[i], next[j]] = [next[j], next[i]];
          store.setDraft(next);
        };
        return h(
          "li",
          { class: `${reached ? "reached" : ""} ${ms?.active_index === i && !store.draftDirty ? "active" : ""}` },
          h("span", { class: "num" }, String(i + 1)),
          h("span", { class: "ll" }, `${w.lat_deg.toFixed(7)}, ${w.lon_deg.toFixed(7)}${w.name ? ` · ${w.name}` : ""}`),
          h("button", { class: "icon", title: "Move up", onclick: () => move(-1), disabled: i === 0 }, "↑"),
          h("button", { class: "icon", title: "Move down", onclick: () => move(1), disabled: i === store.draft.length - 1 }, "↓"),
          h("button", { class: "icon", title: "Delete", onclick: () => store.setDraft(store.draft.filter((_, j) => j !== i)) }, "✕"),
        );
      }),
    );
    if (!store.draft.length) list.append(h("li", { class: "empty" }, "No waypoints: click the map or import a file."));
  };
  store.onDraft(rebuild);

  function render(): void {
    rebuild();
    scenario.hidden = !store.client.hasService("/mission/use_scenario_waypoints");
    const ms = store.mission;
    if (!ms) {
      setBadge(badge, "waiting for /mission/state", "stale");
      return;
    }
    const stale = store.stale("/mission/state");
    setBadge(badge, stale ? "STALE" : ms.state, stale ? "stale" : ms.state === "failed" || ms.state === "aborted" ? "bad" : "ok");
    const next = ms.active_index !== null && ms.active_index !== undefined ? `next #${ms.active_index + 1}, ${fmt(ms.distance_to_next_m, 1, " m")}` : "no active waypoint";
    const reached = ms.waypoints.filter((w) => w.reached).length;
    setText(status, `${ms.state} · ${reached}/${ms.waypoints.length} reached · ${next}${ms.estop ? " · E-STOP" : ""}`);
    const reason = ms.reason || store.diagnostics?.stop_reason || store.plan?.stop_reason || "";
    setText(why, reason ? `why: ${reason}` : "");
    setText(note, store.draftNote);
    note.className = `note ${store.draftNoteKind}`;
    revert.hidden = !(store.draftDirty && store.draftNoteKind === "bad");
  }
  return { root, render };
}
