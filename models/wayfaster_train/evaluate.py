"""Evaluation of an exported model on held-out recordings, with ONNX Runtime.

- The paper's metric: the mean absolute error of the predicted against the experienced (RHE)
  traversability along the driven path, per channel, over in-map path points.
- In the sim, also against the ground-truth μ/ν over the map cells the newest camera sees.
- The ablation table (markdown): vision-only (no occupancy voxels, no history), voxel fusion
  (occupancy, no history) and voxel + temporal (the full input). With one model these are
  inference-time ablations: history is removed by repeating the newest frame at zero motion,
  voxels by zeroing the occupancy (the network is trained with that branch dropped 30 % of the
  time). ``--ablation-models`` evaluates separately trained models instead.
- Under the table, the paper's order pair by pair: each variant's MAE minus the next one's, with
  a 95 % interval from a paired block bootstrap, so that a gap can be told from noise.

Usage: ``python -m wayfaster_train eval --model models/lite.onnx --data DIR``. The last line
printed is ``{"eval":"traversability","model":…,"mae_mu":…,"mae_nu":…,"mae":…,
"mae_vs_truth":…,"samples":…}``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import torch

from .ablation import VARIANTS, ablate
from .config import NetConfig
from .dataset import DatasetError, SampleSpec, TraversabilityDataset, add_stall_label_argument, describe, load_recordings, split_by_recording
from .losses import Grid2, sample_map

INPUTS = ("images", "occupancy", "intrinsics", "ego_from_camera", "ego_from_frame")
PAPER = {"vision-only": 0.125, "voxel fusion": 0.115, "voxel + temporal": 0.095}


def model_config(path: Path) -> NetConfig:
    import onnx

    m = onnx.load(str(path), load_external_data=False)
    meta = {p.key: p.value for p in m.metadata_props}
    if "wayfaster_config" not in meta:
        raise DatasetError(f"{path}: no wayfaster_config in the ONNX metadata; not a WayFASTER export")
    return NetConfig.from_dict(json.loads(meta["wayfaster_config"]))


class Runner:
    """Runs one exported model on a sample. With the ``.frame.onnx`` and ``.fusion.onnx`` parts
    next to it, each frame's features are computed once and reused by every sample (and every
    ablation row) that holds the frame, as nav::perceive::learned does; else the full model."""

    def __init__(self, path: Path, so, cache_frames: int = 256):
        import onnxruntime as ort

        stem = path.name[: -len(".onnx")] if path.name.endswith(".onnx") else path.stem
        parts = [path.with_name(f"{stem}.frame.onnx"), path.with_name(f"{stem}.fusion.onnx")]
        opts = dict(sess_options=so, providers=["CPUExecutionProvider"])
        if all(p.is_file() for p in parts):
            self.full = None
            self.frame = ort.InferenceSession(str(parts[0]), **opts)
            self.fusion = ort.InferenceSession(str(parts[1]), **opts)
        else:
            self.full = ort.InferenceSession(str(path), **opts)
        self.cache: dict = {}
        self.cache_frames = cache_frames

    def _features(self, feeds: dict, j: int, key, occupancy: bool) -> np.ndarray:
        ck = (key, occupancy)
        f = self.cache.get(ck)
        if f is None:
            occ = feeds["occupancy"][:, j] if occupancy else np.zeros_like(feeds["occupancy"][:, j])
            inp = {"image": feeds["images"][:, j], "occupancy": occ, "intrinsics": feeds["intrinsics"][:, j], "ego_from_camera": feeds["ego_from_camera"][:, j]}
            f = self.frame.run(["frame_features"], inp)[0]
            if len(self.cache) >= self.cache_frames:
                self.cache.pop(next(iter(self.cache)))
            self.cache[ck] = f
        return f

    def run(self, feeds: dict, keys: list, variant: str) -> np.ndarray:
        """μ/ν (1, 2, Y, X) for one ablation variant of a sample whose frames have ``keys``."""
        if self.full is not None:
            return self.full.run(["mu_nu"], ablate(feeds, variant))[0]
        t = len(keys)
        if variant == "voxel + temporal":
            order, motion = list(range(t)), feeds["ego_from_frame"]
        else:
            order, motion = [t - 1] * t, np.zeros_like(feeds["ego_from_frame"])
        occ = variant != "vision-only"
        feats = np.stack([self._features(feeds, j, keys[j], occ) for j in order], axis=1)
        return self.fusion.run(["mu_nu"], {"frame_features": feats, "ego_from_frame": motion})[0]


# A path point whose label μ is below this is where the robot was held back by an obstacle (a
# trunk or a wall, μ = 0 in the sim) rather than slowed by the ground.
OBSTACLE_MU = 0.2


class Meter:
    """Sums of absolute error over in-map path points: the whole path (per channel) and three
    parts of it (both channels).

    - behind: ego x < 0, which the newest camera does not see: only history can tell the
      network what is there;
    - ahead: ego x ≥ 0, the part the newest frame sees, and the part MPPI drives on;
    - obstacle: label μ < ``OBSTACLE_MU``, where the robot pushed into geometry (with stalls
      labelled at the contact, these points lie on the obstacle itself). This is where the
      occupancy voxels should pay, and it is a small share of any driven path.
    """

    PARTS = ("behind", "ahead", "obstacle")

    def __init__(self):
        self.block_err: dict = {}
        self.block_n: dict = {}
        self.path_err = np.zeros(2)
        self.path_n = 0
        self.truth_err = 0.0
        self.truth_n = 0
        self.part_err = dict.fromkeys(self.PARTS, 0.0)
        self.part_n = dict.fromkeys(self.PARTS, 0)

    def add(self, mu_nu: np.ndarray, s: dict, grid: Grid2, block=0) -> None:
        """Scores one sample; ``block`` names the stretch of drive it belongs to, for
        :func:`paired_bootstrap` (samples close in time share their path points)."""
        pred, inside = sample_map(torch.from_numpy(mu_nu), s["path_xy"][None], grid)
        m = (s["path_mask"][None] & inside).numpy()
        trav = s["path_trav"][None].numpy()
        d = np.abs(pred.numpy() - trav)
        self.path_err += (d * m[..., None]).sum(axis=(0, 1))
        self.path_n += int(m.sum())
        behind = (s["path_xy"][None, :, 0] < 0.0).numpy()
        parts = {"behind": m & behind, "ahead": m & ~behind, "obstacle": m & (trav[..., 0] < OBSTACLE_MU)}
        d_both = d.mean(-1)
        self.block_err[block] = self.block_err.get(block, 0.0) + float((d_both * m).sum())
        self.block_n[block] = self.block_n.get(block, 0) + int(m.sum())
        for k, pm in parts.items():
            self.part_err[k] += float((d_both * pm).sum())
            self.part_n[k] += int(pm.sum())
        tm = s["truth_mask"].numpy()
        if tm.any():
            self.truth_err += float((np.abs(mu_nu[0] - s["truth"].numpy()) * tm[None]).sum())
            self.truth_n += int(tm.sum()) * 2

    def result(self) -> dict:
        n = max(self.path_n, 1)
        mae = self.path_err / n if self.path_n else np.full(2, math.nan)
        out = {
            "mae_mu": float(mae[0]),
            "mae_nu": float(mae[1]),
            "mae": float(mae.mean()),
            "mae_vs_truth": self.truth_err / self.truth_n if self.truth_n else None,
        }
        for k in self.PARTS:
            out[f"mae_{k}"] = self.part_err[k] / self.part_n[k] if self.part_n[k] else None
        out["points"] = self.path_n
        out["obstacle_points"] = self.part_n["obstacle"]
        return out


# Consecutive evaluated samples of one recording that are resampled together: with 1200 samples
# over 8 drives of 240 s, 10 samples span 16 s, longer than one sample's path reaches.
BLOCK_SAMPLES = 10
BOOTSTRAP_DRAWS = 2000


def paired_bootstrap(a: Meter, b: Meter, draws: int = BOOTSTRAP_DRAWS, seed: int = 0) -> dict:
    """The whole-path MAE of ``a`` minus that of ``b`` (both channels), with a 95 % interval from
    a block bootstrap: the blocks are drawn with replacement, the same draw for both meters,
    because both scored the same samples. ``above_zero`` is the share of draws where ``a`` has
    the larger error (by more than rounding). Blocks, not samples, are the unit, because
    neighbouring samples share most of their path points and are far from independent."""
    keys = [k for k in a.block_n if a.block_n[k] > 0]
    if not keys or set(keys) != {k for k in b.block_n if b.block_n[k] > 0}:
        raise ValueError("paired_bootstrap needs two meters that scored the same samples")
    ea = np.array([a.block_err[k] for k in keys])
    eb = np.array([b.block_err[k] for k in keys])
    n = np.array([a.block_n[k] for k in keys], dtype=float)
    rng = np.random.default_rng(seed)
    pick = rng.integers(0, len(keys), size=(draws, len(keys)))
    diffs = (ea[pick].sum(1) - eb[pick].sum(1)) / n[pick].sum(1)
    lo, hi = np.quantile(diffs, [0.025, 0.975])
    return {"diff": float((ea.sum() - eb.sum()) / n.sum()), "lo": float(lo), "hi": float(hi),
            "above_zero": float((diffs > 1e-9).mean()), "blocks": len(keys)}  # fmt: skip


def order_lines(meters: dict[str, Meter]) -> list[str]:
    """The paper's order, one adjacent pair of variants per row, with bootstrap intervals."""
    pairs = [(x, y) for x, y in zip(VARIANTS, VARIANTS[1:]) if x in meters and y in meters]
    if not pairs:
        return []
    rows = [paired_bootstrap(meters[x], meters[y]) for x, y in pairs]
    lines = [
        "",
        "| paper's order: MAE of | minus MAE of | difference | 95 % interval | share of draws > 0 |",
        "|---|---|---|---|---|",
    ]
    for (x, y), r in zip(pairs, rows):
        lines.append(f"| {x} | {y} | {r['diff']:+.4f} | {r['lo']:+.4f} to {r['hi']:+.4f} | {r['above_zero']:.0%} |")
    lines.append("")
    lines.append(f"The paper's order needs each difference above 0. Whole-path MAE of μ and ν against the same labels; "
                 f"the interval is a paired block bootstrap over {rows[0]['blocks']} block(s) of up to {BLOCK_SAMPLES} "
                 f"consecutive samples of one recording, {BOOTSTRAP_DRAWS} draws.")  # fmt: skip
    return lines


