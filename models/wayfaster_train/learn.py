"""``learn``: labelled drives → a model fine-tuned from ``--from``, scored against the current one
on held-out drives, with its evaluation card. The one Python command under ``wayfaster learn``.

Steps (one ``[learn] step N/4`` line each on stderr, tqdm bars under them):

1. dataset: every recording under ``--data`` (``dataset.load_recordings``); one without labels
   is named and skipped. Whole drives are held out (``split_by_recording``, ``--val-fraction``,
   ``--seed``), so at least two usable drives are needed.
2. training: ``train.run`` from the ``--from`` weights (its config, read from its metadata), the
   cosine schedule fitted to ``--budget-min``. The exported weights are the last step's: the
   held-out drives are scored during training only for the curve and choose nothing.
3. evaluation: the new model (full input and the inference-time ablation rows) and the current
   one (``--current``, default ``--from``) on the same held-out samples (``evaluate.score``),
   per ground class where the drives carry the sim's truth, and the paired block bootstrap of
   (new − current).
4. card: ``card.md`` and ``card.json`` (``card.py``), ``curve.png``.

``--out DIR`` gets the ONNX parts ``NAME.onnx``, ``NAME.frame.onnx``, ``NAME.fusion.onnx``,
``NAME.image.onnx``, ``NAME.compress.onnx``, the card (also as ``NAME.eval.md``, the name
``wayfaster models import`` takes a card from), ``curve.png`` and ``train.json``. Crash safety:
learn writes into DIR only. A DIR left by an earlier run (it carries ``.wayfaster-learn``),
finished or not, is started clean; a DIR with other files is refused. ``card.json`` is written
last, by rename, so a DIR is whole when it has one (and the command exited 0).

Exit status 2, with one ``[learn] error:`` line, on bad input: no usable recording, fewer than
two usable drives, a ``--config`` other than the ``--from`` model's, a ``--current`` of another
config, a bad ``--name``. The last line on stdout is ``{"learn": NAME, "verdict": …, "dir": …}``.

Under ``torchrun`` every process runs steps 1–2 (DDP); rank 0 alone writes DIR, evaluates and
prints the last line. The process group starts before the checks, so that a refusal in one
process stops them all.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from .ablation import VARIANTS
from .dataset import DatasetError, SampleSpec, TraversabilityDataset, add_stall_label_argument, describe, load_recordings, path_times, split_by_recording
from .evaluate import model_config, paired_bootstrap, score
from .losses import Grid2, sample_map
from .terrain import CLASSES, classify

MARK = ".wayfaster-learn"
FULL = VARIANTS[-1]
# A verdict needs an interval: with fewer bootstrap blocks than this it is "not shown".
MIN_BLOCKS = 5
NAME_RE = re.compile(r"^[A-Za-z0-9_\-][A-Za-z0-9_.\-]{0,63}$")


def log(msg: str) -> None:
    if int(os.environ.get("RANK", "0")) == 0:
        print(f"[learn] {msg}", file=sys.stderr, flush=True)


def verdict(diff: dict, min_blocks: int = MIN_BLOCKS) -> tuple[str, str]:
    """The verdict on (new − current) MAE with its 95 % interval ``diff`` (``lo``, ``hi``,
    ``blocks``): "better" only when the whole interval is below zero, "worse" when it is
    wholly above, else "not shown". Returns (verdict, why)."""
    lo, hi, blocks = diff["lo"], diff["hi"], diff.get("blocks", 0)
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return "not shown", "the difference has no interval"
    if blocks < min_blocks:
        return "not shown", f"only {blocks} bootstrap block(s) of held-out samples; at least {min_blocks} are needed for an interval"
    if hi < 0.0:
        return "better", "the whole 95 % interval of (new − current) is below zero"
    if lo > 0.0:
        return "worse", "the whole 95 % interval of (new − current) is above zero"
    return "not shown", "the 95 % interval of (new − current) contains zero"


class ClassMeter:
    """The path error of the new and the current model split by the ground the robot drove on.

    The class of a path state is read from the sim's true traction under the robot at that time
    (``Recording.truth_traction``, nearest in time), named by ``terrain.classify``; a true value
    that names no sim class keeps its value as its name. Path states whose label μ is below the
    stall threshold are counted on their own ("stalls"), since their label lies at an obstacle,
    not on the ground the truth names. Recordings without the truth count as "no truth"."""

    NO_TRUTH = "no truth (not a sim drive)"

    def __init__(self, recs: list, spec: SampleSpec, rows=("new", "current")):
        self.recs, self.spec, self.rows, self.grid = recs, spec, rows, Grid2.of(spec)
        self.err = {r: {} for r in rows}
        self.err_truth = {r: {} for r in rows}
        self.label_err: dict = {}
        self.count: dict = {}
        self.truth_count: dict = {}
        self.cache: dict = {}

    def _classes(self, ri: int, fi: int, trav: np.ndarray):
        key = (ri, fi)
        hit = self.cache.get(key)
        if hit is None:
            rec = self.recs[ri]
            tq = path_times(rec.frames[fi].t_s, self.spec)
            tt = rec.truth_traction
            if tt is None or len(tt) == 0:
                names = np.full(len(tq), self.NO_TRUTH, dtype=object)
                true = np.full((len(tq), 2), np.nan)
            else:
                j = np.searchsorted(tt[:, 0], tq).clip(1, len(tt) - 1)
                j = np.where(np.abs(tt[j - 1, 0] - tq) <= np.abs(tt[j, 0] - tq), j - 1, j)
                true = tt[j, 1:3]
                far = np.abs(tt[j, 0] - tq) > 4 * self.spec.path_dt_s
                names = classify(true)
                for i in np.flatnonzero(names == "boundary"):
                    names[i] = f"true μ {true[i, 0]:.2f}, ν {true[i, 1]:.2f} (not a sim class)"
                names[far | ~np.isfinite(true).all(1)] = self.NO_TRUTH
            hit = self.cache[key] = (names, true)
            if len(self.cache) > 4096:
                self.cache.pop(next(iter(self.cache)))
        names, true = hit
        names = names.copy()
        names[trav[:, 0] < self.spec.stall_mu] = f"stalls (label μ < {self.spec.stall_mu})"
        return names, true

    def observe(self, row: str, mu_nu: np.ndarray, s: dict, ri: int, keys: list) -> None:
        if row not in self.rows:
            return
        pred, inside = sample_map(torch.from_numpy(mu_nu), s["path_xy"][None], self.grid)
        m = (s["path_mask"][None] & inside).numpy()[0]
        trav = s["path_trav"].numpy()
        names, true = self._classes(ri, keys[-1][1], trav)
        p = pred.numpy()[0]
        d = np.abs(p - trav).mean(-1)
        dt = np.abs(p - true).mean(-1)
        lt = np.abs(trav - true).mean(-1)
        for name in np.unique(names[m]):
            sel = m & (names == name)
            self.err[row][name] = self.err[row].get(name, 0.0) + float(d[sel].sum())
            has_truth = sel & np.isfinite(dt)
            self.err_truth[row][name] = self.err_truth[row].get(name, 0.0) + float(dt[has_truth].sum())
            if row == self.rows[0]:
                self.count[name] = self.count.get(name, 0) + int(sel.sum())
                self.truth_count[name] = self.truth_count.get(name, 0) + int(has_truth.sum())
                self.label_err[name] = self.label_err.get(name, 0.0) + float(lt[has_truth].sum())

    def result(self) -> dict:
        total = sum(self.count.values())
        named = [n for n in self.count if n in CLASSES]
        if not total or all(n == self.NO_TRUTH for n in self.count):
            source = "not recovered: the held-out drives carry no /truth/state, so the ground under the robot is not known"
        elif named:
            source = "the sim's true traction under the robot (/truth/state), named by the sim's ground classes (sim/src/surface.rs)"
        else:
            source = "the true traction under the robot (/truth/state); no value matches a sim ground class, so each class is named by its value"
        classes = {}
        for name in sorted(self.count, key=lambda k: -self.count[k]):
            n, nt = self.count[name], self.truth_count[name]
            row = {"points": n, "share": n / total}
            for r in self.rows:
                row[f"{r}_mae"] = self.err[r][name] / n if n else None
                row[f"{r}_mae_vs_truth"] = self.err_truth[r][name] / nt if nt else None
            row["labels_vs_truth"] = self.label_err[name] / nt if nt else None
            classes[name] = row
        return {"source": source, "classes": classes}


def build_parser(ap: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    ap = ap or argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", nargs="+", required=True, help="labelled recordings (*.mcap) or folders of them")
    ap.add_argument("--from", dest="from_model", required=True, help="the exported model (.onnx, parts beside it) to fine-tune from")
    ap.add_argument("--current", default=None, help="the model to compare with (default: --from)")
    ap.add_argument("--out", required=True, help="the folder to write the model, card and curve into")
    ap.add_argument("--name", required=True, help="the new model's name (the ONNX files' stem)")
    ap.add_argument("--config", default=None, help="the config expected of --from (refused when it differs)")
    ap.add_argument("--budget-min", type=float, default=30.0, help="training wall time; the cosine schedule is fitted to it")
    ap.add_argument("--val-fraction", type=float, default=0.2, help="share of drives held out (whole drives)")
    ap.add_argument("--seed", type=int, default=0, help="the split's and the training's seed")
    ap.add_argument("--max-eval-samples", type=int, default=400, help="held-out samples scored, evenly spaced")
    ap.add_argument("--threads", type=int, default=None, help="torch and ONNX Runtime CPU threads")
    ap.add_argument("--software-version", default=None, help="recorded in the card (default: the package and git commit)")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    ap.add_argument("--exit-with-parent", type=int, default=None, metavar="PID", help="stop when the process PID (the caller) is gone")
    g = ap.add_argument_group("recipe (the lite-v7 fine-tune's by default)")
    g.add_argument("--lr", type=float, default=1e-4)
    g.add_argument("--batch-size", type=int, default=8)
    g.add_argument("--window", type=int, default=4, help="consecutive samples per window (not under DDP)")
    g.add_argument("--epochs", type=int, default=20)
    g.add_argument("--freeze-bn", type=int, default=50, metavar="BATCHES", help="BatchNorm statistics measured over this many batches, then fixed (0: off)")
    g.add_argument("--history-dropout", type=float, default=0.0)
    g.add_argument("--val-batches", type=int, default=25, help="held-out batches scored at each epoch's end for the curve")
    g.add_argument("--max-steps", type=int, default=None, help="also stop after this many steps (tests)")
    g.add_argument("--workers", type=int, default=0, help="data loader processes per training process (on a GPU machine: a few)")
    add_stall_label_argument(g)
    return ap


def software_version(given: str | None) -> str:
    if given:
        return given
    import subprocess

    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "-C", str(here), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        rev = ""
    return f"wayfaster_train 0.1.0{' (git ' + rev + ')' if rev else ''}"


def check_out_dir(out: Path) -> None:
    """Refuses a DIR that holds files learn did not write (nothing is changed)."""
    if out.exists() and not out.is_dir():
        raise DatasetError(f"--out {out} is a file, not a folder")
    if out.is_dir() and any(out.iterdir()) and not (out / MARK).is_file():
        raise DatasetError(f"--out {out} holds files that learn did not write; give a new or empty folder")


def start_clean(out: Path) -> None:
    if out.is_dir() and (out / MARK).is_file():
        log(f"{out} holds an earlier run's files (finished or not): starting clean")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / MARK).write_text("written by python -m wayfaster_train learn; the folder is whole when card.json is here\n")


def load_drives(data: list[str]) -> tuple[list, list[dict]]:
    """The usable recordings, and each skipped one with its reason."""
    roots = [Path(d) for d in data]
    missing = [str(r) for r in roots if not r.exists()]
    if missing:
        raise DatasetError(f"no such recording or folder: {', '.join(missing)}")
    found = [p for r in roots for p in ([r] if r.is_file() else sorted(r.rglob("*.mcap")))]
    report = load_recordings(roots)
    loaded = {r.name for r in report.recordings}
    skipped = []
    for p in found:
        if p.name in loaded:
            continue
        why = [m.split(": ", 1)[1].removesuffix("; recording skipped") for m in report.problems if m.startswith(f"recording {p.name}: ")]
        skipped.append({"recording": p.name, "reason": "; ".join(why) or "not readable"})
    if not report.recordings:
        if not found and not report.problems:
            raise DatasetError(f"no recording (*.mcap) under {' '.join(data)}")
        listed = "; ".join(f"{s['recording']}: {s['reason']}" for s in skipped) or "; ".join(report.problems)
        raise DatasetError(f"none of the recordings under {' '.join(data)} is usable ({listed})")
    return report.recordings, skipped


def config_refusal(a, cfg_from, cfg_current) -> str | None:
    from .train import load_config

    if a.config:
        try:
            given = load_config(a.config)
        except (ValueError, OSError) as e:
            return f"--config {a.config}: {e}"
        if given.to_dict() != cfg_from.to_dict():
            diff = sorted(k for k, v in given.to_dict().items() if cfg_from.to_dict().get(k) != v)
            return (f"--config {given.name} is not the config of --from {a.from_model} ({cfg_from.name}"
                    f"{'' if given.name != cfg_from.name else ', differing in ' + ', '.join(diff)}): a fine-tune keeps its model's config")  # fmt: skip
    if cfg_current.to_dict() != cfg_from.to_dict():
        return f"--current {a.current} has config {cfg_current.name}, --from {a.from_model} has {cfg_from.name}: they cannot be scored on the same samples"
    return None


def run(a: argparse.Namespace) -> dict | None:
    from . import card as card_mod
    from . import train as train_mod
    from .export import export_all
    from .model import build

    ddp = _init_ddp()
    failed: DatasetError | None = None
    try:
        t0 = time.monotonic()
        rank = int(os.environ.get("RANK", "0"))
        out, name = Path(a.out), a.name
        from_path = Path(a.from_model)
        current_path = Path(a.current or a.from_model)
        a.current = str(current_path)
        if not NAME_RE.match(name) or name.startswith("."):
            raise DatasetError(f"--name {name!r}: use 1–64 letters, digits, '-', '_' or '.', not starting with '.'")
        if a.budget_min <= 0 or not 0.0 < a.val_fraction < 1.0:
            raise DatasetError("--budget-min must be above 0 and --val-fraction between 0 and 1 (whole drives are held out)")
        for p in (from_path, current_path):
            if p.suffix != ".onnx" or not p.is_file():
                raise DatasetError(f"{p}: not an exported model (give the whole network's .onnx file, its parts beside it)")
        if rank == 0:
            check_out_dir(out)
        cfg = model_config(from_path)
        refusal = config_refusal(a, cfg, model_config(current_path))
        if refusal:
            raise DatasetError(refusal)
        spec = SampleSpec.from_net_config(cfg, stall_label=a.stall_label)

        log(f"step 1/4: dataset from {' '.join(a.data)}")
        recs, skipped = load_drives(a.data)
        for s in skipped:
            log(f"skipped {s['recording']}: {s['reason']}")
        if len(recs) < 2:
            raise DatasetError(f"only {len(recs)} usable recording ({', '.join(r.name for r in recs)}): learn holds out whole drives, so it needs at least 2")
        train_recs, held_recs = split_by_recording(recs, a.val_fraction, a.seed)
        held_ds = TraversabilityDataset(held_recs, spec, augment=False)
        train_n = len(TraversabilityDataset(train_recs, spec).index)
        if len(held_ds) == 0 or train_n == 0:
            raise DatasetError(f"no {'held-out' if len(held_ds) == 0 else 'training'} sample: the drives give no run of {cfg.frames} frames {spec.frame_dt_s} s apart")
        log(f"train {describe(train_recs)} → {train_n} samples; held out {describe(held_recs)} → {len(held_ds)} samples")
        t_dataset = time.monotonic() - t0
    except DatasetError as e:
        failed = e
    _agree(failed, ddp)

    log(f"step 2/4: training {name} from {from_path.name} ({cfg.name}) for {a.budget_min:g} min")
    if rank == 0:
        start_clean(out)
    work = out / "work"
    if rank == 0:
        work.mkdir(parents=True, exist_ok=True)
    # Each process's own copy of the config (under DDP the ranks need not share a disk).
    cfg_dir = Path(tempfile.mkdtemp(prefix="wayfaster-learn-"))
    cfg.to_yaml(cfg_dir / "config.yaml")
    targv = ["--config", str(cfg_dir / "config.yaml"), "--data", *a.data, "--out", str(work), "--runs", str(work / "runs"), "--name", name,
             "--epochs", str(a.epochs), "--batch-size", str(a.batch_size), "--window", str(a.window), "--lr", str(a.lr),
             "--val-fraction", str(a.val_fraction), "--seed", str(a.seed), "--init-from", str(from_path), "--freeze-bn", str(a.freeze_bn),
             "--history-dropout", str(a.history_dropout), "--stall-label", a.stall_label, "--max-minutes", str(a.budget_min),
             "--val-batches", str(a.val_batches), "--workers", str(a.workers), "--no-export"]  # fmt: skip
    targv += ["--max-steps", str(a.max_steps)] if a.max_steps else []
    targv += ["--threads", str(a.threads)] if a.threads else []
    targv += ["--quiet"] if a.quiet else []
    t1 = time.monotonic()
    try:
        summary = train_mod.run(train_mod.build_parser().parse_args(targv), split=(train_recs, held_recs))
    finally:
        shutil.rmtree(cfg_dir, ignore_errors=True)
    if rank != 0:
        return None
    net = build(cfg)
    net.load_state_dict(torch.load(work / "runs" / "last.pt", map_location="cpu", weights_only=False)["model"])
    net.eval()
    origin = f"learn: {name}, fine-tuned from {from_path.name}, {summary['steps']} steps on {len(train_recs)} drives (last step)"
    paths = export_all(net, out, origin, name=name)
    parity = train_mod.parity_check(net, paths, held_ds[0])
    t_training = time.monotonic() - t1

    log(f"step 3/4: evaluation of {name} and {current_path.name} on {len(held_recs)} held-out drives")
    t2 = time.monotonic()
    rows = {f"new · {v}": (paths["full"], v) for v in VARIANTS[:-1]}
    rows["new"] = (paths["full"], FULL)
    rows["current"] = (current_path, FULL)
    classes = ClassMeter(held_recs, spec)
    meters, n_eval = score(rows, held_recs, spec, a.max_eval_samples, a.threads or 2, a.quiet, observe=classes.observe, desc="learn eval")
    diff = paired_bootstrap(meters["new"], meters["current"])
    verd, why = verdict(diff)
    t_eval = time.monotonic() - t2

    log("step 4/4: card")
    curve = work / f"{name}.curve.png"
    if curve.is_file():
        os.replace(curve, out / "curve.png")
    if (work / f"{name}.train.json").is_file():
        os.replace(work / f"{name}.train.json", out / "train.json")
    results = {k: m.result() for k, m in meters.items()}
    ablation = {v: results[f"new · {v}"] for v in VARIANTS[:-1]}
    ablation[FULL] = results["new"]
    recipe = {"config": cfg.name, "from": str(from_path), "budget_min": a.budget_min, "max_steps": a.max_steps, "lr": a.lr,
              "batch_size": a.batch_size, "window": a.window if summary.get("world_size", 1) == 1 else 1, "epochs": a.epochs,
              "freeze_bn": a.freeze_bn, "history_dropout": a.history_dropout, "stall_label": a.stall_label, "val_fraction": a.val_fraction,
              "seed": a.seed, "optimizer": "AdamW, weight decay 1e-4, cosine schedule fitted to the budget, gradient clip 10",
              "exported": "the last step's weights", "processes": summary.get("world_size", 1), "device": summary["device"]}  # fmt: skip
    doc = {
        "card": 1,
        "name": name,
        "config": cfg.name,
        "from": str(from_path),
        "current": str(current_path),
        "verdict": verd,
        "verdict_reason": why,
        "difference": {**diff, "metric": "whole-path MAE of (μ, ν) against the RHE labels, new minus current"},
        "new": results["new"],
        "current_metrics": results["current"],
        "ablation": ablation,
        "per_class": classes.result(),
        "data": {"train": [r.name for r in train_recs], "heldout": [r.name for r in held_recs], "skipped": skipped,
                 "samples_train": train_n, "samples_heldout": len(held_ds), "samples_evaluated": n_eval},  # fmt: skip
        "recipe": {k: "" if v is None else str(v) for k, v in recipe.items()},
        "training": {"steps": summary["steps"], "epochs": summary["epochs"], "minutes": summary["minutes"], "first_loss": summary["first_loss"],
                     "last_loss": summary["last_loss"], "parity_max_abs": parity},  # fmt: skip
        "software_version": software_version(a.software_version),
        "software": {"python": sys.version.split()[0], "torch": torch.__version__, "onnxruntime": _ort_version()},
        "files": {"onnx": sorted(p.name for p in paths.values()), "card": "card.md", "curve": "curve.png" if (out / "curve.png").is_file() else None},
        "timings_s": {"dataset": round(t_dataset, 2), "training": round(t_training, 2), "evaluation": round(t_eval, 2)},
    }
    doc["timings_s"]["total"] = round(time.monotonic() - t0, 2)
    md = card_mod.markdown(doc, meters)
    (out / "card.md").write_text(md)
    (out / f"{name}.eval.md").write_text(md)
    shutil.rmtree(work, ignore_errors=True)
    tmp = out / "card.json.tmp"
    tmp.write_text(json.dumps(doc, indent=1))
    os.replace(tmp, out / "card.json")
    log(f"{name}: {verd} ({why}); new − current {diff['diff']:+.4f} ({diff['lo']:+.4f} to {diff['hi']:+.4f}); card in {out / 'card.md'}")
    return {"learn": name, "verdict": verd, "dir": str(out), "diff": diff["diff"], "lo": diff["lo"], "hi": diff["hi"]}


def _init_ddp() -> bool:
    """Under torchrun (WORLD_SIZE > 1), the process group, started before any check so that the
    processes can agree on a refusal (``train.run`` then uses it); False when alone."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return False
    if torch.cuda.is_available():
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
    torch.distributed.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return True


