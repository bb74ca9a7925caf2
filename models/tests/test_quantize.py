"""``export --quantize``: int8 files beside the float ones, with the float files' interface, their
calibration set in the metadata, the lift-splat left in float, and outputs close to the float
model's on frames it was not calibrated on."""

from __future__ import annotations

import json

import numpy as np
import onnx
import onnxruntime as ort
import pytest

from _fixture import make_fixture
from wayfaster_train.config import TINY
from wayfaster_train.export import main as export_main
from wayfaster_train.quantize import QUANT_KEY, calibration_samples

PARTS = ("", ".frame", ".fusion", ".image", ".compress")


@pytest.fixture(scope="module")
def quantized(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("quantize")
    make_fixture(tmp / "calib", recordings=1, seconds=5.0, seed=0)
    make_fixture(tmp / "held", recordings=1, seconds=5.0, seed=4)
    argv = ["--config", "tiny", "--seed", "1", "--out", str(tmp / "out"), "--quantize",
            "--calib-data", str(tmp / "calib"), "--calib-samples", "3",
            "--heldout-data", str(tmp / "held"), "--heldout-samples", "4"]  # fmt: skip
    export_main(argv)
    return tmp


def meta(path) -> dict:
    return {p.key: p.value for p in onnx.load(str(path)).metadata_props}


def test_every_part_has_an_int8_twin_with_the_same_interface_and_metadata(quantized):
    out = quantized / "out"
    for part in PARTS:
        f, q = out / f"tiny{part}.onnx", out / f"tiny-int8{part}.onnx"
        assert q.is_file(), q
        fs, qs = ort.InferenceSession(str(f)), ort.InferenceSession(str(q))
        for a, b in ((fs.get_inputs(), qs.get_inputs()), (fs.get_outputs(), qs.get_outputs())):
            assert [(i.name, i.shape, i.type) for i in a] == [(i.name, i.shape, i.type) for i in b]
        mf, mq = meta(f), meta(q)
        assert {k: mq[k] for k in mf} == mf  # config, weights, part, contract: the float file's
        info = json.loads(mq[QUANT_KEY])
        assert "int8" in info["scheme"]
        assert "rec00" in info["calibration"] and "3 samples" in info["calibration"]
        check = info["check"]
        assert "rec00" in check["heldout"]
        assert 0.0 <= check["mae_fp32"] <= 1.0 and 0.0 <= check["mae_int8"] <= 1.0
        lo, hi = check["interval_95"]
        assert lo <= check["mae_int8_minus_fp32"] <= hi


def test_convolutions_run_in_int8_and_the_splat_stays_float(quantized):
    out = quantized / "out"
    for part in (".image", ".compress", ".fusion", ".frame", ""):
        g = onnx.load(str(out / f"tiny-int8{part}.onnx")).graph
        ops = [n.op_type for n in g.node]
        assert "QuantizeLinear" in ops and "DequantizeLinear" in ops, part
    g = onnx.load(str(out / "tiny-int8.frame.onnx")).graph
    producer = {o: n for n in g.node for o in n.output}
    for n in g.node:
        if n.op_type in ("Gather", "GridSample", "Softmax"):
            assert producer.get(n.input[0]) is None or producer[n.input[0]].op_type != "DequantizeLinear", n.name
    # The compressor is one convolution over the scaled voxels ⊕ occupancy; the scaling is float.
    g = onnx.load(str(out / "tiny-int8.compress.onnx")).graph
    inits = {i.name for i in g.initializer}
    scaling = [n for n in g.node if n.name == "voxel_equalization"]
    assert len(scaling) == 1 and scaling[0].op_type == "Mul" and scaling[0].input[1] in inits
    assert sum(n.op_type == "Conv" for n in g.node) == 1


def test_int8_outputs_are_close_to_float_on_frames_not_calibrated_on(quantized):
    out = quantized / "out"
    samples, _ = calibration_samples(TINY, [quantized / "held"], 3)
    full = [ort.InferenceSession(str(out / f"{n}.onnx")) for n in ("tiny", "tiny-int8")]
    for s in samples:
        feeds = {k: v.numpy() for k, v in s.items()}
        a, b = (m.run(["mu_nu"], feeds)[0] for m in full)
        assert float(np.abs(a - b).mean()) <= 0.02
        assert float(np.abs(a - b).max()) <= 0.2


def test_quantize_without_calibration_frames_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        export_main(["--config", "tiny", "--out", str(tmp_path), "--quantize"])
    assert "--calib-data" in capsys.readouterr().err
    assert not list(tmp_path.glob("*.onnx"))