def fmt(v) -> str:
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.3f}"


def table(results: dict[str, dict], samples: int, note: str, meters: dict[str, Meter] | None = None) -> str:
    lines = [
        "| variant | MAE μ | MAE ν | MAE (μ, ν) | MAE behind the robot | MAE ahead | MAE at obstacles | MAE vs truth | paper MAE |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    keys = ("mae_mu", "mae_nu", "mae", "mae_behind", "mae_ahead", "mae_obstacle", "mae_vs_truth")
    for v, r in results.items():
        row = [fmt(r[k]) for k in keys]
        lines.append(f"| {v} | {' | '.join(row)} | {PAPER.get(v, '—')} |")
    lines.append("")
    first = results[next(iter(results))]
    lines.append(f"{samples} samples, {first['points']} path points; {note}. "
                 "MAE behind the robot: the path points with ego x < 0, which the newest camera does not see; "
                 "ahead: the rest. MAE at obstacles: the path points whose label μ is below "
                 f"{OBSTACLE_MU} ({first['obstacle_points']} points), where the robot pushed into a trunk or a wall.")
    if meters:
        lines += order_lines(meters)
    return "\n".join(lines)


def evenly_spaced(n: int, max_samples: int | None) -> np.ndarray:
    """The indices of all ``n`` samples, or of ``max_samples`` of them evenly spaced."""
    if max_samples and n > max_samples:
        return np.linspace(0, n - 1, max_samples).round().astype(int)
    return np.arange(n)


def samples(ds: TraversabilityDataset, idx: np.ndarray, desc: str, quiet: bool = False):
    """Yields ``(sample, recording index, frame keys, ONNX feeds)`` for each index, with a
    progress bar: the keys let :class:`Runner` reuse a frame's features across samples."""
    from tqdm import tqdm

    for i in tqdm(idx, desc=desc, disable=quiet, file=sys.stderr):
        s = ds[int(i)]
        ri, frames = ds.index.items[int(i)]
        yield s, ri, [(ri, fi) for fi in frames], {k: s[k].unsqueeze(0).numpy().astype(np.float32) for k in INPUTS}


def score(rows: dict[str, tuple[Path, str]], recs: list, spec: SampleSpec, max_samples: int | None = None, threads: int = 2,
          quiet: bool = False, observe=None, desc: str = "eval") -> tuple[dict[str, Meter], int]:  # fmt: skip
    """{row: meter} over evenly spaced samples of the recordings ``recs``. Each row names a model
    file and the ablation variant it runs with (``{"new": (a.onnx, "voxel + temporal"), …}``);
    all rows score the same samples, in the same bootstrap blocks. ``observe(row, mu_nu, sample,
    recording index, frame keys)``, when given, sees every prediction too."""
    import onnxruntime as ort

    ds = TraversabilityDataset(recs, spec, augment=False)
    if len(ds) == 0:
        raise DatasetError(f"no sample in {describe(recs)}")
    idx = evenly_spaced(len(ds), max_samples)
    print(f"[{desc}] {describe(recs)} → {len(idx)} samples", file=sys.stderr)
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    runners: dict[str, Runner] = {}
    for p, _ in rows.values():
        runners.setdefault(str(p), Runner(Path(p), so))
    grid = Grid2.of(spec)
    meters = {r: Meter() for r in rows}
    per_recording: dict[int, int] = {}
    for s, ri, keys, feeds in samples(ds, idx, desc, quiet):
        nth = per_recording[ri] = per_recording.get(ri, -1) + 1
        block = (ri, nth // BLOCK_SAMPLES)
        for r, (p, variant) in rows.items():
            mu_nu = runners[str(p)].run(feeds, keys, variant)
            meters[r].add(mu_nu, s, grid, block)
            if observe is not None:
                observe(r, mu_nu, s, ri, keys)
    return meters, len(idx)


def evaluate(models: dict[str, Path], data: list[Path], split: str = "all", val_fraction: float = 0.2, seed: int = 0,
             max_samples: int | None = None, threads: int = 2, quiet: bool = False, label_source: str = "rhe",
             stall_label: str = "contact") -> tuple[dict[str, Meter], int]:  # fmt: skip
    """{variant: meter} over the samples of ``data``; ``models`` maps each variant to a file."""
    cfgs = {v: model_config(p) for v, p in models.items()}
    cfg = next(iter(cfgs.values()))
    spec = SampleSpec.from_net_config(cfg, stall_label=stall_label)
    report = load_recordings(data, label_source=label_source)
    recs = report.recordings
    if split == "val":
        recs = split_by_recording(recs, val_fraction, seed)[1]
    if not recs:
        raise DatasetError(f"no usable recording to evaluate under {' '.join(map(str, data))}")
    return score({v: (p, v) for v, p in models.items()}, recs, spec, max_samples, threads, quiet)


def emit_markdown(md: str, out: str | None) -> None:
    """Prints a markdown table, and writes it to ``out`` too when given."""
    print(md)
    if out:
        Path(out).write_text(md + "\n")


def build_parser(ap: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    ap = ap or argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True, help="the full-network ONNX file (e.g. models/lite.onnx)")
    ap.add_argument("--data", nargs="+", required=True, help="folders of held-out recordings")
    ap.add_argument("--split", choices=("all", "val"), default="all", help="all recordings, or the held-out split of training")
    ap.add_argument("--val-fraction", type=float, default=0.2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-samples", type=int, default=None, help="evaluate an evenly spaced subset")
    ap.add_argument("--no-ablation", action="store_true")
    ap.add_argument("--ablation-models", nargs=2, metavar=("VISION_ONLY", "VOXEL"), default=None, help="separately trained models for the first two rows")
    ap.add_argument("--table", default=None, help="also write the markdown table to this file")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--labels", choices=("rhe", "truth"), default="rhe", help="MCAP labels: the labeller's channel, or the sim's truth")
    add_stall_label_argument(ap)
    ap.add_argument("--quiet", action="store_true")
    return ap


def main(argv: list[str] | None = None) -> None:
    a = build_parser().parse_args(argv)
    model = Path(a.model)
    if a.no_ablation:
        models = {"voxel + temporal": model}
    elif a.ablation_models:
        models = {"vision-only": Path(a.ablation_models[0]), "voxel fusion": Path(a.ablation_models[1]), "voxel + temporal": model}
    else:
        models = {v: model for v in VARIANTS}
    try:
        meters, n = evaluate(models, [Path(d) for d in a.data], a.split, a.val_fraction, a.seed, a.max_samples, a.threads, a.quiet, a.labels, a.stall_label)
    except DatasetError as e:
        print(f"[eval] error: {e}", file=sys.stderr)
        sys.exit(2)
    results = {v: m.result() for v, m in meters.items()}
    note = "separately trained models" if a.ablation_models else "inference-time ablation of one model" if len(models) > 1 else "full input"
    note += f"; stalls labelled {'at the contact' if a.stall_label == 'contact' else 'on the robot'}"
    emit_markdown(table(results, n, note, meters), a.table)
    full = results["voxel + temporal"]
    print(json.dumps({"eval": "traversability", "model": str(model), "mae_mu": full["mae_mu"], "mae_nu": full["mae_nu"],
                      "mae": full["mae"], "mae_vs_truth": full["mae_vs_truth"], "samples": n}))  # fmt: skip


if __name__ == "__main__":
    main()
