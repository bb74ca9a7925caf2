"""`wayfaster import` against bags written by an independent tool: the `rosbags` package writes
ROS 2 bags in both storage formats (MCAP and SQLite .db3) with real sensor_msgs types
(models/scripts/make_bag.py), of a drive with known traction. Each is imported with the built
binary and labelled with `wayfaster label`; the labels' μ and ν must match the truth within
0.05, and the training package must load the labelled recording. Bad bags must be refused by
name with nothing written.

It needs the `wayfaster` binary (`cargo build -p server`; `WAYFASTER_BIN` overrides) and is
skipped, saying so, when there is none.
"""

from __future__ import annotations

import importlib.util
import json
import os
import statistics
import subprocess
from pathlib import Path

import pytest

pytest.importorskip("rosbags")
from mcap.reader import make_reader  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("make_bag", REPO / "models/scripts/make_bag.py")
make_bag_module = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make_bag_module)
make_bag = make_bag_module.make_bag


def binary() -> Path | None:
    if os.environ.get("WAYFASTER_BIN"):
        return Path(os.environ["WAYFASTER_BIN"])
    for p in (REPO / "target/debug/wayfaster", REPO / "target/release/wayfaster"):
        if p.exists():
            return p
    return None


@pytest.fixture(scope="module")
def wayfaster() -> Path:
    b = binary()
    if b is None:
        pytest.skip("no wayfaster binary (cargo build -p server first)")
    return b


def run(wayfaster: Path, *args) -> subprocess.CompletedProcess:
    return subprocess.run([str(wayfaster), *map(str, args)], capture_output=True, text=True, timeout=300)


