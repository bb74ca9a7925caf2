//! Recordings panel: the list (duration, distance, scenario), opening one for replay, and the
//! replay timeline with play, pause, seek and speed.

import { fmt, h, panel, setBadge, setText } from "../dom";
import type { Store } from "../store";

export interface RecordingInfo {
  name: string;
  size_bytes: number;
  duration_s: number;
  distance_m: number;
  scenario: string;
  start_utc: string;
  /** False while the file is being written (or was left unfinished). */
  complete?: boolean;
}

/** A byte count the way a person reads it. */
export function size(bytes: number): string {
  if (!Number.isFinite(bytes) || bytes < 0) return "—";
  const units = ["B", "kB", "MB", "GB", "TB"];
  let v = bytes,
    i = 0;
  while (v >= 1000 && i < units.length - 1) {
    v /= 1000;
    i++;
  }
  return `${v >= 100 || i === 0 ? v.toFixed(0) : v.toFixed(1)} ${units[i]}`;
}

function clock(s: number): string {
  if (!Number.isFinite(s)) return "—";
  const m = Math.floor(s / 60);
  return `${m}:${(s - m * 60).toFixed(1).padStart(4, "0")}`;
}

export function mountRecordings(store: Store): {
  root: HTMLElement;
  timeline: HTMLElement;
  render: () => void;
  /** The recording being replayed, if known. */
  opened: () => string | null;
  /** Seeks the replay to a log time (ns), playing on if it played. */
  seek: (t_ns: number) => void;
  /** The recording this live session is writing, if the list shows one. */
  writing: () => string | null;
  /** A listed recording's size in bytes. */
  sizeOf: (name: string) => number | null;
} {
  const refresh = h("button", { "data-testid": "recordings-refresh" }, "Refresh");
  const compare = h("button", { "data-testid": "recordings-compare", disabled: true, title: "Tick two recordings to compare them side by side" }, "Compare");
  /** The recordings ticked for a comparison, oldest tick first (at most two). */
  let picked: string[] = [];
  const live = h("button", { "data-testid": "back-live" }, "Back to live");
  const { root, body, badge } = panel("recordings", "Recordings", compare, refresh, live);
  const msg = h("div", { class: "note" });
  const tbody = h("tbody");
  const table = h(
    "table",
    { class: "recs", "data-testid": "recordings-table" },
    h("thead", {}, h("tr", {}, h("th", {}, "recording"), h("th", {}, "duration"), h("th", {}, "distance"), h("th", {}, "scenario"), h("th"))),
    tbody,
  );
  const play = h("button", { "data-testid": "replay-play" }, "▶");
  const speed = h("select", { "data-testid": "replay-speed" }, ...[0.25, 0.5, 1, 2, 4, 8].map((s) => h("option", { value: String(s), selected: s === 1 }, `${s}×`)));
  const seek = h("input", { type: "range", min: 0, max: 1000, value: 0, step: 1, "data-testid": "replay-seek" });
  const time = h("span", { class: "pval", "data-testid": "replay-time" }, "—");
  const live2 = h("button", { class: "small", title: "Leave the replay" }, "Live");
  live2.addEventListener("click", () => live.click());
  // The timeline sits in the header bar while replaying, so it is always in reach.
  const timeline = h("div", { class: "timeline", hidden: true, "data-testid": "replay-timeline" }, h("strong", { class: "rtag" }, "REPLAY"), play, seek, time, speed, live2);
  body.append(msg, h("div", { class: "scroll" }, table));

  let list: RecordingInfo[] = [];
  let opened: RecordingInfo | null = null;
  let firstSeenNs: number | null = null;
  let endedNs: number | null = null;
  let seeking = false;

  // The token goes in the link's query: the link points at this page's own server only.
  const downloadUrl = (name: string, what = "") => {
    const u = new URL(store.client.httpUrl(`/api/recordings/${encodeURIComponent(name)}${what}`));
    u.searchParams.set("token", store.client.token);
    return u.toString();
  };

  const api = async (path: string, init: RequestInit = {}) => {
    const r = await fetch(store.client.httpUrl(path), { ...init, headers: { ...store.client.authHeaders(), "Content-Type": "application/json", ...(init.headers ?? {}) } });
    if (!r.ok) throw new Error(`${init.method ?? "GET"} ${path}: HTTP ${r.status} ${(await r.text()).slice(0, 200)}`);
    return r;
  };

  async function load(): Promise<void> {
    try {
      const r = await api("/api/recordings");
      if ((r.headers.get("content-type") ?? "").includes("html")) {
        throw new Error(`the server has no recordings API yet (GET /api/recordings answered with the console's HTML page)`);
      }
      list = (await r.json()) as RecordingInfo[];
      list.sort((a, b) => (b.start_utc ?? b.name).localeCompare(a.start_utc ?? a.name));
      // A refresh must not wipe what an open attempt said; it only clears its own messages.
      if (!list.length) setText(msg, "No recordings yet.");
      else if (/^(could not list|No recordings)/.test(msg.textContent ?? "")) setText(msg, "");
    } catch (e) {
      setText(msg, `could not list recordings: ${(e as Error).message}`);
      return;
    }
    tbody.replaceChildren(
      ...list.map((r) =>
        h(
          "tr",
          { "data-name": r.name },
          h(
            "td",
            { class: "name", title: r.start_utc ?? "" },
            r.complete === false
              ? ""
              : h("input", {
                  type: "checkbox",
                  class: "pick",
                  "data-testid": "compare-pick",
                  title: "Compare (tick two)",
                  checked: picked.includes(r.name),
                  onchange: (ev: Event) => pick(r.name, (ev.target as HTMLInputElement).checked),
                }),
            " ",
            r.name,
          ),
          h("td", {}, clock(r.duration_s)),
          h("td", {}, fmt(r.distance_m, 1, " m")),
          h("td", {}, r.scenario ?? ""),
          r.complete === false
            ? h("td", { class: "recording", title: "This file is still being written" }, "recording…")
            : h(
                "td",
                {},
                h("button", { class: "small", onclick: () => open(r) }, "Open"),
                " ",
                // A plain link, so the browser streams the file to disk (the server sends it
                // in blocks with its length) instead of holding it in the page.
                h(
                  "a",
                  {
                    class: "small dl",
                    "data-testid": "recording-download",
                    href: downloadUrl(r.name),
                    download: r.name,
                    title: `Download ${r.name} (${size(r.size_bytes)})`,
                  },
                  `⬇ ${size(r.size_bytes)}`,
                ),
                " ",
                // The server exports the recording to Rerun's .rrd on request (one at a time);
                // open the download with `rerun FILE.rrd` or the Rerun web viewer.
                h(
                  "a",
                  {
                    class: "small dl",
                    "data-testid": "recording-rerun",
                    href: downloadUrl(r.name, "/rerun"),
                    download: r.name.replace(/\.mcap$/, "") + ".rrd",
                    title: `Export ${r.name} to Rerun (.rrd: camera and depth in 3-D, BEV maps, rollouts, time series)`,
                  },
                  "Export to Rerun",
                ),
              ),
        ),
      ),
    );
  }

  async function open(r: RecordingInfo): Promise<void> {
    try {
      setText(msg, `opening ${r.name}…`);
      await api("/api/replay", { method: "POST", body: JSON.stringify({ name: r.name }) });
      opened = r;
      firstSeenNs = null;
      endedNs = null;
      // The server switches this connection in place: a new serverInfo and advertise follow.
      setText(msg, `replaying ${r.name}`);
    } catch (e) {
      setText(msg, `could not open ${r.name}: ${(e as Error).message}`);
    }
  }

  function pick(name: string, on: boolean): void {
    picked = picked.filter((n) => n !== name);
    if (on) picked.push(name);
    // A third tick replaces the oldest.
    if (picked.length > 2) picked = picked.slice(-2);
    compare.disabled = picked.length !== 2;
    for (const box of tbody.querySelectorAll<HTMLInputElement>("input.pick")) {
      box.checked = picked.includes(box.closest("tr")?.dataset.name ?? "");
    }
  }
  compare.addEventListener("click", async () => {
    if (picked.length !== 2) return;
    const [a, b] = picked;
    try {
      setText(msg, `comparing ${a} (A) and ${b} (B)…`);
      const r = await api(`/api/compare?a=${encodeURIComponent(a)}&b=${encodeURIComponent(b)}`);
      const url = URL.createObjectURL(await r.blob());
      window.open(url, "_blank");
      setText(msg, `${a} (A) and ${b} (B) side by side, in a new tab`);
      setTimeout(() => URL.revokeObjectURL(url), 60000);
    } catch (e) {
      setText(msg, `could not compare: ${(e as Error).message}`);
    }
  });

  refresh.addEventListener("click", load);
  live.addEventListener("click", async () => {
    try {
      await api("/api/live", { method: "POST", body: "{}" });
      opened = null;
      setText(msg, "back to live");
    } catch (e) {
      setText(msg, `could not go back to live: ${(e as Error).message}`);
    }
  });

  const bounds = (): [number, number] | null => {
    const pb = store.client.playback;
    const info = store.client.info;
    const start = info?.startNs ?? pb?.startNs ?? firstSeenNs;
    let end = info?.endNs ?? pb?.endNs ?? endedNs;
    if (start !== null && end === null && opened) end = start + opened.duration_s * 1e9;
    return start !== null && end !== null && end > start ? [start, end] : null;
  };

  const currentSpeed = () => Number(speed.value) || 1;
  play.addEventListener("click", () => {
    const playing = store.client.playback?.status === "playing";
    store.client.playbackControl(!playing, currentSpeed());
  });
  speed.addEventListener("change", () => store.client.playbackControl(store.client.playback?.status === "playing", currentSpeed()));
  seek.addEventListener("input", () => {
    seeking = true;
    const b = bounds();
    if (b) setText(time, `${clock(((Number(seek.value) / 1000) * (b[1] - b[0])) / 1e9)} / ${clock((b[1] - b[0]) / 1e9)}`);
  });
  seek.addEventListener("change", () => {
    seeking = false;
    const b = bounds();
    if (!b) return;
    const t = b[0] + (Number(seek.value) / 1000) * (b[1] - b[0]);
    store.client.playbackControl(store.client.playback?.status === "playing", currentSpeed(), t);
  });

  // A page opened on a replay server did not pick the file itself: find it in the list by the
  // name serverInfo gives, to learn the duration when the server does not send its time range.
  let lookedUp = "";
  const findOpened = () => {
    const md = store.client.info?.metadata ?? {};
    const want = (md.recording ?? md.file ?? md.name ?? "").split("/").pop() ?? "";
    if (!want || lookedUp === want) return;
    lookedUp = want;
    const hit = list.find((r) => r.name === want);
    if (hit) opened = hit;
    else load().then(() => (opened = list.find((r) => r.name === want) ?? opened));
  };

  let loadedOnce = false;
  let lastLoad = 0;
  /** While a recording is being written, its row follows it: the list is fetched again every
   * few seconds (the server answers from the recorder's own figures, without reading it). */
  const IN_PROGRESS_REFRESH_MS = 5000;
  function render(): void {
    const now = performance.now();
    const writing = list.some((r) => r.complete === false);
    if (store.client.state === "open" && (!loadedOnce || (writing && now - lastLoad > IN_PROGRESS_REFRESH_MS))) {
      loadedOnce = true;
      lastLoad = now;
      load();
    }
    const replay = store.client.info?.mode === "replay";
    timeline.hidden = !replay;
    live.disabled = !replay;
    const pb = store.client.playback;
    // Without the server's time range, the earliest time seen is the start and `ended` marks the end.
    if (replay && pb && (firstSeenNs === null || pb.currentTimeNs < firstSeenNs)) firstSeenNs = pb.currentTimeNs;
    if (replay && pb?.status === "ended") endedNs = pb.currentTimeNs;
    if (replay && !opened && !(store.client.info?.startNs && store.client.info?.endNs)) findOpened();
    if (!replay) {
      setBadge(badge, `${list.length} recorded`, "");
      return;
    }
    setBadge(badge, `REPLAY · ${pb?.status ?? "waiting"}${pb ? ` · ${pb.speed}×` : ""}`, "warn");
    setText(play, pb?.status === "playing" ? "❚❚" : "▶");
    play.dataset.status = pb?.status ?? "";
    const b = bounds();
    if (pb && b && !seeking) {
      const frac = Math.max(0, Math.min(1, (pb.currentTimeNs - b[0]) / (b[1] - b[0])));
      seek.value = String(Math.round(frac * 1000));
      setText(time, `${clock((pb.currentTimeNs - b[0]) / 1e9)} / ${clock((b[1] - b[0]) / 1e9)}`);
      time.dataset.ns = String(pb.currentTimeNs - b[0]);
    }
  }
  const seekNs = (t_ns: number) => store.client.playbackControl(store.client.playback?.status === "playing", currentSpeed(), t_ns);
  const writing = () => list.find((r) => r.complete === false)?.name ?? null;
  const sizeOf = (name: string) => list.find((r) => r.name === name)?.size_bytes ?? null;
  return { root, timeline, render, opened: () => opened?.name ?? null, seek: seekNs, writing, sizeOf };
}
