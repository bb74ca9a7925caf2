"""ONNX export of the network in three files that share one set of weights.

- ``<name>.frame.onnx``: one frame → its BEV features (cached per frame) and depth logits;
- ``<name>.fusion.onnx``: T frames' features and poses → the μ/ν map;
- ``<name>.onnx``: the whole network over a sequence (the reference; same maths);
- ``<name>.image.onnx`` and ``<name>.compress.onnx``: the frame model without its splat (image →
  depth logits and context; voxels ⊕ occupancy → features), for runtimes that splat themselves.

Every file carries the config as JSON in its metadata (key ``wayfaster_config``) and the
weights' origin (key ``wayfaster_weights``). See ``models/CONTRACT.md``. The graphs are traced
from the export form of the network (``export_form.py``: the same function written with the
operators ONNX Runtime runs fast).

Usage: ``python -m wayfaster_train.export --config paper --out models/`` (random weights unless
``--weights checkpoint.pt``, or ``--init-from X.onnx`` for the weights of an earlier export).
With ``--quantize --calib-data DIR`` it also writes the int8 files ``<name>-int8…`` (see
``quantize.py``), and with ``--heldout-data DIR`` checks them against the float files there.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import torch

from .config import NetConfig, preset
from .export_form import FrameEncoderExport, export_form
from .model import WayFaster, build

OPSET = 18


def example_inputs(cfg: NetConfig, seed: int = 0) -> dict[str, torch.Tensor]:
    """Plausible inputs for one sequence (B = 1): a forward camera 0.5 m up, a robot driving
    forward 0.25 m per frame while turning, random images and sparse occupancy."""
    g = torch.Generator().manual_seed(seed)
    t = cfg.frames
    w, h = cfg.image_width_px, cfg.image_height_px
    images = torch.rand(1, t, 3, h, w, generator=g)
    occupancy = (torch.rand(1, t, cfg.nz, cfg.ny, cfg.nx, generator=g) > 0.97).float()
    f = w / 2.0
    intrinsics = torch.tensor([f, f, (w - 1) / 2.0, (h - 1) / 2.0]).repeat(1, t, 1)
    cam = torch.tensor([[0.0, 0.0, 1.0, 0.17], [-1.0, 0.0, 0.0, 0.06], [0.0, -1.0, 0.0, 0.5], [0.0, 0.0, 0.0, 1.0]])
    ego_from_camera = cam.repeat(1, t, 1, 1)
    k = torch.arange(t, dtype=torch.float32) - (t - 1)  # … −2, −1, 0
    ego_from_frame = torch.stack([0.25 * k, 0.02 * k, 0.05 * k], dim=-1).unsqueeze(0)
    return dict(
        images=images,
        occupancy=occupancy,
        intrinsics=intrinsics,
        ego_from_camera=ego_from_camera,
        ego_from_frame=ego_from_frame,
    )


class _Image(torch.nn.Module):
    def __init__(self, frame: FrameEncoderExport):
        super().__init__()
        self.net = frame

    def forward(self, image):
        return self.net.lift(image)


class _Compress(torch.nn.Module):
    def __init__(self, frame: FrameEncoderExport):
        super().__init__()
        self.net = frame

    def forward(self, voxels, occupancy):
        return self.net.compress_voxels(voxels, occupancy)


def _export(module: torch.nn.Module, args: tuple, path: Path, inputs: list[str], outputs: list[str], meta: dict) -> None:
    import onnx

    module.eval()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prog = torch.onnx.export(
            module,
            args,
            dynamo=True,
            opset_version=OPSET,
            input_names=inputs,
            output_names=outputs,
            external_data=False,
            verbose=False,
        )
    prog.optimize()
    model = prog.model_proto
    for k, v in meta.items():
        p = model.metadata_props.add()
        p.key, p.value = k, v
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save_model(model, str(path))


def export_all(net: WayFaster, out_dir: Path, weights: str, name: str | None = None) -> dict[str, Path]:
    """Writes the five files for ``net`` into ``out_dir`` and returns their paths."""
    cfg = net.cfg
    name = name or cfg.name
    net.eval()
    form = export_form(net)
    ex = example_inputs(cfg)
    meta = {"wayfaster_config": cfg.to_json(), "wayfaster_weights": weights, "wayfaster_contract": "1"}
    paths = {
        "full": out_dir / f"{name}.onnx",
        "frame": out_dir / f"{name}.frame.onnx",
        "fusion": out_dir / f"{name}.fusion.onnx",
        "image": out_dir / f"{name}.image.onnx",
        "compress": out_dir / f"{name}.compress.onnx",
    }
    with torch.no_grad():
        frame_args = (ex["images"][:, 0], ex["occupancy"][:, 0], ex["intrinsics"][:, 0], ex["ego_from_camera"][:, 0])
        _export(
            form.frame,
            frame_args,
            paths["frame"],
            ["image", "occupancy", "intrinsics", "ego_from_camera"],
            ["frame_features", "depth_logits"],
            {**meta, "wayfaster_part": "frame"},
        )
        depth0, context0 = net.frame.lift(frame_args[0])
        _export(
            _Image(form.frame),
            (frame_args[0],),
            paths["image"],
            ["image"],
            ["depth_logits", "context"],
            {**meta, "wayfaster_part": "image"},
        )
        vox0 = net.frame.splat(depth0, context0, frame_args[2], frame_args[3])
        _export(
            _Compress(form.frame),
            (vox0, frame_args[1]),
            paths["compress"],
            ["voxels", "occupancy"],
            ["frame_features"],
            {**meta, "wayfaster_part": "compress"},
        )
        feats = torch.cat([net.frame(*(ex[k][:, i] for k in ("images", "occupancy", "intrinsics", "ego_from_camera")))[0].unsqueeze(1) for i in range(cfg.frames)], dim=1)
        _export(
            form.fusion,
            (feats, ex["ego_from_frame"]),
            paths["fusion"],
            ["frame_features", "ego_from_frame"],
            ["mu_nu"],
            {**meta, "wayfaster_part": "fusion"},
        )
        full_args = tuple(ex[k] for k in ("images", "occupancy", "intrinsics", "ego_from_camera", "ego_from_frame"))
        _export(
            form,
            full_args,
            paths["full"],
            ["images", "occupancy", "intrinsics", "ego_from_camera", "ego_from_frame"],
            ["mu_nu", "depth_logits"],
            {**meta, "wayfaster_part": "full"},
        )
    return paths


def load_net(cfg: NetConfig, weights: str | None, seed: int, init_from: str | None = None) -> tuple[WayFaster, str]:
    net = build(cfg, seed=seed)
    if init_from:
        import onnx

        from .unfuse import load_onnx

        load_onnx(net, Path(init_from))
        meta = {p.key: p.value for p in onnx.load(init_from, load_external_data=False).metadata_props}
        return net.eval(), meta.get("wayfaster_weights", f"from {init_from}")
    if weights:
        state = torch.load(weights, map_location="cpu")
        net.load_state_dict(state.get("model", state))
        return net.eval(), f"checkpoint {weights}"
    print(
        f"[export] {cfg.name}: random initialization (seed {seed}); ImageNet weights are not available offline",
        file=sys.stderr,
    )
    return net.eval(), f"random init, seed {seed}"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="paper", help="preset name or a YAML file")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1]), help="output folder")
    ap.add_argument("--weights", default=None, help="checkpoint (state dict); random init if absent")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--init-from", default=None, help="the weights of an exported model (.onnx); its config must be --config's")
    ap.add_argument("--name", default=None, help="file stem (default: the config's name)")
    ap.add_argument("--quantize", action="store_true", help="also write int8 files <name>-int8… (needs --calib-data)")
    ap.add_argument("--calib-data", nargs="+", default=None, help="folders of recordings to calibrate the int8 ranges on")
    ap.add_argument("--calib-samples", type=int, default=16, help="calibration samples, evenly spaced")
    ap.add_argument("--heldout-data", nargs="+", default=None, help="folders of held-out recordings to check int8 against float on")
    ap.add_argument("--heldout-samples", type=int, default=None, help="held-out samples, evenly spaced (default: all)")
    ap.add_argument("--labels", choices=("rhe", "truth"), default="rhe")
    a = ap.parse_args(argv)
    if a.quantize and not a.calib_data:
        ap.error("--quantize needs --calib-data: the int8 ranges are calibrated on recorded frames")
    cfg = NetConfig.from_yaml(Path(a.config)) if a.config.endswith((".yaml", ".yml")) else preset(a.config)
    net, origin = load_net(cfg, a.weights, a.seed, a.init_from)
    name = a.name or cfg.name
    paths = export_all(net, Path(a.out), origin, name=name)
    out = {k: str(v) for k, v in paths.items()}
    if a.quantize:
        from .quantize import heldout_check, quantize_all, rewrite_info

        qpaths, info = quantize_all(net, paths, [Path(d) for d in a.calib_data], a.calib_samples, name, a.labels)
        if a.heldout_data:
            info["check"] = heldout_check(paths["full"], qpaths["full"], [Path(d) for d in a.heldout_data], a.heldout_samples,
                                          label_source=a.labels)  # fmt: skip
            rewrite_info(qpaths, info)
            print(f"[quantize] held-out check: {json.dumps(info['check'])}", file=sys.stderr)
        out.update({f"{k}_int8": str(v) for k, v in qpaths.items()})
    print(json.dumps(out))


if __name__ == "__main__":
    main()
