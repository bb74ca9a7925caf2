"""The training loss: SmoothL1 (β = 0.1) on μ and ν sampled along the driven path, weighted by
label distribution smoothing, plus λ = 0.1 × the depth-bin cross-entropy.

Path sampling is a bilinear lookup with nav::map's convention: cell i has its centre at
min + (i + 0.5)·cell, values are exact at centres, edge cells hold out to the map's edge, and
points outside the map are masked (never clamped into it).

The depth-branch dropout (p = 0.3) lives in the network (``FrameEncoder``, active in training
mode, ``NetConfig.occupancy_dropout_p``); :func:`check_depth_dropout` confirms the config.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

SMOOTH_L1_BETA = 0.1
DEPTH_WEIGHT = 0.1
DEPTH_DROPOUT_P = 0.3
LDS_BINS = 5
LDS_SIGMA_BINS = 1.0
# The largest weight a label may get, relative to the mean weight of 1.
LDS_MAX_WEIGHT = 10.0


@dataclass(frozen=True)
class Grid2:
    """The planar map extent (metres) that path points are looked up in."""

    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float

    @classmethod
    def of(cls, spec) -> "Grid2":
        return cls(spec.x_min_m, spec.x_max_m, spec.y_min_m, spec.y_max_m)


def sample_map(mu_nu: torch.Tensor, xy: torch.Tensor, grid: Grid2) -> tuple[torch.Tensor, torch.Tensor]:
    """Bilinear (μ, ν) of maps (B, 2, Y, X) at points (B, P, 2) in metres → values (B, P, 2) and
    the in-map mask (B, P). Differentiable in the map."""
    gx = (xy[..., 0] - grid.x_min_m) / (grid.x_max_m - grid.x_min_m) * 2.0 - 1.0
    gy = (xy[..., 1] - grid.y_min_m) / (grid.y_max_m - grid.y_min_m) * 2.0 - 1.0
    inside = (gx >= -1.0) & (gx <= 1.0) & (gy >= -1.0) & (gy <= 1.0)
    g = torch.stack([gx, gy], dim=-1).unsqueeze(1).to(mu_nu.dtype)  # (B, 1, P, 2)
    # align_corners=False puts pixel i's centre at (i + 0.5)/n, the cell-centre convention;
    # border padding holds the edge cells out to the map's edge, as nav::map::BevMap::sample.
    v = F.grid_sample(mu_nu, g, mode="bilinear", padding_mode="border", align_corners=False)
    return v[:, :, 0].permute(0, 2, 1), inside


class LdsWeights:
    """Label distribution smoothing (Yang et al. 2021): per channel, a histogram of 5 bins of width
    0.2 on [0, 1], smoothed by a Gaussian of σ = 1 bin; a label's weight is 1/density, scaled so
    that the mean weight over the fitted labels is 1."""

    def __init__(self, labels: np.ndarray, bins: int = LDS_BINS, sigma_bins: float = LDS_SIGMA_BINS):
        labels = np.asarray(labels, dtype=np.float64).reshape(-1, 2)
        labels = labels[np.isfinite(labels).all(1)]
        self.bins = bins
        r = int(np.ceil(2 * sigma_bins))
        ker = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma_bins) ** 2)
        ker /= ker.sum()
        self.table = np.ones((2, bins))
        for c in range(2):
            hist = np.bincount(self._bin(labels[:, c]), minlength=bins).astype(np.float64)
            dens = np.convolve(hist, ker, mode="same")
            w = 1.0 / np.maximum(dens, 1e-6)
            if len(labels):
                w = w / w[self._bin(labels[:, c])].mean()
                # A bin with a handful of labels (a collision's few steps at μ ≈ 0) would
                # otherwise outweigh the whole dataset; cap, then restore the mean weight of 1.
                w = np.minimum(w, LDS_MAX_WEIGHT)
                w = w / w[self._bin(labels[:, c])].mean()
            self.table[c] = w

    def _bin(self, v: np.ndarray) -> np.ndarray:
        return np.clip(np.floor(np.asarray(v) * self.bins), 0, self.bins - 1).astype(np.int64)

    def __call__(self, trav: torch.Tensor) -> torch.Tensor:
        """Weights (…, 2) for labels (…, 2)."""
        table = torch.as_tensor(self.table, dtype=trav.dtype, device=trav.device)
        b = torch.clamp((trav * self.bins).floor(), 0, self.bins - 1).long()
        return torch.stack([table[0][b[..., 0]], table[1][b[..., 1]]], dim=-1)

    def to_list(self) -> list[list[float]]:
        return self.table.tolist()

    @classmethod
    def from_list(cls, table) -> "LdsWeights":
        w = cls(np.zeros((0, 2)))
        w.table = np.asarray(table, dtype=np.float64)
        w.bins = w.table.shape[1]
        return w


def traversability_loss(
    mu_nu: torch.Tensor, path_xy: torch.Tensor, path_trav: torch.Tensor, path_mask: torch.Tensor, grid: Grid2, lds: LdsWeights | None
) -> tuple[torch.Tensor, dict]:
    """LDS-weighted SmoothL1 over valid in-map path points and both channels, and the plain MAE
    over the same points (for reporting)."""
    pred, inside = sample_map(mu_nu.float(), path_xy.float(), grid)
    m = (path_mask & inside).unsqueeze(-1).expand_as(pred).float()
    n = m.sum()
    err = F.smooth_l1_loss(pred, path_trav.float(), beta=SMOOTH_L1_BETA, reduction="none")
    w = lds(path_trav.float()) if lds is not None else torch.ones_like(err)
    if n.item() == 0:
        zero = mu_nu.sum() * 0.0
        return zero, {"mae": float("nan"), "points": 0}
    loss = (err * w * m).sum() / n
    with torch.no_grad():
        mae = ((pred - path_trav).abs() * m).sum() / n
    return loss, {"mae": float(mae), "points": int(n.item() // 2)}


def depth_loss(depth_logits: torch.Tensor, depth_target: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of depth logits (B, T, D, Hf, Wf) against bins (B, T, Hf, Wf), −1 ignored."""
    logits = depth_logits.flatten(0, 1).float()
    target = depth_target.flatten(0, 1).long()
    if target.shape[-2:] != logits.shape[-2:]:
        raise ValueError(f"depth targets {tuple(target.shape[-2:])} do not match logits {tuple(logits.shape[-2:])}")
    if not (target >= 0).any():
        return logits.sum() * 0.0
    return F.cross_entropy(logits, target, ignore_index=-1)


def total_loss(mu_nu, depth_logits, batch: dict, grid: Grid2, lds: LdsWeights | None, depth_weight: float = DEPTH_WEIGHT):
    """The paper's loss: traversability + λ·depth. Returns (loss, stats)."""
    lt, stats = traversability_loss(mu_nu, batch["path_xy"], batch["path_trav"], batch["path_mask"], grid, lds)
    ld = depth_loss(depth_logits, batch["depth_target"])
    loss = lt + depth_weight * ld
    stats.update(trav=float(lt.detach()), depth=float(ld.detach()), loss=float(loss.detach()))
    return loss, stats


def check_depth_dropout(cfg) -> float:
    """The network's depth-branch dropout probability (0.3 for the paper's training)."""
    p = float(getattr(cfg, "occupancy_dropout_p", DEPTH_DROPOUT_P))
    if not 0.0 <= p < 1.0:
        raise ValueError(f"depth-branch dropout p = {p} must lie in [0, 1)")
    return p
