"""Smoke test of the whole training path on a tiny fixture: a few steps reduce the loss, and the
result exports to ONNX, agrees with ONNX Runtime, and evaluates with the JSON summary line."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from _fixture import make_fixture
from wayfaster_train.config import TINY
from wayfaster_train.dataset import SampleSpec, TraversabilityDataset, load_recordings
from wayfaster_train.losses import Grid2, total_loss
from wayfaster_train.model import build
from wayfaster_train.train import INPUTS, build_parser, run


def fixed_loss(net, batch) -> float:
    net.eval()
    with torch.no_grad():
        mu_nu, depth = net(*(batch[k] for k in INPUTS))
        return total_loss(mu_nu, depth, batch, Grid2.of(SampleSpec.from_net_config(TINY)), None)[0].item()


def test_a_few_steps_reduce_the_loss_and_export(tmp_path, capsys):
    data, out = tmp_path / "data", tmp_path / "out"
    make_fixture(data, recordings=2, seconds=4.0)
    argv = ["--config", "tiny", "--data", str(data), "--out", str(out), "--epochs", "50", "--max-steps", "10",
            "--batch-size", "4", "--lr", "3e-3", "--val-fraction", "0.5", "--quiet", "--threads", "2"]  # fmt: skip
    summary = run(build_parser().parse_args(argv))
    assert summary["steps"] == 10
    recs = load_recordings(data).recordings
    ds = TraversabilityDataset(recs, SampleSpec.from_net_config(TINY))
    batch = torch.utils.data.default_collate([ds[i] for i in range(0, len(ds), max(1, len(ds) // 6))])
    before = fixed_loss(build(TINY, seed=0), batch)
    trained = build(TINY, seed=0)
    trained.load_state_dict(torch.load(out / "runs" / "tiny" / "last.pt", weights_only=False)["model"])
    after = fixed_loss(trained, batch)
    assert after < 0.9 * before, (before, after)
    # Reporting and export: the curve, the checkpoints, three ONNX files that agree with PyTorch.
    assert (out / "tiny.curve.png").stat().st_size > 1000
    assert (out / "runs" / "tiny" / "best.pt").is_file()
    assert summary["parity_max_abs"] < 1e-4
    assert all((out / f"tiny{s}.onnx").is_file() for s in ("", ".frame", ".fusion"))
    assert json.loads((out / "tiny.train.json").read_text())["trunk"].startswith("random initialization")
    # Evaluation prints the ablation table and ends with the JSON summary.
    from wayfaster_train.evaluate import main as eval_main

    capsys.readouterr()
    eval_main(["--model", str(out / "tiny.onnx"), "--data", str(data), "--quiet", "--max-samples", "4"])
    lines = capsys.readouterr().out.strip().splitlines()
    assert any(line.startswith("| voxel + temporal |") for line in lines)
    last = json.loads(lines[-1])
    assert last["eval"] == "traversability" and last["samples"] == 4
    assert 0.0 <= last["mae"] <= 1.0 and last["mae_vs_truth"] is None


def test_cli_refuses_a_dataset_without_labels(tmp_path, capsys):
    data = tmp_path / "data"
    make_fixture(data, recordings=0, bad=True)
    (data / "corrupt").rename(data / "gone")  # leave only the unlabelled recording
    with pytest.raises(SystemExit) as e:
        from wayfaster_train.__main__ import main

        main(["train", "--config", "tiny", "--data", str(data), "--out", str(tmp_path / "o"), "--quiet"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "recording unlabelled: no traversability labels" in err and "no usable recording" in err

def test_eval_on_sim_recordings_reports_truth_and_the_ablation(tmp_path, capsys):
    """Evaluation of the committed tiny model on MCAP recordings with sim truth."""
    import json
    from pathlib import Path

    from _fixture import make_mcap_fixture
    from wayfaster_train.evaluate import ablate, main

    model = Path(__file__).resolve().parents[1] / "fixtures" / "tiny" / "tiny.onnx"
    if not model.is_file():
        pytest.skip("the tiny parity fixture is not here")
    make_mcap_fixture(tmp_path, recordings=1, seconds=4.0)
    table = tmp_path / "table.md"
    main(["--model", str(model), "--data", str(tmp_path), "--quiet", "--max-samples", "3", "--table", str(table)])
    out = capsys.readouterr().out.strip().splitlines()
    last = json.loads(out[-1])
    assert last["samples"] == 3 and 0.0 < last["mae_vs_truth"] < 1.0
    md = table.read_text()
    assert all(f"| {v} |" in md for v in ("vision-only", "voxel fusion", "voxel + temporal"))
    assert all(f"| {c} |" in md.splitlines()[0] for c in ("MAE behind the robot", "MAE ahead", "MAE at obstacles"))
    assert "| vision-only | voxel fusion |" in md and "paired block bootstrap" in md
    # The ablations: no history = the newest frame repeated at zero motion; vision-only also
    # has no occupancy.
    feeds = {"images": np.arange(3.0).reshape(1, 3, 1), "occupancy": np.ones((1, 3, 2)), "ego_from_frame": np.ones((1, 3, 3))}
    v = ablate(feeds, "vision-only")
    assert v["images"].ravel().tolist() == [2.0, 2.0, 2.0] and not v["occupancy"].any() and not v["ego_from_frame"].any()
    assert ablate(feeds, "voxel fusion")["occupancy"].all()
    assert ablate(feeds, "voxel + temporal") is feeds


def test_ablation_of_a_training_batch_keeps_paths_and_repeats_the_newest_frame():
    """``train --ablation`` transforms torch batches the way eval does NumPy feeds."""
    import torch
    from wayfaster_train.ablation import ablate

    batch = {
        "images": torch.arange(6.0).reshape(2, 3, 1),
        "frame_keys": torch.tensor([[4, 5, 6], [5, 6, 7]]),
        "depth_target": torch.arange(6).reshape(2, 3, 1),
        "occupancy": torch.ones(2, 3, 2),
        "ego_from_frame": torch.ones(2, 3, 3),
        "path_xy": torch.ones(2, 300, 2),
    }
    v = ablate(batch, "voxel fusion")
    assert v["frame_keys"].tolist() == [[6, 6, 6], [7, 7, 7]]
    assert v["depth_target"][:, :, 0].tolist() == [[2, 2, 2], [5, 5, 5]]
    assert v["occupancy"].all() and not v["ego_from_frame"].any() and v["path_xy"] is batch["path_xy"]
    assert not ablate(batch, "vision-only")["occupancy"].any()
    with pytest.raises(ValueError, match="unknown ablation variant"):
        ablate(batch, "lidar")


def test_trunk_takes_imagenet_weights_when_present(tmp_path, monkeypatch):
    """A local ResNet-34 state dict loads into the paper trunk; lite's trunk does not fit it."""
    import torchvision

    from wayfaster_train.config import LITE, PAPER
    from wayfaster_train.train import init_trunk

    monkeypatch.delenv("WAYFASTER_PRETRAINED", raising=False)
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "none"))
    assert init_trunk(build(TINY), None).startswith("random initialization (no ImageNet weights")
    weights = tmp_path / "resnet34.pth"
    torch.save(torchvision.models.resnet34().state_dict(), weights)
    net = build(PAPER)
    msg = init_trunk(net, str(weights))
    # Everything of the trunk but the decoder and the depth/context head (not in a ResNet).
    assert msg.startswith("ImageNet-pretrained trunk") and "(145/190 tensors)" in msg, msg
    ref = torch.load(weights)
    assert torch.equal(net.frame.image.layer3[5].conv2.weight, ref["layer3.5.conv2.weight"])
    assert init_trunk(build(LITE), str(weights)).startswith("random initialization (the weights")


