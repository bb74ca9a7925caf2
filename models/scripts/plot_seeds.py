"""Plots the ablation of `lite-v6` over its seeds, from the evaluation summaries in a folder.

Usage: python models/scripts/plot_seeds.py FOLDER [OUT.png]

The `lite-v6` seeds' folder has left the tree; `git archive afc5d19 models/trained/lite-v6-seeds
| tar -x` puts it back, and then FOLDER is `models/trained/lite-v6-seeds`.

Each summary is `all-s<SEED>-<LABELS>.json`, with LABELS `rhe` (the RHE labels) or `truth` (the
sim's true μ/ν along the true path). Each bar is a variant's mean over the seeds; each dot is
one seed.
"""

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

VARIANTS = ("vision-only", "voxel fusion", "voxel + temporal")
PANELS = (
    ("rhe", "mae", "along the path, RHE labels\n(the paper's metric)"),
    ("truth", "mae", "along the true path,\nthe sim's true μ/ν"),
    ("rhe", "mae_vs_truth", "the visible map,\nthe sim's true μ/ν"),
    ("rhe", "mae_behind", "behind the robot,\nRHE labels"),
    ("rhe", "mae_ahead", "ahead of the robot,\nRHE labels"),
    ("rhe", "mae_obstacle", "at obstacles (label μ < 0.2),\nRHE labels"),
)
COLUMNS = 3


def main() -> int:
    folder = Path(sys.argv[1])
    out = Path(sys.argv[2]) if len(sys.argv) > 2 else folder / "seeds.png"
    runs: dict[tuple[str, str], dict] = {}
    for f in sorted(folder.glob("all-s*-*.json")):
        j = json.loads(f.read_text())
        runs[(str(j["seed"]), j["labels"])] = j["results"]
    if not runs:
        print(f"no all-s*-*.json summaries in {folder}", file=sys.stderr)
        return 2
    rows = -(-len(PANELS) // COLUMNS)
    fig, grid = plt.subplots(rows, COLUMNS, figsize=(4 * COLUMNS, 3.4 * rows), sharey=True, squeeze=False)
    axes = grid.ravel()
    colours = ("#9aa5b1", "#5b8cc9", "#2f9e6f")
    for ax, (labels, key, title) in zip(axes, PANELS):
        for i, v in enumerate(VARIANTS):
            # Summaries written before a column existed have no value for it.
            xs = [r[v][key] for (_, lab), r in sorted(runs.items()) if lab == labels and r[v].get(key) is not None]
            if not xs:
                continue
            mean = sum(xs) / len(xs)
            ax.bar(i, mean, color=colours[i], width=0.7)
            ax.scatter([i] * len(xs), xs, color="black", s=12, zorder=3)
            ax.text(i, mean / 2, f"{mean:.3f}", ha="center", color="white", fontsize=9)
        ax.set_title(title, fontsize=9)
        ax.set_xticks(range(len(VARIANTS)), [v.replace(" + ", "\n+ ") for v in VARIANTS], fontsize=8)
    for ax in grid[:, 0]:
        ax.set_ylabel("MAE of μ and ν")
    for ax in axes[len(PANELS) :]:
        ax.set_visible(False)
    seeds = sorted({s for s, _ in runs})
    fig.suptitle(f"lite-v6 recipe, seeds {', '.join(seeds)}: bars are means, dots are seeds", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
