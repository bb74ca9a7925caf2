//! The console's entry point: reads the token, connects, routes each stream into the store, lays
//! out the panels and draws them on animation frames.

import "./style.css";
import { Client } from "./client";
import { h, setText } from "./dom";
import { mountBev } from "./panels/bev";
import { mountCamera } from "./panels/camera";
import { mountEstimator } from "./panels/estimator";
import { mountLink } from "./panels/link";
import { mountMap } from "./panels/map";
import { missionControls, mountMission, waypointSync } from "./panels/mission";
import { mountParams } from "./panels/params";
import { mountModels } from "./panels/models";
import { mountRecordings } from "./panels/recordings";
import { mountReview } from "./panels/review";
import { fixView, gridView, type Diagnostics, type Estimate, type LinkStats, type MissionState, type Plan, type RobotLink, type RobotState, type RoutePlan } from "./messages";
import { Store } from "./store";
import { wsEndpoint } from "./endpoint";

const TRACK_MAX = 5000;

function token(): string | null {
  const u = new URL(location.href);
  const t = u.searchParams.get("token");
  if (t) {
    sessionStorage.setItem("wayfaster-token", t);
    // The token leaves the address bar (history, screenshots, a shared link), not the tab.
    u.searchParams.delete("token");
    history.replaceState(history.state, "", u.toString());
    return t;
  }
  return sessionStorage.getItem("wayfaster-token");
}

function askToken(app: HTMLElement, why: string): void {
  const input = h("input", { type: "password", placeholder: "access token", autocomplete: "current-password" });
  const form = h(
    "form",
    { class: "login" },
    h("h1", {}, "WayFASTER console"),
    h("p", {}, why),
    input,
    h("button", { type: "submit" }, "Connect"),
  );
  form.addEventListener("submit", (ev) => {
    ev.preventDefault();
    sessionStorage.setItem("wayfaster-token", input.value.trim());
    const u = new URL(location.href);
    u.searchParams.delete("token");
    // A foreign ?ws= is not carried into the session the token opens.
    if (wsEndpoint(u.searchParams.get("ws"), location.href) === null) u.searchParams.delete("ws");
    location.href = u.toString();
  });
  app.replaceChildren(form);
}

/** Seconds of a downlink lag over LOW_BANDWIDTH_LAG_MS before the low-bandwidth mode turns on by itself. */
const LOW_BANDWIDTH_AFTER_S = 3;
/** A downlink lag (the server's `/link.echo_lag_ms`) that counts as a poor link. */
const LOW_BANDWIDTH_LAG_MS = 1000;

/**
 * The low-bandwidth mode's toggle: on with `?lowbw=1` or the last choice (kept in localStorage),
 * and on by itself when the link stays poor for a few seconds, unless the operator turned it off.
 */
function lowBandwidthToggle(store: Store): HTMLElement {
  const client = store.client;
  const box = h("input", { type: "checkbox", "data-testid": "lowbw" });
  const asked = new URL(location.href).searchParams.get("lowbw");
  box.checked = asked !== null ? asked === "1" : localStorage.getItem("wayfaster-lowbw") === "1";
  client.setLowBandwidth(box.checked);
  let manual = asked !== null;
  box.addEventListener("change", () => {
    manual = true;
    localStorage.setItem("wayfaster-lowbw", box.checked ? "1" : "0");
    client.setLowBandwidth(box.checked);
  });
  let poorSince: number | null = null;
  client.on("/link", (m) => {
    const lag = (m as LinkStats).echo_lag_ms;
    if (typeof lag !== "number" || lag < LOW_BANDWIDTH_LAG_MS) {
      poorSince = null;
      return;
    }
    poorSince ??= performance.now();
    if (!manual && !client.lowBandwidth && performance.now() - poorSince >= LOW_BANDWIDTH_AFTER_S * 1000) {
      box.checked = true;
      client.setLowBandwidth(true);
      store.toast(1, `the link lags ${(lag / 1000).toFixed(1)} s: low-bandwidth mode on (camera thumbnails only)`);
    }
  });
  return h("label", { class: "lowbw", title: "Low-bandwidth mode: state, BEV map and mission; camera thumbnails only" }, box, " low bandwidth");
}

