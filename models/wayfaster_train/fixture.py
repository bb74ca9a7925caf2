"""Writes the parity fixture: the tiny network's three ONNX files, inputs and PyTorch outputs.

Usage: ``python -m wayfaster_train.fixture`` → ``models/fixtures/tiny/``. Every tensor is raw
little-endian float32 in C order; ``manifest.json`` lists each file's name and shape. The Rust
test ``nav::perceive::learned`` runs the ONNX files through ort and compares within 1e-4.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from .config import TINY
from .export import example_inputs, export_all
from .model import build

FIXTURE_DIR = Path(__file__).resolve().parents[1] / "fixtures" / "tiny"
KEYS = ("images", "occupancy", "intrinsics", "ego_from_camera", "ego_from_frame")


def write(out: Path = FIXTURE_DIR, seed: int = 3) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    net = build(TINY, seed=seed).eval()
    export_all(net, out, f"random init, seed {seed}")
    ex = example_inputs(TINY, seed=seed + 1)
    with torch.no_grad():
        mu_nu, depth = net(*(ex[k] for k in KEYS))
        feats, contexts, voxels = [], [], []
        for i in range(TINY.frames):
            image, occ, intr, e = (ex[k][:, i] for k in KEYS[:4])
            d, c = net.frame.lift(image)
            v = net.frame.splat(d, c, intr, e)
            feats.append(net.frame.compress_voxels(v, occ))
            contexts.append(c)
            voxels.append(v)
        feats, contexts, voxels = (torch.stack(x, dim=1) for x in (feats, contexts, voxels))
    tensors = {
        **{k: ex[k] for k in KEYS},
        "frame_features": feats,
        "context": contexts,
        "voxels": voxels,
        "mu_nu": mu_nu,
        "depth_logits": depth,
    }
    manifest = {"config": TINY.to_dict(), "seed": seed, "tensors": {}}
    for name, t in tensors.items():
        a = t.detach().numpy().astype("<f4")
        (out / f"{name}.bin").write_bytes(a.tobytes(order="C"))
        manifest["tensors"][name] = list(a.shape)
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


def read(name: str, out: Path = FIXTURE_DIR) -> np.ndarray:
    shape = json.loads((out / "manifest.json").read_text())["tensors"][name]
    return np.frombuffer((out / f"{name}.bin").read_bytes(), dtype="<f4").reshape(shape)


if __name__ == "__main__":
    print(json.dumps(write()["tensors"]))
