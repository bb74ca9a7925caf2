"""The WayFASTER network: image trunk → lift (softmax depth ⊗ context) → splat into voxels by
projecting voxel centres into the camera → ⊕ occupancy voxels → compress to BEV features, per
frame; then warp every frame's BEV features into the newest ego frame, fuse them over time with
causal 3-D convolutions, and decode a 2-channel sigmoid map (μ, ν).

The model is split into the per-frame part (:class:`FrameEncoder`) and the per-update part
(:class:`Fusion`): a frame's features are computed once, in that frame's own ego frame, and are
reused by every later map update; only the cheap planar warp depends on the newest pose. The
full :class:`WayFaster` is exactly ``Fusion(FrameEncoder(frame) for frame in sequence)``.

Tensor layouts follow nav::map: BEV maps are (…, Y, X) with x fastest; voxels are (…, Z, Y, X).
Frames: ego is gravity-aligned with the robot's heading (x forward, y left, z up); the camera is
optical (z forward, x right, y down); pixel (u, v) has its centre at integer coordinates.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import NetConfig

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def conv_bn_relu(cin: int, cout: int, k: int = 3, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, k, stride=stride, padding=k // 2, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class BasicBlock(nn.Module):
    """A ResNet basic block; parameter names match torchvision's so its weights can load."""

    def __init__(self, cin: int, cout: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(
                nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        idt = x if self.downsample is None else self.downsample(x)
        y = self.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return self.relu(y + idt)


def res_layer(cin: int, cout: int, blocks: int, stride: int) -> nn.Sequential:
    layers = [BasicBlock(cin, cout, stride)]
    layers += [BasicBlock(cout, cout) for _ in range(blocks - 1)]
    return nn.Sequential(*layers)


class ImageEncoder(nn.Module):
    """ResNet trunk to layer3 plus a layer2 skip; returns depth logits and context at 1/8."""

    def __init__(self, cfg: NetConfig):
        super().__init__()
        c0 = cfg.trunk_stem_channels
        c1, c2, c3 = cfg.trunk_channels
        b1, b2, b3 = cfg.trunk_blocks
        self.conv1 = nn.Conv2d(3, c0, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(c0)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        self.layer1 = res_layer(c0, c1, b1, 1)
        self.layer2 = res_layer(c1, c2, b2, 2)
        self.layer3 = res_layer(c2, c3, b3, 2)
        self.up = nn.Sequential(
            conv_bn_relu(c3 + c2, cfg.decoder_channels),
            conv_bn_relu(cfg.decoder_channels, cfg.decoder_channels),
        )
        self.out = nn.Conv2d(cfg.decoder_channels, cfg.depth_bins + cfg.context_channels, 1)
        self.depth_bins = cfg.depth_bins
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1))

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = (image - self.mean) / self.std
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        x2 = self.layer2(self.layer1(x))
        x3 = self.layer3(x2)
        x3 = F.interpolate(x3, size=x2.shape[-2:], mode="bilinear", align_corners=False)
        y = self.out(self.up(torch.cat([x3, x2], dim=1)))
        return y[:, : self.depth_bins], y[:, self.depth_bins :]


def voxel_centres(cfg: NetConfig) -> torch.Tensor:
    """(Z, Y, X, 3) voxel centres in metres: cell i at min + (i + 0.5)·cell."""
    xs = cfg.x_min_m + (torch.arange(cfg.nx, dtype=torch.float64) + 0.5) * cfg.xy_cell_m
    ys = cfg.y_min_m + (torch.arange(cfg.ny, dtype=torch.float64) + 0.5) * cfg.xy_cell_m
    zs = cfg.z_min_m + (torch.arange(cfg.nz, dtype=torch.float64) + 0.5) * cfg.z_cell_m
    z, y, x = torch.meshgrid(zs, ys, xs, indexing="ij")
    return torch.stack([x, y, z], dim=-1).float()


def splat_grid(
    cfg: NetConfig, centres: torch.Tensor, intrinsics: torch.Tensor, ego_from_camera: torch.Tensor
) -> torch.Tensor:
    """The grid_sample coordinates of each voxel centre in the (depth, v, u) frustum volume.

    ``intrinsics`` (B, 4) = fx, fy, cx, cy in model-input pixels; ``ego_from_camera`` (B, 4, 4).
    Returns (B, Z, Y, X, 3) with (u, v, depth bin) normalized for align_corners=False; voxels
    behind the camera get coordinates far outside [−1, 1], so they sample zeros.
    """
    b = intrinsics.shape[0]
    rot = ego_from_camera[:, :3, :3]
    trans = ego_from_camera[:, :3, 3]
    p = centres.reshape(1, -1, 3) - trans[:, None, :]
    # camera_from_ego = Rᵀ(p − t); with row vectors that is (p − t)·R.
    pc = torch.bmm(p, rot)
    x, y, z = pc[..., 0], pc[..., 1], pc[..., 2]
    front = z > 1e-3
    zs = torch.where(front, z, torch.ones_like(z))
    fx, fy, cx, cy = (intrinsics[:, i : i + 1] for i in range(4))
    u = fx * x / zs + cx
    v = fy * y / zs + cy
    gu = (u + 0.5) / cfg.image_width_px * 2.0 - 1.0
    gv = (v + 0.5) / cfg.image_height_px * 2.0 - 1.0
    gd = ((z - cfg.depth_min_m) / cfg.depth_cell_m + 0.5) / cfg.depth_bins * 2.0 - 1.0
    far = torch.full_like(gu, -4.0)
    g = torch.stack([torch.where(front, gu, far), gv, torch.where(front, gd, far)], dim=-1)
    return g.reshape(b, cfg.nz, cfg.ny, cfg.nx, 3)


class FrameEncoder(nn.Module):
    """One frame → its BEV features in its own ego frame (and its depth logits)."""

    def __init__(self, cfg: NetConfig):
        super().__init__()
        self.cfg = cfg
        self.image = ImageEncoder(cfg)
        cin = cfg.context_channels * cfg.nz + cfg.nz
        k = cfg.compress_kernel_cells
        self.compress = conv_bn_relu(cin, cfg.bev_channels, k)
        self.register_buffer("centres", voxel_centres(cfg), persistent=False)
        self.occupancy_dropout_p = cfg.occupancy_dropout_p

    def lift(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """image (B,3,H,W) in [0,1] → depth logits (B,D,Hf,Wf), context (B,C,Hf,Wf)."""
        return self.image(image)

    def splat(
        self, depth_logits: torch.Tensor, context: torch.Tensor, intrinsics: torch.Tensor, ego_from_camera: torch.Tensor
    ) -> torch.Tensor:
        """The outer product softmax(depth) ⊗ context, sampled trilinearly at every voxel centre
        projected into the camera → (B, C·Z, Y, X), channel index c·Z + z."""
        cfg = self.cfg
        frustum = depth_logits.softmax(dim=1).unsqueeze(1) * context.unsqueeze(2)
        grid = splat_grid(cfg, self.centres, intrinsics, ego_from_camera)
        vox = F.grid_sample(frustum, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
        return vox.reshape(depth_logits.shape[0], cfg.context_channels * cfg.nz, cfg.ny, cfg.nx)

    def compress_voxels(self, voxels: torch.Tensor, occupancy: torch.Tensor) -> torch.Tensor:
        """(B, C·Z, Y, X) context voxels ⊕ (B, Z, Y, X) occupancy → (B, C_bev, Y, X)."""
        if self.training and self.occupancy_dropout_p > 0:
            b = occupancy.shape[0]
            keep = torch.rand(b, 1, 1, 1, device=occupancy.device) >= self.occupancy_dropout_p
            occupancy = occupancy * keep.to(occupancy.dtype)
        return self.compress(torch.cat([voxels, occupancy], dim=1))

    @torch.no_grad()
    def forget_occupancy(self) -> None:
        """Zeroes the compressor's weights on the occupancy channels (the last Z of its input).

        A vision-only model never sees occupancy, so these weights are left over from whatever
        it started from. Zeroed, the network ignores occupancy until training teaches it to use
        it: a voxel-fusion model grown from a vision-only one starts as exactly that model."""
        self.compress[0].weight[:, -self.cfg.nz :] = 0.0

    def forward(
        self,
        image: torch.Tensor,
        occupancy: torch.Tensor,
        intrinsics: torch.Tensor,
        ego_from_camera: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """image (B,3,H,W) in [0,1]; occupancy (B,Z,Y,X) ∈ {0,1}; intrinsics (B,4);
        ego_from_camera (B,4,4) → features (B,C_bev,Y,X), depth logits (B,D,Hf,Wf)."""
        depth_logits, context = self.lift(image)
        vox = self.splat(depth_logits, context, intrinsics, ego_from_camera)
        return self.compress_voxels(vox, occupancy), depth_logits


def warp_grid(cfg: NetConfig, ego_from_frame: torch.Tensor) -> torch.Tensor:
    """grid_sample coordinates that carry a frame's BEV map into the newest ego frame.

    ``ego_from_frame`` (N, 3) = (x_m, y_m, yaw_rad) of the frame's ego in the newest ego frame.
    Returns (N, Y, X, 2): for each newest-ego cell centre, where it lies in the old frame's map.
    """
    xs = cfg.x_min_m + (torch.arange(cfg.nx, dtype=torch.float32) + 0.5) * cfg.xy_cell_m
    ys = cfg.y_min_m + (torch.arange(cfg.ny, dtype=torch.float32) + 0.5) * cfg.xy_cell_m
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    tx = ego_from_frame[:, 0].view(-1, 1, 1)
    ty = ego_from_frame[:, 1].view(-1, 1, 1)
    c = torch.cos(ego_from_frame[:, 2]).view(-1, 1, 1)
    s = torch.sin(ego_from_frame[:, 2]).view(-1, 1, 1)
    # frame_from_ego: rotate (p − t) by −yaw.
    dx, dy = gx - tx, gy - ty
    fx = c * dx + s * dy
    fy = -s * dx + c * dy
    nx = (fx - cfg.x_min_m) / (cfg.x_max_m - cfg.x_min_m) * 2.0 - 1.0
    ny = (fy - cfg.y_min_m) / (cfg.y_max_m - cfg.y_min_m) * 2.0 - 1.0
    return torch.stack([nx, ny], dim=-1)


class TemporalBlock(nn.Module):
    """A causal spatio-temporal residual block: (2, k, k) causal conv ⊕ 1×1×1 ⊕ global pooling.

    Without temporal padding the output is one step shorter than the input: after frames − 1
    blocks only the newest step is left, and no step that is later dropped is ever computed.
    """

    def __init__(self, c: int, k: int):
        super().__init__()
        h = c // 2
        self.causal = nn.Sequential(
            nn.Conv3d(c, h, (2, k, k), padding=(0, k // 2, k // 2), bias=False),
            nn.BatchNorm3d(h),
            nn.ReLU(inplace=True),
        )
        self.point = nn.Sequential(nn.Conv3d(c, h, 1, bias=False), nn.BatchNorm3d(h), nn.ReLU(inplace=True))
        self.pool = nn.Sequential(nn.Conv3d(c, h, 1, bias=False), nn.ReLU(inplace=True))
        self.merge = nn.Sequential(nn.Conv3d(3 * h, c, 1, bias=False), nn.BatchNorm3d(c))
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a = self.causal(x)
        newer = x[:, :, 1:]
        b = self.point(newer)
        g = self.pool(x.mean(dim=(2, 3, 4), keepdim=True)).expand_as(b)
        return self.relu(newer + self.merge(torch.cat([a, b, g], dim=1)))


class BevEncoderDecoder(nn.Module):
    """ResNet-18-style encoder (layer1..layer3) with upsample-and-add back to full size."""

    def __init__(self, cfg: NetConfig):
        super().__init__()
        c1, c2, c3 = cfg.bev_encoder_channels
        b1, b2, b3 = cfg.bev_encoder_blocks
        self.layer1 = res_layer(cfg.bev_channels, c1, b1, 1)
        self.layer2 = res_layer(c1, c2, b2, 2)
        self.layer3 = res_layer(c2, c3, b3, 2)
        self.lat3 = nn.Conv2d(c3, c2, 1)
        self.lat2 = nn.Conv2d(c2, c1, 1)
        self.post = conv_bn_relu(c1, c1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x1 = self.layer1(x)
        x2 = self.layer2(x1)
        x3 = self.layer3(x2)
        y = F.interpolate(self.lat3(x3), size=x2.shape[-2:], mode="bilinear", align_corners=False) + x2
        y = F.interpolate(self.lat2(y), size=x1.shape[-2:], mode="bilinear", align_corners=False) + x1
        return self.post(y)


class Fusion(nn.Module):
    """T frames' BEV features (each in its own ego frame) → the μ/ν map in the newest ego frame."""

    def __init__(self, cfg: NetConfig):
        super().__init__()
        self.cfg = cfg
        k = cfg.temporal_kernel_cells
        self.temporal = nn.Sequential(*[TemporalBlock(cfg.bev_channels, k) for _ in range(cfg.frames - 1)])
        self.bev = BevEncoderDecoder(cfg)
        c1 = cfg.bev_encoder_channels[0]
        self.head = nn.Sequential(conv_bn_relu(c1, cfg.head_channels), nn.Conv2d(cfg.head_channels, 2, 1))

    def forward(self, frame_features: torch.Tensor, ego_from_frame: torch.Tensor) -> torch.Tensor:
        """frame_features (B,T,C,Y,X), oldest first; ego_from_frame (B,T,3) → μ/ν (B,2,Ym,Xm)."""
        cfg = self.cfg
        b, t, c, ny, nx = frame_features.shape
        warped = warp_frames(cfg, frame_features, ego_from_frame)
        x = warped.reshape(b, t, c, ny, nx).permute(0, 2, 1, 3, 4)
        x = self.temporal(x)[:, :, -1]
        return map_from_logits(cfg, self.head(self.bev(x)), ny, nx)


def warp_frames(cfg: NetConfig, frame_features: torch.Tensor, ego_from_frame: torch.Tensor) -> torch.Tensor:
    """Every frame's BEV features (B,T,C,Y,X) brought into the newest frame's ego grid by its pose
    (B,T,3): (B·T,C,Y,X), frames in the batch."""
    b, t, c, ny, nx = frame_features.shape
    grid = warp_grid(cfg, ego_from_frame.reshape(b * t, 3))
    return F.grid_sample(
        frame_features.reshape(b * t, c, ny, nx), grid, mode="bilinear", padding_mode="zeros", align_corners=False
    )


def map_from_logits(cfg: NetConfig, logits: torch.Tensor, ny: int, nx: int) -> torch.Tensor:
    """The head's logits on the (ny, nx) feature grid → μ/ν on the map grid, in [0, 1]."""
    if (cfg.map_ny, cfg.map_nx) != (ny, nx):
        logits = F.interpolate(logits, size=(cfg.map_ny, cfg.map_nx), mode="bilinear", align_corners=False)
    return torch.sigmoid(logits)


class WayFaster(nn.Module):
    """The whole network over a sequence; equal to FrameEncoder per frame followed by Fusion."""

    def __init__(self, cfg: NetConfig):
        super().__init__()
        self.cfg = cfg
        self.frame = FrameEncoder(cfg)
        self.fusion = Fusion(cfg)

    def forward(
        self,
        images: torch.Tensor,
        occupancy: torch.Tensor,
        intrinsics: torch.Tensor,
        ego_from_camera: torch.Tensor,
        ego_from_frame: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """images (B,T,3,H,W); occupancy (B,T,Z,Y,X); intrinsics (B,T,4);
        ego_from_camera (B,T,4,4), camera → that frame's own ego; ego_from_frame (B,T,3)
        → μ/ν (B,2,Y,X), depth logits (B,T,D,Hf,Wf)."""
        b, t = images.shape[:2]
        feats, depth = self.frame(
            images.flatten(0, 1), occupancy.flatten(0, 1), intrinsics.flatten(0, 1), ego_from_camera.flatten(0, 1)
        )
        feats = feats.reshape(b, t, *feats.shape[1:])
        return self.fusion(feats, ego_from_frame), depth.reshape(b, t, *depth.shape[1:])


def build(cfg: NetConfig, seed: int | None = 0) -> WayFaster:
    """A network with random initialization (ImageNet weights cannot be downloaded here)."""
    if seed is not None:
        torch.manual_seed(seed)
    net = WayFaster(cfg)
    # Random BN statistics make untrained outputs less degenerate than all-identity BN.
    g = torch.Generator().manual_seed(seed or 0)
    for m in net.modules():
        if isinstance(m, (nn.BatchNorm2d, nn.BatchNorm3d)):
            m.running_mean.copy_(torch.randn(m.num_features, generator=g) * 0.1)
            m.running_var.copy_(torch.rand(m.num_features, generator=g) * 0.5 + 0.75)
    return net


def parameter_count(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters() if p.requires_grad)
