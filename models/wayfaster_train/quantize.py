"""Static int8 quantization of the exported files (ONNX Runtime's QDQ format), calibrated on
real frames, and its check against the float model on held-out recordings.

``export --quantize --calib-data DIR`` writes ``<name>-int8{,.frame,.fusion,.image,.compress}.onnx``
beside the float files: the same inputs and outputs (float32, the contract's), with
``QuantizeLinear``/``DequantizeLinear`` pairs that ONNX Runtime's CPU provider fuses into int8
kernels (``QLinearConv`` and the like; VNNI dot products on AVX-512 VNNI). The choice and its
figures are in docs/decisions (int8 inference).

- Weights: signed int8, per output channel. Activations: unsigned int8, per tensor, ranges from
  the min/max over the calibration frames.
- The compressor is rewritten for int8 (:func:`equalize_voxels`): its context voxels span 10⁵
  between height layers (the ground layer holds nearly all of the depth probability), so one
  int8 scale per tensor would round most of them to zero; each voxel channel is scaled to the
  same range first (by its largest |value| over the calibration frames) and the weights carry
  the inverse. It is one convolution over voxels ⊕ occupancy, as in training: two convolutions
  added (the float export's form) would round each partial sum to int8.
- Left in float: the lift-splat (its gathers and geometry, which Rust runs in float for the
  parts the learned mode loads) and the voxel scaling; the warp (``GridSample``, which has no
  int8 kernel); the image encoder's last convolution (its depth logits go through a softmax)
  and the head's, with the ``Softmax`` and the ``Sigmoid``, so the map is not rounded to 1/255.
- Calibration: samples evenly spaced over the recordings under ``--calib-data``; each part is
  calibrated on the inputs the float network gives it on those samples (every frame of each
  sample for the per-frame parts).
- Metadata: the float file's keys, plus ``wayfaster_quantization`` (JSON: scheme, calibration
  set, and the held-out check when ``--heldout-data`` is given).
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

from .dataset import SampleSpec, TraversabilityDataset, describe, load_recordings
from .evaluate import evenly_spaced
from .model import WayFaster

SUFFIX = "-int8"
QUANT_KEY = "wayfaster_quantization"
INPUTS = ("images", "occupancy", "intrinsics", "ego_from_camera", "ego_from_frame")
FRAME_INPUTS = ("image", "occupancy", "intrinsics", "ego_from_camera")


def int8_name(name: str) -> str:
    return f"{name}{SUFFIX}"


def calibration_samples(cfg, data: list[Path], n: int, label_source: str = "rhe") -> tuple[list[dict], str]:
    """``n`` samples evenly spaced over the recordings under ``data`` (batch 1, float32
    tensors) and a description of the set (recordings by name, samples, frames)."""
    recs = load_recordings(data, label_source=label_source).recordings
    if not recs:
        raise ValueError(f"no usable recording under {' '.join(map(str, data))} to calibrate on")
    ds = TraversabilityDataset(recs, SampleSpec.from_net_config(cfg), augment=False)
    idx = evenly_spaced(len(ds), n)
    out = [{k: ds[int(i)][k].unsqueeze(0).float() for k in INPUTS} for i in idx]
    names = sorted(r.name for r in recs)
    desc = f"{len(out)} samples ({len(out) * cfg.frames} frames) evenly spaced over {describe(recs)}: {', '.join(names)}"
    return out, desc


class PartFeeds:
    """Each exported part's inputs on the calibration samples, computed from the float network
    when asked for (a part's whole calibration set of voxels would not fit in memory)."""

    def __init__(self, net: WayFaster, samples: list[dict]):
        self.net = net.eval()
        self.samples = samples
        self.t = net.cfg.frames

    def count(self, part: str) -> int:
        return len(self.samples) * (self.t if part in ("image", "compress", "frame") else 1)

    @torch.no_grad()
    def get(self, part: str, i: int) -> dict[str, np.ndarray]:
        net = self.net
        if part in ("fusion", "full"):
            s = self.samples[i]
            if part == "full":
                return {k: s[k].numpy() for k in INPUTS}
            feats = [net.frame(*(s[k][:, j] for k in INPUTS[:4]))[0] for j in range(self.t)]
            return {"frame_features": torch.stack(feats, dim=1).numpy(), "ego_from_frame": s["ego_from_frame"].numpy()}
        s, j = self.samples[i // self.t], i % self.t
        args = [s[k][:, j] for k in INPUTS[:4]]
        if part == "image":
            return {"image": args[0].numpy()}
        if part == "frame":
            return dict(zip(FRAME_INPUTS, (a.numpy() for a in args)))
        depth, context = net.frame.lift(args[0])
        voxels = net.frame.splat(depth, context, args[2], args[3])
        return {"voxels": voxels.numpy(), "occupancy": args[1].numpy()}


def float_nodes(model) -> list[str]:
    """The nodes left in float: the lift-splat (every node that depends on the camera's
    geometry or on the depth softmax, up to the compressor's convolution), and the last
    convolutions of the image encoder and of the head, with what follows them."""
    g = model.graph
    consumers: dict[str, list] = {}
    producer = {}
    for n in g.node:
        for t in n.input:
            consumers.setdefault(t, []).append(n)
        for t in n.output:
            producer[t] = n

    def reach(tensors, stop=lambda n: False) -> list:
        seen, todo, out = set(), list(tensors), []
        while todo:
            for n in consumers.get(todo.pop(), []):
                if n.name in seen or stop(n):
                    continue
                seen.add(n.name)
                out.append(n)
                todo.extend(n.output)
        return out

    names = {i.name for i in g.input}
    keep: list[str] = []
    if "intrinsics" in names:
        # The splat has no convolution; the first one after it is the compressor's.
        starts = [t for t in ("intrinsics", "ego_from_camera") if t in names]
        starts += [o for n in g.node if n.op_type == "Softmax" for o in n.output]
        keep += [n.name for n in reach(starts, stop=lambda n: n.op_type == "Conv")]
    keep += [n.name for n in g.node if n.op_type in ("Softmax", "Sigmoid")]
    # The image encoder's last convolution (its depth logits feed a softmax) and the head's.
    ends = [n.input[0] for n in g.node if n.op_type in ("Softmax", "Sigmoid")]
    ends += [o.name for o in g.output if o.name in ("depth_logits", "context")]
    for t in ends:
        n = producer.get(t)
        while n is not None and n.op_type != "Conv":
            keep.append(n.name)
            n = producer.get(n.input[0])
        if n is not None:
            keep.append(n.name)
    keep += [n.name for n in g.node if n.name == EQUALIZE]
    return sorted(set(keep))


# The compressor's kernels (voxels, occupancy): ``frame.`` + these in the whole network,
# ``net.`` + these in the compress part, these alone in the frame part
# (``export_form.FrameEncoderExport``).
COMPRESS_WEIGHTS = ("compress_voxel_weight", "compress_occupancy_weight")


def voxel_channel_max(feeds: "PartFeeds") -> np.ndarray:
    """The largest |value| of each context-voxel channel over the calibration frames."""
    m = None
    for i in range(feeds.count("compress")):
        v = np.abs(feeds.get("compress", i)["voxels"]).max(axis=(0, 2, 3))
        m = v if m is None else np.maximum(m, v)
    return m


EQUALIZE = "voxel_equalization"


def equalize_voxels(model, channel_max: np.ndarray) -> bool:
    """Rewrites the compressor for int8: each context-voxel channel scaled to a largest |value|
    of 1 (a float ``Mul``), concatenated with the occupancy and run through one convolution
    whose voxel weights carry the inverse scale. The same function; one per-tensor int8 scale
    then fits every channel, and the sum of the two convolutions is not rounded to int8 before
    it is complete. Returns whether the model has the compressor."""
    from onnx import helper, numpy_helper

    g = model.graph
    inits = {i.name: i for i in g.initializer}
    by_kernel = {n.input[1].split(".")[-1]: n for n in g.node if n.op_type == "Conv" and len(n.input) > 1}
    cv, co = by_kernel.get(COMPRESS_WEIGHTS[0]), by_kernel.get(COMPRESS_WEIGHTS[1])
    add = next((n for n in g.node if n.op_type == "Add" and cv is not None and co is not None
                and set(n.input) == {cv.output[0], co.output[0]}), None)  # fmt: skip
    if add is None or cv.input[1] not in inits or co.input[1] not in inits:
        return False
    wv = numpy_helper.to_array(inits[cv.input[1]])
    wo = numpy_helper.to_array(inits[co.input[1]])
    scale = np.ones(wv.shape[1], dtype=np.float32)
    m = channel_max[: wv.shape[1]]
    scale[: len(m)] = np.where(m > 0, 1.0 / np.maximum(m, 1e-30), 1.0)
    joined = np.concatenate([wv / scale[None, :, None, None], wo], axis=1).astype(np.float32)
    g.initializer.append(numpy_helper.from_array(joined, "compress_joined_weight"))
    g.initializer.append(numpy_helper.from_array(scale.reshape(1, -1, 1, 1), EQUALIZE))
    mul = helper.make_node("Mul", [cv.input[0], EQUALIZE], [EQUALIZE + "_out"], name=EQUALIZE)
    cat = helper.make_node("Concat", [EQUALIZE + "_out", co.input[0]], ["compress_joined_input"], name="compress_join", axis=1)
    conv = helper.make_node("Conv", ["compress_joined_input", "compress_joined_weight", *cv.input[2:]], [add.output[0]],
                            name="compress_joined")  # fmt: skip
    conv.attribute.extend(cv.attribute)
    nodes = []
    for n in g.node:
        if n is cv:
            nodes += [mul, cat, conv]
        elif n is not co and n is not add:
            nodes.append(n)
    del g.node[:]
    g.node.extend(nodes)
    used = {t for n in g.node for t in n.input}
    kept = [i for i in g.initializer if i.name in used or i.name not in (cv.input[1], co.input[1])]
    del g.initializer[:]
    g.initializer.extend(kept)
    return True


class _Reader:
    """A calibration data reader over one part's feeds, in strides (``CalibStridedMinMax``: the
    ranges are merged after every stride, so only one stride's intermediate tensors are held)."""

    def __init__(self, feeds: PartFeeds, part: str):
        self.feeds, self.part = feeds, part
        self.i, self.end = 0, feeds.count(part)

    def __len__(self) -> int:
        return self.feeds.count(self.part)

    def set_range(self, start_index: int, end_index: int) -> None:
        self.i, self.end = start_index, end_index

    def get_next(self):
        if self.i >= self.end:
            return None
        self.i += 1
        return self.feeds.get(self.part, self.i - 1)


def quantize_file(src: Path, dst: Path, reader: _Reader, info: dict, channel_max: np.ndarray | None = None) -> dict:
    """Writes the int8 QDQ model of ``src`` to ``dst``; returns what was left in float."""
    import onnx
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    src_model = onnx.load(str(src))
    meta = {p.key: p.value for p in src_model.metadata_props}
    with tempfile.TemporaryDirectory() as tmp:
        pre = Path(tmp) / "pre.onnx"
        quant_pre_process(str(src), str(pre), skip_symbolic_shape=True)
        pre_model = onnx.load(str(pre))
        if channel_max is not None and equalize_voxels(pre_model, channel_max):
            onnx.save_model(pre_model, str(pre))
        keep = float_nodes(pre_model)
        quantize_static(
            str(pre),
            str(dst),
            reader,
            quant_format=QuantFormat.QDQ,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            per_channel=True,
            calibrate_method=CalibrationMethod.MinMax,
            nodes_to_exclude=keep,
            extra_options={"CalibStridedMinMax": 1},
        )
    model = onnx.load(str(dst))
    del model.metadata_props[:]
    for k, v in {**meta, QUANT_KEY: json.dumps(info, sort_keys=True)}.items():
        p = model.metadata_props.add()
        p.key, p.value = k, v
    onnx.save_model(model, str(dst))
    return {"float_nodes": len(keep)}


def quantize_all(net: WayFaster, paths: dict[str, Path], calib_data: list[Path], samples: int,
                 name: str, label_source: str = "rhe") -> tuple[dict[str, Path], dict]:  # fmt: skip
    """Quantizes the five float files in ``paths`` (as ``export_all`` wrote them) into
    ``<name>-int8…`` beside them; returns their paths and the metadata written."""
    cal, desc = calibration_samples(net.cfg, calib_data, samples, label_source)
    print(f"[quantize] calibrating on {desc}", file=sys.stderr)
    feeds = PartFeeds(net, cal)
    channel_max = voxel_channel_max(feeds)
    info = {
        "scheme": "int8 QDQ (onnxruntime.quantization.quantize_static): weights int8 per channel, activations uint8 per tensor, MinMax",
        "float": "lift-splat, the compressor's per-channel voxel scaling, GridSample warp, last convolutions of the image encoder and the head, Softmax, Sigmoid",
        "calibration": desc,
        "calibration_labels": label_source,
    }
    out = {}
    for part, src in paths.items():
        stem = src.name[: -len(".onnx")]
        rest = stem[len(name):]  # "" or ".frame" etc.
        dst = src.with_name(f"{int8_name(name)}{rest}.onnx")
        quantize_file(src, dst, _Reader(feeds, part), info, channel_max)
        out[part] = dst
    return out, info


def heldout_check(fp32: Path, int8: Path, data: list[Path], max_samples: int | None, threads: int = 2,
                  label_source: str = "rhe") -> dict:  # fmt: skip
    """The whole-path MAE of both models on held-out recordings (full input), their difference
    with a 95 % paired block-bootstrap interval, and the mean |int8 − float| of the maps."""
    from .evaluate import evaluate, paired_bootstrap

    variant = "voxel + temporal"
    ma, n = evaluate({variant: fp32}, data, max_samples=max_samples, threads=threads, quiet=True, label_source=label_source)
    mb, _ = evaluate({variant: int8}, data, max_samples=max_samples, threads=threads, quiet=True, label_source=label_source)
    a, b = ma[variant].result(), mb[variant].result()
    diff = paired_bootstrap(mb[variant], ma[variant])
    recs = load_recordings(data, label_source=label_source).recordings
    return {
        "heldout": f"{n} samples of {describe(recs)}: {', '.join(sorted(r.name for r in recs))}",
        "mae_fp32": a["mae"],
        "mae_int8": b["mae"],
        "mae_int8_minus_fp32": diff["diff"],
        "interval_95": [diff["lo"], diff["hi"]],
        "mae_vs_truth_fp32": a["mae_vs_truth"],
        "mae_vs_truth_int8": b["mae_vs_truth"],
    }


def rewrite_info(paths: dict[str, Path], info: dict) -> None:
    """Replaces the ``wayfaster_quantization`` metadata of the files in ``paths``."""
    import onnx

    for p in paths.values():
        m = onnx.load(str(p))
        for prop in m.metadata_props:
            if prop.key == QUANT_KEY:
                prop.value = json.dumps(info, sort_keys=True)
        onnx.save_model(m, str(p))
