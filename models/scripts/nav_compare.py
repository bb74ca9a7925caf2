"""Drives the same scenario leg in the sim with two perception modes and draws both tracks.

Usage: python models/scripts/nav_compare.py [--scenario belltower] [--modes learned geometric]
           [--duration-s 110] [--out docs/img/belltower-learned-vs-geometric.png]

Each mode runs `wayfaster sim record` on the scenario's scripted route (fixed sun, same seed),
and the true track is read back from `/truth/state`. The picture shows the scenario's regions
and buildings with both tracks; the last line printed is a JSON summary with, per mode, the
distance driven, the sim seconds spent inside tall grass, whether the first waypoint was
reached, and when.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
CLASS_RGB = {
    "short_grass": (0.26, 0.52, 0.17),
    "tall_grass": (0.66, 0.68, 0.28),
    "mud": (0.36, 0.24, 0.11),
    "gravel": (0.52, 0.54, 0.60),
    "concrete": (0.72, 0.70, 0.64),
}
MODE_COLOUR = {"learned": "#1f6fe0", "geometric": "#e0421f", "oracle": "#8a2be2"}


def track(path: Path) -> np.ndarray:
    """(n, 3) t_s, x_m, y_m from a recording's /truth/state."""
    from mcap.reader import make_reader

    rows = []
    with open(path, "rb") as f:
        for _, _, msg in make_reader(f).iter_messages(topics=["/truth/state"]):
            d = json.loads(msg.data)
            rows.append((d["t_ns"] * 1e-9, d["pose"]["x_m"], d["pose"]["y_m"]))
    if not rows:
        raise SystemExit(f"{path}: no /truth/state messages")
    return np.array(rows)


def inside_regions(xy: np.ndarray, regions: list[dict], cls: str) -> np.ndarray:
    """Whether each point lies in a rect or circle region of class `cls`."""
    hit = np.zeros(len(xy), dtype=bool)
    for r in regions:
        if r.get("class") != cls:
            continue
        if "rect" in r:
            (x0, y0), (x1, y1) = r["rect"]["min_m"], r["rect"]["max_m"]
            hit |= (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)
        elif "circle" in r:
            (cx, cy), rad = r["circle"]["centre_m"], r["circle"]["radius_m"]
            hit |= np.hypot(xy[:, 0] - cx, xy[:, 1] - cy) <= rad
    return hit


