"""The evaluation card of ``learn`` as Markdown, from the same document as ``card.json``.

The verdict comes first, then the tables (the two models on the held-out drives, the new model's
ablation rows with the paper's order, the ground classes), then the data it saw, the recipe, the
software, the timings and the training curve (``curve.png``, linked relatively).
"""

from __future__ import annotations

import math
from pathlib import Path

from .ablation import VARIANTS
from .evaluate import BLOCK_SAMPLES, BOOTSTRAP_DRAWS, fmt, table


def _signed(v) -> str:
    return "—" if v is None or not math.isfinite(v) else f"{v:+.4f}"


def _names(names: list[str]) -> str:
    return ", ".join(f"`{n}`" for n in names) if names else "none"


def markdown(doc: dict, meters: dict) -> str:
    d = doc["difference"]
    name, current = doc["name"], Path(doc["current"]).name.removesuffix(".onnx")
    head = {"better": "better than", "worse": "worse than", "not shown": "not shown to be better than"}[doc["verdict"]]
    lines = [
        f"# `{name}`: {head} `{current}`",
        "",
        f"**Verdict: {doc['verdict']}.** {doc['verdict_reason'][0].upper()}{doc['verdict_reason'][1:]}. "
        f"New minus current, {d['metric'].split(', new minus')[0]}: {_signed(d['diff'])} "
        f"(95 % interval {_signed(d['lo'])} to {_signed(d['hi'])}; paired block bootstrap over {d['blocks']} blocks of up to "
        f"{BLOCK_SAMPLES} consecutive samples of one drive, {BOOTSTRAP_DRAWS} draws). "
        "This card calls the new model better only when the whole interval is below zero.",
        "",
        "## The two models on the held-out drives",
        "",
        "| model | MAE μ | MAE ν | MAE (μ, ν) | behind the robot | ahead | at obstacles | vs truth (visible map) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    keys = ("mae_mu", "mae_nu", "mae", "mae_behind", "mae_ahead", "mae_obstacle", "mae_vs_truth")
    for label, r in ((f"new: `{name}`", doc["new"]), (f"current: `{current}`", doc["current_metrics"])):
        lines.append(f"| {label} | " + " | ".join(fmt(r[k]) for k in keys) + " |")
    n = doc["data"]["samples_evaluated"]
    lines += [
        "",
        f"Against the RHE labels along the driven path ({n} samples, {doc['new']['points']} path points), and against the "
        "sim's truth over the map cells the newest camera sees where the drives carry it (— where they do not).",
        "",
        "## Ablation of the new model (at inference time)",
        "",
    ]
    abl_meters = {v: meters[f"new · {v}"] for v in VARIANTS[:-1]}
    abl_meters[VARIANTS[-1]] = meters["new"]
    lines.append(table(doc["ablation"], n, "inference-time ablation of the new model", abl_meters))
    pc = doc["per_class"]
    lines += ["", "## By ground class", "", f"Class source: {pc['source']}.", ""]
    if pc["classes"]:
        lines += [
            "| ground | share of path points | new: vs labels | current: vs labels | new: vs truth | current: vs truth | labels vs truth |",
            "|---|---|---|---|---|---|---|",
        ]
        for cname, c in pc["classes"].items():
            lines.append(f"| {cname} | {c['share']:.0%} | {fmt(c['new_mae'])} | {fmt(c['current_mae'])} | {fmt(c['new_mae_vs_truth'])} | "
                         f"{fmt(c['current_mae_vs_truth'])} | {fmt(c['labels_vs_truth'])} |")  # fmt: skip
        lines += ["", "MAE of (μ, ν) along the path; \"vs truth\" against the true traction of the ground the robot drove on at that time. "
                  "Stalls are counted apart: their labels lie at the obstacle, not on the ground the truth names."]  # fmt: skip
    data = doc["data"]
    lines += [
        "",
        "## Data",
        "",
        f"- Trained on {len(data['train'])} drives ({data['samples_train']} samples): {_names(data['train'])}.",
        f"- Held out, whole drives, {len(data['heldout'])} ({data['samples_heldout']} samples, {n} scored): {_names(data['heldout'])}.",
    ]
    if data["skipped"]:
        lines.append("- Skipped: " + "; ".join(f"`{s['recording']}` ({s['reason']})" for s in data["skipped"]) + ".")
    else:
        lines.append("- Skipped: none.")
    t = doc["training"]
    lines += ["", "## Recipe", "", "| setting | value |", "|---|---|"]
    lines += [f"| {k} | {v or '—'} |" for k, v in doc["recipe"].items()]
    lines += [
        "",
        f"Training ran {t['steps']} steps ({t['epochs']} epochs, {t['minutes']} min); loss {fmt(t['first_loss'])} → {fmt(t['last_loss'])}. "
        f"ONNX Runtime and PyTorch agree to {t['parity_max_abs']:.1e} on a held-out sample.",
        "",
        "## Software",
        "",
        f"{doc['software_version']}; Python {doc['software']['python']}, PyTorch {doc['software']['torch']}, "
        f"ONNX Runtime {doc['software']['onnxruntime']}.",
        "",
        "## Timings",
        "",
        "| step | seconds |",
        "|---|---|",
    ]
    lines += [f"| {k} | {v} |" for k, v in doc["timings_s"].items()]
    if doc["files"]["curve"]:
        lines += ["", "## Training curve", "", f"![training curve]({doc['files']['curve']})",
                  "", "The held-out MAE on the curve is measured on the held-out drives for the picture only; it chose no checkpoint."]  # fmt: skip
    return "\n".join(lines) + "\n"
