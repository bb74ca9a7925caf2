"""Training samples from labelled recordings, as the paper defines them.

A sample at step k holds the observations o_{k−N+1:k} (RGB images, depth), their intrinsics K and
extrinsics T (camera → the newest ego frame: gravity-aligned, with the yaw of the newest frame),
and the driven path (x, trav) of length 2M around step k, expressed in the newest ego frame.

The network (``model.py``) takes T in two factors, and the sample carries both them and their
product: ``ego_from_camera`` (camera → that frame's own ego, i.e. level(roll, pitch) · cam2base)
and ``ego_from_frame`` (x, y, yaw of that frame's ego in the newest ego frame). Occupancy voxels
are built from each frame's depth in that frame's own ego, with the convention of
nav::perceive::voxels (cell i holds [min + i·cell, min + (i+1)·cell)).

Two readers produce :class:`Recording` objects:

- :func:`read_mcap`: our labelled MCAP recordings (``wayfaster sim record`` then
  ``wayfaster label``), through the official Python ``mcap`` and ``mcap-protobuf-support``
  packages;
- :func:`read_wayfaster_folder`: the original WayFASTER layout (``rosbags.csv`` listing folders,
  each with ``states.csv`` and ``images.csv``; depth as 16-bit PNG in millimetres).

Bad input never stops the whole dataset: a recording without labels, or a frame that does not
decode, is reported by name (``DatasetReport.problems``, also printed to stderr) and left out.
The split is by recording.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from .config import NetConfig

# ---------------------------------------------------------------------------------------------
# The sample specification
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SampleSpec:
    """What one training sample looks like: the network's config (image size, frames, the voxel
    grid, depth bins; its fields read through as attributes) plus the sampling of the sequence
    and of the path."""

    net: NetConfig
    frame_dt_s: float = 0.5
    # The path: 2M states at path_dt_s, from step k − M + 1 to step k + M.
    path_dt_s: float = 0.1
    path_half_steps: int = 150
    # A frame is used for a wanted time only when it lies this close to it.
    frame_tolerance_s: float = 0.2
    # States further apart than this are a gap: path points inside a gap are masked.
    state_gap_s: float = 0.6
    # Where a stall's label lies (see :func:`label_positions`). "contact" puts a state whose μ is
    # below stall_mu (below every ground's; the robot is pushing into an obstacle) at the point
    # it pushes against, contact_reach_m from its centre; "body" keeps every label at the
    # robot's own position, as the paper defines the path. The motion that tells which way
    # the robot is blocked is measured over ±contact_window_s.
    stall_label: str = "contact"
    stall_mu: float = 0.15
    contact_reach_m: float = 0.4
    contact_window_s: float = 0.5

    def __getattr__(self, name: str):
        # Only called for names the spec itself lacks: the network's sizes and grid.
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.net, name)

    @property
    def path_points(self) -> int:
        return 2 * self.path_half_steps

    # The output map's grid: the network's map_cell_m where it has one (the map may be finer
    # than the voxels), else the voxel grid's cell.
    @property
    def map_cell(self) -> float:
        return float(getattr(self.net, "map_cell_m", self.net.xy_cell_m))

    @property
    def map_shape(self) -> tuple[int, int]:
        c = self.map_cell
        return round((self.y_max_m - self.y_min_m) / c), round((self.x_max_m - self.x_min_m) / c)

    @classmethod
    def from_net_config(cls, cfg: NetConfig, **overrides) -> "SampleSpec":
        """The spec for a network config."""
        return cls(cfg, **overrides)


class DatasetError(Exception):
    """A dataset that cannot be used at all (no usable recording, or a bad root)."""


# ---------------------------------------------------------------------------------------------
# Geometry (numpy, float64)
# ---------------------------------------------------------------------------------------------


def wrap_angle(a):
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def homogeneous(r: np.ndarray, t) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = t
    return m


def quat_xyzw_to_matrix(q) -> np.ndarray:
    """The rotation matrix of a quaternion given as (x, y, z, w), the one order of the repository
    (ROS, Foxglove, nav's rigid_from_xyzw); it is normalised first."""
    x, y, z, w = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError(f"quaternion {list(q)} has no direction")
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_rpy(r: np.ndarray) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw) of R = Rz(yaw)·Ry(pitch)·Rx(roll)."""
    pitch = math.asin(max(-1.0, min(1.0, -r[2, 0])))
    roll = math.atan2(r[2, 1], r[2, 2])
    yaw = math.atan2(r[1, 0], r[0, 0])
    return roll, pitch, yaw


def level_from_body(roll: float, pitch: float) -> np.ndarray:
    """The gravity-aligned frame from the body frame (nav::perceive::camera::level_from_body)."""
    return rot_y(pitch) @ rot_x(roll)


def scale_intrinsics(k: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """K of the same camera after resizing by (sx, sy); pixel centres at integers (nav's rule)."""
    k = np.asarray(k, dtype=np.float64).copy()
    k[0, 0] *= sx
    k[1, 1] *= sy
    k[0, 1] *= sx
    k[0, 2] = (k[0, 2] + 0.5) * sx - 0.5
    k[1, 2] = (k[1, 2] + 0.5) * sy - 0.5
    return k


def occupancy_from_depth(depth_m: np.ndarray, k: np.ndarray, ego_from_camera: np.ndarray, spec: SampleSpec) -> np.ndarray:
    """Binary occupancy voxels (Z, Y, X) of a depth image, as nav::perceive::voxels builds them."""
    h, w = depth_m.shape
    occ = np.zeros((spec.nz, spec.ny, spec.nx), dtype=np.float32)
    v, u = np.nonzero(np.isfinite(depth_m) & (depth_m > 0))
    if v.size == 0:
        return occ
    z = depth_m[v, u].astype(np.float64)
    x = (u - k[0, 2]) / k[0, 0] * z
    y = (v - k[1, 2]) / k[1, 1] * z
    p = np.stack([x, y, z], axis=1) @ ego_from_camera[:3, :3].T + ego_from_camera[:3, 3]
    ix = np.floor((p[:, 0] - spec.x_min_m) / spec.xy_cell_m).astype(np.int64)
    iy = np.floor((p[:, 1] - spec.y_min_m) / spec.xy_cell_m).astype(np.int64)
    iz = np.floor((p[:, 2] - spec.z_min_m) / spec.z_cell_m).astype(np.int64)
    ok = (ix >= 0) & (ix < spec.nx) & (iy >= 0) & (iy < spec.ny) & (iz >= 0) & (iz < spec.nz)
    occ[iz[ok], iy[ok], ix[ok]] = 1.0
    return occ


def depth_bin_targets(depth_m: np.ndarray, spec: SampleSpec) -> np.ndarray:
    """Depth-bin classes at the feature resolution: nearest resize, bin = round((d − d0)/Δ);
    −1 where the depth is invalid or outside the bins."""
    h, w = depth_m.shape
    hf, wf = spec.feature_height_px, spec.feature_width_px
    rows = np.minimum(((np.arange(hf) + 0.5) * h / hf).astype(np.int64), h - 1)
    cols = np.minimum(((np.arange(wf) + 0.5) * w / wf).astype(np.int64), w - 1)
    d = depth_m[rows[:, None], cols[None, :]].astype(np.float64)
    with np.errstate(invalid="ignore"):
        b = np.round((d - spec.depth_min_m) / spec.depth_cell_m)
    ok = np.isfinite(d) & (d > 0) & (b >= 0) & (b < spec.depth_bins)
    return np.where(ok, b, -1).astype(np.int64)


def resize_rgb(rgb: np.ndarray, width: int, height: int) -> np.ndarray:
    """RGB uint8 (H, W, 3) → float32 in [0, 1] at (height, width), as nav::perceive::learned
    resizes: a box filter for integer factors, nearest (at pixel centres) otherwise."""
    h, w = rgb.shape[:2]
    if w % width == 0 and h % height == 0:
        fx, fy = w // width, h // height
        a = rgb.astype(np.float32).reshape(height, fy, width, fx, 3).sum(axis=(1, 3))
        return a * (1.0 / (255.0 * fx * fy))
    rows = np.minimum(((np.arange(height) + 0.5) * h / height).astype(np.int64), h - 1)
    cols = np.minimum(((np.arange(width) + 0.5) * w / width).astype(np.int64), w - 1)
    return rgb[rows[:, None], cols[None, :]].astype(np.float32) / 255.0


# ---------------------------------------------------------------------------------------------
# Recordings
# ---------------------------------------------------------------------------------------------


@dataclass
class Frame:
    """One camera frame: time, intrinsics at its native resolution, camera → base, and a loader
    returning (RGB uint8 H×W×3, depth in metres H×W float32, 0 = invalid)."""

    t_s: float
    k: np.ndarray
    base_from_camera: np.ndarray
    load: Callable[[], tuple[np.ndarray, np.ndarray]]
    name: str


@dataclass
class Recording:
    """A labelled drive. States are the labeller's: time, planar pose (world), μ, ν; plus roll
    and pitch from the IMU. ``truth`` (sim only) maps a time to the true (2, Y, X) map;
    ``truth_traction`` (sim only) is the sim's true (t_s, μ, ν) under the robot, from
    ``/truth/state``, which names the ground class it drove on (see ``terrain.py``)."""

    name: str
    t_s: np.ndarray
    xy_m: np.ndarray
    yaw_rad: np.ndarray
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    mu: np.ndarray
    nu: np.ndarray
    frames: list[Frame]
    truth: Callable[[float, np.ndarray, SampleSpec], np.ndarray | None] | None = None
    problems: list[str] = field(default_factory=list)
    truth_traction: np.ndarray | None = None

    def pose_at(self, t: float) -> tuple[float, float, float, float, float]:
        """(x, y, yaw, roll, pitch) interpolated at time t (clamped to the track)."""
        yaw = np.unwrap(self.yaw_rad)
        return (
            float(np.interp(t, self.t_s, self.xy_m[:, 0])),
            float(np.interp(t, self.t_s, self.xy_m[:, 1])),
            float(wrap_angle(np.interp(t, self.t_s, yaw))),
            float(np.interp(t, self.t_s, self.roll_rad)),
            float(np.interp(t, self.t_s, self.pitch_rad)),
        )


@dataclass
class DatasetReport:
    recordings: list[Recording]
    problems: list[str]


def _warn(problems: list[str], msg: str) -> None:
    problems.append(msg)
    print(f"[dataset] {msg}", file=sys.stderr)


# ----- the original WayFASTER layout ---------------------------------------------------------

_FLOAT = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|nan|inf", re.IGNORECASE)


def parse_array(text: str, n: int, what: str) -> np.ndarray:
    """Parses "[1 2 3]", "[[...]]" or "1,2,3" into n floats; raises ValueError naming ``what``."""
    vals = [float(v) for v in _FLOAT.findall(text or "")]
    if len(vals) != n:
        raise ValueError(f"{what}: expected {n} numbers, got {len(vals)} in {text!r}")
    return np.array(vals, dtype=np.float64)


def _seconds(v: float) -> float:
    # Timestamps may be seconds or nanoseconds.
    return v * 1e-9 if abs(v) > 1e12 else v


def _load_png_pair(rgb_path: Path, depth_path: Path) -> tuple[np.ndarray, np.ndarray]:
    from PIL import Image

    with Image.open(rgb_path) as im:
        rgb = np.asarray(im.convert("RGB"))
    with Image.open(depth_path) as im:
        d = np.asarray(im)
    if d.ndim != 2:
        raise ValueError(f"{depth_path}: depth must be a single-channel 16-bit PNG, got shape {d.shape}")
    return rgb, d.astype(np.float32) * 1e-3


def _check_image(path: Path) -> None:
    from PIL import Image

    if not path.is_file():
        raise ValueError(f"{path}: missing")
    with Image.open(path) as im:
        im.verify()


def _dict_rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return [{(k or "").strip().lower(): (v or "") for k, v in r.items()} for r in rows]


def _col(row: dict, *names: str) -> str:
    for n in names:
        if n in row:
            return row[n]
    raise KeyError(f"none of the columns {names} (have {sorted(row)})")


def read_wayfaster_folder(folder: Path, problems: list[str]) -> Recording | None:
    """One recording folder of the original layout; None (with a message) when unusable."""
    folder = Path(folder)
    name = folder.name
    states_csv, images_csv = folder / "states.csv", folder / "images.csv"
    for p in (states_csv, images_csv):
        if not p.is_file():
            _warn(problems, f"recording {name}: {p.name} is missing; recording skipped")
            return None
    t, xy, yaw, roll, pitch, mu, nu = [], [], [], [], [], [], []
    bad_rows = 0
    for i, row in enumerate(_dict_rows(states_csv), start=2):
        try:
            ts = _seconds(float(_col(row, "timestamp", "time", "stamp")))
            pos = parse_array(_col(row, "position"), 3, f"{states_csv}:{i} position")
            # The original layout stores the quaternion as [w x y z]; reordered here, once.
            qw, qx, qy, qz = parse_array(_col(row, "quaternion", "orientation"), 4, f"{states_csv}:{i} quaternion")
            trav_text = row.get("traversability", "")
            trav = parse_array(trav_text, 2, f"{states_csv}:{i} traversability") if trav_text.strip() else np.full(2, np.nan)
            r, p_, y_ = matrix_to_rpy(quat_xyzw_to_matrix((qx, qy, qz, qw)))
        except (ValueError, KeyError) as e:
            bad_rows += 1
            if bad_rows <= 3:
                _warn(problems, f"recording {name}: {e}; row skipped")
            continue
        t.append(ts), xy.append(pos[:2]), yaw.append(y_), roll.append(r), pitch.append(p_)
        mu.append(trav[0]), nu.append(trav[1])
    if bad_rows > 3:
        _warn(problems, f"recording {name}: {bad_rows} bad rows in states.csv in all")
    mu_a, nu_a = np.array(mu), np.array(nu)
    if len(t) < 2 or not np.isfinite(mu_a).any():
        _warn(problems, f"recording {name}: no traversability labels in states.csv; recording skipped")
        return None
    frames: list[Frame] = []
    for i, row in enumerate(_dict_rows(images_csv), start=2):
        try:
            ts = _seconds(float(_col(row, "timestamp", "time", "stamp")))
            rgb_p = folder / _col(row, "image", "image_path", "rgb", "color").strip()
            dep_p = folder / _col(row, "depth", "depth_path").strip()
            k = parse_array(_col(row, "intrinsics", "k", "camera_matrix"), 9, f"{images_csv}:{i} intrinsics").reshape(3, 3)
            c2b = parse_array(_col(row, "cam2base", "extrinsics"), 16, f"{images_csv}:{i} cam2base").reshape(4, 4)
            _check_image(rgb_p)
            _check_image(dep_p)
        except Exception as e:  # noqa: BLE001 - any decode failure of one frame skips that frame only
            _warn(problems, f"recording {name}: frame at {images_csv.name}:{i} is corrupt ({e}); frame skipped")
            continue
        frames.append(
            Frame(ts, k, c2b, (lambda a=rgb_p, b=dep_p: _load_png_pair(a, b)), f"{name}:{rgb_p.name}")
        )
    if not frames:
        _warn(problems, f"recording {name}: no usable frames; recording skipped")
        return None
    order = np.argsort(t)
    arr = lambda v: np.asarray(v, dtype=np.float64)[order]  # noqa: E731
    frames.sort(key=lambda f: f.t_s)
    return Recording(
        name, arr(t), np.asarray(xy)[order], arr(yaw), arr(roll), arr(pitch), arr(mu), arr(nu), frames
    )


def read_wayfaster_layout(root: Path, problems: list[str]) -> list[Recording]:
    """Every folder listed in ``root/rosbags.csv``."""
    root = Path(root)
    listing = root / "rosbags.csv"
    folders: list[Path] = []
    with open(listing, newline="") as f:
        for i, row in enumerate(csv.reader(f), start=1):
            if not row or not row[0].strip() or row[0].strip().startswith("#"):
                continue
            p = Path(row[0].strip())
            p = p if p.is_absolute() else root / p
            if not p.is_dir():
                if i == 1:
                    continue  # a header line
                _warn(problems, f"{listing}:{i}: folder {p} does not exist; skipped")
                continue
            folders.append(p)
    recs = []
    for p in folders:
        r = read_wayfaster_folder(p, problems)
        if r is not None:
            recs.append(r)
    return recs


# ----- our MCAP recordings -------------------------------------------------------------------

# Topics of `wayfaster sim record` (server/src/schemas) and `wayfaster label`.
TOPIC_COLOR = "/raw/camera/color"
TOPIC_DEPTH = "/raw/camera/depth"
TOPIC_CALIBRATION = "/raw/camera/calibration"
TOPIC_EXTRINSIC = "/raw/camera/extrinsic"
TOPIC_IMU = "/raw/imu"
TOPIC_TRUTH_STATE = "/truth/state"
TOPIC_TRUTH_BEV = "/truth/bev"
# The labeller's channel; the first topic present of these is used.
LABEL_TOPICS = ("/labels/traction", "/labels", "/rhe/labels")


def _raw_image(msg) -> np.ndarray:
    """A foxglove.RawImage as an array: rgb8/bgr8/rgba8/bgra8 → H×W×3 uint8; 16UC1/mono16 →
    H×W depth in metres (from mm); 32FC1 → H×W metres."""
    w, h, enc = int(msg.width), int(msg.height), msg.encoding.lower()
    data = bytes(msg.data)
    chans = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "16uc1": 1, "mono16": 1, "32fc1": 1, "mono8": 1}
    dtypes = {"16uc1": "<u2", "mono16": "<u2", "32fc1": "<f4"}
    if enc not in chans:
        raise ValueError(f"unknown image encoding {msg.encoding!r}")
    c, dt = chans[enc], np.dtype(dtypes.get(enc, "u1"))
    row = w * c * dt.itemsize
    step = int(msg.step) or row
    if w <= 0 or h <= 0 or step < row or len(data) < step * (h - 1) + row:
        raise ValueError(f"{w}×{h} {msg.encoding} image with step {step} needs {step * h} bytes, has {len(data)}")
    buf = np.frombuffer(data[: step * h].ljust(step * h, b"\0"), dtype=np.uint8).reshape(h, step)[:, :row]
    img = np.ascontiguousarray(buf).view(dt).reshape(h, w, c)
    if enc in ("16uc1", "mono16"):
        return img[..., 0].astype(np.float32) * 1e-3
    if enc == "32fc1":
        return img[..., 0].astype(np.float32)
    if enc == "mono8":
        return np.repeat(img, 3, axis=2)
    if enc.startswith("bgr"):
        img = img[..., [2, 1, 0]]
    return np.ascontiguousarray(img[..., :3])


