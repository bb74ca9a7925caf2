"""Dataset: both readers, the sample geometry, the flip, the split, and bad input by name."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from _fixture import make_fixture, make_mcap_fixture, mu_field
from wayfaster_train.config import PAPER, TINY
from wayfaster_train.dataset import (
    DatasetError,
    Recording,
    SampleSpec,
    TraversabilityDataset,
    bev_centres,
    build_sample,
    depth_bin_targets,
    label_positions,
    load_recordings,
    parse_array,
    quat_xyzw_to_matrix,
    rot_z,
    scale_intrinsics,
    split_by_recording,
)

# The "tiny" network: 64 × 36 images, 3 frames, z layers [-1, -0.4), [-0.4, 0.2), … so flat
# ground (z = 0) is layer 1.
SPEC = SampleSpec(TINY, path_half_steps=40)


@pytest.fixture(scope="module")
def layout(tmp_path_factory):
    root = tmp_path_factory.mktemp("layout")
    make_fixture(root, recordings=2, seconds=5.0, bad=True)
    return root


@pytest.fixture(scope="module")
def mcaps(tmp_path_factory):
    root = tmp_path_factory.mktemp("mcap")
    make_mcap_fixture(root, recordings=2, seconds=5.0, bad=True)
    return root


def check(problems: list[str], *fragments: str) -> None:
    for frag in fragments:
        assert any(frag in p for p in problems), f"no problem mentions {frag!r}: {problems}"


def test_original_layout_loads_and_names_bad_input(layout):
    rep = load_recordings(layout)
    names = sorted(r.name for r in rep.recordings)
    # The unlabelled recording is refused by name; the corrupt one loses one frame only.
    assert names == ["corrupt", "rec00", "rec01"]
    check(rep.problems, "recording unlabelled: no traversability labels", "recording corrupt: frame at images.csv:4 is corrupt")
    corrupt = next(r for r in rep.recordings if r.name == "corrupt")
    assert len(corrupt.frames) == 13 - 1  # 6 s at 2 Hz, one frame lost
    rec = next(r for r in rep.recordings if r.name == "rec00")
    assert len(rec.frames) == 11 and len(rec.t_s) == 51
    assert rec.frames[0].k[0, 0] == pytest.approx(38.4) and rec.frames[0].base_from_camera[2, 3] == pytest.approx(0.5)


def test_mcap_loads_and_names_bad_input(mcaps):
    rep = load_recordings(mcaps)
    assert sorted(r.name for r in rep.recordings) == ["corrupt.mcap", "drive00.mcap", "drive01.mcap", "truncated.mcap"]
    check(
        rep.problems,
        "recording unlabelled.mcap: no labels channel",
        "recording truncated.mcap: reading stopped early",
        "recording corrupt.mcap: corrupt message on /raw/camera/color at 1001.000 s (64×36 rgb8 image with step 192 needs 6912 bytes, has 3456)",
    )
    corrupt = next(r for r in rep.recordings if r.name == "corrupt.mcap")
    assert len(corrupt.frames) == 9 - 1
    trunc = next(r for r in rep.recordings if r.name == "truncated.mcap")
    assert 0 < len(trunc.frames) < 21


def test_mcap_frames_off_the_half_second_grid_are_kept(tmp_path):
    from _fixture import make_fixture_module

    make_fixture_module.make_mcap_recording(tmp_path / "phase.mcap", 7, 5.0, 64, 36, camera_phase=3)
    rep = load_recordings(tmp_path)
    (rec,) = rep.recordings
    ts = np.array([f.t_s for f in rec.frames])
    assert len(ts) == 10 and np.allclose(np.diff(ts), 0.5) and np.isclose(ts[0] % 1.0, 0.3)


def test_mcap_truth_labels_are_an_option(mcaps):
    rep = load_recordings(mcaps, label_source="truth")
    # The sim truth labels every recording, the unlabelled one included; exact μ ∈ {0.3, 0.9}.
    assert len(rep.recordings) == 5
    mu = np.concatenate([r.mu for r in rep.recordings])
    assert np.all(np.isclose(mu, 0.3) | np.isclose(mu, 0.9))


@pytest.mark.parametrize("which", ["layout", "mcaps"])
def test_sample_geometry(which, request):
    recs = load_recordings(request.getfixturevalue(which)).recordings
    rec = next(r for r in recs if r.name.startswith(("rec00", "drive00")))
    ds = TraversabilityDataset([rec], SPEC)
    assert len(ds) == len(rec.frames) - (SPEC.frames - 1)
    s = ds.raw(len(ds) // 2)
    t = SPEC.frames
    assert s["images"].shape == (t, 3, 36, 64) and s["occupancy"].shape == (t, 5, 20, 20)
    assert s["depth_target"].shape == (t, 5, 8) and s["path_xy"].shape == (80, 2)
    # The newest frame is the ego frame: no offset, and T = ego_from_camera there.
    assert np.allclose(s["ego_from_frame"][-1], 0.0, atol=1e-6)
    assert np.allclose(s["camera_to_ego"][-1], s["ego_from_camera"][-1], atol=1e-6)
    # Older frames lie behind (the robot drives forward at ≤ 0.6 m/s, 0.5 s apart).
    dx = s["ego_from_frame"][:, 0]
    assert np.all(np.diff(dx) > 0) and dx[0] > -0.7 * (t - 1)
    # Flat ground at z = 0 fills only layer 1 of the occupancy.
    per_layer = s["occupancy"].sum(axis=(0, 2, 3))
    assert per_layer[1] > 50 and per_layer.sum() == per_layer[1]
    # The path passes through the ego origin at step k (index M − 1) with the label there.
    m = SPEC.path_half_steps
    assert np.allclose(s["path_xy"][m - 1], 0.0, atol=0.05)
    assert s["path_mask"][m - 1]
    mu_true = mu_field(np.array(rec.xy_m[:, 0]), np.array(rec.xy_m[:, 1]))
    assert abs(float(np.mean(rec.mu - mu_true))) < 0.05
    if which == "mcaps":
        # Sim truth over the visible cells equals the world's μ there.
        assert s["truth_mask"].sum() > 20
        # (The truth grid's cells need not be the map's: a few values are interpolated.)
        vals = s["truth"][0][s["truth_mask"]]
        assert np.mean(np.isclose(vals, 0.3, atol=1e-5) | np.isclose(vals, 0.9, atol=1e-5)) > 0.8
        # …at the right place: the world's μ at each visible ego cell centre.
        ri, idx = ds.index.items[len(ds) // 2]
        x, y, yaw = rec.pose_at(rec.frames[idx[-1]].t_s)[:3]
        c = bev_centres(SPEC)
        wx = x + np.cos(yaw) * c[:, 0] - np.sin(yaw) * c[:, 1]
        wy = y + np.sin(yaw) * c[:, 0] + np.cos(yaw) * c[:, 1]
        want = mu_field(wx, wy).reshape(SPEC.map_shape)
        assert np.mean(np.isclose(s["truth"][0], want, atol=1e-3)[s["truth_mask"]]) > 0.8


def test_flip_mirrors_everything(layout):
    rec = next(r for r in load_recordings(layout).recordings if r.name == "rec01")
    a = build_sample(rec, [2, 3, 4], SPEC)
    b = build_sample(rec, [2, 3, 4], SPEC, flip=True)
    assert np.allclose(b["images"], a["images"][..., ::-1])
    assert np.allclose(b["ego_from_frame"], a["ego_from_frame"] * [1, -1, -1], atol=1e-6)
    assert np.allclose(b["path_xy"], a["path_xy"] * [1, -1])
    assert np.array_equal(b["path_trav"], a["path_trav"])
    agree = float((b["occupancy"] == a["occupancy"][:, :, ::-1]).mean())
    assert agree > 0.995, agree


def test_split_is_by_recording_and_deterministic(layout):
    recs = load_recordings(layout).recordings
    tr, va = split_by_recording(recs, 0.34, seed=3)
    assert len(va) == 1 and len(tr) == 2 and not {r.name for r in tr} & {r.name for r in va}
    assert [r.name for r in split_by_recording(recs, 0.34, seed=3)[1]] == [r.name for r in va]


def test_parsers_and_helpers():
    assert parse_array("[1 2  3]", 3, "x").tolist() == [1, 2, 3]
    assert parse_array("[[1., 0, -2e-1]\n [4, nan, 6]]", 6, "x")[2] == pytest.approx(-0.2)
    with pytest.raises(ValueError, match="position: expected 3 numbers, got 2"):
        parse_array("[1 2]", 3, "position")
    k = np.array([[100.0, 0, 159.5], [0, 100.0, 89.5], [0, 0, 1]])
    k2 = scale_intrinsics(k, 0.5, 0.5)
    assert k2[0, 2] == pytest.approx(79.5) and k2[1, 2] == pytest.approx(44.5) and k2[0, 0] == 50.0
    d = np.array([[0.0, 0.3, 0.41], [0.5, 8.1, math.nan]])
    spec = SampleSpec(replace(PAPER, image_width_px=24, image_height_px=16))  # features 3 × 2
    assert (spec.feature_width_px, spec.feature_height_px, spec.depth_bins) == (3, 2, 38)
    assert depth_bin_targets(d, spec).tolist() == [[-1, 0, 1], [1, -1, -1]]
    # Quaternions are (x, y, z, w): a turn about z has its sine in z and its cosine last.
    a = 0.7
    assert np.allclose(quat_xyzw_to_matrix((0.0, 0.0, math.sin(a / 2), math.cos(a / 2))), rot_z(a))


def stalled_recording(heading_rad: float, vel_mps: tuple[float, float]) -> Recording:
    """A drive at constant heading and velocity whose middle second is a stall (μ = 0.05)."""
    t = np.arange(0.0, 3.0, 0.1)
    xy = np.stack([vel_mps[0] * t, vel_mps[1] * t], 1)
    mu = np.where((t > 1.0) & (t < 2.0), 0.05, 0.9)
    z = np.zeros_like(t)
    return Recording("stall", t, xy, z + heading_rad, z, z, mu, mu.copy(), [])


def test_a_stall_is_labelled_where_the_robot_meets_the_obstacle():
    def check(rec: Recording, want_offset_m: tuple[float, float], stall_label: str = "contact") -> None:
        spec = replace(SPEC, stall_label=stall_label)
        xy = label_positions(rec, spec)
        stalled = rec.mu < spec.stall_mu
        assert np.allclose(xy[~stalled], rec.xy_m[~stalled]), "a label off a stall moved"
        assert np.allclose(xy[stalled] - rec.xy_m[stalled], want_offset_m, atol=1e-6)

    reach = SPEC.contact_reach_m
    # Pushed head-on (no motion): the contact is straight ahead.
    check(stalled_recording(math.pi / 2, (0.0, 0.0)), (0.0, reach))
    # Facing a wall at 45° and sliding along it (+x): the contact is along the wall's normal.
    check(stalled_recording(math.pi / 4, (0.2, 0.0)), (0.0, reach))
    # The paper's rule keeps every label on the robot.
    check(stalled_recording(math.pi / 2, (0.0, 0.0)), (0.0, 0.0), stall_label="body")
    with pytest.raises(DatasetError, match="stall label 'bumper'"):
        label_positions(stalled_recording(0.0, (0.0, 0.0)), replace(SPEC, stall_label="bumper"))
