"""The path error of each ablation variant split by the sim's ground class, and its bias in μ.

Against ``--labels truth`` every path point carries its class's true (μ, ν), so the classes can
be told apart by value (``wayfaster_train/terrain.py``, the sim's own table); a point within
0.02 of no class (a boundary between two, sampled bilinearly) counts as "boundary".

A second pair of tables splits the same points into those beside an obstacle (within
``BESIDE_M`` in x and in y of a visible map cell whose true μ is 0: a trunk or a wall the
newest camera sees) and those in the open.

Usage: python models/scripts/terrain_breakdown.py --data HELDOUT --models VISION VOXEL TEMPORAL
       [--max-samples 1200] [--out table.md]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from wayfaster_train.ablation import VARIANTS  # noqa: E402
from wayfaster_train.dataset import SampleSpec, TraversabilityDataset, load_recordings  # noqa: E402
from wayfaster_train.evaluate import Runner, emit_markdown, evenly_spaced, model_config, samples  # noqa: E402
from wayfaster_train.losses import Grid2, sample_map  # noqa: E402
from wayfaster_train.terrain import CLASSES, TOLERANCE, classify  # noqa: E402,F401

BESIDE_M = 1.0


def beside_obstacle(s: dict, xy: torch.Tensor, grid: Grid2) -> np.ndarray:
    """(P,) whether each path point lies within ``BESIDE_M`` of a visible trunk or wall cell."""
    truth, seen = s["truth"], s["truth_mask"]
    obstacle = (seen & (truth[0] < TOLERANCE)).float()[None, None]
    cell_m = (grid.x_max_m - grid.x_min_m) / truth.shape[-1]
    r = max(1, round(BESIDE_M / cell_m))
    near = torch.nn.functional.max_pool2d(obstacle, 2 * r + 1, stride=1, padding=r)
    v, _ = sample_map(near.expand(1, 2, -1, -1), xy[None], grid)
    return v.numpy()[0, :, 0] > 0.5


def table_lines(err: dict, bias: dict, count: dict, caption: str) -> list[str]:
    """Two markdown tables over the same columns: MAE of μ and ν, then the bias of μ."""
    total = sum(count.values())
    order = sorted(count, key=lambda k: -count[k])
    head = " | ".join(f"{k} ({count[k] / total:.0%})" for k in order)
    lines = [f"| variant | {head} |", "|---" * (len(order) + 1) + "|"]
    lines += [f"| {v} | " + " | ".join(f"{err[v][k] / count[k]:.3f}" for k in order) + " |" for v in VARIANTS]
    lines += ["", caption, "", f"| bias of μ (predicted − true) | {head} |", "|---" * (len(order) + 1) + "|"]
    lines += [f"| {v} | " + " | ".join(f"{bias[v][k] / count[k]:+.3f}" for k in order) + " |" for v in VARIANTS]
    return lines


def main() -> None:
    import onnxruntime as ort

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--models", nargs=3, required=True, metavar=("VISION_ONLY", "VOXEL", "TEMPORAL"))
    ap.add_argument("--max-samples", type=int, default=1200)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    models = dict(zip(VARIANTS, map(Path, a.models)))
    spec = SampleSpec.from_net_config(model_config(models["voxel + temporal"]))
    recs = load_recordings([Path(a.data)], label_source="truth").recordings
    ds = TraversabilityDataset(recs, spec, augment=False)
    idx = evenly_spaced(len(ds), a.max_samples)
    so = ort.SessionOptions()
    so.intra_op_num_threads = a.threads
    runners = {v: Runner(p, so) for v, p in models.items()}
    grid = Grid2.of(spec)
    sums = {split: ({v: {} for v in VARIANTS}, {v: {} for v in VARIANTS}, {}) for split in ("class", "beside")}
    for s, _, keys, feeds in samples(ds, idx, "terrain"):
        trav = s["path_trav"].numpy()
        beside = beside_obstacle(s, s["path_xy"], grid)
        for v in VARIANTS:
            pred, inside = sample_map(torch.from_numpy(runners[v].run(feeds, keys, v)), s["path_xy"][None], grid)
            m = (s["path_mask"][None] & inside).numpy()[0]
            signed = pred.numpy()[0] - trav
            d = np.abs(signed).mean(-1)[m]
            b = signed[..., 0][m]
            names = classify(trav[m])
            where = np.where(beside[m], "beside an obstacle", "in the open")
            for split, labels in (("class", names), ("beside", where)):
                err, bias, count = sums[split]
                for name in np.unique(labels):
                    sel = labels == name
                    err[v][name] = err[v].get(name, 0.0) + float(d[sel].sum())
                    bias[v][name] = bias[v].get(name, 0.0) + float(b[sel].sum())
                    if v == VARIANTS[0]:
                        count[name] = count.get(name, 0) + int(sel.sum())
    total = sum(sums["class"][2].values())
    lines = table_lines(*sums["class"], f"MAE of μ and ν against the sim's truth along the true path, by ground class; {len(idx)} samples, {total} path points.")
    lines += [""] + table_lines(*sums["beside"], f"The same points, split by whether a trunk or wall cell the camera sees lies within {BESIDE_M} m in x and y.")
    emit_markdown("\n".join(lines), a.out)


if __name__ == "__main__":
    main()
