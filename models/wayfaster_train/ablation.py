"""The paper's ablation variants as transformations of a model's inputs.

- ``vision-only``: no occupancy voxels and no history (the newest frame repeated at zero motion);
- ``voxel fusion``: occupancy, no history;
- ``voxel + temporal``: the full input.

:func:`ablate` works on NumPy feeds (evaluation with ONNX Runtime) and on torch batches
(training a separate ablation model with ``train --ablation``): both index the frame axis the
same way. Keys that carry no frame axis (paths, labels) pass through unchanged.
"""

from __future__ import annotations

VARIANTS = ("vision-only", "voxel fusion", "voxel + temporal")
# Inputs (and training targets) with a frame axis at position 1, oldest frame first.
PER_FRAME = ("images", "occupancy", "intrinsics", "ego_from_camera", "frame_keys", "depth_target")


def ablate(feeds: dict, variant: str) -> dict:
    """The inputs of one ablation variant: for all but the full input, every per-frame entry
    holds the newest frame, ``ego_from_frame`` is zero (no motion), and for ``vision-only`` the
    occupancy is zero. The full input is returned as it is."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown ablation variant {variant!r}; expected one of {', '.join(VARIANTS)}")
    if variant == "voxel + temporal":
        return feeds
    t = feeds["ego_from_frame"].shape[1]
    newest = [t - 1] * t
    out = dict(feeds)
    for k in PER_FRAME:
        if k in feeds:
            out[k] = feeds[k][:, newest]
    out["ego_from_frame"] = feeds["ego_from_frame"] * 0
    if variant == "vision-only":
        out["occupancy"] = out["occupancy"] * 0
    return out
