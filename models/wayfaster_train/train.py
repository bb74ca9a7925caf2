"""Training: labelled recordings → the WayFASTER network → checkpoints, a curve and ONNX files.

AdamW (lr 1e-4, weight decay 1e-4) with a cosine schedule, gradient clipping at 10, AMP on a
GPU; the loss of ``losses.py``; the flip and colour-jitter augmentations of ``dataset.py``; the
depth-branch dropout of the network. Runs on the CPU, on one CUDA GPU, or on several through
``torchrun`` (DDP: one process per GPU, ``WORLD_SIZE``/``LOCAL_RANK`` from the environment).

Usage: ``python -m wayfaster_train train --config lite --data recordings/ --out models/``.
Outputs in ``--out``: ``<name>.onnx`` (+ ``.frame.onnx``, ``.fusion.onnx``), ``<name>.curve.png``,
``<name>.train.json``; checkpoints in ``--runs`` (default ``<out>/runs/<name>``). The last line
printed is a JSON summary.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch

from .ablation import VARIANTS, ablate
from .config import NetConfig, preset
from .dataset import DatasetError, SampleSpec, TraversabilityDataset, WindowBatchSampler, add_stall_label_argument, describe, load_recordings, split_by_recording
from .losses import Grid2, LdsWeights, check_depth_dropout, sample_map, total_loss

INPUTS = ("images", "occupancy", "intrinsics", "ego_from_camera", "ego_from_frame")
FULL = VARIANTS[-1]


def log(msg: str) -> None:
    if int(os.environ.get("RANK", "0")) == 0:
        print(f"[train] {msg}", file=sys.stderr, flush=True)


def load_config(name: str) -> NetConfig:
    return NetConfig.from_yaml(Path(name)) if name.endswith((".yaml", ".yml")) else preset(name)


def find_pretrained(explicit: str | None) -> Path | None:
    """torchvision's ResNet-34 ImageNet weights when present locally (never downloaded)."""
    cands = [Path(explicit)] if explicit else []
    env = os.environ.get("WAYFASTER_PRETRAINED")
    if env:
        cands.append(Path(env))
    hub = Path(os.environ.get("TORCH_HOME", Path.home() / ".cache" / "torch")) / "hub" / "checkpoints"
    if hub.is_dir():
        cands += sorted(hub.glob("resnet34-*.pth"))
    return next((p for p in cands if p.is_file()), None)


def init_trunk(net, explicit: str | None) -> str:
    """Loads ImageNet weights into the image trunk where the shapes fit; returns what was done."""
    path = find_pretrained(explicit)
    if path is None:
        return "random initialization (no ImageNet weights found locally)"
    state = torch.load(path, map_location="cpu")
    own = net.frame.image.state_dict()
    take = {k: v for k, v in state.items() if k in own and v.ndim > 0 and own[k].shape == v.shape}
    if "conv1.weight" not in take:
        return f"random initialization (the weights in {path} do not fit the {net.cfg.name} trunk)"
    net.frame.image.load_state_dict(take, strict=False)
    return f"ImageNet-pretrained trunk from {path} ({len(take)}/{len(own)} tensors)"


def forward_shared(net, batch: dict, jitter=None, history_dropout_p: float = 0.0):
    """The network over a batch whose samples share frames: each distinct frame (by
    ``frame_keys``) is encoded once, then every sample's fusion gathers its T frames. Equal to
    ``net(*inputs)`` when no frame is shared, and to it up to the per-frame dropout draws
    otherwise. ``jitter``, when given, is applied once to the distinct frames' images."""
    keys = batch["frame_keys"]
    b, t = keys.shape
    uniq, inverse = torch.unique(keys.reshape(-1), return_inverse=True)
    first = torch.full((len(uniq),), b * t, dtype=torch.long, device=keys.device)
    first.scatter_reduce_(0, inverse, torch.arange(b * t, device=keys.device), reduce="amin")

    def pick(name: str) -> torch.Tensor:
        return batch[name].flatten(0, 1)[first]

    images = pick("images")
    if jitter is not None:
        images = jitter(images)
    feats, depth = net.frame(images, pick("occupancy"), pick("intrinsics"), pick("ego_from_camera"))
    depth = depth[inverse].reshape(b, t, *depth.shape[1:])
    ego_from_frame = batch["ego_from_frame"]
    if history_dropout_p > 0:
        # History dropout: some samples see only their newest frame, repeated at zero motion (a
        # robot that has not moved yet), with their true labels, so that "no motion" is not
        # learned as "stuck against something".
        drop = torch.rand(b, device=keys.device) < history_dropout_p
        inv = inverse.reshape(b, t).clone()
        inv[drop] = inv[drop][:, -1:].expand(-1, t)
        inverse = inv.reshape(-1)
        ego_from_frame = torch.where(drop.view(b, 1, 1), torch.zeros_like(ego_from_frame), ego_from_frame)
    feats = feats[inverse].reshape(b, t, *feats.shape[1:])
    return net.fusion(feats, ego_from_frame), depth, len(uniq)


