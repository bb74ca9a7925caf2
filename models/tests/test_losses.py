"""Losses: path lookup with nav::map's cell-centre convention, LDS weights, masking, depth bins."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from wayfaster_train.losses import (
    Grid2,
    LdsWeights,
    check_depth_dropout,
    depth_loss,
    sample_map,
    total_loss,
    traversability_loss,
)

GRID = Grid2(-2.0, 8.0, -5.0, 5.0)  # the paper's 100 × 100 map at 0.1 m


def check(got, want, tol=1e-5):
    assert np.allclose(np.asarray(got), np.asarray(want), atol=tol), f"{got} != {want}"


def ramp_map() -> torch.Tensor:
    """μ = cell index along x, ν = cell index along y (so a lookup reads back coordinates)."""
    ix = torch.arange(100.0).view(1, 100).expand(100, 100)
    iy = torch.arange(100.0).view(100, 1).expand(100, 100)
    return torch.stack([ix, iy]).unsqueeze(0)


def test_lookup_uses_cell_centres_holds_edges_and_masks_outside():
    m = ramp_map()
    # Cell i has its centre at min + (i + 0.5)·cell; between centres the lookup is linear.
    pts = torch.tensor([[[-1.95, -4.95], [0.05, 0.05], [0.10, 0.10], [3.33, -1.27]]])
    v, inside = sample_map(m, pts, GRID)
    check(v[0, 0], [0.0, 0.0])
    check(v[0, 1], [20.0, 50.0])
    check(v[0, 2], [20.5, 50.5])
    check(v[0, 3], [(3.33 + 2) / 0.1 - 0.5, (-1.27 + 5) / 0.1 - 0.5], 1e-3)
    assert inside.all()
    # Between the outermost centre and the edge the edge cell holds; outside is masked.
    v, inside = sample_map(m, torch.tensor([[[-2.0, 5.0], [7.99, 0.0], [8.01, 0.0], [0.0, -5.2]]]), GRID)
    check(v[0, 0], [0.0, 99.0])
    check(v[0, 1], [99.0, 49.5])
    assert inside[0].tolist() == [True, True, False, False]


def test_lds_weights():
    # Uniform labels: symmetric weights; the edge bins (smoothed with zeros beyond [0, 1], as
    # in Yang et al.) have the lowest density and so the largest weight.
    u = np.stack([np.repeat(np.arange(5) * 0.2 + 0.1, 20)] * 2, 1)
    lds = LdsWeights(u)
    check(lds.table, lds.table[:, ::-1], 1e-9)
    assert lds.table[0, 0] > lds.table[0, 1] > lds.table[0, 2]
    # Imbalanced: the rare bin weighs more than the common one; the mean weight is 1.
    lab = np.array([[0.95, 0.9]] * 90 + [[0.1, 0.3]] * 10)
    lds = LdsWeights(lab)
    w = lds(torch.tensor(lab, dtype=torch.float32)).numpy()
    assert w[-1, 0] > 3 * w[0, 0]
    check(w.mean(axis=0), [1.0, 1.0], 1e-5)
    # A Gaussian of σ = 1 bin: the smoothed density of an unseen bin next to a full one is > 0.
    assert np.isfinite(lds.table).all() and lds.table.max() < 1e6
    assert LdsWeights.from_list(lds.to_list()).table.tolist() == lds.table.tolist()


def test_masked_points_do_not_count():
    m = torch.full((1, 2, 100, 100), 0.5, requires_grad=True)
    xy = torch.tensor([[[1.0, 0.0], [2.0, 0.0], [20.0, 0.0]]])
    trav = torch.tensor([[[0.5, 0.5], [0.9, 0.1], [0.0, 0.0]]])
    # The second point is masked by its label, the third by lying outside the map.
    loss, st = traversability_loss(m, xy, trav, torch.tensor([[True, False, True]]), GRID, None)
    assert float(loss.detach()) == 0.0 and st["points"] == 1
    loss, st = traversability_loss(m, xy, trav, torch.tensor([[True, True, True]]), GRID, None)
    # SmoothL1 with β = 0.1 for |e| = 0.4: |e| − β/2 = 0.35, over 2 points × 2 channels.
    check(float(loss.detach()), 2 * 0.35 / 4)
    check(st["mae"], 0.8 / 4)
    loss.backward()
    assert m.grad.abs().sum() > 0
    # No valid point at all: a zero loss that still backpropagates.
    loss, st = traversability_loss(m, xy, trav, torch.zeros(1, 3, dtype=torch.bool), GRID, None)
    assert float(loss.detach()) == 0.0 and st["points"] == 0


def test_depth_loss_ignores_invalid():
    logits = torch.zeros(1, 2, 38, 3, 4)
    logits[..., 5, :, :] = 10.0
    target = torch.full((1, 2, 3, 4), 5, dtype=torch.long)
    good = float(depth_loss(logits, target))
    target[0, 0, 0, 0] = 20
    worse = float(depth_loss(logits, target))
    target[0, 0, 0, 0] = -1
    assert float(depth_loss(logits, target)) == pytest.approx(good)
    assert worse > good
    assert float(depth_loss(logits, torch.full_like(target, -1))) == 0.0


def test_total_loss_weights_depth_by_lambda():
    m = torch.full((1, 2, 100, 100), 0.5)
    batch = {
        "path_xy": torch.tensor([[[1.0, 0.0]]]),
        "path_trav": torch.tensor([[[0.5, 0.5]]]),
        "path_mask": torch.tensor([[True]]),
        "depth_target": torch.zeros(1, 1, 2, 2, dtype=torch.long),
    }
    logits = torch.zeros(1, 1, 38, 2, 2)
    loss, st = total_loss(m, logits, batch, GRID, None)
    check(st["depth"], np.log(38.0), 1e-4)
    check(float(loss.detach()), 0.1 * np.log(38.0), 1e-4)


def test_depth_dropout_is_the_papers():
    pytest.importorskip("wayfaster_train.config")
    from wayfaster_train.config import LITE, PAPER

    assert check_depth_dropout(PAPER) == 0.3 and check_depth_dropout(LITE) == 0.3