def test_the_meter_scores_the_path_behind_ahead_and_at_obstacles_on_their_own():
    """Path points with ego x < 0 count in the MAE and, on their own, in the MAE behind; the
    others in the MAE ahead; points whose label μ is under 0.2 also in the MAE at obstacles."""
    from wayfaster_train.evaluate import Meter

    spec = SampleSpec.from_net_config(TINY)
    grid = Grid2.of(spec)
    mu_nu = np.full((1, 2, *spec.map_shape), 0.5, dtype=np.float32)
    xy = torch.tensor([[-1.0, 0.0], [-0.5, 0.0], [1.0, 0.0], [2.0, 0.0]])
    s = {
        "path_xy": xy,
        "path_trav": torch.tensor([[0.1, 0.1], [0.5, 0.5], [0.1, 0.1], [0.3, 0.3]]),
        "path_mask": torch.ones(4, dtype=torch.bool),
        "truth_mask": torch.zeros(spec.map_shape, dtype=torch.bool),
    }
    m = Meter()
    m.add(mu_nu, s, grid)
    r = m.result()
    assert r["mae"] == pytest.approx(0.25) and r["points"] == 4
    assert r["mae_behind"] == pytest.approx(0.2) and r["mae_ahead"] == pytest.approx(0.3)
    assert r["mae_obstacle"] == pytest.approx(0.4) and r["obstacle_points"] == 2


