"""Geometry of the lift-splat and of the temporal warp, checked with single bright cells."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from wayfaster_train.config import PAPER
from wayfaster_train.model import splat_grid, voxel_centres, warp_grid

# Optical frame from body: optical z = body x, optical x = −body y, optical y = −body z.
BODY_FROM_OPTICAL = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def check_splat(ix: int, iy: int, iz: int, ju: int, jv: int, jd: int) -> None:
    """Places a camera so that voxel (ix, iy, iz) projects exactly onto the centre of frustum
    cell (jd, jv, ju), lights that one frustum cell, splats, and finds the voxel that lit up."""
    cfg = PAPER
    centres = voxel_centres(cfg)
    p = centres[iz, iy, ix].double()
    depth_m = cfg.depth_min_m + jd * cfg.depth_cell_m
    # Camera on the ray back from p along body x, looking forward, 0.3 m to the side and 0.2 m up.
    cam_pos = torch.tensor([p[0] - depth_m, p[1] - 0.3, p[2] - 0.2], dtype=torch.float64)
    pc = BODY_FROM_OPTICAL.double().T @ (p - cam_pos)
    assert abs(float(pc[2]) - depth_m) < 1e-9
    f = 160.0
    sx = cfg.image_width_px / cfg.feature_width_px
    sy = cfg.image_height_px / cfg.feature_height_px
    u_want = (ju + 0.5) * sx - 0.5
    v_want = (jv + 0.5) * sy - 0.5
    cx = u_want - f * float(pc[0] / pc[2])
    cy = v_want - f * float(pc[1] / pc[2])
    intr = torch.tensor([[f, f, cx, cy]])
    e = torch.eye(4, dtype=torch.float64)
    e[:3, :3] = BODY_FROM_OPTICAL.double()
    e[:3, 3] = cam_pos
    grid = splat_grid(cfg, centres.double(), intr.double(), e[None])
    frustum = torch.zeros(1, 1, cfg.depth_bins, cfg.feature_height_px, cfg.feature_width_px, dtype=torch.float64)
    frustum[0, 0, jd, jv, ju] = 1.0
    vox = F.grid_sample(frustum, grid, mode="bilinear", padding_mode="zeros", align_corners=False)[0, 0]
    assert abs(float(vox.max()) - 1.0) < 1e-6
    hot = (vox > 1.0 - 1e-6).nonzero().tolist()
    assert hot == [[iz, iy, ix]]
    # Its BEV column is the cell whose centre is p's (x, y).
    bev = vox.sum(dim=0)
    assert divmod(int(bev.argmax()), cfg.nx) == (iy, ix)
    assert abs(cfg.x_min_m + (ix + 0.5) * cfg.xy_cell_m - float(p[0])) < 1e-6


def test_a_bright_frustum_cell_lands_in_its_voxel():
    check_splat(ix=40, iy=55, iz=6, ju=20, jv=11, jd=10)
    check_splat(ix=70, iy=20, iz=3, ju=5, jv=15, jd=30)


def test_voxels_behind_the_camera_sample_nothing():
    cfg = PAPER
    e = torch.eye(4)
    e[:3, :3] = BODY_FROM_OPTICAL
    e[0, 3] = 9.0  # in front of the whole grid, looking forward: every voxel is behind.
    grid = splat_grid(cfg, voxel_centres(cfg), torch.tensor([[160.0, 160.0, 159.5, 89.5]]), e[None])
    ones = torch.ones(1, 1, cfg.depth_bins, cfg.feature_height_px, cfg.feature_width_px)
    assert float(F.grid_sample(ones, grid, align_corners=False).abs().max()) == 0.0


def test_warp_after_a_90_degree_turn():
    """A cell 3 m ahead in an old frame; the robot then turned 90° left on the spot, so the
    old frame's x axis is the new frame's −y axis: the cell must appear 3 m to the right."""
    cfg = PAPER
    old = torch.zeros(1, 1, cfg.ny, cfg.nx)
    ix_old, iy_old = 50, 50  # centre (3.05, 0.05)
    old[0, 0, iy_old, ix_old] = 1.0
    # ego_from_frame: the old frame's pose in the new ego frame (yaw −90°).
    pose = torch.tensor([[0.0, 0.0, -math.pi / 2]])
    new = F.grid_sample(old, warp_grid(cfg, pose), mode="bilinear", align_corners=False)[0, 0]
    iy, ix = divmod(int(new.argmax()), cfg.nx)
    x = cfg.x_min_m + (ix + 0.5) * cfg.xy_cell_m
    y = cfg.y_min_m + (iy + 0.5) * cfg.xy_cell_m
    assert abs(x - 0.05) < 1e-6 and abs(y - (-3.05)) < 1e-6
    assert abs(float(new.max()) - 1.0) < 1e-4
