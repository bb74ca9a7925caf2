"""Generates a tiny dataset in the original WayFASTER layout, for tests and demonstrations.

The world is a flat ground plane with patches of "grass" (green, μ = 0.3) on "dirt" (brown,
μ = 0.9), ν = 0.8·μ + 0.1. A camera 0.5 m up, pitched 10° down, is ray-cast against it: RGB
(PNG) and z-depth (16-bit PNG in millimetres, 0 = sky). The robot drives at 0.6 m/s with a slow
sinusoidal turn; states at 10 Hz carry the ground truth μ/ν under the robot (plus noise) as the
"experienced" traversability, images come at 2 Hz. Layout:

    ROOT/rosbags.csv                 one folder name per line
    ROOT/<rec>/states.csv            timestamp, position "[x y z]", quaternion "[w x y z]" (the
                                     original's order; everywhere else it is x, y, z, w),
                                     action "[v ω]", traversability "[μ ν]"
    ROOT/<rec>/images.csv            timestamp, image, depth, intrinsics "[[3×3]]", cam2base "[[4×4]]"
    ROOT/<rec>/rgb/*.png, depth/*.png

``--bad`` adds two bad recordings: one without labels and one with a truncated image.

``--mcap`` writes the same drives as labelled MCAP recordings in our own layout instead (the
channels of ``wayfaster sim record`` + ``wayfaster label``: ``/raw/camera/color`` and
``/raw/camera/depth`` as foxglove.RawImage (rgb8, 16UC1 mm), ``/raw/camera/calibration``,
``/raw/camera/extrinsic``, ``/raw/imu``, ``/labels/traction`` (JSON: t_ns, pose, mu, nu,
dtheta_rad, ok) and
the sim truth ``/truth/state`` and ``/truth/bev`` (foxglove.Grid of the ego grid placed in the
world frame)); with
``--bad``, one recording without labels, one cut short and one with a corrupt frame.

Usage: python models/scripts/make_fixture.py OUT_DIR [--recordings 3] [--seconds 12] [--bad] [--mcap]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
from PIL import Image

GRASS_MU, DIRT_MU = 0.3, 0.9


def mu_field(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    grass = (np.sin(0.9 * x) + np.sin(0.8 * y + 0.5)) > 0.6
    return np.where(grass, GRASS_MU, DIRT_MU)


def colour_of(x: np.ndarray, y: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    mu = mu_field(x, y)
    grass = np.array([50.0, 150.0, 45.0])
    dirt = np.array([150.0, 110.0, 70.0])
    a = ((mu - GRASS_MU) / (DIRT_MU - GRASS_MU))[..., None]
    c = grass * (1 - a) + dirt * a + rng.normal(0, 8, size=mu.shape + (3,))
    return np.clip(c, 0, 255)


def body_from_camera(pitch_down_rad: float = math.radians(10.0), t=(0.17, 0.06, 0.5)) -> np.ndarray:
    fwd = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    c, s = math.cos(pitch_down_rad), math.sin(pitch_down_rad)
    ry = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    m = np.eye(4)
    m[:3, :3] = ry @ fwd
    m[:3, 3] = t
    return m


def render(pose, k: np.ndarray, b_from_c: np.ndarray, w: int, h: int, rng) -> tuple[np.ndarray, np.ndarray]:
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    w_from_b = np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    w_from_c = w_from_b @ b_from_c
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    d_c = np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones_like(u, dtype=float)], -1)
    d_w = d_c @ w_from_c[:3, :3].T
    o = w_from_c[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d_w[..., 2] < -1e-6, -o[2] / d_w[..., 2], np.inf)
    hit = t < 10.0
    px, py = o[0] + t * d_w[..., 0], o[1] + t * d_w[..., 1]
    rgb = np.where(hit[..., None], colour_of(np.where(hit, px, 0), np.where(hit, py, 0), rng), np.array([150.0, 190.0, 235.0]))
    depth_mm = np.where(hit, np.round(t * 1000.0), 0).astype(np.uint16)
    return rgb.astype(np.uint8), depth_mm


def quat_xyzw(r: np.ndarray) -> tuple[float, float, float, float]:
    """The unit quaternion (x, y, z, w) of a rotation matrix, from its largest component."""
    r = np.asarray(r, dtype=np.float64)
    # 4·q_i² for i = w, x, y, z, from the trace and the diagonal.
    sq = [1 + r[0, 0] + r[1, 1] + r[2, 2], 1 + r[0, 0] - r[1, 1] - r[2, 2], 1 - r[0, 0] + r[1, 1] - r[2, 2], 1 - r[0, 0] - r[1, 1] + r[2, 2]]
    k = int(np.argmax(sq))
    s = 2.0 * math.sqrt(sq[k])  # 4·|q_k|
    if k == 0:
        q = (r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1], s * s / 4)
    elif k == 1:
        q = (s * s / 4, r[0, 1] + r[1, 0], r[0, 2] + r[2, 0], r[2, 1] - r[1, 2])
    elif k == 2:
        q = (r[0, 1] + r[1, 0], s * s / 4, r[1, 2] + r[2, 1], r[0, 2] - r[2, 0])
    else:
        q = (r[0, 2] + r[2, 0], r[1, 2] + r[2, 1], s * s / 4, r[1, 0] - r[0, 1])
    x, y, z, w = (float(v) / s for v in q)
    return x, y, z, w


def fmt(a) -> str:
    return "[" + " ".join(f"{v:.6f}" for v in np.ravel(a)) + "]"


def fmt_mat(m) -> str:
    return "[" + " ".join(fmt(r) for r in np.asarray(m)) + "]"


def make_recording(folder: Path, seed: int, seconds: float, w: int, h: int, labelled: bool = True, corrupt_frame: int | None = None) -> None:
    rng = np.random.default_rng(seed)
    (folder / "rgb").mkdir(parents=True, exist_ok=True)
    (folder / "depth").mkdir(parents=True, exist_ok=True)
    k = np.array([[w * 0.6, 0, (w - 1) / 2], [0, w * 0.6, (h - 1) / 2], [0, 0, 1.0]])
    b_from_c = body_from_camera()
    dt = 0.1
    x, y, yaw = rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-math.pi, math.pi)
    phase = rng.uniform(0, 2 * math.pi)
    t0 = 1000.0 + seed
    states, images = [], []
    n = int(round(seconds / dt)) + 1
    for i in range(n):
        t = i * dt
        v, om = 0.6, 0.25 * math.sin(0.3 * t + phase)
        mu = float(mu_field(np.array(x), np.array(y)))
        mu_l = float(np.clip(mu + rng.normal(0, 0.03), 0, 1))
        nu_l = float(np.clip(0.8 * mu + 0.1 + rng.normal(0, 0.03), 0, 1))
        qx, qy, qz, qw = 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)
        trav = fmt([mu_l, nu_l]) if labelled else ""
        # The original layout's column order, [w x y z].
        states.append([f"{t0 + t:.3f}", fmt([x, y, 0.0]), fmt([qw, qx, qy, qz]), fmt([v, om]), trav])
        if i % 5 == 0:
            rgb, dep = render((x, y, yaw), k, b_from_c, w, h, rng)
            name = f"{i:05d}.png"
            Image.fromarray(rgb).save(folder / "rgb" / name)
            Image.fromarray(dep).save(folder / "depth" / name)
            if corrupt_frame is not None and len(images) == corrupt_frame:
                data = (folder / "rgb" / name).read_bytes()
                (folder / "rgb" / name).write_bytes(data[: len(data) // 3])
            images.append([f"{t0 + t:.3f}", f"rgb/{name}", f"depth/{name}", fmt_mat(k), fmt_mat(b_from_c)])
        # Unicycle step at the actual speed (μ scales v, ν scales ω, as the RHE model has it).
        x += mu * v * math.cos(yaw) * dt
        y += mu * v * math.sin(yaw) * dt
        yaw += (0.8 * mu + 0.1) * om * dt
    import csv

    with open(folder / "states.csv", "w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(["timestamp", "position", "quaternion", "action", "traversability"])
        wr.writerows(states)
    with open(folder / "images.csv", "w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(["timestamp", "image", "depth", "intrinsics", "cam2base"])
        wr.writerows(images)


def make_fixture(root: Path, recordings: int = 3, seconds: float = 12.0, width: int = 64, height: int = 36, bad: bool = False, seed: int = 0) -> list[str]:
    """Writes the fixture under ``root`` and returns the recording folder names."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    names = []
    for i in range(recordings):
        name = f"rec{i:02d}"
        make_recording(root / name, seed + i, seconds, width, height)
        names.append(name)
    if bad:
        make_recording(root / "unlabelled", seed + 100, 4.0, width, height, labelled=False)
        make_recording(root / "corrupt", seed + 101, 6.0, width, height, corrupt_frame=2)
        names += ["unlabelled", "corrupt"]
    (root / "rosbags.csv").write_text("".join(f"{n}\n" for n in names))
    return names