@torch.no_grad()
def recalibrate_batch_norm(net, loader, device, batches: int, jitter=None, variant: str = FULL) -> int:
    """Re-estimates every BatchNorm's running statistics as plain averages over ``batches``
    training batches (no gradient, no weight change).

    The running averages (momentum 0.1) start from the initial statistics; where a layer's true
    variance is far from them (the splatted voxel features are tiny), they take hundreds of
    steps to forget the start, and a short CPU run would validate and export a network whose
    eval-mode outputs differ from what it learned. Returns the batches used."""
    bns = [m for m in net.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    saved = [m.momentum for m in bns]
    for m in bns:
        m.reset_running_stats()
        m.momentum = None  # cumulative average
    n = 0
    with modes_kept(net):
        net.train()
        for batch in loader:
            if n >= batches:
                break
            forward_shared(net, ablate(to_device(batch, device), variant), jitter)
            n += 1
    for m, mom in zip(bns, saved):
        m.momentum = mom
    return n


@contextmanager
def modes_kept(net):
    """Restores each module's own training flag on exit. ``net.train(flag)`` would set every
    module alike, and so undo the eval-mode BatchNorm layers of ``--freeze-bn``."""
    saved = [(m, m.training) for m in net.modules()]
    try:
        yield
    finally:
        for m, training in saved:
            m.training = training


def train_mode(net, freeze_bn: bool) -> None:
    """Training mode, with every BatchNorm layer kept in eval mode when ``freeze_bn``.

    Frozen, a layer normalizes with its measured population statistics in training exactly as
    at inference, and only its affine weights learn. With batches of 2 windows of consecutive
    samples, batch statistics come from 2 scenes: the network otherwise learns under a
    per-batch normalization that inference never applies (see models/README.md)."""
    net.train()
    if freeze_bn:
        for m in net.modules():
            if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                m.eval()


def to_device(batch: dict, device) -> dict:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


@torch.no_grad()
def validate(net, loader, grid: Grid2, device, max_batches: int | None = None, variant: str = FULL) -> dict:
    """MAE of the predicted against the experienced traversability along the path, per channel,
    with the inputs of the ablation ``variant``. The modules keep their training flags."""
    err = torch.zeros(2, dtype=torch.float64)
    n = 0
    with modes_kept(net):
        net.eval()
        for bi, batch in enumerate(loader):
            if max_batches is not None and bi >= max_batches:
                break
            batch = ablate(to_device(batch, device), variant)
            mu_nu, _ = net(*(batch[k] for k in INPUTS))
            pred, inside = sample_map(mu_nu.float(), batch["path_xy"], grid)
            m = batch["path_mask"] & inside
            err += ((pred - batch["path_trav"]).abs() * m.unsqueeze(-1)).sum(dim=(0, 1)).double().cpu()
            n += int(m.sum())
    if n == 0:
        return {"mae_mu": math.nan, "mae_nu": math.nan, "mae": math.nan, "points": 0}
    mae = err / n
    return {"mae_mu": float(mae[0]), "mae_nu": float(mae[1]), "mae": float(mae.mean()), "points": n}


def plot_curve(history: dict, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    steps = np.array(history["step"])
    loss = np.array(history["loss"])
    if len(loss):
        ax[0].plot(steps, loss, lw=0.6, alpha=0.4, label="loss (step)")
        k = max(1, len(loss) // 20)
        smooth = np.convolve(loss, np.ones(k) / k, mode="valid")
        ax[0].plot(steps[k - 1 :], smooth, lw=1.5, label=f"loss (mean of {k})")
    ax[0].set_xlabel("step")
    ax[0].set_ylabel("loss")
    ax[0].legend()
    ax[0].grid(alpha=0.3)
    if history["val_step"]:
        ax[1].plot(history["val_step"], history["val_mae"], "o-", label="held-out MAE (μ, ν)")
    ax[1].set_xlabel("step")
    ax[1].set_ylabel("MAE along the path")
    ax[1].legend()
    ax[1].grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def parity_check(net, paths: dict, sample: dict) -> float:
    """The largest |ONNX Runtime − PyTorch| over the full model's outputs on one real sample."""
    import onnxruntime as ort

    net.eval()
    so = ort.SessionOptions()
    so.intra_op_num_threads = 2
    sess = ort.InferenceSession(str(paths["full"]), so, providers=["CPUExecutionProvider"])
    feeds = {k: sample[k].unsqueeze(0).float().cpu() for k in INPUTS}
    with torch.no_grad():
        ref = net.cpu()(*(feeds[k] for k in INPUTS))
    got = sess.run(None, {k: v.numpy() for k, v in feeds.items()})
    return max(float(np.abs(g - r.numpy()).max()) for g, r in zip(got, ref))


def reseed_worker(_: int) -> None:
    """Each loader worker draws its own augmentations (the dataset's generator is copied)."""
    from torch.utils.data import get_worker_info

    info = get_worker_info()
    info.dataset.rng = np.random.default_rng(torch.initial_seed() % 2**32)


def agree_max(value: float, ddp: bool, device) -> float:
    """The largest value over all DDP processes (so that every process takes the same decisions
    on time: the fitted schedule and when to stop)."""
    if not ddp:
        return value
    t = torch.tensor([value], dtype=torch.float64, device=device)
    torch.distributed.all_reduce(t, op=torch.distributed.ReduceOp.MAX)
    return float(t.item())


def build_parser(ap: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    ap = ap or argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="lite", help="preset (paper, lite, tiny) or a YAML file")
    ap.add_argument("--data", nargs="+", required=True, help="folders of recordings (*.mcap, rosbags.csv)")
    ap.add_argument("--out", default="models", help="folder for the ONNX files, curve and summary")
    ap.add_argument("--runs", default=None, help="checkpoint folder (default <out>/runs/<name>)")
    ap.add_argument("--name", default=None, help="output name (default: the config's name)")
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--batch-size", type=int, default=4, help="per process")
    ap.add_argument("--window", type=int, default=1, help="consecutive samples per window of a batch (> 1: frames shared, each encoded once; not with DDP)")
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--weight-decay", type=float, default=1e-4)
    ap.add_argument("--grad-clip", type=float, default=10.0)
    ap.add_argument("--val-fraction", type=float, default=0.2, help="share of recordings held out")
    ap.add_argument("--labels", choices=("rhe", "truth"), default="rhe", help="MCAP labels: the labeller's channel, or the sim's truth (an oracle check)")
    add_stall_label_argument(ap)
    ap.add_argument("--max-steps", type=int, default=None, help="stop after this many optimizer steps")
    ap.add_argument("--max-minutes", type=float, default=None, help="stop (and export) after this wall time; the cosine schedule is fitted to it")
    ap.add_argument("--val-batches", type=int, default=None, help="limit validation to this many batches")
    ap.add_argument("--val-every", type=int, default=None, help="also validate and checkpoint every this many steps")
    ap.add_argument("--workers", type=int, default=0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--split-seed", type=int, default=None, help="seed of the split by recording (default: --seed), so that runs with several seeds can share one split")
    ap.add_argument("--pretrained", default=None, help="ResNet-34 ImageNet state dict (else looked for locally)")
    ap.add_argument("--resume", default=None, help="checkpoint to resume from")
    ap.add_argument("--ablation", choices=VARIANTS, default=FULL, help="train a separate ablation model: its inputs always lack history (and, for vision-only, occupancy), as eval --ablation-models expects")
    ap.add_argument("--history-dropout", type=float, default=0.0, help="probability that a training sample sees only its newest frame at zero motion")
    ap.add_argument("--bn-recalibrate", type=int, default=10, help="training batches to re-estimate the BatchNorm statistics from before each validation (0: keep the running averages; see models/README.md on how noisy 10 batches are)")
    ap.add_argument("--freeze-bn", type=int, default=0, metavar="BATCHES", help="measure the BatchNorm statistics once, over this many training batches, then train with them fixed (eval-mode BatchNorm): training, validation and the exported model then normalize alike (0: off)")
    ap.add_argument("--init-from", default=None, help="checkpoint (.pt) or exported model (.onnx) whose weights start this run (a new schedule and optimizer: fine-tuning)")
    ap.add_argument("--forget-occupancy", action="store_true", help="with --init-from FILE.onnx: zero the compressor's occupancy weights, so that a voxel-fusion model grown from a vision-only one starts as exactly that model")
    ap.add_argument("--no-export", action="store_true")
    ap.add_argument("--no-augment", action="store_true")
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    return ap


def run(a: argparse.Namespace, split: tuple[list, list] | None = None) -> dict:
    """Trains as the options ``a`` say; returns the summary. ``split``, when given, is the
    (training, held-out) recordings already loaded (``learn``), and ``--data`` is not read."""
    from torch.utils.data import DataLoader, DistributedSampler

    from .export import export_all
    from .model import build, parameter_count

    if a.forget_occupancy and not (a.init_from or "").endswith(".onnx"):
        raise DatasetError("--forget-occupancy needs --init-from with an exported .onnx model")
    if a.threads:
        torch.set_num_threads(a.threads)
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    ddp = world > 1
    if torch.cuda.is_available():
        local = int(os.environ.get("LOCAL_RANK", "0"))
        torch.cuda.set_device(local)
        device = torch.device("cuda", local)
    else:
        device = torch.device("cpu")
    if ddp and not torch.distributed.is_initialized():  # learn starts the group itself, earlier
        torch.distributed.init_process_group("nccl" if device.type == "cuda" else "gloo")
    torch.manual_seed(a.seed + rank)

    cfg = load_config(a.config)
    name = a.name or cfg.name
    out = Path(a.out)
    runs = Path(a.runs) if a.runs else out / "runs" / name
    spec = SampleSpec.from_net_config(cfg, stall_label=a.stall_label)
    if split is None:
        report = load_recordings([Path(d) for d in a.data], label_source=a.labels)
        if a.labels == "truth":
            log("labels: the sim's /truth/state (oracle), not the RHE")
        if not report.recordings:
            raise DatasetError(f"no usable recording under {' '.join(a.data)} ({len(report.problems)} problems, listed above)")
        train_recs, val_recs = split_by_recording(report.recordings, a.val_fraction, a.seed if a.split_seed is None else a.split_seed)
    else:
        train_recs, val_recs = split
    train_ds = TraversabilityDataset(train_recs, spec, augment=not a.no_augment, seed=a.seed + rank)
    val_ds = TraversabilityDataset(val_recs or train_recs, spec, augment=False)
    if len(train_ds) == 0:
        raise DatasetError(f"no training sample: the recordings give no run of {cfg.frames} frames {spec.frame_dt_s} s apart")
    log(f"data: train {describe(train_recs)} → {len(train_ds)} samples; held out {describe(val_recs)} → {len(val_ds) if val_recs else 0} samples")
    lds = LdsWeights(train_ds.labels())
    log(f"label distribution smoothing weights μ {np.round(lds.table[0], 3).tolist()} ν {np.round(lds.table[1], 3).tolist()}")

    net = build(cfg, seed=a.seed)
    trunk = init_trunk(net, a.pretrained)
    log(f"{cfg.name}: {parameter_count(net) / 1e6:.2f} M parameters; trunk: {trunk}; depth-branch dropout p = {check_depth_dropout(cfg)}")
    net.to(device).train()
    model = torch.nn.parallel.DistributedDataParallel(net, device_ids=[device.index] if device.type == "cuda" else None) if ddp else net

    sampler = DistributedSampler(train_ds, shuffle=True, seed=a.seed) if ddp else None
    g = torch.Generator().manual_seed(a.seed)
    jitter = None
    if a.window > 1 and not ddp:
        # Windows of consecutive samples: each frame is encoded once per step (see
        # WindowBatchSampler); the colour jitter is drawn once per batch, on its frames.
        windows = WindowBatchSampler(train_ds, a.batch_size, a.window, seed=a.seed, augment=not a.no_augment)
        loader = DataLoader(train_ds, batch_sampler=windows, num_workers=a.workers, worker_init_fn=reseed_worker,
                            pin_memory=device.type == "cuda")  # fmt: skip
        if not a.no_augment:
            from torchvision.transforms import ColorJitter

            jitter = ColorJitter(0.2, 0.2, 0.2, 0.1)
        log(f"batches of {windows.windows} windows × {windows.window} consecutive samples (frames shared within a window)")
    else:
        loader = DataLoader(train_ds, batch_size=a.batch_size, shuffle=sampler is None, sampler=sampler, drop_last=len(train_ds) > a.batch_size,
                            num_workers=a.workers, generator=g, worker_init_fn=reseed_worker, pin_memory=device.type == "cuda")  # fmt: skip
    val_loader = DataLoader(val_ds, batch_size=a.batch_size, shuffle=False, num_workers=a.workers)
    opt = torch.optim.AdamW(net.parameters(), lr=a.lr, weight_decay=a.weight_decay)
    total = a.epochs * len(loader)
    if a.max_steps:
        total = min(total, a.max_steps)
    sched_total = [max(1, total)]
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 0.5 * (1.0 + math.cos(math.pi * min(1.0, s / sched_total[0]))))
    use_amp = device.type == "cuda"
    amp_dtype = torch.bfloat16 if use_amp and torch.cuda.is_bf16_supported() else torch.float16
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp and amp_dtype == torch.float16)
    grid = Grid2.of(spec)
    history = {"step": [], "loss": [], "trav": [], "depth": [], "val_step": [], "val_mae": []}
    step, epoch0, best = 0, 0, math.inf
    if a.init_from and not a.resume and a.init_from.endswith(".onnx"):
        from .unfuse import load_onnx, match_batch_norm

        loaded = load_onnx(net, Path(a.init_from))
        if a.forget_occupancy:
            net.frame.forget_occupancy()
            log("the compressor's occupancy weights start at zero (--forget-occupancy)")
        used = match_batch_norm(net, itertools.islice(loader, max(1, a.bn_recalibrate)),
                                lambda n, b: forward_shared(n, ablate(to_device(b, device), a.ablation)))  # fmt: skip
        trunk = f"weights from the exported {a.init_from}"
        log(f"initialized from {a.init_from} ({loaded} tensors; BatchNorm statistics from {used} batches)")
    elif a.init_from and not a.resume:
        net.load_state_dict(torch.load(a.init_from, map_location="cpu", weights_only=False)["model"])
        trunk = f"weights from {a.init_from}"
        log(f"initialized from {a.init_from}")
    if a.resume:
        ck = torch.load(a.resume, map_location="cpu", weights_only=False)
        net.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        sched.load_state_dict(ck["scheduler"])
        step, epoch0, best, history = ck["step"], ck["epoch"] + 1, ck["best"], ck["history"]
        log(f"resumed from {a.resume} at step {step}")
    if a.freeze_bn > 0 and not a.resume:
        used = recalibrate_batch_norm(net, loader, device, a.freeze_bn, jitter, a.ablation)
        log(f"BatchNorm frozen at statistics measured over {used} training batches (--freeze-bn)")
    train_mode(net, a.freeze_bn > 0)
    log(f"device {device}{' ×' + str(world) + ' (DDP)' if ddp else ''}, AMP {'on (' + str(amp_dtype).split('.')[-1] + ')' if use_amp else 'off'}, {total} steps planned")

    def save(path: Path, epoch: int) -> None:
        if rank != 0:
            return
        runs.mkdir(parents=True, exist_ok=True)
        torch.save(
            {"model": net.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(), "step": step, "epoch": epoch,
             "best": best, "history": history, "config": cfg.to_dict(), "lds": lds.to_list()},
            path,
        )  # fmt: skip

    def check_point(epoch: int, when: str) -> None:
        nonlocal best
        if not ddp and a.bn_recalibrate > 0 and a.freeze_bn == 0:
            recalibrate_batch_norm(net, loader, device, a.bn_recalibrate, jitter, a.ablation)
        v = validate(net, val_loader, grid, device, a.val_batches, a.ablation)
        history["val_step"].append(step)
        history["val_mae"].append(v["mae"])
        recent = history["loss"][-max(1, a.val_every or len(loader)):]
        loss = f"{np.mean(recent):.4f}" if recent else "—"
        log(f"{when}: loss {loss}, held-out MAE μ {v['mae_mu']:.4f} ν {v['mae_nu']:.4f} ({v['points']} points)")
        if math.isfinite(v["mae"]) and v["mae"] < best:
            best = v["mae"]
            save(runs / "best.pt", epoch)
        save(runs / "last.pt", epoch)

    from tqdm import tqdm

    if a.init_from and step == 0 and val_recs:
        # A fine-tune's curve starts at the model it starts from, so the picture shows the gain.
        check_point(epoch0, "before training (step 0)")
    t0 = time.monotonic()
    stop = False
    first_loss = None
    epoch = epoch0
    for epoch in range(epoch0, a.epochs):
        if sampler is not None:
            sampler.set_epoch(epoch)
        bar = tqdm(loader, desc=f"epoch {epoch + 1}/{a.epochs}", disable=a.quiet or rank != 0, file=sys.stderr, leave=False)
        for batch in bar:
            batch = ablate(to_device(batch, device), a.ablation)
            with torch.autocast(device.type, dtype=amp_dtype, enabled=use_amp):
                if ddp:
                    mu_nu, depth_logits = model(*(batch[k] for k in INPUTS))
                else:
                    mu_nu, depth_logits, _ = forward_shared(net, batch, jitter, a.history_dropout)
            loss, st = total_loss(mu_nu.float(), depth_logits.float(), batch, grid, lds)
            opt.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            scaler.unscale_(opt)
            torch.nn.utils.clip_grad_norm_(net.parameters(), a.grad_clip)
            scaler.step(opt)
            scaler.update()
            sched.step()
            step += 1
            first_loss = st["loss"] if first_loss is None else first_loss
            for k in ("loss", "trav", "depth"):
                history[k].append(st[k])
            history["step"].append(step)
            bar.set_postfix(loss=f"{st['loss']:.4f}", mae=f"{st['mae']:.3f}", lr=f"{sched.get_last_lr()[0]:.2e}")
            elapsed = agree_max(time.monotonic() - t0, ddp, device)
            if a.max_minutes and (step == 5 or step % 25 == 0):
                # Fit the cosine schedule to the time budget from the measured step time (again
                # every 25 steps, since the machine's load changes).
                fit = min(total, int(a.max_minutes * 60.0 / (elapsed / step)))
                if fit != sched_total[0]:
                    sched_total[0] = max(step + 1, fit)
                    log(f"{elapsed / step:.2f} s/step: the schedule is fitted to {sched_total[0]} steps in {a.max_minutes} min")
            if (a.max_steps and step >= a.max_steps) or (a.max_minutes and elapsed >= a.max_minutes * 60.0):
                stop = True
                break
            if a.val_every and step % a.val_every == 0:
                check_point(epoch, f"step {step}")
        bar.close()
        check_point(epoch, f"epoch {epoch + 1} (step {step})")
        if stop:
            break
    minutes = (time.monotonic() - t0) / 60.0
    summary = {"train": name, "config": cfg.name, "steps": step, "epochs": epoch + 1, "minutes": round(minutes, 2), "ablation": a.ablation, "stall_label": a.stall_label,
               "first_loss": first_loss, "last_loss": float(np.mean(history["loss"][-10:])) if history["loss"] else None,
               "val_mae": best if math.isfinite(best) else None, "trunk": trunk, "device": str(device), "world_size": world,
               "train_samples": len(train_ds), "val_samples": len(val_ds) if val_recs else 0,
               "train_recordings": [r.name for r in train_recs], "val_recordings": [r.name for r in val_recs]}  # fmt: skip
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        plot_curve(history, out / f"{name}.curve.png", f"{name}: {step} steps, {minutes:.1f} min on {device}")
        if (runs / "best.pt").is_file():
            net.load_state_dict(torch.load(runs / "best.pt", map_location="cpu", weights_only=False)["model"])
        net.cpu().eval()
        if not a.no_export:
            origin = f"trained: {name}, {step} steps, held-out MAE {summary['val_mae']}, data {' '.join(a.data)}"
            paths = export_all(net, out, origin, name=name)
            summary["onnx"] = {k: str(p) for k, p in paths.items()}
            summary["onnx_mb"] = round(sum(p.stat().st_size for p in paths.values()) / 1e6, 2)
            summary["parity_max_abs"] = parity_check(net, paths, val_ds[0])
        (out / f"{name}.train.json").write_text(json.dumps({**summary, "history": history}, indent=1))
    if ddp:
        torch.distributed.destroy_process_group()
    return summary


def run_cli(tag: str, parser: argparse.ArgumentParser, command, argv: list[str] | None) -> None:
    """Parses ``argv``, runs ``command``, and prints its summary as the last line (on DDP rank 0
    only); a :class:`DatasetError` is one clear line on stderr and exit status 2."""
    a = parser.parse_args(argv)
    try:
        s = command(a)
    except DatasetError as e:
        print(f"[{tag}] error: {e}", file=sys.stderr)
        sys.exit(2)
    if int(os.environ.get("RANK", "0")) == 0:
        print(json.dumps(s))


def main(argv: list[str] | None = None) -> None:
    run_cli("train", build_parser(), run, argv)


if __name__ == "__main__":
    main()
