"""How often a stall's label lands on the obstacle the robot pushed against, per stall rule.

For every state the RHE labels as a stall (μ below ``SampleSpec.stall_mu``) near a frame time
of a sim recording, the sim's true map is read at the label's position under each rule of
``--stall-label``: "body" (the robot's own position, the paper's) and "contact". A label on a
trunk or a wall reads μ = 0 there. Only sim recordings (with a /truth/bev channel) count.

Usage: python models/scripts/stall_contacts.py --data DIR [DIR …] [--out table.md]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from wayfaster_train.config import LITE  # noqa: E402
from wayfaster_train.dataset import STALL_LABELS, SampleSpec, ego_xy, label_positions, load_recordings  # noqa: E402
from wayfaster_train.evaluate import emit_markdown  # noqa: E402

OBSTACLE_MU = 0.05


def on_obstacle(rec, spec: SampleSpec) -> tuple[int, int]:
    """(stall labels checked, those whose position reads a true obstacle) for one recording."""
    xy = label_positions(rec, spec)
    checked = hits = 0
    for k in np.flatnonzero(np.isfinite(rec.mu) & (rec.mu < spec.stall_mu)):
        # The truth is sampled in the robot's frame at that time.
        pose = (rec.xy_m[k, 0], rec.xy_m[k, 1], rec.yaw_rad[k])
        tv = rec.truth(float(rec.t_s[k]), ego_xy(pose, xy[k : k + 1]), spec)
        if tv is None or not np.isfinite(tv).all():
            continue
        checked += 1
        hits += int(tv.reshape(2, -1)[0, 0] < OBSTACLE_MU)
    return checked, hits


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", nargs="+", required=True)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    recs = [r for r in load_recordings([Path(d) for d in a.data]).recordings if r.truth is not None]
    spec = SampleSpec.from_net_config(LITE)
    lines = ["| recording | stall labels | " + " | ".join(f"on the obstacle, {rule}" for rule in STALL_LABELS) + " |",
             "|---|---|" + "---|" * len(STALL_LABELS)]  # fmt: skip
    total = dict.fromkeys(STALL_LABELS, 0)
    n_all = 0
    for r in recs:
        per = {rule: on_obstacle(r, replace(spec, stall_label=rule)) for rule in STALL_LABELS}
        n = per[STALL_LABELS[0]][0]
        if n == 0:
            continue
        n_all += n
        for rule in STALL_LABELS:
            total[rule] += per[rule][1]
        lines.append(f"| {r.name} | {n} | " + " | ".join(f"{per[rule][1] / n:.0%}" for rule in STALL_LABELS) + " |")
    lines.append(f"| **all** | {n_all} | " + " | ".join(f"**{total[rule] / max(n_all, 1):.0%}**" for rule in STALL_LABELS) + " |")
    emit_markdown("\n".join(lines), a.out)


if __name__ == "__main__":
    main()
