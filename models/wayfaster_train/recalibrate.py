"""Re-estimates an exported model's BatchNorm statistics over many training batches, validates
it, and exports it again.

Training measures the statistics over ``--bn-recalibrate`` batches before each validation and
export. Batches are windows of consecutive samples, so 10 batches hold only 20 distinct scenes:
two draws of 10 batches gave one checkpoint validation MAEs of 0.068 and 0.084. This command
measures a model exported that way again, over as many batches as asked, without training it.
Over 200 batches it made the models that use occupancy worse on held-out drives (see
models/README.md), so it is a tool for that investigation, not a step of the recipe.

Usage: ``python -m wayfaster_train recalibrate --model M.onnx --data DIR --ablation VARIANT
--batches 200 --out DIR --name NAME``. The last line printed is a JSON summary.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from .ablation import VARIANTS, ablate
from .dataset import DatasetError, SampleSpec, TraversabilityDataset, WindowBatchSampler, load_recordings, split_by_recording
from .losses import Grid2


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True, help="the exported full-network ONNX file")
    ap.add_argument("--data", nargs="+", required=True, help="the training recordings (folders)")
    ap.add_argument("--ablation", choices=VARIANTS, default=VARIANTS[-1], help="the inputs the model was trained with")
    ap.add_argument("--batches", type=int, default=200, help="training batches to measure the statistics over")
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--window", type=int, default=4)
    ap.add_argument("--val-fraction", type=float, default=0.1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True, help="folder for the re-exported files")
    ap.add_argument("--name", required=True, help="output name")
    ap.add_argument("--threads", type=int, default=None)
    return ap


def run(a: argparse.Namespace) -> dict:
    from torch.utils.data import DataLoader
    from torchvision.transforms import ColorJitter

    from .evaluate import model_config
    from .export import export_all
    from .model import build
    from .train import forward_shared, log, parity_check, recalibrate_batch_norm, to_device, validate
    from .unfuse import load_onnx, match_batch_norm

    if a.threads:
        torch.set_num_threads(a.threads)
    cfg = model_config(Path(a.model))
    spec = SampleSpec.from_net_config(cfg)
    report = load_recordings([Path(d) for d in a.data])
    if not report.recordings:
        raise DatasetError(f"no usable recording under {' '.join(a.data)}")
    train_recs, val_recs = split_by_recording(report.recordings, a.val_fraction, a.seed)
    train_ds = TraversabilityDataset(train_recs, spec, augment=True, seed=a.seed)
    loader = DataLoader(train_ds, batch_sampler=WindowBatchSampler(train_ds, a.batch_size, a.window, seed=a.seed, augment=True))
    jitter = ColorJitter(0.2, 0.2, 0.2, 0.1)
    net = build(cfg, seed=a.seed)
    load_onnx(net, Path(a.model))
    match_batch_norm(net, [next(iter(loader))], lambda n, b: forward_shared(n, ablate(to_device(b, "cpu"), a.ablation)))
    used = recalibrate_batch_norm(net, loader, "cpu", a.batches, jitter, a.ablation)
    log(f"BatchNorm statistics of {a.model} re-estimated over {used} batches")
    summary: dict = {"recalibrate": a.name, "model": a.model, "ablation": a.ablation, "batches": used}
    if val_recs:
        val_ds = TraversabilityDataset(val_recs, spec)
        v = validate(net, DataLoader(val_ds, batch_size=a.batch_size), Grid2.of(spec), "cpu", None, a.ablation)
        summary["val_mae"] = v["mae"]
        log(f"held-out MAE μ {v['mae_mu']:.4f} ν {v['mae_nu']:.4f} ({v['points']} points)")
    net.eval()
    origin = f"{a.model}, BatchNorm statistics re-estimated over {used} training batches"
    paths = export_all(net, Path(a.out), origin, name=a.name)
    summary["onnx"] = {k: str(p) for k, p in paths.items()}
    summary["parity_max_abs"] = parity_check(net, paths, (val_ds if val_recs else train_ds)[0])
    return summary


def main(argv: list[str] | None = None) -> None:
    from .train import run_cli

    run_cli("recalibrate", build_parser(), run, argv)
