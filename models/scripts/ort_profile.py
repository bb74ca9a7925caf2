#!/usr/bin/env python3
"""Per-operator time of an ONNX model in ONNX Runtime's CPU execution provider.

Runs the model a few times with ``SessionOptions.enable_profiling`` on and sums the profiler's
node events by operator type (and lists the slowest nodes), so that a slow export can be traced
to the operators it produced. Inputs are random of the model's declared shapes (values do not
change a dense network's cost).

Usage: ``python models/scripts/ort_profile.py MODEL.onnx [--threads 2] [--iters 3] [--top 15]
[--opt all|extended|basic|disable]``
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import statistics
import tempfile
import time

import numpy as np
import onnxruntime as ort

LEVELS = {
    "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
    "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
    "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
    "disable": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,
}


def session(path: str, threads: int, opt: str, profile_dir: str | None = None) -> ort.InferenceSession:
    so = ort.SessionOptions()
    so.graph_optimization_level = LEVELS[opt]
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    # As the Rust runtime sets it (onnx/src/lib.rs): no spinning on a shared machine.
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    if profile_dir:
        so.enable_profiling = True
        so.profile_file_prefix = os.path.join(profile_dir, "ort")
    return ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])


def feeds(sess: ort.InferenceSession, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {i.name: rng.random([int(d) for d in i.shape], dtype=np.float32) for i in sess.get_inputs()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--iters", type=int, default=3)
    ap.add_argument("--top", type=int, default=15)
    ap.add_argument("--opt", choices=sorted(LEVELS), default="all")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        sess = session(a.model, a.threads, a.opt, tmp)
        x = feeds(sess)
        sess.run(None, x)  # warm-up (its events are dropped below)
        wall = []
        for _ in range(a.iters):
            t0 = time.perf_counter()
            sess.run(None, x)
            wall.append((time.perf_counter() - t0) * 1e3)
        events = json.load(open(sess.end_profiling()))
    runs = [e for e in events if e.get("cat") == "Session" and e.get("name") == "model_run"]
    first_timed = runs[1]["ts"] if len(runs) > 1 else 0
    by_op: dict[str, float] = collections.defaultdict(float)
    by_node: dict[tuple[str, str], float] = collections.defaultdict(float)
    for e in events:
        if e.get("cat") != "Node" or not e["name"].endswith("_kernel_time") or e["ts"] < first_timed:
            continue
        op = e["args"].get("op_name", "?")
        by_op[op] += e["dur"] / 1e3 / a.iters
        by_node[(e["name"].removesuffix("_kernel_time"), op)] += e["dur"] / 1e3 / a.iters
    total = sum(by_op.values())
    print(f"{a.model}: median wall {statistics.median(wall):.1f} ms over {a.iters} runs, kernels {total:.1f} ms, {a.threads} threads, opt {a.opt}")
    for op, ms in sorted(by_op.items(), key=lambda kv: -kv[1]):
        print(f"  {op:28s} {ms:9.2f} ms  {100 * ms / total:5.1f} %")
    print("  slowest nodes:")
    for (node, op), ms in sorted(by_node.items(), key=lambda kv: -kv[1])[: a.top]:
        print(f"    {ms:9.2f} ms  {op:20s} {node}")


if __name__ == "__main__":
    main()