def test_the_paired_bootstrap_tells_a_real_gap_from_a_tie():
    """A model worse on every block of the drive has its whole interval above zero; two models
    that trade places block by block have an interval that spans zero; meters of different
    samples are refused."""
    from wayfaster_train.evaluate import Meter, order_lines, paired_bootstrap

    spec = SampleSpec.from_net_config(TINY)
    grid = Grid2.of(spec)
    s = {
        "path_xy": torch.tensor([[1.0, 0.0], [2.0, 0.0]]),
        "path_trav": torch.full((2, 2), 0.5),
        "path_mask": torch.ones(2, dtype=torch.bool),
        "truth_mask": torch.zeros(spec.map_shape, dtype=torch.bool),
    }
    rng = np.random.default_rng(1)
    meters = {v: Meter() for v in ("vision-only", "voxel fusion", "voxel + temporal")}
    for block in range(40):
        e = rng.uniform(0.05, 0.15)
        swing = 0.05 if block % 2 else -0.05
        for v, err in zip(meters, (e + 0.03, e + 0.03 + swing, e)):
            meters[v].add(np.full((1, 2, *spec.map_shape), 0.5 + err, dtype=np.float32), s, grid, block)
    gap = paired_bootstrap(meters["vision-only"], meters["voxel + temporal"])
    assert gap["diff"] == pytest.approx(0.03, abs=1e-5) and gap["lo"] > 0.0 and gap["above_zero"] == 1.0
    assert gap["blocks"] == 40
    tie = paired_bootstrap(meters["vision-only"], meters["voxel fusion"])
    assert abs(tie["diff"]) < 1e-5 and tie["lo"] < 0.0 < tie["hi"]
    lines = order_lines(meters)
    assert any(line.startswith("| vision-only | voxel fusion |") for line in lines)
    assert any(line.startswith("| voxel fusion | voxel + temporal |") for line in lines)
    other = Meter()
    other.add(np.full((1, 2, *spec.map_shape), 0.5, dtype=np.float32), s, grid, "elsewhere")
    with pytest.raises(ValueError, match="same samples"):
        paired_bootstrap(meters["vision-only"], other)


def test_a_voxel_model_grown_from_a_vision_only_one_starts_as_that_model():
    """``--forget-occupancy``: with the compressor's occupancy weights at zero, the network's
    map no longer depends on the occupancy, so it equals the vision-only model it came from."""
    net = build(TINY, seed=3).eval()
    g = torch.Generator().manual_seed(0)
    t, z, y, x = TINY.frames, TINY.nz, TINY.ny, TINY.nx
    images = torch.rand(1, t, 3, TINY.image_height_px, TINY.image_width_px, generator=g)
    k = torch.tensor([[40.0, 40.0, 31.5, 17.5]]).expand(1, t, 4)
    cam = torch.tensor([[0.0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 0.5], [0, 0, 0, 1]]).expand(1, t, 4, 4)
    motion = torch.zeros(1, t, 3)
    occupied = (torch.rand(1, t, z, y, x, generator=g) > 0.5).float()
    with torch.no_grad():
        before = net(images, occupied, k, cam, motion)[0]
        net.frame.forget_occupancy()
        after = net(images, occupied, k, cam, motion)[0]
        vision = net(images, torch.zeros_like(occupied), k, cam, motion)[0]
    assert not torch.allclose(before, after)
    assert torch.allclose(after, vision, atol=1e-6)


def test_recalibrate_re_estimates_the_batch_norm_of_an_exported_model(tmp_path, capsys):
    """``recalibrate`` takes an exported model back, measures its BatchNorm statistics over
    training batches, validates it and exports it again, agreeing with ONNX Runtime."""
    from wayfaster_train.export import export_all
    from wayfaster_train.recalibrate import main as recalibrate

    data, out = tmp_path / "data", tmp_path / "out"
    make_fixture(data, recordings=2, seconds=4.0)
    export_all(build(TINY, seed=1), tmp_path, "random", name="tiny")
    argv = ["--model", str(tmp_path / "tiny.onnx"), "--data", str(data), "--batches", "3", "--batch-size", "2",
            "--window", "2", "--val-fraction", "0.5", "--out", str(out), "--name", "re"]  # fmt: skip
    recalibrate(argv)
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert s["batches"] == 3 and 0.0 <= s["val_mae"] <= 1.0 and s["parity_max_abs"] < 1e-4
    assert all((out / f"re{p}.onnx").is_file() for p in ("", ".frame", ".fusion"))


def test_frozen_batch_norm_keeps_the_statistics_it_measured_and_still_learns(tmp_path):
    """``--freeze-bn N``: the statistics are measured once over N batches and no training step
    changes them (each layer has counted exactly N batches), while the weights still learn."""
    data, out = tmp_path / "data", tmp_path / "out"
    make_fixture(data, recordings=2, seconds=4.0)
    argv = ["--config", "tiny", "--data", str(data), "--out", str(out), "--epochs", "50", "--max-steps", "6",
            "--batch-size", "2", "--window", "2", "--lr", "3e-3", "--val-fraction", "0.5", "--quiet",
            "--threads", "2", "--freeze-bn", "3", "--val-every", "3", "--no-export"]  # fmt: skip
    assert run(build_parser().parse_args(argv))["steps"] == 6
    state = torch.load(out / "runs" / "tiny" / "last.pt", weights_only=False)["model"]
    counts = {int(v) for k, v in state.items() if k.endswith("num_batches_tracked")}
    assert counts == {3}, counts
    start = build(TINY, seed=0).state_dict()
    assert not torch.allclose(state["frame.compress.1.weight"], start["frame.compress.1.weight"])