def labels(path: Path) -> list[dict]:
    with open(path, "rb") as f:
        return [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/labels/traction"])]


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_bag_imports_and_labels_to_its_truth(tmp_path, wayfaster, storage):
    truth = make_bag(tmp_path / "bag", storage=storage, mu=0.6, nu=0.9, seconds=30.0)
    out = tmp_path / "drive.mcap"
    r = run(wayfaster, "import", tmp_path / "bag", "--out", out)
    assert r.returncode == 0, r.stderr
    summary = r.stdout.strip().splitlines()[-1]
    assert summary.startswith(f"imported rosbag2 {storage}"), summary
    assert "/fix 301/301" in summary and "/joy 0/301" in summary, summary
    assert "not a topic of the robot file" in summary, summary
    with open(out, "rb") as f:
        rd = make_reader(f)
        s = rd.get_summary()
        counts = {s.channels[c].topic: n for c, n in s.statistics.channel_message_counts.items()}
        first = next(rd.iter_messages(topics=["/raw/gnss"]))[2]
    assert counts["/raw/gnss"] == truth["counts"]["/fix"]
    assert counts["/raw/imu"] == truth["counts"]["/imu/data"]
    assert counts["/raw/command"] == truth["counts"]["/cmd_vel"]
    # Every camera frame has colour, depth and its CameraInfo (which comes after the images).
    assert counts["/raw/camera/color"] == truth["counts"]["/camera/color/image_raw"]
    assert counts["/raw/camera/depth"] == counts["/raw/camera/extrinsic"] == counts["/raw/camera/color"]
    # The original stamps: the fix's header stamp, not the bag's receive time (4 ms later).
    assert first.log_time == 1_700_000_000 * 10**9
    labelled = tmp_path / "labelled.mcap"
    r = run(wayfaster, "label", out, "--out", labelled)
    assert r.returncode == 0, r.stderr
    ls = [lab for lab in labels(labelled) if lab["ok"]]
    assert len(ls) > 250
    late = ls[len(ls) // 4:]
    mu = statistics.median(lab["mu"] for lab in late)
    nu = statistics.median(lab["nu"] for lab in late)
    assert abs(mu - truth["mu"]) < 0.05, mu
    assert abs(nu - truth["nu"]) < 0.05, nu
    # The training package takes the imported, labelled drive like one of ours.
    from wayfaster_train.dataset import load_recordings

    rep = load_recordings(tmp_path)
    rec = [r for r in rep.recordings if r.name.startswith("labelled")]
    assert len(rec) == 1, rep.problems
    assert len(rec[0].frames) == counts["/raw/camera/color"]


def test_a_bag_of_only_joystick_imports_with_a_warning_and_labels_no_traction(tmp_path, wayfaster):
    make_bag(tmp_path / "bag", storage="mcap", seconds=10.0, bad="no-commands")
    out = tmp_path / "drive.mcap"
    r = run(wayfaster, "import", tmp_path / "bag", "--out", out)
    assert r.returncode == 0, r.stderr
    assert "no commands on /cmd_vel" in r.stderr and "/joy" in r.stderr, r.stderr
    r = run(wayfaster, "label", out, "--out", tmp_path / "labelled.mcap")
    assert r.returncode == 0, r.stderr
    assert "no messages on /raw/command" in r.stderr, r.stderr
    ls = labels(tmp_path / "labelled.mcap")
    assert ls and not any(lab["ok"] for lab in ls)
    assert all("no commands" in lab["reason"] for lab in ls)


BAD = [
    ("wrong-type", "topic /fix is sensor_msgs/msg/Imu in the bag, but the robot file's topics.gnss takes sensor_msgs/msg/NavSatFix"),
    ("no-gnss", "no GNSS on /fix (topics.gnss)"),
    ("bad-encoding", "colour encoding `yuv422` is not taken"),
    ("lie", "says /fix has 102 messages, the bag files hold 101"),
    ("unknown-storage", "unknown storage format `rosbag_v3`"),
    ("missing-file", "which is not in"),
    ("truncate", None),
]


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
@pytest.mark.parametrize("bad,message", BAD, ids=[b for b, _ in BAD])
def test_a_bad_bag_is_refused_by_name_and_nothing_is_written(tmp_path, wayfaster, storage, bad, message):
    make_bag(tmp_path / "bag", storage=storage, seconds=10.0, bad=bad)
    out = tmp_path / "drive.mcap"
    r = run(wayfaster, "import", tmp_path / "bag", "--out", out)
    assert r.returncode != 0, r.stdout
    if message is None:
        message = "cut short" if storage == "mcap" else "malformed"
    assert message in r.stderr, r.stderr
    assert "nothing was written" in r.stderr
    assert not out.exists()
    assert leftovers(tmp_path) == []


def test_a_cut_mcap_bag_imports_up_to_its_last_complete_chunk_and_says_so(tmp_path, wayfaster):
    # Big enough for several of the writer's 1 MiB chunks, so half of it holds complete ones.
    truth = make_bag(tmp_path / "bag", storage="mcap", seconds=30.0, width=160, height=120, bad="truncate")
    out = tmp_path / "drive.mcap"
    r = run(wayfaster, "import", tmp_path / "bag", "--out", out)
    assert r.returncode == 0, r.stderr
    assert "cut short or damaged after" in r.stderr and "complete chunks" in r.stderr, r.stderr
    with open(out, "rb") as f:
        fixes = sum(1 for _ in make_reader(f).iter_messages(topics=["/raw/gnss"]))
    assert 0 < fixes < truth["counts"]["/fix"], fixes
    assert leftovers(tmp_path) == []


def test_a_file_of_no_known_storage_is_refused(tmp_path, wayfaster):
    (tmp_path / "drive.bag").write_bytes(b"#ROSBAG V2.0\n" + bytes(64))
    r = run(wayfaster, "import", tmp_path / "drive.bag", "--out", tmp_path / "out.mcap")
    assert r.returncode != 0
    assert "unknown storage format" in r.stderr, r.stderr
    assert not (tmp_path / "out.mcap").exists() and leftovers(tmp_path) == []


def test_a_lone_bag_file_imports_without_its_metadata(tmp_path, wayfaster):
    truth = make_bag(tmp_path / "bag", storage="sqlite3", seconds=10.0)
    lone = Path(truth["files"][0])
    r = run(wayfaster, "import", lone, "--out", tmp_path / "drive.mcap")
    assert r.returncode == 0, r.stderr
    assert "imported rosbag2 sqlite3" in r.stdout


def test_the_wayfaster_layout_imports_and_labels(tmp_path, wayfaster):
    from _fixture import make_fixture

    names = make_fixture(tmp_path / "layout", recordings=1, seconds=12.0)
    out = tmp_path / "drive.mcap"
    r = run(wayfaster, "import", tmp_path / "layout", "--out", out)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("imported wayfaster layout"), r.stdout
    r = run(wayfaster, "label", out, "--out", tmp_path / "labelled.mcap")
    assert r.returncode == 0, r.stderr
    assert sum(lab["ok"] for lab in labels(tmp_path / "labelled.mcap")) > 50
    from wayfaster_train.dataset import load_recordings

    rep = load_recordings(tmp_path / "labelled.mcap")
    assert len(rep.recordings) == 1 and rep.recordings[0].frames, rep.problems
    assert names