def _frame_transform_matrix(msg) -> tuple[np.ndarray, str, str]:
    t, q = msg.translation, msg.rotation
    m = homogeneous(quat_xyzw_to_matrix((q.x, q.y, q.z, q.w)), (t.x, t.y, t.z))
    return m, msg.parent_frame_id, msg.child_frame_id


def _json_pose(v: dict) -> tuple[float, float, float]:
    """(x, y, yaw) from a JSON message: ``pose: {x_m, y_m, yaw_rad}`` (or ``east_m``/``north_m``),
    nested or flat."""
    p = v["pose"] if isinstance(v.get("pose"), dict) else v
    x = p["x_m"] if "x_m" in p else p["east_m"]
    y = p["y_m"] if "y_m" in p else p["north_m"]
    return float(x), float(y), float(p["yaw_rad"])


def _json_label(v: dict, log_time_ns: int) -> tuple[float, float, float, float, float, float]:
    """(t_s, x, y, yaw, μ, ν) of one labels message; μ, ν are NaN where the step is not ok."""
    if "t_ns" in v:
        t = float(v["t_ns"]) * 1e-9
    elif "t_s" in v:
        t = float(v["t_s"])
    else:
        t = log_time_ns * 1e-9
    x, y, yaw = _json_pose(v)
    tr = v["traction"] if isinstance(v.get("traction"), dict) else v
    ok = v.get("ok", True) is not False
    mu = float(tr["mu"]) if ok and tr.get("mu") is not None else math.nan
    nu = float(tr["nu"]) if ok and tr.get("nu") is not None else math.nan
    return t, x, y, yaw, mu, nu


