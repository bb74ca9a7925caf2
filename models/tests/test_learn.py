"""``learn``: labelled drives → a fine-tuned model with its evaluation card; its refusals; the
verdict rule; and the distributed runs (two torchrun nodes on gloo, the labelling shards)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from _fixture import make_fixture_module, make_mcap_fixture
from wayfaster_train.learn import MARK, check_out_dir, main, start_clean, verdict

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "models" / "fixtures" / "tiny" / "tiny.onnx"
LITE = ROOT / "models" / "lite.onnx"
PARTS = ("", ".frame", ".fusion", ".image", ".compress")
# Small enough for seconds on two shared cores: 3 steps (or 3 s), 2 windows of 2, 12 samples scored.
FAST = ["--budget-min", "0.05", "--max-steps", "3", "--batch-size", "2", "--window", "2", "--freeze-bn", "2",
        "--val-fraction", "0.34", "--threads", "1", "--max-eval-samples", "12", "--quiet"]  # fmt: skip


def drives(root: Path, n: int = 3, unlabelled: bool = True) -> Path:
    make_mcap_fixture(root, recordings=n, seconds=6.0)
    if unlabelled:
        make_fixture_module.make_mcap_recording(root / "unlabelled.mcap", 50, 4.0, 64, 36, labelled=False)
    return root


def refused(capsys, argv: list[str]) -> str:
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("[learn] error:")]
    assert len(err) == 1, err
    return err[0]


def killed_while_training(data: Path, out: Path) -> None:
    """Starts learn in a process of its own and kills it (SIGKILL) once its training has begun."""
    env = {**os.environ, "PYTHONPATH": str(ROOT / "models")}
    argv = [sys.executable, "-m", "wayfaster_train", "learn", "--data", str(data), "--from", str(TINY), "--out", str(out),
            "--name", "tiny-ft", *FAST, "--max-steps", "100000", "--budget-min", "10"]  # fmt: skip
    p = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        for line in p.stderr:
            if line.startswith("[train] device"):
                break
    finally:
        p.kill()
        p.wait(timeout=60)


def test_learn_writes_the_model_parts_the_card_and_the_curve_and_names_a_skipped_drive(tmp_path, capsys):
    """After a run killed half-way through its training, a rerun into the same DIR starts clean
    and writes the whole folder."""
    data, out = drives(tmp_path / "data"), tmp_path / "out"
    killed_while_training(data, out)
    assert (out / MARK).is_file() and not (out / "card.json").exists()
    main(["--data", str(data), "--from", str(TINY), "--out", str(out), "--name", "tiny-ft", "--software-version", "test 1.2.3", *FAST])
    cap = capsys.readouterr()
    last = json.loads(cap.out.strip().splitlines()[-1])
    assert last["learn"] == "tiny-ft" and last["dir"] == str(out) and last["verdict"] in ("better", "worse", "not shown")
    assert all((out / f"tiny-ft{p}.onnx").stat().st_size > 1000 for p in PARTS)
    assert (out / "curve.png").stat().st_size > 1000 and not (out / "work").exists()
    assert "unlabelled.mcap" in cap.err and "[learn] step 4/4" in cap.err and "starting clean" in cap.err
    card = json.loads((out / "card.json").read_text())
    assert card["name"] == "tiny-ft" and card["config"] == "tiny" and card["from"] == str(TINY) and card["current"] == str(TINY)
    assert card["verdict"] == last["verdict"] == verdict(card["difference"])[0]
    assert set(card["difference"]) >= {"diff", "lo", "hi", "blocks"} and card["difference"]["lo"] <= card["difference"]["hi"]
    assert 0.0 <= card["new"]["mae"] <= 1.0 and 0.0 <= card["current_metrics"]["mae"] <= 1.0
    assert card["new"]["mae_vs_truth"] is not None  # the fixture carries the sim's truth
    assert set(card["ablation"]) == {"vision-only", "voxel fusion", "voxel + temporal"}
    assert card["ablation"]["voxel + temporal"] == card["new"]
    # The fixture's ground (μ 0.3 and 0.9) is no sim class: named by its value, not invented.
    classes = card["per_class"]["classes"]
    assert classes and all("not a sim class" in c or c.startswith("stalls") for c in classes)
    assert sum(c["points"] for c in classes.values()) == card["new"]["points"]
    d = card["data"]
    assert d["skipped"][0]["recording"] == "unlabelled.mcap" and "no labels channel" in d["skipped"][0]["reason"]
    assert len(d["heldout"]) == 1 and len(d["train"]) == 2 and not set(d["heldout"]) & set(d["train"])
    assert d["samples_train"] > 0 and 0 < d["samples_heldout"] and d["samples_evaluated"] <= 12
    assert all(isinstance(v, str) for v in card["recipe"].values()) and card["recipe"]["exported"] == "the last step's weights"
    assert card["software_version"] == "test 1.2.3" and set(card["timings_s"]) >= {"dataset", "training", "evaluation"}
    md = (out / "card.md").read_text()
    assert md.startswith("# `tiny-ft`: ") and f"**Verdict: {card['verdict']}.**" in md.splitlines()[2]
    assert "![training curve](curve.png)" in md and "`unlabelled.mcap`" in md and "test 1.2.3" in md
    assert (out / "tiny-ft.eval.md").read_text() == md  # the name `wayfaster models import` takes a card from


def test_the_verdict_is_better_only_when_the_whole_interval_is_below_zero():
    assert verdict({"lo": -0.02, "hi": -0.001, "blocks": 40})[0] == "better"
    assert verdict({"lo": -0.02, "hi": 0.001, "blocks": 40})[0] == "not shown"
    assert verdict({"lo": -0.02, "hi": 0.0, "blocks": 40})[0] == "not shown"
    assert verdict({"lo": 0.001, "hi": 0.02, "blocks": 40})[0] == "worse"
    # An "interval" from too few blocks is no interval.
    assert verdict({"lo": -0.02, "hi": -0.01, "blocks": 2}) == ("not shown", verdict({"lo": 0, "hi": 0, "blocks": 2})[1])
    assert "contains zero" in verdict({"lo": -0.02, "hi": 0.001, "blocks": 40})[1]


def test_a_from_model_of_another_config_is_refused(tmp_path, capsys):
    if not LITE.is_file():
        pytest.skip("the shipped lite model is not here")
    data, out = drives(tmp_path / "data", n=2, unlabelled=False), tmp_path / "out"
    line = refused(capsys, ["--data", str(data), "--from", str(LITE), "--config", "tiny", "--out", str(out), "--name", "x", *FAST])
    assert "--config tiny" in line and "(lite)" in line and str(LITE) in line
    line = refused(capsys, ["--data", str(data), "--from", str(TINY), "--current", str(LITE), "--out", str(out), "--name", "x", *FAST])
    assert "config lite" in line and "has tiny" in line
    assert not out.exists()


def test_no_usable_recording_or_a_single_drive_is_refused(tmp_path, capsys):
    empty, out = tmp_path / "empty", tmp_path / "out"
    empty.mkdir()
    assert "no recording" in refused(capsys, ["--data", str(empty), "--from", str(TINY), "--out", str(out), "--name", "x", *FAST])
    assert "no such recording" in refused(capsys, ["--data", str(tmp_path / "gone"), "--from", str(TINY), "--out", str(out), "--name", "x", *FAST])
    only_bad = tmp_path / "bad"
    make_fixture_module.make_mcap_recording(only_bad / "unlabelled.mcap", 50, 4.0, 64, 36, labelled=False)
    line = refused(capsys, ["--data", str(only_bad), "--from", str(TINY), "--out", str(out), "--name", "x", *FAST])
    assert "none of the recordings" in line and "unlabelled.mcap: no labels channel" in line
    one = drives(tmp_path / "one", n=1)
    line = refused(capsys, ["--data", str(one), "--from", str(TINY), "--out", str(out), "--name", "x", *FAST])
    assert "only 1 usable recording (drive00.mcap)" in line and "at least 2" in line
    assert "--name" in refused(capsys, ["--data", str(one), "--from", str(TINY), "--out", str(out), "--name", "../x", *FAST])
    assert not out.exists()


def test_an_earlier_runs_folder_starts_clean_and_a_foreign_one_is_refused(tmp_path):
    mine = tmp_path / "mine"
    start_clean(mine)
    (mine / "work").mkdir()
    (mine / "half.onnx").write_bytes(b"x")
    check_out_dir(mine)
    start_clean(mine)
    assert sorted(p.name for p in mine.iterdir()) == [MARK]
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    from wayfaster_train.dataset import DatasetError

    with pytest.raises(DatasetError, match="did not write"):
        check_out_dir(foreign)
    assert (foreign / "notes.txt").read_text() == "keep me"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def torchrun() -> str:
    exe = Path(sys.executable).with_name("torchrun")
    if not exe.is_file():
        pytest.skip(f"no torchrun beside {sys.executable}")
    return str(exe)


def two_nodes(tmp_path: Path, args: list[str]) -> list[tuple[int, str, str]]:
    """``learn ARGS`` as two ``torchrun --nnodes 2`` invocations on this machine (static
    rendezvous at 127.0.0.1, one process each, gloo): (exit status, stdout, stderr) per node."""
    port = free_port()
    env = {**os.environ, "GLOO_SOCKET_IFNAME": "lo", "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT / "models")}
    procs = []
    for node in (0, 1):
        cmd = [torchrun(), "--nnodes", "2", "--nproc_per_node", "1", "--node_rank", str(node), "--master_addr", "127.0.0.1",
               "--master_port", str(port), "-m", "wayfaster_train", "learn", *args]  # fmt: skip
        procs.append(subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    outs = [p.communicate(timeout=300) for p in procs]
    return [(p.returncode, o, e) for p, (o, e) in zip(procs, outs)]


def test_learn_runs_on_two_nodes_of_one_process_each_over_gloo(tmp_path):
    """Both ranks train (DDP, gloo), both finish, and rank 0 alone exports and writes the card."""
    data, out = drives(tmp_path / "data", n=3, unlabelled=False), tmp_path / "out"
    results = two_nodes(tmp_path, ["--data", str(data), "--from", str(TINY), "--out", str(out), "--name", "ddp", *FAST])
    for rc, _, err in results:
        assert rc == 0, err[-3000:]
    last = json.loads(results[0][1].strip().splitlines()[-1])
    assert last["learn"] == "ddp"
    assert not results[1][1].strip(), results[1][1]  # rank 1 prints no summary
    assert "×2 (DDP)" in results[0][2]
    assert all((out / f"ddp{p}.onnx").is_file() for p in PARTS)
    card = json.loads((out / "card.json").read_text())
    assert card["recipe"]["processes"] == "2" and card["recipe"]["window"] == "1"


def test_a_refusal_on_rank_0_stops_both_nodes_at_once(tmp_path):
    """Rank 0 alone checks DIR; when it refuses, rank 1 hears of it and exits too, instead of
    waiting for a rendezvous that never comes."""
    data, out = drives(tmp_path / "data", n=2, unlabelled=False), tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    results = two_nodes(tmp_path, ["--data", str(data), "--from", str(TINY), "--out", str(out), "--name", "ddp", *FAST])
    # torchrun reports a worker's failure as its own exit status 1; the worker's line says why.
    assert all(rc != 0 for rc, _, _ in results)
    assert "[learn] error: --out" in results[0][2] and "did not write" in results[0][2]
    assert "[learn] error: another process" in results[1][2]
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def wayfaster_bin() -> Path | None:
    cands = [os.environ.get("WAYFASTER_BIN")]
    target = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
    cands += [str(target / "release" / "wayfaster"), str(target / "debug" / "wayfaster")]
    return next((Path(c) for c in cands if c and Path(c).is_file() and os.access(c, os.X_OK)), None)


def test_the_shards_of_the_labelling_cover_every_recording_once():
    from wayfaster_train.label_shard import shard

    items = [f"r{i}" for i in range(7)]
    parts = [shard(items, r, 3) for r in range(3)]
    assert parts == [["r0", "r3", "r6"], ["r1", "r4"], ["r2", "r5"]]
    assert shard(items, 0, 1) == items
    with pytest.raises(ValueError):
        shard(items, 3, 3)


def test_two_label_shard_ranks_label_their_share_and_a_rerun_skips_what_is_complete(tmp_path):
    binary = wayfaster_bin()
    if binary is None:
        pytest.skip("no wayfaster binary (set WAYFASTER_BIN, or build target/release/wayfaster: the Rust tests build it)")
    from wayfaster_train.dataset import load_recordings

    raw, out = tmp_path / "raw", tmp_path / "labelled"
    for i in range(3):
        make_fixture_module.make_mcap_recording(raw / f"r{i}.mcap", 10 + i, 4.0, 64, 36, labelled=False)
    (raw / "garbage.mcap").write_bytes(b"not an mcap")
    env = {**os.environ, "PYTHONPATH": str(ROOT / "models")}

    def run_job() -> list[dict]:
        cmd = [torchrun(), "--standalone", "--nproc_per_node", "2", "-m", "wayfaster_train", "label-shard", "--bin", str(binary),
               "--out", str(out), "--quiet", str(raw)]  # fmt: skip
        p = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr[-3000:]
        lines = [json.loads(ln) for ln in p.stdout.splitlines() if ln.startswith('{"label_shard"')]
        return sorted(lines, key=lambda r: r["label_shard"]["rank"])

    first = run_job()
    # Sorted: garbage, r0, r1, r2 → rank 0 has garbage and r1, rank 1 has r0 and r2.
    assert [r["labelled"] for r in first] == [["r1.mcap"], ["r0.mcap", "r2.mcap"]]
    assert first[0]["failed"][0]["recording"] == "garbage.mcap" and "not an MCAP" in first[0]["failed"][0]["reason"]
    assert {r.name for r in load_recordings(out).recordings} == {"r0.mcap", "r1.mcap", "r2.mcap"}
    again = run_job()
    assert [r["complete"] for r in again] == [["r1.mcap"], ["r0.mcap", "r2.mcap"]] and not any(r["labelled"] for r in again)


def test_learn_stops_itself_when_its_parent_is_gone():
    """``--exit-with-parent PID``: the watch sees that PID is not (or no longer) its parent and
    ends the process with status 3, as after ``wayfaster learn`` is killed."""
    env = {**os.environ, "PYTHONPATH": str(ROOT / "models")}
    code = "import time; from wayfaster_train.learn import exit_with_parent; exit_with_parent(-1, 0.05); time.sleep(60)"
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=50)
    assert p.returncode == 3, p.stderr
    assert "the parent process -1 is gone" in p.stderr
