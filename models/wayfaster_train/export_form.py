"""The network as it is exported: the same function on the same weights, written with the
operators that ONNX Runtime's CPU execution provider runs fast.

The training model (``model.py``) is unchanged; these modules wrap its layers and are what
``export.py`` traces. Three rewrites, each measured with ``models/scripts/ort_profile.py``:

- **Temporal blocks as 2-D convolutions.** ORT runs a ``Conv`` with a 3-D kernel through a
  generic im2col path and never in its blocked (NCHWc) layout; a causal ``(2, k, k)`` kernel
  without temporal padding is the sum of two ``k × k`` kernels on consecutive frames, so it is
  one 2-D convolution over the frame pairs' channels concatenated, with frames in the batch.
- **The compressor as two convolutions**, one over the context voxels and one over the
  occupancy, added: the concatenation had ``C·Z + Z`` channels (975 for ``paper``), and ORT
  moves a convolution into its blocked layout only when its input channels divide into the
  block (16 with AVX-512; the voxels' ``C·Z`` do, padded with zero weights where not; the
  occupancy is padded so that both together fill whole blocks as well). For int8,
  ``quantize.equalize_voxels`` joins them again (976 channels for ``paper``: int8 too runs an
  unaligned convolution slower, 88 ms against 46 ms for 975 against 976).
- **The lift-splat as gathers** in the frame and whole-network files: ORT's 5-D ``GridSample`` is a generic
  per-element loop (60 % of the whole pass for ``paper``). Trilinear sampling of
  ``softmax(depth) ⊗ context`` factors into 4 image corners, each a row gather of channel-last
  context weighted by its two depth bins' probabilities, as ``nav::perceive::splat`` does.
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

from .config import NetConfig
from .model import FrameEncoder, Fusion, TemporalBlock, WayFaster, map_from_logits, splat_grid, warp_frames

# ORT's NCHWc block with AVX-512 (8 with AVX2, which divides it).
CHANNEL_BLOCK = 16


def _bn(x: torch.Tensor, bn: nn.Module) -> torch.Tensor:
    """An eval-mode BatchNorm{2,3}d applied to a tensor of any rank (channels at dim 1)."""
    return F.batch_norm(x, bn.running_mean, bn.running_var, bn.weight, bn.bias, False, 0.0, bn.eps)


class TemporalBlock2d(nn.Module):
    """:class:`model.TemporalBlock` on (B·T, C, Y, X) with frames in the batch (B = 1)."""

    def __init__(self, block: TemporalBlock):
        super().__init__()
        conv = block.causal[0]
        w = conv.weight  # (h, C, 2, k, k): [:, :, 0] on the older frame, [:, :, 1] on the newer.
        self.causal_weight = nn.Parameter(torch.cat([w[:, :, 0], w[:, :, 1]], dim=1).detach().clone())
        self.pad = conv.padding[1]
        self.causal_bn = block.causal[1]
        self.point_weight = nn.Parameter(block.point[0].weight.detach()[:, :, 0, 0, 0].clone()[..., None, None])
        self.point_bn = block.point[1]
        self.pool_weight = nn.Parameter(block.pool[0].weight.detach()[:, :, 0, 0, 0].clone()[..., None, None])
        self.merge_weight = nn.Parameter(block.merge[0].weight.detach()[:, :, 0, 0, 0].clone()[..., None, None])
        self.merge_bn = block.merge[1]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (T, C, Y, X), oldest first → (T − 1, C, Y, X)."""
        older, newer = x[:-1], x[1:]
        a = F.relu(_bn(F.conv2d(torch.cat([older, newer], dim=1), self.causal_weight, padding=self.pad), self.causal_bn))
        b = F.relu(_bn(F.conv2d(newer, self.point_weight), self.point_bn))
        g = F.relu(F.conv2d(x.mean(dim=(0, 2, 3), keepdim=True), self.pool_weight)).expand_as(b)
        return F.relu(newer + _bn(F.conv2d(torch.cat([a, b, g], dim=1), self.merge_weight), self.merge_bn))


