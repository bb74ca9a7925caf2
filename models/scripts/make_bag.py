"""Writes a small ROS 2 bag of a drive with known traction, with the `rosbags` package (an
independent writer of rosbag2: its own CDR serialiser and its own MCAP and SQLite storage).

The robot drives a unicycle: commanded v = 1 m/s and ω = 0.4·sin(0.5 t) on /cmd_vel
(geometry_msgs/Twist, 20 Hz), moving at μ·v and turning at ν·ω (μ, ν given). The bag has
sensor_msgs NavSatFix on /fix (10 Hz, known covariance, centimetre noise), Imu on /imu/data
(20 Hz, ENU orientation), Image rgb8 on /camera/color/image_raw and 16UC1 depth (mm) on
/camera/aligned_depth_to_color/image_raw with CameraInfo (2 Hz), tf2_msgs TFMessage on
/tf_static (base_link → camera optical frame) and sensor_msgs Joy on /joy. The topic names are
those of `wayfaster import`'s built-in robot file.

``bad`` spoils it on purpose: ``wrong-type`` (/fix carries Imu), ``no-gnss``,
``bad-encoding`` (colour as yuv422), ``no-commands`` (only /joy), ``lie`` (metadata.yaml claims
more /fix messages than there are), ``unknown-storage`` (metadata.yaml names a storage plugin
that is neither mcap nor sqlite3), ``missing-file`` (metadata.yaml lists a file that is not
there), ``truncate`` (the bag file cut in half).

Usage: python models/scripts/make_bag.py OUT_DIR --storage mcap|sqlite3 [--mu 0.6] [--nu 0.9]
       [--seconds 30] [--bad KIND] [--width 32 --height 24]
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import yaml
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

DATUM = (40.0631, -88.2075)
T0_S = 1_700_000_000
EARTH_R_M = 6_378_137.0


def _time(ts, t_s: float):
    sec = int(math.floor(t_s))
    return ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t_s - sec) * 1e9)) % 1_000_000_000)


def _header(ts, t_s: float, frame: str):
    return ts.types["std_msgs/msg/Header"](stamp=_time(ts, t_s), frame_id=frame)


def _latlon(east_m: float, north_m: float) -> tuple[float, float]:
    lat0, lon0 = DATUM
    lat = lat0 + math.degrees(north_m / EARTH_R_M)
    lon = lon0 + math.degrees(east_m / (EARTH_R_M * math.cos(math.radians(lat0))))
    return lat, lon


def make_bag(out: Path, storage: str = "mcap", mu: float = 0.6, nu: float = 0.9, seconds: float = 30.0,
             bad: str | None = None, width: int = 32, height: int = 24, seed: int = 0) -> dict:
    """Writes the bag folder ``out`` and returns the truth (μ, ν, counts) as a dict."""
    out = Path(out)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    rng = np.random.default_rng(seed)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    counts: dict[str, int] = {}
    with Writer(out, version=9, storage_plugin=plugin) as w:
        conns = {}

        def conn(topic: str, msgtype: str):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ts)
            return conns[topic]

        def put(topic: str, msgtype: str, msg, t_s: float):
            c = conn(topic, msgtype)
            # The recorder receives a message a few milliseconds after its stamp.
            w.write(c, int(round((t_s + 0.004) * 1e9)), ts.serialize_cdr(msg, msgtype))
            counts[topic] = counts.get(topic, 0) + 1

        tf = T["geometry_msgs/msg/TransformStamped"](
            header=_header(ts, T0_S, "base_link"),
            child_frame_id="camera_color_optical_frame",
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=0.2, y=0.0, z=0.5),
                # base_from_optical: optical z forward, x right, y down.
                rotation=T["geometry_msgs/msg/Quaternion"](x=-0.5, y=0.5, z=-0.5, w=0.5),
            ),
        )
        put("/tf_static", "tf2_msgs/msg/TFMessage", T["tf2_msgs/msg/TFMessage"](transforms=[tf]), T0_S)
        dt = 0.01
        x = y = 0.0
        yaw = 0.3
        n = int(round(seconds / dt))
        k = np.array([width * 0.6, 0, (width - 1) / 2, 0, width * 0.6, (height - 1) / 2, 0, 0, 1.0])
        for i in range(n + 1):
            t = i * dt
            ts_s = T0_S + t
            v, om = 1.0, 0.4 * math.sin(0.5 * t)
            if i % 5 == 0 and bad != "no-commands":
                twist = T["geometry_msgs/msg/Twist"](
                    linear=T["geometry_msgs/msg/Vector3"](x=v, y=0.0, z=0.0),
                    angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=om),
                )
                put("/cmd_vel", "geometry_msgs/msg/Twist", twist, ts_s)
            if i % 10 == 0:
                joy = T["sensor_msgs/msg/Joy"](header=_header(ts, ts_s, "joy"), axes=np.array([v, om], dtype=np.float32),
                                               buttons=np.array([0, 1], dtype=np.int32))
                put("/joy", "sensor_msgs/msg/Joy", joy, ts_s)
            if i % 5 == 0:
                q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
                imu = T["sensor_msgs/msg/Imu"](
                    header=_header(ts, ts_s, "imu_link"),
                    orientation=q,
                    orientation_covariance=np.array([1e-4, 0, 0, 0, 1e-4, 0, 0, 0, 1e-4]),
                    angular_velocity=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=nu * om),
                    angular_velocity_covariance=np.zeros(9),
                    linear_acceleration=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=9.81),
                    linear_acceleration_covariance=np.zeros(9),
                )
                put("/imu/data", "sensor_msgs/msg/Imu", imu, ts_s)
            if i % 10 == 0 and bad != "no-gnss":
                lat, lon = _latlon(x + rng.normal(0, 0.02), y + rng.normal(0, 0.02))
                status = T["sensor_msgs/msg/NavSatStatus"](status=2, service=1)
                var = 0.05**2
                fix = T["sensor_msgs/msg/NavSatFix"](
                    header=_header(ts, ts_s, "gnss_link"), status=status, latitude=lat, longitude=lon, altitude=200.0,
                    position_covariance=np.array([var, 0, 0, 0, var, 0, 0, 0, 4 * var]), position_covariance_type=2,
                )
                if bad == "wrong-type":
                    put("/fix", "sensor_msgs/msg/Imu", imu, ts_s)
                else:
                    put("/fix", "sensor_msgs/msg/NavSatFix", fix, ts_s)
            if i % 50 == 0:
                frame = "camera_color_optical_frame"
                enc = "yuv422" if bad == "bad-encoding" else "rgb8"
                rgb = rng.integers(0, 255, size=(height, width, 3), dtype=np.uint8)
                data = rgb.reshape(-1) if enc == "rgb8" else rgb[:, :, :2].reshape(-1)
                img = T["sensor_msgs/msg/Image"](header=_header(ts, ts_s, frame), height=height, width=width, encoding=enc,
                                                 is_bigendian=0, step=width * (3 if enc == "rgb8" else 2), data=data)
                put("/camera/color/image_raw", "sensor_msgs/msg/Image", img, ts_s)
                depth_mm = np.full((height, width), 3000, dtype="<u2")
                dimg = T["sensor_msgs/msg/Image"](header=_header(ts, ts_s, frame), height=height, width=width,
                                                  encoding="16UC1", is_bigendian=0, step=width * 2,
                                                  data=depth_mm.view(np.uint8).reshape(-1))
                put("/camera/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image", dimg, ts_s)
                roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
                info = T["sensor_msgs/msg/CameraInfo"](
                    header=_header(ts, ts_s, frame), height=height, width=width, distortion_model="plumb_bob",
                    d=np.zeros(5), k=k, r=np.eye(3).reshape(-1), p=np.array([k[0], 0, k[2], 0, 0, k[4], k[5], 0, 0, 0, 1, 0.0]),
                    binning_x=0, binning_y=0, roi=roi,
                )
                put("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", info, ts_s)
            x += mu * v * math.cos(yaw) * dt
            y += mu * v * math.sin(yaw) * dt
            yaw += nu * om * dt
    files = sorted(p for p in out.iterdir() if p.suffix in (".mcap", ".db3"))
    meta = out / "metadata.yaml"
    if bad == "lie":
        info = yaml.safe_load(meta.read_text())
        for t in info["rosbag2_bagfile_information"]["topics_with_message_count"]:
            if t["topic_metadata"]["name"] == "/fix":
                t["message_count"] += 1
        meta.write_text(yaml.safe_dump(info))
    elif bad == "unknown-storage":
        info = yaml.safe_load(meta.read_text())
        info["rosbag2_bagfile_information"]["storage_identifier"] = "rosbag_v3"
        meta.write_text(yaml.safe_dump(info))
    elif bad == "missing-file":
        files[0].rename(files[0].with_name("elsewhere" + files[0].suffix + ".bak"))
    elif bad == "truncate":
        data = files[0].read_bytes()
        files[0].write_bytes(data[: len(data) // 2])
    return {"mu": mu, "nu": nu, "seconds": seconds, "counts": counts, "files": [str(f) for f in files]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--storage", choices=["mcap", "sqlite3"], default="mcap")
    ap.add_argument("--mu", type=float, default=0.6)
    ap.add_argument("--nu", type=float, default=0.9)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--bad", default=None)
    ap.add_argument("--width", type=int, default=32)
    ap.add_argument("--height", type=int, default=24)
    a = ap.parse_args()
    truth = make_bag(a.out, a.storage, a.mu, a.nu, a.seconds, a.bad, a.width, a.height)
    print(json.dumps(truth))


if __name__ == "__main__":
    main()