def _grid_sampler(msg) -> tuple[str, np.ndarray, np.ndarray]:
    """A foxglove.Grid with float32 fields mu and nu → (frame, origin (x, y, yaw), (2, rows, cols))."""
    cols, cell = int(msg.column_count), msg.cell_size
    stride, cstride = int(msg.row_stride), int(msg.cell_stride)
    data = bytes(msg.data)
    rows = len(data) // stride if stride else 0
    offs = {f.name: int(f.offset) for f in msg.fields}
    if "mu" not in offs or "nu" not in offs or rows == 0:
        raise ValueError(f"grid needs float32 fields mu and nu (has {sorted(offs)}, {rows} rows)")
    raw = np.frombuffer(data[: rows * stride], dtype=np.uint8).reshape(rows, stride)
    out = np.empty((2, rows, cols), dtype=np.float32)
    for ci, key in enumerate(("mu", "nu")):
        idx = np.arange(cols) * cstride + offs[key]
        b = np.stack([raw[:, idx + j] for j in range(4)], axis=-1)
        out[ci] = np.ascontiguousarray(b).view("<f4")[..., 0]
    o, q = msg.pose.position, msg.pose.orientation
    yaw = matrix_to_rpy(quat_xyzw_to_matrix((q.x, q.y, q.z, q.w)))[2] if (q.w or q.x or q.y or q.z) else 0.0
    return msg.frame_id, np.array([o.x, o.y, yaw, cell.x, cell.y]), out