def _agree(failed: DatasetError | None, ddp: bool) -> None:
    """Raises ``failed``; under DDP, in every process when any one refused (rank 0 alone checks
    DIR), so that no process waits for the others until a timeout."""
    if not ddp:
        if failed is not None:
            raise failed
        return
    dist = torch.distributed
    dev = torch.device("cuda", torch.cuda.current_device()) if dist.get_backend() == "nccl" else torch.device("cpu")
    flag = torch.tensor([0.0 if failed is None else 1.0], device=dev)
    dist.all_reduce(flag, op=dist.ReduceOp.MAX)
    if flag.item() > 0:
        dist.destroy_process_group()
        raise failed or DatasetError("another process of this torchrun job refused the run (rank 0's log has its reason)")


def _ort_version() -> str:
    import onnxruntime

    return onnxruntime.__version__


def exit_with_parent(pid: int, every_s: float = 1.0) -> None:
    """Ends this process when its parent ``pid`` is gone (its parent process changes): a
    ``wayfaster learn`` killed by SIGKILL cannot stop its child, so the child stops itself
    rather than train on, unseen, beside a rerun. The store is untouched either way (the
    parent imports only after this command exits 0)."""
    import threading

    def watch() -> None:
        while os.getppid() == pid:
            time.sleep(every_s)
        print(f"[learn] the parent process {pid} is gone: stopping", file=sys.stderr)
        os._exit(3)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def main(argv: list[str] | None = None) -> None:
    a = build_parser().parse_args(argv)
    if a.exit_with_parent is not None:
        exit_with_parent(a.exit_with_parent)
    try:
        s = run(a)
    except DatasetError as e:
        print(f"[learn] error: {e}", file=sys.stderr)
        sys.exit(2)
    except OSError as e:
        print(f"[learn] error: {e}", file=sys.stderr)
        sys.exit(1)
    if s is not None:
        print(json.dumps(s))


if __name__ == "__main__":
    main()
