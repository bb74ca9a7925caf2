"""ONNX Runtime agrees with PyTorch on every exported part, and the parts compose to the whole."""

from __future__ import annotations

import numpy as np
import onnxruntime as ort
import pytest
import torch

from wayfaster_train.config import LITE, TINY
from wayfaster_train.export import example_inputs, export_all
from wayfaster_train.model import build

TOL = 1e-4


def check(session: ort.InferenceSession, feeds: dict[str, torch.Tensor], expected: list[torch.Tensor]) -> None:
    got = session.run(None, {k: v.numpy() for k, v in feeds.items()})
    for g, e in zip(got, expected):
        assert g.shape == tuple(e.shape)
        err = float(np.abs(g - e.numpy()).max())
        assert err <= TOL, f"ONNX Runtime differs from PyTorch by {err:.3e}"


@pytest.mark.parametrize("cfg", [TINY, LITE], ids=lambda c: c.name)
def test_onnx_matches_pytorch(cfg, tmp_path):
    net = build(cfg, seed=1).eval()
    paths = export_all(net, tmp_path, "random init, seed 1")
    ex = example_inputs(cfg, seed=2)
    so = ort.SessionOptions()
    so.intra_op_num_threads = 2
    sess = {k: ort.InferenceSession(str(p), so) for k, p in paths.items()}
    keys = ("images", "occupancy", "intrinsics", "ego_from_camera", "ego_from_frame")
    with torch.no_grad():
        mu_nu, depth = net(*(ex[k] for k in keys))
        check(sess["full"], dict(zip(keys, (ex[k] for k in keys))), [mu_nu, depth])
        feats = []
        for i in range(cfg.frames):
            args = [ex[k][:, i] for k in keys[:4]]
            f, d = net.frame(*args)
            check(sess["frame"], dict(zip(("image", "occupancy", "intrinsics", "ego_from_camera"), args)), [f, d])
            feats.append(f)
            d, c = net.frame.lift(args[0])
            check(sess["image"], {"image": args[0]}, [d, c])
            v = net.frame.splat(d, c, args[2], args[3])
            check(sess["compress"], {"voxels": v, "occupancy": args[1]}, [f])
        feats = torch.stack(feats, dim=1)
        # The two parts compose to the whole network.
        assert float((net.fusion(feats, ex["ego_from_frame"]) - mu_nu).abs().max()) <= 1e-5
        check(sess["fusion"], {"frame_features": feats, "ego_from_frame": ex["ego_from_frame"]}, [mu_nu])
    assert mu_nu.shape == (1, 2, cfg.map_ny, cfg.map_nx)
    if cfg is LITE:
        assert mu_nu.shape[-2:] == (100, 100)  # the same map as paper, from coarser voxels
    assert 0.0 <= float(mu_nu.min()) and float(mu_nu.max()) <= 1.0
