//! The console's shared state: the latest value of each stream and the operator's draft waypoints.

import type { Client } from "./client";
import type { Datum } from "./geo";
import type { Diagnostics, Estimate, GridView, LinkStats, MissionState, Plan, RobotLink, RobotState, RoutePlan } from "./messages";
import type { Waypoint } from "./waypoints/formats";

/** How old a stream may be before the console marks it stale, in milliseconds. */
export const STALE_MS: Record<string, number> = {
  "/robot/state": 1000,
  "/bev/grid": 1500,
  "/mppi/plan": 1000,
  "/rhe/estimate": 1000,
  "/gnss/fix": 2000,
  "/camera/color": 2000,
  "/camera/depth": 2000,
  "/mission/state": 2500,
  "/diagnostics": 3000,
  "/link": 3000,
  "/mppi/critics": 1000,
  "/plan/route": 2500,
  "/world/grid": 12000,
};

export interface Toast {
  level: number;
  message: string;
}

export class Store {
  robot: RobotState | null = null;
  datum: Datum | null = null;
  grid: GridView | null = null;
  gridSeq = 0;
  plan: Plan | null = null;
  route: RoutePlan | null = null;
  /** The world memory decimated (`/world/grid`) and a canvas of its μ, redrawn when it comes. */
  world: GridView | null = null;
  worldSeq = 0;
  estimate: Estimate | null = null;
  mission: MissionState | null = null;
  diagnostics: Diagnostics | null = null;
  link: LinkStats | null = null;
  /** The live robot's link (ROS 2), null with the simulator. */
  robotLink: RobotLink | null = null;
  /** GNSS fixes as [lat, lon], newest last. */
  track: [number, number][] = [];
  /** The waypoints being edited; the server's list when nothing is pending. */
  draft: Waypoint[] = [];
  /** True while the draft has edits the server has not accepted yet. */
  draftDirty = false;
  draftNote = "";
  draftNoteKind: "" | "ok" | "bad" = "";
  /** Local frame drops per stream (a frame replaced before it was drawn). */
  dropped = new Map<string, number>();
  seq = 0;
  private draftListeners = new Set<() => void>();
  private toastListeners = new Set<(t: Toast) => void>();

  constructor(readonly client: Client) {}

  onDraft(f: () => void): void {
    this.draftListeners.add(f);
  }

  onToast(f: (t: Toast) => void): void {
    this.toastListeners.add(f);
  }

  toast(level: number, message: string): void {
    for (const f of this.toastListeners) f({ level, message });
  }

  /** Replaces the draft and tells the panels; `fromServer` keeps it clean. */
  setDraft(list: Waypoint[], fromServer = false): void {
    this.draft = list;
    if (!fromServer) this.draftDirty = true;
    for (const f of this.draftListeners) f();
  }

  dropFrame(topic: string): void {
    this.dropped.set(topic, (this.dropped.get(topic) ?? 0) + 1);
  }

  stale(topic: string): boolean {
    if (this.client.state !== "open") return true;
    const age = this.client.ageMs(topic);
    return age === null || age > (STALE_MS[topic] ?? 2000);
  }

  /**
   * Am I the controlling client? The mission state names the controller and /link names this
   * client (the server names a client by the `name` it gave at the upgrade or in
   * /control/acquire); null until they have come.
   */
  inControl(): boolean | null {
    const you = this.link?.you ?? this.client.clientName;
    const controller = this.mission ? this.mission.controller : this.link?.controller;
    if (controller === undefined) return null;
    return controller !== null && controller === you;
  }
}