function start(): void {
  const app = document.getElementById("app")!;
  const tok = token();
  if (!tok) {
    askToken(app, "The server printed a URL with a token when it started; open that URL, or paste the token here.");
    return;
  }
  const asked = new URL(location.href).searchParams.get("ws");
  const wsUrl = wsEndpoint(asked, location.href) ?? "/ws";
  const client = new Client(wsUrl, tok, `console-${Math.random().toString(36).slice(2, 6)}`);
  const store = new Store(client);

  // Streams into the store; drawing reads the latest values.
  const bump = () => store.seq++;
  client.on("/robot/state", (m) => {
    store.robot = m as RobotState;
    if (store.robot.datum) store.datum = store.robot.datum;
    bump();
  });
  client.on("/bev/grid", (m) => {
    try {
      store.grid = gridView(m as Record<string, unknown>);
      store.gridSeq++;
      bump();
    } catch (e) {
      const st = client.stats.get("/bev/grid");
      if (st) {
        st.errors++;
        st.lastError = (e as Error).message;
      }
    }
  });
  client.on("/plan/route", (m) => {
    store.route = m as RoutePlan;
    bump();
  });
  client.on("/world/grid", (m) => {
    try {
      store.world = gridView(m as Record<string, unknown>);
      store.worldSeq++;
      bump();
    } catch (e) {
      const st = client.stats.get("/world/grid");
      if (st) {
        st.errors++;
        st.lastError = (e as Error).message;
      }
    }
  });
  client.on("/mppi/plan", (m) => {
    store.plan = m as Plan;
    bump();
  });
  client.on("/rhe/estimate", (m) => {
    store.estimate = m as Estimate;
    bump();
  });
  client.on("/gnss/fix", (m) => {
    const f = fixView(m as Record<string, unknown>);
    if (!Number.isFinite(f.lat_deg) || !Number.isFinite(f.lon_deg) || (f.lat_deg === 0 && f.lon_deg === 0)) return;
    store.track.push([f.lat_deg, f.lon_deg]);
    if (store.track.length > TRACK_MAX) store.track.splice(0, store.track.length - TRACK_MAX);
    bump();
  });
  client.on("/diagnostics", (m) => {
    store.diagnostics = m as Diagnostics;
    bump();
  });
  // The mission listener that keeps the store goes first, so the waypoint sync sees the new state.
  let acquiredFor = "";
  client.on("/mission/state", (m) => {
    store.mission = m as MissionState;
    bump();
    // Take the lease when nobody holds it, once per connection.
    const session = `${client.info?.sessionId}-${connections}`;
    if (store.mission.controller === null && acquiredFor !== session && client.hasService("/control/acquire") && client.info?.mode !== "replay") {
      acquiredFor = session;
      client.call("/control/acquire", { name: client.clientName }).catch((e: Error) => store.toast(1, `control: ${e.message}`));
    }
  });
  client.on("/link", (m) => {
    store.link = m as LinkStats;
    bump();
  });
  client.on("/robot/link", (m) => {
    store.robotLink = m as RobotLink;
    bump();
  });
  let connections = 0;

  const sync = waypointSync(store);
  const controls = missionControls(store, sync);
  const conn = h("span", { class: "conn", "data-testid": "conn" }, "connecting");
  const mode = h("span", { class: "mode", "data-testid": "mode" }, "");
  const map = mountMap(store);
  const bev = mountBev(store);
  const camera = mountCamera(store);
  const mission = mountMission(store);
  const estimator = mountEstimator(store);
  const params = mountParams(store);
  const link = mountLink(store);
  const recordings = mountRecordings(store);
  const models = mountModels(store);
  const review = mountReview(store, { opened: recordings.opened, seek: recordings.seek, writing: recordings.writing, sizeOf: recordings.sizeOf });
  const lowBw = lowBandwidthToggle(store);
  const header = h("header", { class: "top" }, h("div", { class: "brand" }, h("strong", {}, "WayFASTER"), mode, conn, lowBw), controls.root, controls.estop, recordings.timeline);
  const toasts = h("div", { class: "toasts", "data-testid": "toasts", "aria-live": "polite" });
  // Shown while a live robot's required sensor is missing (a mission cannot start).
  const banner = h("div", { class: "banner", "data-testid": "robot-banner", role: "alert" });
  banner.hidden = true;
  const grid = h("main", { class: "grid" }, map.root, bev.root, camera.root, mission.root, params.root, estimator.root, link.root, recordings.root, models.root, review.root);
  app.replaceChildren(header, banner, grid, toasts);

  if (asked !== null && wsEndpoint(asked, location.href) === null) {
    store.toast(2, `ignored ?ws=${asked}: the console connects only to the server that served it (the token would go there)`);
  }
  store.onToast((t) => {
    const el = h("div", { class: `toast l${t.level}` }, t.message);
    toasts.append(el);
    while (toasts.children.length > 5) toasts.firstElementChild?.remove();
    setTimeout(() => el.remove(), t.level >= 2 ? 9000 : 5000);
  });
  client.onStatus((level, message) => {
    if (level >= 1) store.toast(level, message);
  });
  client.onChange(() => {
    if (client.state === "open" && conn.dataset.state !== "open") connections++;
    conn.dataset.state = client.state;
    if (client.state === "unauthorized") {
      client.close();
      sessionStorage.removeItem("wayfaster-token");
      askToken(app, "The server refused that token. Paste the token the server printed.");
      return;
    }
    store.seq++;
  });

  const panels = [controls, map, bev, camera, mission, estimator, params, link, recordings, models, review];
  const frame = () => {
    const info = client.info;
    const rl = store.robotLink;
    banner.hidden = !rl || rl.ready;
    if (rl && !rl.ready) setText(banner, `Robot stopped — a mission cannot start: ${rl.missing.join("; ")}`);
    setText(conn, client.state === "open" ? "● connected" : client.state === "connecting" ? "○ connecting…" : "✕ disconnected");
    conn.className = `conn ${client.state}`;
    setText(mode, info ? `${info.mode === "replay" ? "REPLAY" : "LIVE"}${info.scenario ? ` · ${info.scenario}` : ""}${info.robot ? ` · ${info.robot}` : ""}` : "");
    mode.className = `mode ${info?.mode ?? ""}`;
    for (const p of panels) {
      try {
        p.render();
      } catch (e) {
        console.error(e);
      }
    }
    requestAnimationFrame(frame);
  };
  requestAnimationFrame(frame);
  client.connect();
  // Exposed for debugging in the browser's console.
  (window as unknown as { wayfaster: unknown }).wayfaster = { client, store };
}

start();
