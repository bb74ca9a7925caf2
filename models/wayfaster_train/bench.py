"""PyTorch eager CPU timing of the whole network (every frame encoded on every update, as the
original runs), for ``wayfaster bench perceive``. Prints one JSON line.

Usage: ``python -m wayfaster_train.bench --config paper --iters 5 --threads 2 [--seed 0 | --weights ckpt.pt]``
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from .config import preset
from .export import example_inputs, load_net

KEYS = ("images", "occupancy", "intrinsics", "ego_from_camera", "ego_from_frame")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="paper")
    ap.add_argument("--iters", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--weights", default=None)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    cfg = preset(a.config)
    net, origin = load_net(cfg, a.weights, a.seed)
    ex = example_inputs(cfg)
    args = tuple(ex[k] for k in KEYS)
    times = []
    with torch.inference_mode():
        for i in range(a.warmup + a.iters):
            t0 = time.perf_counter()
            net(*args)
            if i >= a.warmup:
                times.append((time.perf_counter() - t0) * 1e3)
    print(
        json.dumps(
            {
                "pytorch_median_ms": statistics.median(times),
                "iters": a.iters,
                "threads": a.threads,
                "torch": torch.__version__,
                "weights": origin,
            }
        )
    )


if __name__ == "__main__":
    main()