def draw(scn: dict, tracks: dict, waypoint: tuple[float, float], out: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon, Rectangle

    allxy = np.concatenate([t[:, 1:] for t in tracks.values()])
    x0, y0 = allxy.min(0) - 8.0
    x1, y1 = allxy.max(0) + 8.0
    x1, y1 = max(x1, waypoint[0] + 8.0), max(y1, waypoint[1] + 8.0)
    fig, ax = plt.subplots(figsize=(9, 6))
    ax.set_facecolor(CLASS_RGB.get(scn["world"].get("base", "short_grass"), (0.3, 0.5, 0.2)))
    for r in scn.get("regions", []):
        c = CLASS_RGB.get(r.get("class"), (0.5, 0.5, 0.5))
        if "rect" in r:
            (a, b), (c1, d) = r["rect"]["min_m"], r["rect"]["max_m"]
            ax.add_patch(Rectangle((a, b), c1 - a, d - b, color=c, label=r["class"].replace("_", " ")))
        elif "circle" in r:
            ax.add_patch(Circle(r["circle"]["centre_m"], r["circle"]["radius_m"], color=c))
        elif "polygon" in r:
            ax.add_patch(Polygon(r["polygon"], color=c))
    for b in scn.get("buildings", []):
        (a, bb), (c1, d) = b["min_m"], b["max_m"]
        ax.add_patch(Rectangle((a, bb), c1 - a, d - bb, color="#7a4a3a", label="building"))
    for mode, t in tracks.items():
        ax.plot(t[:, 1], t[:, 2], lw=2.2, color=MODE_COLOUR.get(mode, "k"), label=f"{mode} track")
    ax.plot(*waypoint, marker="*", ms=16, color="gold", mec="k", ls="", label="waypoint 1")
    ax.plot(0, 0, marker="o", ms=8, color="w", mec="k", ls="", label="start")
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    handles, labels = ax.get_legend_handles_labels()
    seen = dict(zip(labels, handles))
    ax.legend(seen.values(), seen.keys(), loc="upper left", fontsize=8, framealpha=0.9)
    ax.set_title(title)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="belltower")
    ap.add_argument("--modes", nargs="+", default=["learned", "geometric"])
    ap.add_argument("--duration-s", type=float, default=110.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default=str(ROOT / "docs" / "img" / "belltower-learned-vs-geometric.png"))
    ap.add_argument("--bin", default=None, help="the wayfaster binary (default: target/release, or $CARGO_TARGET_DIR's)")
    ap.add_argument("--model", default=None, help="passed to sim record as --model (learned mode)")
    a = ap.parse_args()
    target = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
    wf = Path(a.bin) if a.bin else target / "release" / "wayfaster"
    if not wf.is_file():
        raise SystemExit(f"no {wf}: build it with `cargo build --release -p server`")
    scn_path = ROOT / "sim" / "scenarios" / f"{a.scenario}.toml"
    scn = tomllib.loads(scn_path.read_text())
    tracks, summary, waypoint = {}, {}, None
    with tempfile.TemporaryDirectory() as tmp:
        for mode in a.modes:
            rec = Path(tmp) / f"{mode}.mcap"
            cmd = [str(wf), "sim", "record", "--scenario", a.scenario, "--route", "scripted", "--seed", str(a.seed),
                   "--perception", mode, "--lighting", "fixed", "--duration-s", str(a.duration_s), "--out", str(rec),
                   "--plain-progress"]  # fmt: skip
            if a.model and mode == "learned":
                cmd += ["--model", a.model]
            print(f"[nav] {mode}: {' '.join(cmd)}", file=sys.stderr, flush=True)
            done = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            if done.returncode != 0:
                raise SystemExit(f"{mode}: sim record failed:\n{done.stderr[-2000:]}")
            for line in done.stderr.splitlines():
                if line.startswith("warning"):
                    print(f"[nav] {mode}: {line}", file=sys.stderr)
                    if mode == "learned" and "learned perception unavailable" in line:
                        raise SystemExit(f"learned mode did not load: {line}")
            t = track(rec)
            tracks[mode] = t
            if waypoint is None:
                waypoint = first_waypoint(rec)
            dist = float(np.hypot(*np.diff(t[:, 1:], axis=0).T).sum())
            grass = inside_regions(t[:, 1:], scn.get("regions", []), "tall_grass")
            dt = np.diff(t[:, 0], prepend=t[0, 0])
            near = np.hypot(t[:, 1] - waypoint[0], t[:, 2] - waypoint[1]) <= 1.5
            summary[mode] = {
                "distance_m": round(dist, 1),
                "tall_grass_s": round(float(dt[grass].sum()), 1),
                "reached_waypoint_1": bool(near.any()),
                "reached_at_s": round(float(t[near.argmax(), 0]), 1) if near.any() else None,
            }
            print(f"[nav] {mode}: {summary[mode]}", file=sys.stderr, flush=True)
    title = f"{a.scenario}: " + " vs ".join(f"{m} ({summary[m]['tall_grass_s']:.0f} s in tall grass)" for m in a.modes)
    draw(scn, {m: cut_at_waypoint(t, waypoint) for m, t in tracks.items()}, waypoint, Path(a.out), title)
    print(f"[nav] wrote {a.out}", file=sys.stderr)
    print(json.dumps({"nav": a.scenario, "modes": summary, "picture": str(a.out)}))


def first_waypoint(path: Path) -> tuple[float, float]:
    """The mission's first waypoint in the local frame, from /mission/state."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        for _, _, msg in make_reader(f).iter_messages(topics=["/mission/state"]):
            w = json.loads(msg.data).get("waypoints") or []
            if w:
                return float(w[0]["x_m"]), float(w[0]["y_m"])
    raise SystemExit(f"{path}: no mission waypoints in /mission/state")


def cut_at_waypoint(t: np.ndarray, wp: tuple[float, float], radius_m: float = 1.5) -> np.ndarray:
    """The track up to the first time it comes within `radius_m` of the waypoint."""
    near = np.hypot(t[:, 1] - wp[0], t[:, 2] - wp[1]) <= radius_m
    return t[: int(near.argmax()) + 1] if near.any() else t


if __name__ == "__main__":
    main()