class Fusion2d(nn.Module):
    """:class:`model.Fusion` with 2-D temporal blocks; batch 1 (the contract's)."""

    def __init__(self, fusion: Fusion):
        super().__init__()
        self.cfg = fusion.cfg
        self.temporal = nn.Sequential(*[TemporalBlock2d(b) for b in fusion.temporal])
        self.bev = fusion.bev
        self.head = fusion.head

    def forward(self, frame_features: torch.Tensor, ego_from_frame: torch.Tensor) -> torch.Tensor:
        ny, nx = frame_features.shape[-2:]
        x = warp_frames(self.cfg, frame_features, ego_from_frame)
        return map_from_logits(self.cfg, self.head(self.bev(self.temporal(x))), ny, nx)


def padded_channels(n: int) -> int:
    return -(-n // CHANNEL_BLOCK) * CHANNEL_BLOCK


def _corners(i: torch.Tensor, n: int) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """The two linear-interpolation corners of continuous index ``i`` on ``0..n``: (index
    clamped into range, weight that is 0 where the corner is outside)."""
    i0 = torch.floor(i)
    w1 = i - i0
    out = []
    for k, w in ((i0, 1.0 - w1), (i0 + 1.0, w1)):
        inside = (k >= 0) & (k <= n - 1)
        out.append((k.clamp(0, n - 1).to(torch.int64), torch.where(inside, w, torch.zeros_like(w))))
    return out


def splat_gather(cfg: NetConfig, centres: torch.Tensor, depth_logits: torch.Tensor, context: torch.Tensor,
                 intrinsics: torch.Tensor, ego_from_camera: torch.Tensor) -> torch.Tensor:
    """:meth:`model.FrameEncoder.splat` (5-D ``grid_sample``, align_corners=False, zeros
    outside) by gathers: (B, C·Z, Y, X), channel index c·Z + z."""
    b, nd, hf, wf = depth_logits.shape
    nc = context.shape[1]
    hw = hf * wf
    grid = splat_grid(cfg, centres, intrinsics, ego_from_camera).reshape(b, -1, 3)
    # Normalized coordinates back to continuous indices (align_corners=False).
    fu = ((grid[..., 0] + 1.0) * wf - 1.0) * 0.5
    fv = ((grid[..., 1] + 1.0) * hf - 1.0) * 0.5
    fd = ((grid[..., 2] + 1.0) * nd - 1.0) * 0.5
    prob = depth_logits.softmax(dim=1).reshape(b * nd * hw)
    ctx = context.reshape(b, nc, hw).transpose(1, 2).reshape(b * hw, nc)
    base = torch.arange(b, dtype=torch.int64).view(b, 1)
    out = None
    cd = _corners(fd, nd)
    for iv, wv in _corners(fv, hf):
        for iu, wu in _corners(fu, wf):
            pix = iv * wf + iu
            a = wv * wu * sum(wd * prob[(base * nd + idx) * hw + pix] for idx, wd in cd)
            term = ctx[(base * hw + pix).reshape(-1)].reshape(b, -1, nc) * a.unsqueeze(-1)
            out = term if out is None else out + term
    out = out.reshape(b, cfg.nz, cfg.ny, cfg.nx, nc).permute(0, 4, 1, 2, 3)
    return out.reshape(b, nc * cfg.nz, cfg.ny, cfg.nx)


class FrameEncoderExport(nn.Module):
    """:class:`model.FrameEncoder` with the splat by gathers and the compressor split in two:
    one convolution over the context voxels (padded to the channel block) and one over the
    occupancy, added, with the BatchNorm folded into them."""

    def __init__(self, frame: FrameEncoder):
        super().__init__()
        self.cfg = frame.cfg
        self.image = frame.image
        self.register_buffer("centres", frame.centres.clone(), persistent=False)
        conv, bn = frame.compress[0], frame.compress[1]
        scale = (bn.weight / torch.sqrt(bn.running_var + bn.eps)).detach()
        w = conv.weight.detach() * scale.view(-1, 1, 1, 1)
        nz = self.cfg.nz
        wv, wo = w[:, :-nz], w[:, -nz:]
        self.pad_channels = padded_channels(wv.shape[1]) - wv.shape[1]
        if self.pad_channels:
            wv = torch.cat([wv, wv.new_zeros(wv.shape[0], self.pad_channels, *wv.shape[2:])], dim=1)
        # The occupancy padded so that voxels ⊕ occupancy fill whole blocks too (int8 joins them).
        self.pad_occupancy = padded_channels(wv.shape[1] + nz) - wv.shape[1] - nz
        if self.pad_occupancy:
            wo = torch.cat([wo, wo.new_zeros(wo.shape[0], self.pad_occupancy, *wo.shape[2:])], dim=1)
        self.compress_voxel_weight = nn.Parameter(wv.clone())
        self.compress_occupancy_weight = nn.Parameter(wo.clone())
        self.compress_bias = nn.Parameter((bn.bias - bn.running_mean * scale).detach().clone())
        self.compress_padding = conv.padding

    def lift(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.image(image)

    def splat(self, depth_logits, context, intrinsics, ego_from_camera) -> torch.Tensor:
        return splat_gather(self.cfg, self.centres, depth_logits, context, intrinsics, ego_from_camera)

    def compress_voxels(self, voxels: torch.Tensor, occupancy: torch.Tensor) -> torch.Tensor:
        if self.pad_channels:
            b, _, ny, nx = voxels.shape
            voxels = torch.cat([voxels, voxels.new_zeros(b, self.pad_channels, ny, nx)], dim=1)
        if self.pad_occupancy:
            b, _, ny, nx = occupancy.shape
            occupancy = torch.cat([occupancy, occupancy.new_zeros(b, self.pad_occupancy, ny, nx)], dim=1)
        p = self.compress_padding
        x = F.conv2d(voxels, self.compress_voxel_weight, self.compress_bias, padding=p)
        return F.relu(x + F.conv2d(occupancy, self.compress_occupancy_weight, padding=p))

    def forward(self, image, occupancy, intrinsics, ego_from_camera):
        depth_logits, context = self.lift(image)
        vox = self.splat(depth_logits, context, intrinsics, ego_from_camera)
        return self.compress_voxels(vox, occupancy), depth_logits


class WayFasterExport(nn.Module):
    """:class:`model.WayFaster` over a sequence, in the export form (B = 1)."""

    def __init__(self, net: WayFaster):
        super().__init__()
        self.frame = FrameEncoderExport(net.frame)
        self.fusion = Fusion2d(net.fusion)

    def forward(self, images, occupancy, intrinsics, ego_from_camera, ego_from_frame):
        b, t = images.shape[:2]
        feats, depth = self.frame(
            images.flatten(0, 1), occupancy.flatten(0, 1), intrinsics.flatten(0, 1), ego_from_camera.flatten(0, 1)
        )
        feats = feats.reshape(b, t, *feats.shape[1:])
        return self.fusion(feats, ego_from_frame), depth.reshape(b, t, *depth.shape[1:])


def export_form(net: WayFaster) -> WayFasterExport:
    """The export form of a network (a copy, in eval mode; ``.frame`` and ``.fusion`` are its
    parts)."""
    return WayFasterExport(copy.deepcopy(net).eval())


def training_tensors(inits: dict, net: WayFaster) -> dict:
    """The initializers of an export-form file under the training model's names and shapes
    (for ``unfuse.load_onnx``); a file of the earlier export (the training model traced as it
    is) passes through unchanged. ``inits`` maps names to numpy arrays."""
    import numpy as np

    out = {}
    cin = net.frame.compress[0].in_channels
    voxel_weight = occupancy_weight = None
    for name, v in inits.items():
        stem, _, leaf = name.rpartition(".")
        bias = leaf.endswith("_bias")
        base = leaf.removesuffix("_bias")
        if name.startswith("fusion.temporal.") and base in ("causal_weight", "point_weight", "pool_weight", "merge_weight"):
            if not bias:
                if base == "causal_weight":
                    c = v.shape[1] // 2
                    v = np.stack([v[:, :c], v[:, c:]], axis=2)
                else:
                    v = v[:, :, None]
            key = f"{stem}.{base.removesuffix('_weight')}.0.weight" + ("_bias" if bias else "")
            out[key] = v
        elif name == "frame.compress_voxel_weight":
            voxel_weight = v[:, : cin - net.cfg.nz]
        elif name == "frame.compress_occupancy_weight":
            occupancy_weight = v[:, : net.cfg.nz]
        elif name == "frame.compress_bias":
            out["frame.compress.0.weight_bias"] = v
        else:
            out[name] = v
    if voxel_weight is not None and occupancy_weight is not None:
        out["frame.compress.0.weight"] = np.concatenate([voxel_weight, occupancy_weight], axis=1)
    return out