def _sample_grid(values: np.ndarray, origin: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Bilinear lookup (cell centres, edge cells hold to the edge) of a (2, R, C) grid at points
    (N, 2) given in the grid's frame; NaN outside."""
    ox, oy, yaw, cx, cy = origin
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = pts[:, 0] - ox, pts[:, 1] - oy
    gx, gy = (c * dx + s * dy) / cx, (-s * dx + c * dy) / cy
    rows, cols = values.shape[1:]
    inside = (gx >= 0) & (gx <= cols) & (gy >= 0) & (gy <= rows)
    fx = np.clip(gx - 0.5, 0, cols - 1)
    fy = np.clip(gy - 0.5, 0, rows - 1)
    x0, y0 = np.floor(fx).astype(int), np.floor(fy).astype(int)
    x1, y1 = np.minimum(x0 + 1, cols - 1), np.minimum(y0 + 1, rows - 1)
    ax, ay = fx - x0, fy - y0
    v = (
        values[:, y0, x0] * (1 - ax) * (1 - ay)
        + values[:, y0, x1] * ax * (1 - ay)
        + values[:, y1, x0] * (1 - ax) * ay
        + values[:, y1, x1] * ax * ay
    )
    return np.where(inside[None], v, np.nan)


def read_mcap(path: Path, problems: list[str], keep_dt_s: float = 0.5, label_source: str = "rhe") -> Recording | None:
    """A labelled MCAP recording; frames are kept about every ``keep_dt_s`` (the 2 Hz rate of
    the paper's dataset) and held in memory. None (with a message) when unusable.

    ``label_source="truth"`` takes the labels from the sim's ``/truth/state`` (true pose, μ, ν)
    instead of the labeller's channel: an oracle for checking the pipeline, not self-supervision.
    """
    from mcap.reader import NonSeekingReader
    from mcap_protobuf.decoder import DecoderFactory

    path = Path(path)
    name = path.name
    factory = DecoderFactory()
    decoders: dict[int, Callable] = {}
    colors: dict[int, object] = {}
    depths: dict[int, object] = {}
    calib: list[tuple[int, np.ndarray, int, int]] = []
    extr: list[tuple[int, np.ndarray]] = []
    imu: list[tuple[float, float, float]] = []
    labels: dict[str, list[tuple]] = {}
    truth_grids: list[tuple[float, str, np.ndarray, np.ndarray]] = []
    truth_poses: list[tuple[float, float, float, float]] = []
    truth_traction: list[tuple[float, float, float]] = []
    bad_frames = 0

    def decode(schema, channel, message):
        d = decoders.get(channel.id)
        if d is None:
            if channel.message_encoding == "json":
                d = lambda b: json.loads(b)  # noqa: E731
            else:
                d = factory.decoder_for(channel.message_encoding, schema)
                if d is None:
                    raise ValueError(f"no decoder for {channel.message_encoding!r} on {channel.topic}")
            decoders[channel.id] = d
        return d(message.data)

    try:
        f = open(path, "rb")
    except OSError as e:
        _warn(problems, f"recording {name}: cannot open ({e}); recording skipped")
        return None
    with f:
        try:
            for schema, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                topic, ts = channel.topic, message.log_time * 1e-9
                try:
                    if topic in (TOPIC_COLOR, TOPIC_DEPTH):
                        key = "color" if topic == TOPIC_COLOR else "depth"
                        store = colors if key == "color" else depths
                        # Keep the first message of each keep_dt_s slot (2 Hz); colour and depth
                        # of one frame share a log time, so they land in the same slot.
                        slot = round(ts / keep_dt_s)
                        if slot in store:
                            continue
                        m = decode(schema, channel, message)
                        store[slot] = (ts, _raw_image(m))
                    elif topic == TOPIC_CALIBRATION:
                        m = decode(schema, channel, message)
                        kk = m.K if hasattr(m, "K") else m.k  # the Foxglove schema names it K
                        calib.append((message.log_time, np.array(kk, dtype=np.float64).reshape(3, 3), int(m.width), int(m.height)))
                    elif topic == TOPIC_EXTRINSIC:
                        m = decode(schema, channel, message)
                        mat, parent, child = _frame_transform_matrix(m)
                        # base ← camera: the pose of the camera (child) in the base (parent).
                        if "base" not in parent and "base" in child:
                            mat = np.linalg.inv(mat)
                        extr.append((message.log_time, mat))
                    elif topic == TOPIC_IMU:
                        v = decode(schema, channel, message)
                        imu.append((ts, float(v["roll_rad"]), float(v["pitch_rad"])))
                    elif label_source == "rhe" and (topic in LABEL_TOPICS or ("label" in topic and (not labels or topic in labels))):
                        labels.setdefault(topic, []).append(_json_label(decode(schema, channel, message), message.log_time))
                    elif topic == TOPIC_TRUTH_STATE:
                        v = decode(schema, channel, message)
                        truth_poses.append((ts, *_json_pose(v)))
                        true_label = _json_label(v, message.log_time)
                        truth_traction.append((true_label[0], true_label[4], true_label[5]))
                        if label_source == "truth":
                            labels.setdefault(topic, []).append(true_label)
                    elif topic == TOPIC_TRUTH_BEV:
                        slot = round(ts / keep_dt_s)
                        if truth_grids and round(truth_grids[-1][0] / keep_dt_s) == slot:
                            continue
                        frame_id, origin, vals = _grid_sampler(decode(schema, channel, message))
                        truth_grids.append((ts, frame_id, origin, vals))
                except Exception as e:  # noqa: BLE001 - one bad message is reported and skipped
                    bad_frames += 1
                    if bad_frames <= 3:
                        _warn(problems, f"recording {name}: corrupt message on {topic} at {ts:.3f} s ({e}); skipped")
        except Exception as e:  # noqa: BLE001 - a truncated or damaged file keeps what was read
            _warn(problems, f"recording {name}: reading stopped early ({type(e).__name__}: {e}); using the messages before the damage")
    if bad_frames > 3:
        _warn(problems, f"recording {name}: {bad_frames} corrupt messages in all")
    if not labels:
        why = f"no {TOPIC_TRUTH_STATE} channel (not a sim recording)" if label_source == "truth" else f"no labels channel (run `wayfaster label {name} --out …` first)"
        _warn(problems, f"recording {name}: {why}; recording skipped")
        return None
    lab = np.array(sorted(next(iter(labels.values()))), dtype=np.float64)
    if len(lab) < 2 or not np.isfinite(lab[:, 4]).any():
        _warn(problems, f"recording {name}: the labels channel has no usable μ/ν; recording skipped")
        return None
    if not calib:
        _warn(problems, f"recording {name}: no camera calibration on {TOPIC_CALIBRATION}; recording skipped")
        return None
    if not extr:
        _warn(problems, f"recording {name}: no camera extrinsic on {TOPIC_EXTRINSIC}; recording skipped")
        return None
    imu_a = np.array(sorted(imu)) if imu else np.zeros((1, 3))
    t = lab[:, 0]
    roll = np.interp(t, imu_a[:, 0], imu_a[:, 1])
    pitch = np.interp(t, imu_a[:, 0], imu_a[:, 2])
    calib.sort(key=lambda c: c[0])
    extr.sort(key=lambda c: c[0])

    def latest(seq, t_ns):
        best = seq[0]
        for item in seq:
            if item[0] <= t_ns:
                best = item
        return best

    frames = []
    for slot in sorted(set(colors) & set(depths)):
        tc, rgb = colors[slot]
        td, dep = depths[slot]
        if abs(tc - td) > 1e-3:
            continue  # a message of this slot was lost: its colour and depth are not one frame
        t_ns = int(tc * 1e9)
        _, k, cw, ch = latest(calib, t_ns)
        if cw and (cw != rgb.shape[1] or ch != rgb.shape[0]):
            k = scale_intrinsics(k, rgb.shape[1] / cw, rgb.shape[0] / ch)
        if dep.shape != rgb.shape[:2]:
            _warn(problems, f"recording {name}: frame at {tc:.3f} s has depth {dep.shape} and colour {rgb.shape[:2]}; frame skipped")
            continue
        # Depth is held as 16-bit millimetres (what the recording has), half the memory of f32.
        mm = np.round(np.nan_to_num(dep, nan=0.0, posinf=0.0) * 1000.0).clip(0, 65535).astype(np.uint16)
        frames.append(Frame(tc, k, latest(extr, t_ns)[1], (lambda a=rgb, b=mm: (a, b.astype(np.float32) * 1e-3)), f"{name}@{tc:.2f}s"))
    if not frames:
        _warn(problems, f"recording {name}: no frame with both colour and depth; recording skipped")
        return None

    truth = None
    if truth_grids:
        tg = [g[0] for g in truth_grids]
        tp = np.array(sorted(truth_poses)) if truth_poses else None

        def truth(t_s: float, pts_ego: np.ndarray, spec: SampleSpec) -> np.ndarray | None:
            i = int(np.argmin(np.abs(np.asarray(tg) - t_s)))
            tgrid, frame_id, origin, vals = truth_grids[i]
            if abs(tgrid - t_s) > spec.frame_tolerance_s:
                return None
            pts = pts_ego
            if frame_id in ("world", "map", "odom", "enu"):
                if tp is None:
                    return None
                x = np.interp(t_s, tp[:, 0], tp[:, 1])
                y = np.interp(t_s, tp[:, 0], tp[:, 2])
                yaw = float(wrap_angle(np.interp(t_s, tp[:, 0], np.unwrap(tp[:, 3]))))
                c, s = math.cos(yaw), math.sin(yaw)
                pts = np.stack([x + c * pts_ego[:, 0] - s * pts_ego[:, 1], y + s * pts_ego[:, 0] + c * pts_ego[:, 1]], 1)
            return _sample_grid(vals, origin, pts)

    traction = np.array(sorted(truth_traction), dtype=np.float64) if truth_traction else None
    return Recording(name, t, lab[:, 1:3], lab[:, 3], roll, pitch, lab[:, 4], lab[:, 5], frames, truth, truth_traction=traction)


def load_recordings(roots: Iterable[Path] | Path, label_source: str = "rhe") -> DatasetReport:
    """Every recording under the given roots: ``*.mcap`` files (recursively) and original-layout
    datasets (a folder with ``rosbags.csv``, or a single folder with states.csv + images.csv).
    ``label_source`` ("rhe" or "truth") applies to MCAP recordings (see :func:`read_mcap`)."""
    if label_source not in ("rhe", "truth"):
        raise DatasetError(f"label source {label_source!r}: use rhe or truth")
    if isinstance(roots, (str, Path)):
        roots = [roots]
    problems: list[str] = []
    recs: list[Recording] = []
    for root in map(Path, roots):
        if not root.exists():
            _warn(problems, f"{root}: does not exist")
            continue
        if root.is_file() and root.suffix == ".mcap":
            mcaps, layouts, singles = [root], [], []
        else:
            mcaps = sorted(root.rglob("*.mcap"))
            layouts = sorted({p.parent for p in root.rglob("rosbags.csv")})
            singles = [root] if (root / "states.csv").is_file() and not layouts else []
        for p in mcaps:
            r = read_mcap(p, problems, label_source=label_source)
            if r is not None:
                recs.append(r)
        for p in layouts:
            recs.extend(read_wayfaster_layout(p, problems))
        for p in singles:
            r = read_wayfaster_folder(p, problems)
            if r is not None:
                recs.append(r)
    return DatasetReport(recs, problems)


def split_by_recording(recs: list[Recording], val_fraction: float, seed: int = 0) -> tuple[list[Recording], list[Recording]]:
    """A deterministic split by recording name; with two or more recordings at least one is held
    out when val_fraction > 0."""
    if val_fraction <= 0 or len(recs) < 2:
        return list(recs), []
    key = lambda r: hashlib.sha256(f"{seed}:{r.name}".encode()).hexdigest()  # noqa: E731
    ordered = sorted(recs, key=key)
    n_val = min(len(recs) - 1, max(1, round(val_fraction * len(recs))))
    val = {id(r) for r in ordered[:n_val]}
    return [r for r in recs if id(r) not in val], [r for r in recs if id(r) in val]


# ---------------------------------------------------------------------------------------------
# Samples
# ---------------------------------------------------------------------------------------------


def ego_xy(pose_k, xy: np.ndarray) -> np.ndarray:
    """World points (N, 2) in the ego frame of ``pose_k`` = (x, y, yaw, …)."""
    x, y, yaw = pose_k[:3]
    c, s = math.cos(yaw), math.sin(yaw)
    d = xy - np.array([x, y])
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)