# ----- MCAP recordings in our layout ---------------------------------------------------------


def _foxglove_classes():
    """Protobuf classes with the field names of the Foxglove schemas used (built at run time, so
    no generated code is needed); returns (classes by name, FileDescriptorSet bytes)."""
    from google.protobuf import descriptor_pb2 as d
    from google.protobuf.descriptor_pool import DescriptorPool
    from google.protobuf.message_factory import GetMessageClass

    T = d.FieldDescriptorProto
    f = d.FileDescriptorProto(name="foxglove_fixture.proto", package="foxglove", syntax="proto3")

    def msg(name, *fields):
        m = f.message_type.add(name=name)
        for i, (fname, ftype, *rest) in enumerate(fields, start=1):
            fd = m.field.add(name=fname, number=i, type=ftype, label=T.LABEL_REPEATED if rest and rest[0] == "rep" else T.LABEL_OPTIONAL)
            if ftype == T.TYPE_MESSAGE:
                fd.type_name = ".foxglove." + rest[-1]

    msg("Vector2", ("x", T.TYPE_DOUBLE), ("y", T.TYPE_DOUBLE))
    msg("Vector3", ("x", T.TYPE_DOUBLE), ("y", T.TYPE_DOUBLE), ("z", T.TYPE_DOUBLE))
    msg("Quaternion", ("x", T.TYPE_DOUBLE), ("y", T.TYPE_DOUBLE), ("z", T.TYPE_DOUBLE), ("w", T.TYPE_DOUBLE))
    msg("Pose", ("position", T.TYPE_MESSAGE, "Vector3"), ("orientation", T.TYPE_MESSAGE, "Quaternion"))
    msg("RawImage", ("frame_id", T.TYPE_STRING), ("width", T.TYPE_FIXED32), ("height", T.TYPE_FIXED32),
        ("encoding", T.TYPE_STRING), ("step", T.TYPE_FIXED32), ("data", T.TYPE_BYTES))
    msg("CameraCalibration", ("frame_id", T.TYPE_STRING), ("width", T.TYPE_FIXED32), ("height", T.TYPE_FIXED32),
        ("distortion_model", T.TYPE_STRING), ("D", T.TYPE_DOUBLE, "rep"), ("K", T.TYPE_DOUBLE, "rep"),
        ("R", T.TYPE_DOUBLE, "rep"), ("P", T.TYPE_DOUBLE, "rep"))
    msg("FrameTransform", ("parent_frame_id", T.TYPE_STRING), ("child_frame_id", T.TYPE_STRING),
        ("translation", T.TYPE_MESSAGE, "Vector3"), ("rotation", T.TYPE_MESSAGE, "Quaternion"))
    msg("PackedElementField", ("name", T.TYPE_STRING), ("offset", T.TYPE_FIXED32), ("type", T.TYPE_INT32))
    msg("Grid", ("frame_id", T.TYPE_STRING), ("pose", T.TYPE_MESSAGE, "Pose"), ("column_count", T.TYPE_FIXED32),
        ("cell_size", T.TYPE_MESSAGE, "Vector2"), ("row_stride", T.TYPE_FIXED32), ("cell_stride", T.TYPE_FIXED32),
        ("fields", T.TYPE_MESSAGE, "rep", "PackedElementField"), ("data", T.TYPE_BYTES))  # fmt: skip
    pool = DescriptorPool()
    pool.Add(f)
    classes = {m.name: GetMessageClass(pool.FindMessageTypeByName("foxglove." + m.name)) for m in f.message_type}
    return classes, d.FileDescriptorSet(file=[f]).SerializeToString()


