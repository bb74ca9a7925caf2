"""Tests of the analysis scripts under models/scripts that hold facts of their own."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def load_script(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "models" / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_terrain_breakdown_knows_the_sims_ground_classes_and_tells_them_apart():
    """The script's table of true (μ, ν) per ground class is the sim's own, and a point between
    two classes is a boundary, not either of them."""
    tb = load_script("terrain_breakdown")
    src = (ROOT / "sim" / "src" / "surface.rs").read_text()
    sim = {m[0]: (float(m[1]), float(m[2])) for m in re.findall(r"Self::(\w+) => \(([\d.]+), ([\d.]+)\)", src)}
    names = {"ShortGrass": "short grass", "TallGrass": "tall grass", "Mud": "mud", "Gravel": "gravel", "Concrete": "concrete"}
    # Trunks and walls (μ = ν = 0) are never under the robot, so the script has no class for them.
    assert {names[k]: v for k, v in sim.items() if k in names} == tb.CLASSES
    assert set(sim) - set(names) == {"Wall"}
    trav = np.array([[0.95, 0.90], [0.751, 0.649], [0.30, 0.40], [0.625, 0.65]])
    assert tb.classify(trav).tolist() == ["short grass", "tall grass", "mud", "boundary"]


def test_a_path_point_is_beside_an_obstacle_only_near_a_trunk_the_camera_sees():
    """A point 0.5 m from a visible trunk cell is beside it, one 3 m away is not, and a trunk
    cell outside the visible mask counts for nothing."""
    import torch

    from wayfaster_train.config import TINY
    from wayfaster_train.dataset import SampleSpec
    from wayfaster_train.losses import Grid2

    tb = load_script("terrain_breakdown")
    spec = SampleSpec.from_net_config(TINY)
    grid = Grid2.of(spec)
    ny, nx = spec.map_shape
    cell_m = (grid.x_max_m - grid.x_min_m) / nx
    truth = torch.ones(2, ny, nx)
    seen = torch.ones(ny, nx, dtype=torch.bool)
    # The cell whose centre is nearest (1 m, 0 m) is a trunk.
    col = int((1.0 - grid.x_min_m) / cell_m)
    row = int((0.0 - grid.y_min_m) / cell_m)
    truth[:, row, col] = 0.0
    xy = torch.tensor([[1.5, 0.0], [1.0, 3.0]])
    assert tb.beside_obstacle({"truth": truth, "truth_mask": seen}, xy, grid).tolist() == [True, False]
    seen[row, col] = False
    assert not tb.beside_obstacle({"truth": truth, "truth_mask": seen}, xy, grid).any()


def test_stall_contacts_counts_a_stall_label_on_the_trunk_it_pushed_against():
    """A robot stopped head-on at a trunk 0.4 m ahead: the contact rule's labels read the trunk,
    the body rule's read the open ground under the robot."""
    from dataclasses import replace

    from wayfaster_train.config import TINY
    from wayfaster_train.dataset import Recording, SampleSpec

    sc = load_script("stall_contacts")
    t = np.arange(0.0, 2.0, 0.1)
    z = np.zeros_like(t)
    mu = np.where(t > 1.0, 0.02, 0.9)

    def truth(t_s, pts_body, spec):
        # Ground everywhere but a trunk from 0.3 m to 0.6 m straight ahead (body x).
        trunk = (pts_body[:, 0] > 0.3) & (pts_body[:, 0] < 0.6) & (np.abs(pts_body[:, 1]) < 0.15)
        return np.stack([np.where(trunk, 0.0, 0.95)] * 2)

    rec = Recording("push", t, np.zeros((len(t), 2)), z, z, z, mu, mu.copy(), [], truth)
    spec = SampleSpec.from_net_config(TINY)
    stalls = int((mu < spec.stall_mu).sum())
    assert sc.on_obstacle(rec, spec) == (stalls, stalls)
    assert sc.on_obstacle(rec, replace(spec, stall_label="body")) == (stalls, 0)