def bev_centres(spec: SampleSpec) -> np.ndarray:
    """(Y·X, 2) cell centres of the output map's grid, x fastest."""
    ny, nx = spec.map_shape
    xs = spec.x_min_m + (np.arange(nx) + 0.5) * spec.map_cell
    ys = spec.y_min_m + (np.arange(ny) + 0.5) * spec.map_cell
    gy, gx = np.meshgrid(ys, xs, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


def visible_mask(k: np.ndarray, ego_from_camera: np.ndarray, w: int, h: int, spec: SampleSpec, max_range_m: float = 8.0) -> np.ndarray:
    """(Y, X) map cells whose ground point (z = 0 in the ego frame) the newest camera sees."""
    c = bev_centres(spec)
    p = np.concatenate([c, np.zeros((len(c), 1))], axis=1)
    cam_from_ego = np.linalg.inv(ego_from_camera)
    pc = p @ cam_from_ego[:3, :3].T + cam_from_ego[:3, 3]
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = k[0, 0] * pc[:, 0] / z + k[0, 2]
        v = k[1, 1] * pc[:, 1] / z + k[1, 2]
    ok = (z > spec.depth_min_m) & (z < max_range_m) & (u >= -0.5) & (u <= w - 0.5) & (v >= -0.5) & (v <= h - 0.5)
    return ok.reshape(spec.map_shape)


class SequenceIndex:
    """The valid (recording, frame indices) of every sample: N frames about frame_dt_s apart,
    ending at step k, with states around k."""

    def __init__(self, recs: list[Recording], spec: SampleSpec):
        self.items: list[tuple[int, list[int]]] = []
        for ri, r in enumerate(recs):
            ts = np.array([f.t_s for f in r.frames])
            for k in range(len(ts)):
                want = ts[k] - spec.frame_dt_s * np.arange(spec.frames - 1, -1, -1)
                idx = np.searchsorted(ts, want).clip(1, len(ts) - 1)
                idx = np.where(np.abs(ts[idx - 1] - want) <= np.abs(ts[idx] - want), idx - 1, idx)
                if np.any(np.abs(ts[idx] - want) > spec.frame_tolerance_s):
                    continue
                if ts[k] < r.t_s[0] or ts[k] > r.t_s[-1]:
                    continue
                self.items.append((ri, idx.tolist()))

    def __len__(self) -> int:
        return len(self.items)


STALL_LABELS = ("contact", "body")


def add_stall_label_argument(ap) -> None:
    """``--stall-label``, shared by ``train`` and ``eval`` (see :func:`label_positions`)."""
    ap.add_argument("--stall-label", choices=STALL_LABELS, default="contact", help="where a stall's label lies: where the robot meets the obstacle, or (the paper's) on the robot itself")


def label_positions(rec: Recording, spec: SampleSpec) -> np.ndarray:
    """(N, 2) where in the world each state's label lies.

    A robot pushing into a trunk or a wall barely moves, so the RHE labels the step with μ near
    0. The paper places that label on the robot's own position, which is open ground in front
    of the obstacle: the network is then taught that ground beside an obstacle is slow. With
    ``stall_label="contact"`` such a state's label lies instead where the robot meets the
    obstacle: ``contact_reach_m`` from its centre, along the part of its heading that its motion
    does not follow. Sliding along a wall, that is the wall's normal; stopped head-on, it is
    the heading. Only the labeller's pose is used, so the rule stays self-supervised.
    """
    if spec.stall_label not in STALL_LABELS:
        raise DatasetError(f"stall label {spec.stall_label!r}: use {' or '.join(STALL_LABELS)}")
    k = np.flatnonzero(np.isfinite(rec.mu) & (rec.mu < spec.stall_mu))
    if spec.stall_label == "body" or len(k) == 0 or len(rec.t_s) < 2:
        return rec.xy_m
    xy = np.array(rec.xy_m, dtype=np.float64)
    a = np.searchsorted(rec.t_s, rec.t_s[k] - spec.contact_window_s).clip(0, len(rec.t_s) - 1)
    b = (np.searchsorted(rec.t_s, rec.t_s[k] + spec.contact_window_s, side="right") - 1).clip(0, len(rec.t_s) - 1)
    dt = np.maximum(rec.t_s[b] - rec.t_s[a], 1e-6)
    vel = (rec.xy_m[b] - rec.xy_m[a]) / dt[:, None]
    speed = np.linalg.norm(vel, axis=1)
    heading = np.stack([np.cos(rec.yaw_rad[k]), np.sin(rec.yaw_rad[k])], 1)
    along = vel / np.maximum(speed, 1e-9)[:, None]
    blocked = heading - (heading * along).sum(1, keepdims=True) * along
    norm = np.linalg.norm(blocked, axis=1)
    # Creeping straight ahead (or not moving at all), the heading itself is blocked.
    use_heading = (speed < 1e-3) | (norm < 0.1)
    direction = np.where(use_heading[:, None], heading, blocked / np.maximum(norm, 1e-9)[:, None])
    xy[k] += spec.contact_reach_m * direction
    return xy


def path_times(t_k: float, spec: SampleSpec) -> np.ndarray:
    """The times of a sample's 2M path states: step k − M + 1 … k + M, ``path_dt_s`` apart."""
    m = spec.path_half_steps
    return t_k + spec.path_dt_s * (np.arange(2 * m) - m + 1)


def _path_labels(rec: Recording, t_k: float, pose_k, spec: SampleSpec):
    tq = path_times(t_k, spec)
    inside = (tq >= rec.t_s[0]) & (tq <= rec.t_s[-1])
    j = np.searchsorted(rec.t_s, tq).clip(1, len(rec.t_s) - 1)
    gap = (rec.t_s[j] - rec.t_s[j - 1]) > spec.state_gap_s
    lxy = label_positions(rec, spec)
    xy = np.stack([np.interp(tq, rec.t_s, lxy[:, 0]), np.interp(tq, rec.t_s, lxy[:, 1])], 1)
    # Non-finite labels must not leak into their neighbours' interpolation.
    fin = np.isfinite(rec.mu) & np.isfinite(rec.nu)
    if fin.sum() >= 2:
        mu = np.interp(tq, rec.t_s[fin], rec.mu[fin])
        nu = np.interp(tq, rec.t_s[fin], rec.nu[fin])
        near = np.minimum(fin[j], fin[j - 1])
    else:
        mu = nu = np.zeros_like(tq)
        near = np.zeros_like(inside)
    mask = inside & ~gap & near.astype(bool)
    trav = np.stack([mu, nu], 1).clip(0.0, 1.0)
    return ego_xy(pose_k, xy), trav, mask


# Per-frame inputs are the same in every sample that uses the frame, so they are cached (per
# recording, frame and flip) up to this many bytes in all; WAYFASTER_CACHE_MB overrides.
_CACHE_BYTES = int(float(__import__("os").environ.get("WAYFASTER_CACHE_MB", "1500")) * 1e6)
_cache_used = [0]


def frame_inputs(rec: Recording, fi: int, spec: SampleSpec, flip: bool) -> dict:
    """One frame's model inputs, in its own ego frame: image, occupancy, intrinsics (model
    pixels), ego_from_camera, depth targets, and the depth camera (for visibility)."""
    cache = rec.__dict__.setdefault("_frame_cache", {})
    key = (fi, flip, spec)
    hit = cache.get(key)
    if hit is not None:
        return hit
    fr = rec.frames[fi]
    w, h = spec.image_width_px, spec.image_height_px
    rgb, depth = fr.load()
    _, _, _, roll, pitch = rec.pose_at(fr.t_s)
    h0, w0 = depth.shape
    k = scale_intrinsics(fr.k, w / rgb.shape[1], h / rgb.shape[0])
    kd = fr.k if (w0, h0) == (rgb.shape[1], rgb.shape[0]) else scale_intrinsics(fr.k, w0 / rgb.shape[1], h0 / rgb.shape[0])
    ego_cam = homogeneous(level_from_body(roll, pitch), np.zeros(3)) @ fr.base_from_camera
    rgb = resize_rgb(rgb, w, h)
    if flip:
        # Mirror left/right: image columns, the principal point, and y in the camera and ego
        # frames (which negates the roll); the per-sample poses are mirrored by the caller.
        rgb, depth = rgb[:, ::-1], depth[:, ::-1]
        k, kd = k.copy(), kd.copy()
        k[0, 2] = w - 1 - k[0, 2]
        kd[0, 2] = w0 - 1 - kd[0, 2]
        ego_cam = np.diag([1.0, -1.0, 1.0, 1.0]) @ ego_cam @ np.diag([-1.0, 1.0, 1.0, 1.0])
    depth = np.ascontiguousarray(depth)
    out = dict(
        image=np.ascontiguousarray(rgb.transpose(2, 0, 1), dtype=np.float32),
        occupancy=occupancy_from_depth(depth, kd, ego_cam, spec).astype(np.uint8),
        intrinsics=np.array([k[0, 0], k[1, 1], k[0, 2], k[1, 2]]),
        ego_from_camera=ego_cam,
        depth_target=depth_bin_targets(depth, spec).astype(np.int16),
        camera=(kd, ego_cam, w0, h0),
    )
    size = out["image"].nbytes + out["occupancy"].nbytes + out["depth_target"].nbytes
    if _cache_used[0] + size <= _CACHE_BYTES:
        cache[key] = out
        _cache_used[0] += size
    return out


def build_sample(rec: Recording, frame_idx: list[int], spec: SampleSpec, flip: bool = False, with_truth: bool = True) -> dict:
    """The numpy sample for frames ``frame_idx`` of ``rec`` (oldest first; the last is step k)."""
    newest = rec.frames[frame_idx[-1]]
    pose_k = rec.pose_at(newest.t_s)
    images, occ, intr, e_cam, e_frame, t_full, dtargets = [], [], [], [], [], [], []
    cam_newest = None
    for fi in frame_idx:
        f = frame_inputs(rec, fi, spec, flip)
        x, y, yaw = rec.pose_at(rec.frames[fi].t_s)[:3]
        rel = ego_xy(pose_k, np.array([[x, y]]))[0]
        dyaw = float(wrap_angle(yaw - pose_k[2]))
        if flip:
            rel = rel * np.array([1.0, -1.0])
            dyaw = -dyaw
        ego_cam = f["ego_from_camera"]
        images.append(f["image"])
        occ.append(f["occupancy"].astype(np.float32))
        intr.append(f["intrinsics"])
        e_cam.append(ego_cam)
        e_frame.append([rel[0], rel[1], dyaw])
        t_full.append(homogeneous(rot_z(dyaw), [rel[0], rel[1], 0.0]) @ ego_cam)
        dtargets.append(f["depth_target"].astype(np.int64))
        cam_newest = f["camera"]
    path_xy, trav, mask = _path_labels(rec, newest.t_s, pose_k, spec)
    if flip:
        path_xy = path_xy * np.array([1.0, -1.0])
    sample = dict(
        images=np.stack(images),
        occupancy=np.stack(occ),
        intrinsics=np.array(intr, dtype=np.float32),
        ego_from_camera=np.stack(e_cam).astype(np.float32),
        ego_from_frame=np.array(e_frame, dtype=np.float32),
        camera_to_ego=np.stack(t_full).astype(np.float32),
        depth_target=np.stack(dtargets),
        path_xy=path_xy.astype(np.float32),
        path_trav=trav.astype(np.float32),
        path_mask=mask,
        truth=np.zeros((2, *spec.map_shape), dtype=np.float32),
        truth_mask=np.zeros(spec.map_shape, dtype=bool),
    )
    if with_truth and rec.truth is not None:
        pts = bev_centres(spec)
        if flip:
            pts = pts * np.array([1.0, -1.0])
        tv = rec.truth(newest.t_s, pts, spec)
        if tv is not None:
            tv = tv.reshape(2, *spec.map_shape)
            vis = visible_mask(*cam_newest[:2], cam_newest[2], cam_newest[3], spec) & np.isfinite(tv).all(0)
            sample["truth"] = np.nan_to_num(tv).astype(np.float32)
            sample["truth_mask"] = vis
    return sample


class TraversabilityDataset:
    """A torch-style dataset of samples over recordings (``__len__``/``__getitem__`` → tensors).

    ``augment`` turns on the horizontal flip (p = 0.5) and colour jitter (0.2, 0.2, 0.2, 0.1).
    A frame that fails to load at run time is reported once and the next sample is used instead.
    """

    def __init__(self, recs: list[Recording], spec: SampleSpec, augment: bool = False, seed: int = 0, with_truth: bool = True):
        self.recs, self.spec, self.augment, self.with_truth = recs, spec, augment, with_truth
        self.index = SequenceIndex(recs, spec)
        self.rng = np.random.default_rng(seed)
        self.failed: set[int] = set()
        self._jitter = None

    def __len__(self) -> int:
        return len(self.index)

    def labels(self) -> np.ndarray:
        """(N, 2) every finite state label of the recordings (for label distribution smoothing)."""
        arr = [np.stack([r.mu, r.nu], 1) for r in self.recs]
        a = np.concatenate(arr) if arr else np.zeros((0, 2))
        return a[np.isfinite(a).all(1)]

    def raw(self, i: int, flip: bool = False) -> dict:
        ri, idx = self.index.items[i]
        return build_sample(self.recs[ri], idx, self.spec, flip=flip, with_truth=self.with_truth)

    def __getitem__(self, i) -> dict:
        """Sample ``i``; or, from :class:`WindowBatchSampler`, ``(i, flip)``: then the flip is the
        window's and the colour jitter is left to the caller (one draw for the window's frames)."""
        import torch

        forced = None
        if isinstance(i, tuple):
            i, forced = int(i[0]), bool(i[1])
        n = len(self)
        for attempt in range(n):
            j = (i + attempt) % n
            if j in self.failed:
                continue
            flip = forced if forced is not None else bool(self.augment and self.rng.random() < 0.5)
            try:
                s = self.raw(j, flip=flip)
                break
            except Exception as e:  # noqa: BLE001 - a frame that does not decode skips its sample
                self.failed.add(j)
                ri, idx = self.index.items[j]
                print(f"[dataset] recording {self.recs[ri].name}: sample {j} failed to load ({e}); using another", file=sys.stderr)
        else:
            raise DatasetError("no sample of this dataset loads")
        out = {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in s.items()}
        ri, idx = self.index.items[j]
        # Which frames the sample holds (recording, frame index, flip), so that a batch of
        # overlapping samples can encode each frame once.
        out["frame_keys"] = torch.tensor([(ri << 32) | (fi << 1) | int(flip) for fi in idx], dtype=torch.int64)
        if self.augment and forced is None:
            out["images"] = self._colour_jitter(out["images"])
        return out

    def _colour_jitter(self, images):
        from torchvision.transforms import ColorJitter

        if self._jitter is None:
            self._jitter = ColorJitter(0.2, 0.2, 0.2, 0.1)
        # One draw per sequence: every frame of a sample gets the same jitter.
        return self._jitter(images)


class WindowBatchSampler:
    """Batches made of windows of consecutive samples of one recording, each window with one
    flip draw. Consecutive samples share all but one frame, so a batch of ``windows`` windows
    of ``window`` samples holds about windows·(frames + window − 1) distinct frames instead of
    batch·frames: the trunk, which dominates the cost of a step, runs on each frame once."""

    def __init__(self, ds: "TraversabilityDataset", batch_size: int, window: int, seed: int = 0, augment: bool = True):
        self.ds, self.window, self.augment = ds, max(1, window), augment
        self.windows = max(1, batch_size // self.window)
        self.rng = np.random.default_rng(seed)
        # Runs of consecutive items of one recording, cut into windows.
        items = ds.index.items
        self.starts: list[int] = []
        i = 0
        while i < len(items):
            j = i
            while j + 1 < len(items) and items[j + 1][0] == items[i][0] and j + 1 - i < self.window:
                j += 1
            self.starts.append(i)
            i = j + 1
        self.ends = self.starts[1:] + [len(items)]

    def __len__(self) -> int:
        return max(1, len(self.starts) // self.windows)

    def __iter__(self):
        order = self.rng.permutation(len(self.starts))
        for b in range(len(self)):
            batch = []
            for w in order[b * self.windows : (b + 1) * self.windows]:
                flip = bool(self.augment and self.rng.random() < 0.5)
                batch += [(i, flip) for i in range(self.starts[w], self.ends[w])]
            yield batch


def describe(recs: list[Recording]) -> str:
    n_frames = sum(len(r.frames) for r in recs)
    dur = sum(float(r.t_s[-1] - r.t_s[0]) for r in recs)
    return f"{len(recs)} recordings, {n_frames} frames, {dur / 60:.1f} min of labelled states"




__all__ = [
    "SampleSpec", "Frame", "Recording", "DatasetReport", "DatasetError", "TraversabilityDataset", "WindowBatchSampler",
    "load_recordings", "read_mcap", "read_wayfaster_folder", "read_wayfaster_layout",
    "split_by_recording", "build_sample", "occupancy_from_depth", "depth_bin_targets",
    "scale_intrinsics", "level_from_body", "describe", "bev_centres", "visible_mask",
]  # fmt: skip
