"""Network configurations: every size is a field with its unit in its name.

Two presets: ``paper`` (the paper's network) and ``lite`` (the same interfaces, small enough for
real time on two CPU cores). Configs round-trip through YAML and through the JSON that is stored
in every exported ONNX file's metadata (key ``wayfaster_config``).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class NetConfig:
    name: str
    # Model input image (RGB in [0, 1]); intrinsics are given at this resolution.
    image_width_px: int = 320
    image_height_px: int = 180
    # Frames per sequence, oldest first; the newest frame defines the ego frame.
    frames: int = 6
    # Voxel grid in the ego frame; cell i has its centre at min + (i + 0.5)·cell.
    x_min_m: float = -2.0
    x_max_m: float = 8.0
    y_min_m: float = -5.0
    y_max_m: float = 5.0
    xy_cell_m: float = 0.1
    z_min_m: float = -1.0
    z_max_m: float = 2.0
    z_cell_m: float = 0.2
    # The output map's cell (same x/y extent); when coarser voxels are used (lite), the head's
    # logits are upsampled bilinearly to this cell before the sigmoid.
    map_cell_m: float = 0.1
    # Depth bins: bin i is centred at depth_min_m + i·depth_cell_m.
    depth_min_m: float = 0.3
    depth_cell_m: float = 0.2
    depth_bins: int = 38
    # Image trunk: a ResNet of basic blocks (ResNet-34 up to layer3 = (3, 4, 6), (64, 128, 256)).
    trunk_stem_channels: int = 64
    trunk_blocks: tuple[int, int, int] = (3, 4, 6)
    trunk_channels: tuple[int, int, int] = (64, 128, 256)
    decoder_channels: int = 128
    context_channels: int = 64
    # Per-frame compression of (context voxels ⊕ occupancy voxels) to BEV features.
    bev_channels: int = 64
    compress_kernel_cells: int = 3
    # Temporal fusion: frames − 1 causal blocks with this spatial kernel.
    temporal_kernel_cells: int = 3
    # BEV encoder (ResNet-18 style, layer1..layer3) and decoder.
    bev_encoder_channels: tuple[int, int, int] = (64, 128, 256)
    bev_encoder_blocks: tuple[int, int, int] = (2, 2, 2)
    head_channels: int = 64
    # Training-time probability of zeroing the occupancy branch.
    occupancy_dropout_p: float = 0.3

    @property
    def nx(self) -> int:
        return round((self.x_max_m - self.x_min_m) / self.xy_cell_m)

    @property
    def ny(self) -> int:
        return round((self.y_max_m - self.y_min_m) / self.xy_cell_m)

    @property
    def map_nx(self) -> int:
        return round((self.x_max_m - self.x_min_m) / self.map_cell_m)

    @property
    def map_ny(self) -> int:
        return round((self.y_max_m - self.y_min_m) / self.map_cell_m)

    @property
    def nz(self) -> int:
        return round((self.z_max_m - self.z_min_m) / self.z_cell_m)

    @property
    def feature_height_px(self) -> int:
        return _stride8(self.image_height_px)

    @property
    def feature_width_px(self) -> int:
        return _stride8(self.image_width_px)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> "NetConfig":
        names = {f.name: f for f in dataclasses.fields(cls)}
        unknown = set(d) - set(names)
        if unknown:
            raise ValueError(f"unknown config fields: {sorted(unknown)}")
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        return cls(**kw)

    def to_yaml(self, path: Path) -> None:
        import yaml

        Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))

    @classmethod
    def from_yaml(cls, path: Path) -> "NetConfig":
        import yaml

        return cls.from_dict(yaml.safe_load(Path(path).read_text()))


def _conv_out(n: int) -> int:
    # A 3×3 (or 7×7 with padding 3) stride-2 convolution with "same" padding: ceil(n / 2).
    return (n + 1) // 2


def _stride8(n: int) -> int:
    # conv1 (stride 2), maxpool (stride 2), layer2 (stride 2).
    return _conv_out(_conv_out(_conv_out(n)))


PAPER = NetConfig(name="paper")

LITE = NetConfig(
    name="lite",
    image_width_px=160,
    image_height_px=90,
    xy_cell_m=0.2,
    z_cell_m=0.6,
    trunk_stem_channels=32,
    trunk_blocks=(1, 1, 1),
    trunk_channels=(32, 64, 128),
    decoder_channels=64,
    context_channels=16,
    bev_channels=32,
    compress_kernel_cells=1,
    temporal_kernel_cells=1,
    bev_encoder_channels=(32, 64, 96),
    bev_encoder_blocks=(1, 1, 1),
    head_channels=32,
)

# A tiny network for the committed parity fixture: same structure, small everything.
TINY = NetConfig(
    name="tiny",
    image_width_px=64,
    image_height_px=36,
    frames=3,
    x_min_m=-2.0,
    x_max_m=6.0,
    y_min_m=-4.0,
    y_max_m=4.0,
    xy_cell_m=0.4,
    map_cell_m=0.4,
    z_min_m=-1.0,
    z_max_m=2.0,
    z_cell_m=0.6,
    depth_bins=20,
    depth_cell_m=0.4,
    trunk_stem_channels=8,
    trunk_blocks=(1, 1, 1),
    trunk_channels=(8, 16, 16),
    decoder_channels=16,
    context_channels=8,
    bev_channels=8,
    bev_encoder_channels=(8, 16, 16),
    bev_encoder_blocks=(1, 1, 1),
    head_channels=8,
)

PRESETS = {c.name: c for c in (PAPER, LITE, TINY)}


def preset(name: str) -> NetConfig:
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown config {name!r}; presets: {sorted(PRESETS)}") from None