def make_mcap_recording(path: Path, seed: int, seconds: float, w: int, h: int, labelled: bool = True, truncate: bool = False,
                        grid=(-2.0, 6.0, -4.0, 4.0, 0.4), corrupt_frame: int | None = None, camera_phase: int = 0) -> None:  # fmt: skip
    """One drive as an MCAP file in our layout (10 Hz states and labels, 2 Hz camera)."""
    import json

    from mcap.writer import CompressionType, Writer

    rng = np.random.default_rng(seed)
    cls, fds = _foxglove_classes()
    k = np.array([[w * 0.6, 0, (w - 1) / 2], [0, w * 0.6, (h - 1) / 2], [0, 0, 1.0]])
    b_from_c = body_from_camera()
    path.parent.mkdir(parents=True, exist_ok=True)
    f = open(path, "wb")
    wr = Writer(f, chunk_size=64 * 1024, compression=CompressionType.NONE)
    wr.start()
    sch = {n: wr.register_schema(f"foxglove.{n}", "protobuf", fds) for n in ("RawImage", "CameraCalibration", "FrameTransform", "Grid")}
    js = wr.register_schema("wayfaster.Json", "jsonschema", b'{"type":"object"}')
    ch = {
        "color": wr.register_channel("/raw/camera/color", "protobuf", sch["RawImage"]),
        "depth": wr.register_channel("/raw/camera/depth", "protobuf", sch["RawImage"]),
        "calib": wr.register_channel("/raw/camera/calibration", "protobuf", sch["CameraCalibration"]),
        "extr": wr.register_channel("/raw/camera/extrinsic", "protobuf", sch["FrameTransform"]),
        "bev": wr.register_channel("/truth/bev", "protobuf", sch["Grid"]),
        "imu": wr.register_channel("/raw/imu", "json", js),
        "truth": wr.register_channel("/truth/state", "json", js),
        # What `wayfaster label` reads: GNSS fixes, the IMU heading, the commands.
        "gnss": wr.register_channel("/raw/gnss", "json", js),
        "cmd": wr.register_channel("/raw/command", "json", js),
    }
    lat0, lon0, earth_m = 40.1, -88.2, 6_371_000.0
    if labelled:
        ch["labels"] = wr.register_channel("/labels/traction", "json", js)
    x_min, x_max, y_min, y_max, cell = grid
    xs = x_min + (np.arange(round((x_max - x_min) / cell)) + 0.5) * cell
    ys = y_min + (np.arange(round((y_max - y_min) / cell)) + 0.5) * cell
    gy, gx = np.meshgrid(ys, xs, indexing="ij")
    x, y, yaw = rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-math.pi, math.pi)
    phase, dt, t0 = rng.uniform(0, 2 * math.pi), 0.1, 1_000_000_000_000
    n = int(round(seconds / dt)) + 1
    q = math.sin(math.radians(10.0) / 2)
    for i in range(n):
        t_ns = t0 + i * 100_000_000
        put = lambda c, m: wr.add_message(ch[c], log_time=t_ns, publish_time=t_ns, data=m if isinstance(m, bytes) else m.SerializeToString())  # noqa: E731
        v, om = 0.6, 0.25 * math.sin(0.3 * i * dt + phase)
        mu = float(mu_field(np.array(x), np.array(y)))
        nu = 0.8 * mu + 0.1
        pose = {"x_m": x, "y_m": y, "yaw_rad": yaw}
        put("imu", json.dumps({"t_ns": t_ns, "roll_rad": 0.0, "pitch_rad": 0.0, "yaw_rad": yaw}).encode())
        lat = lat0 + math.degrees((y + rng.normal(0, 0.02)) / earth_m)
        lon = lon0 + math.degrees((x + rng.normal(0, 0.02)) / (earth_m * math.cos(math.radians(lat0))))
        put("gnss", json.dumps({"t_ns": t_ns, "lat_deg": lat, "lon_deg": lon, "alt_m": 200.0, "accuracy_m": 0.05}).encode())
        put("cmd", json.dumps({"t_ns": t_ns, "v_mps": v, "omega_radps": om}).encode())
        put("truth", json.dumps({"t_ns": t_ns, "pose": pose, "mu": mu, "nu": nu}).encode())
        if labelled:
            lab = {"t_ns": t_ns, "pose": pose, "mu": float(np.clip(mu + rng.normal(0, 0.03), 0, 1)),
                   "nu": float(np.clip(nu + rng.normal(0, 0.03), 0, 1)), "dtheta_rad": 0.0, "ok": True}  # fmt: skip
            put("labels", json.dumps(lab).encode())
        if (i - camera_phase) % 5 == 0:
            if i == camera_phase:
                put("calib", cls["CameraCalibration"](frame_id="camera", width=w, height=h, distortion_model="plumb_bob", D=[0.0] * 5, K=k.ravel().tolist()))
                qx, qy, qz, qw = quat_xyzw(b_from_c[:3, :3])
                quat = cls["Quaternion"](x=qx, y=qy, z=qz, w=qw)
                tr = cls["Vector3"](x=b_from_c[0, 3], y=b_from_c[1, 3], z=b_from_c[2, 3])
                put("extr", cls["FrameTransform"](parent_frame_id="base_link", child_frame_id="camera", translation=tr, rotation=quat))
            rgb, dep = render((x, y, yaw), k, b_from_c, w, h, rng)
            data = rgb.tobytes()
            if corrupt_frame is not None and i // 5 == corrupt_frame:
                data = data[: len(data) // 2]  # a frame cut short
            put("color", cls["RawImage"](frame_id="camera", width=w, height=h, encoding="rgb8", step=w * 3, data=data))
            put("depth", cls["RawImage"](frame_id="camera", width=w, height=h, encoding="16UC1", step=w * 2, data=dep.astype("<u2").tobytes()))
            c, s = math.cos(yaw), math.sin(yaw)
            m = mu_field(x + c * gx - s * gy, y + s * gx + c * gy).astype(np.float32)
            cells = np.stack([m, 0.8 * m + 0.1], -1).astype("<f4")
            fields = [cls["PackedElementField"](name="mu", offset=0, type=7), cls["PackedElementField"](name="nu", offset=4, type=7)]
            # As the server does: the truth map on the ego grid, placed in the world frame.
            corner = cls["Vector3"](x=x + c * x_min - s * y_min, y=y + s * x_min + c * y_min, z=0.0)
            origin = cls["Pose"](position=corner, orientation=cls["Quaternion"](w=math.cos(yaw / 2), z=math.sin(yaw / 2)))
            put("bev", cls["Grid"](frame_id="world", pose=origin, column_count=len(xs), cell_size=cls["Vector2"](x=cell, y=cell),
                                   row_stride=8 * len(xs), cell_stride=8, fields=fields, data=cells.tobytes()))  # fmt: skip
        x += mu * v * math.cos(yaw) * dt
        y += mu * v * math.sin(yaw) * dt
        yaw += nu * om * dt
    if truncate:
        f.flush()
        size = f.tell()
        f.close()
        data = path.read_bytes()
        path.write_bytes(data[: int(size * 0.6)])
        return
    wr.finish()
    f.close()


def make_mcap_fixture(root: Path, recordings: int = 3, seconds: float = 12.0, width: int = 64, height: int = 36, bad: bool = False, seed: int = 0) -> list[str]:
    """Writes labelled MCAP recordings under ``root`` and returns their file names."""
    root = Path(root)
    names = []
    for i in range(recordings):
        names.append(f"drive{i:02d}.mcap")
        make_mcap_recording(root / names[-1], seed + i, seconds, width, height)
    if bad:
        names += ["unlabelled.mcap", "truncated.mcap", "corrupt.mcap"]
        make_mcap_recording(root / names[-3], seed + 100, 4.0, width, height, labelled=False)
        make_mcap_recording(root / names[-2], seed + 101, 10.0, width, height, truncate=True)
        make_mcap_recording(root / names[-1], seed + 102, 4.0, width, height, corrupt_frame=2)
    return names


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--recordings", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=12.0)
    ap.add_argument("--width", type=int, default=64)
    ap.add_argument("--height", type=int, default=36)
    ap.add_argument("--bad", action="store_true", help="add a recording without labels and one with a corrupt frame")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mcap", action="store_true", help="labelled MCAP recordings in our layout instead")
    a = ap.parse_args()
    names = (make_mcap_fixture if a.mcap else make_fixture)(Path(a.out), a.recordings, a.seconds, a.width, a.height, a.bad, a.seed)
    print(f"wrote {len(names)} recordings to {a.out}: {', '.join(names)}")


if __name__ == "__main__":
    main()
