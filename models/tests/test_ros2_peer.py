"""The independent ROS 2 peer: Cyclone DDS (the `cyclonedds` package from PyPI, not our code)
plays the robot for `wayfaster run --robot ros2`. It publishes sensor_msgs/NavSatFix, Imu,
Image (colour rgb8 and depth 32FC1) and CameraInfo with the standard ROS 2 type names on `rt/...`
topics, defined here from the .msg files with its own IDL types, and subscribes to the command
topic. It checks that commands come within 1 s of a mission start, that a zero command comes
within the silence limit after it stops publishing (and the robot stays stopped), that our
commands decode with its types, and that SIGTERM ends with zero commands after motion.

It needs the `wayfaster` binary (`cargo build -p server`, or the one `cargo test` builds in
target/debug; `WAYFASTER_BIN` overrides) and is skipped, saying so, when there is none.
"""

# No `from __future__ import annotations`: Cyclone's IDL types are read from real annotations.
import base64
import json
import math
import os
import socket
import struct
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

cyclonedds = pytest.importorskip("cyclonedds")

from cyclonedds.core import Qos, Policy  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
from cyclonedds.idl.types import array, float32, float64, int8, int32, sequence, uint8, uint16, uint32  # noqa: E402,F401
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402

REPO = Path(__file__).resolve().parents[2]


# The ROS 2 message definitions (Humble), written as Cyclone IDL types.
@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class NavSatStatus(IdlStruct, typename="sensor_msgs::msg::dds_::NavSatStatus_"):
    status: int8
    service: uint16


@dataclass
class NavSatFix(IdlStruct, typename="sensor_msgs::msg::dds_::NavSatFix_"):
    header: Header
    status: NavSatStatus
    latitude: float64
    longitude: float64
    altitude: float64
    position_covariance: array[float64, 9]
    position_covariance_type: uint8


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64
    y: float64
    z: float64
    w: float64


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64
    y: float64
    z: float64


@dataclass
class Imu(IdlStruct, typename="sensor_msgs::msg::dds_::Imu_"):
    header: Header
    orientation: Quaternion
    orientation_covariance: array[float64, 9]
    angular_velocity: Vector3
    angular_velocity_covariance: array[float64, 9]
    linear_acceleration: Vector3
    linear_acceleration_covariance: array[float64, 9]


@dataclass
class Image(IdlStruct, typename="sensor_msgs::msg::dds_::Image_"):
    header: Header
    height: uint32
    width: uint32
    encoding: str
    is_bigendian: uint8
    step: uint32
    data: sequence[uint8]


@dataclass
class RegionOfInterest(IdlStruct, typename="sensor_msgs::msg::dds_::RegionOfInterest_"):
    x_offset: uint32
    y_offset: uint32
    height: uint32
    width: uint32
    do_rectify: bool


@dataclass
class CameraInfo(IdlStruct, typename="sensor_msgs::msg::dds_::CameraInfo_"):
    header: Header
    height: uint32
    width: uint32
    distortion_model: str
    d: sequence[float64]
    k: array[float64, 9]
    r: array[float64, 9]
    p: array[float64, 12]
    binning_x: uint32
    binning_y: uint32
    roi: RegionOfInterest


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3
    angular: Vector3


# The camera: 160 × 90, 0.30 m above the ground, pitched 10° down (the file's [camera]).
W, H, FX, CX, CY = 160, 90, 66.0, 79.5, 44.5
Q_BASE_FROM_CAMERA = (-0.5416752, 0.5416752, -0.4545195, 0.4545195)
CAMERA_HEIGHT_M = 0.30

ROBOT_TOML = """
[robot]
name = "peer"
profile = "terrasentia"
[topics]
gnss = "/peer/fix"
imu = "/peer/imu"
color = "/peer/color"
camera_info = "/peer/camera_info"
depth = "/peer/depth"
command = "/peer/cmd_vel"
[camera]
translation_m = [0.17, 0.06, 0.30]
rotation_xyzw = [-0.5416752, 0.5416752, -0.4545195, 0.4545195]
[time]
silent_after_ms = 1000.0
"""

LAT0, LON0 = 40.1106, -88.2073


def rotate(q, v):
    x, y, z, w = q
    # v' = q v q*, written out.
    tx = 2 * (y * v[2] - z * v[1])
    ty = 2 * (z * v[0] - x * v[2])
    tz = 2 * (x * v[1] - y * v[0])
    return (v[0] + w * tx + (y * tz - z * ty), v[1] + w * ty + (z * tx - x * tz), v[2] + w * tz + (x * ty - y * tx))


def ground_depth() -> bytes:
    """32FC1 z-depth of flat ground seen by the camera (0 above the horizon)."""
    out = bytearray()
    for v in range(H):
        for u in range(W):
            d = ((u - CX) / FX, (v - CY) / FX, 1.0)
            down = -rotate(Q_BASE_FROM_CAMERA, d)[2]
            z = CAMERA_HEIGHT_M / down if down > 1e-3 else 0.0
            out += struct.pack("<f", z if z < 20.0 else 0.0)
    return bytes(out)


def binary() -> Path | None:
    if os.environ.get("WAYFASTER_BIN"):
        return Path(os.environ["WAYFASTER_BIN"])
    for p in (REPO / "target/debug/wayfaster", REPO / "target/release/wayfaster"):
        if p.exists():
            return p
    return None


class Ws:
    """The smallest Foxglove WebSocket client: JSON text ops and service calls."""

    def __init__(self, addr: str, token: str):
        host, port = addr.rsplit(":", 1)
        self.s = socket.create_connection((host, int(port)), timeout=20)
        key = base64.b64encode(os.urandom(16)).decode()
        self.s.sendall(
            (
                f"GET /ws?token={token}&name=peer HTTP/1.1\r\nHost: {addr}\r\nUpgrade: websocket\r\n"
                f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                "Sec-WebSocket-Protocol: foxglove.websocket.v1\r\n\r\n"
            ).encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:
            head += self.s.recv(1)
        assert b" 101 " in head.split(b"\r\n")[0], head
        self.services: dict[str, int] = {}
        self.next_call = 1

    def _read_exact(self, n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            chunk = self.s.recv(n - len(buf))
            if not chunk:
                raise ConnectionError("closed")
            buf += chunk
        return buf

    def recv(self):
        b0, b1 = self._read_exact(2)
        n = b1 & 0x7F
        if n == 126:
            n = struct.unpack(">H", self._read_exact(2))[0]
        elif n == 127:
            n = struct.unpack(">Q", self._read_exact(8))[0]
        payload = self._read_exact(n)
        op = b0 & 0x0F
        if op == 1:
            msg = json.loads(payload)
            if msg.get("op") == "advertiseServices":
                for s in msg["services"]:
                    self.services[s["name"]] = s["id"]
            return msg
        return payload if op == 2 else None

    def send(self, opcode: int, payload: bytes):
        mask = os.urandom(4)
        n = len(payload)
        head = bytes([0x80 | opcode])
        if n < 126:
            head += bytes([0x80 | n])
        elif n < 65536:
            head += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            head += bytes([0x80 | 127]) + struct.pack(">Q", n)
        self.s.sendall(head + mask + bytes(c ^ mask[i % 4] for i, c in enumerate(payload)))

    def call(self, name: str, req: dict):
        while name not in self.services:
            self.recv()
        call = self.next_call
        self.next_call += 1
        body = json.dumps(req).encode()
        frame = bytes([2]) + struct.pack("<III", self.services[name], call, 4) + b"json" + body
        self.send(2, frame)
        while True:
            m = self.recv()
            if isinstance(m, bytes) and m[0] == 3 and struct.unpack("<I", m[5:9])[0] == call:
                enc_len = struct.unpack("<I", m[9:13])[0]
                return True, json.loads(m[13 + enc_len :])
            if isinstance(m, dict) and m.get("op") == "serviceCallFailure" and m.get("callId") == call:
                return False, m.get("message", "")


@dataclass
class Peer:
    """The Cyclone DDS robot: publishes sensors until told to stop, records commands."""

    domain: int
    publishing: bool = True
    stop: bool = False
    commands: list = field(default_factory=list)
    error: Exception | None = None

    def run(self):
        try:
            self._run()
        except Exception as e:  # noqa: BLE001 - the test reports it
            self.error = e

    def _run(self):
        dp = DomainParticipant(self.domain)
        sensor = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(5))
        reliable = Qos(Policy.Reliability.Reliable(0), Policy.History.KeepLast(10))
        fix_w = DataWriter(dp, Topic(dp, "rt/peer/fix", NavSatFix), sensor)
        imu_w = DataWriter(dp, Topic(dp, "rt/peer/imu", Imu), sensor)
        color_w = DataWriter(dp, Topic(dp, "rt/peer/color", Image), sensor)
        depth_w = DataWriter(dp, Topic(dp, "rt/peer/depth", Image), sensor)
        info_w = DataWriter(dp, Topic(dp, "rt/peer/camera_info", CameraInfo), sensor)
        cmd_r = DataReader(dp, Topic(dp, "rt/peer/cmd_vel", Twist), reliable)
        depth = list(ground_depth())
        color = [60, 140, 50] * (W * H)
        ident = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]
        yaw = 0.3
        q = Quaternion(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
        tick = 0
        while not self.stop:
            if self.publishing:
                now = time.time_ns()
                hdr = Header(Time(now // 1_000_000_000, now % 1_000_000_000), "peer")
                if tick % 5 == 0:
                    fix_w.write(NavSatFix(hdr, NavSatStatus(2, 1), LAT0, LON0, 200.0, [0.0004, 0, 0, 0, 0.0004, 0, 0, 0, 0.001], 3))
                if tick % 10 == 0:
                    cam = Header(hdr.stamp, "peer_camera")
                    info_w.write(CameraInfo(cam, H, W, "plumb_bob", [0.0] * 5, [FX, 0, CX, 0, FX, CY, 0, 0, 1], ident, [FX, 0, CX, 0, 0, FX, CY, 0, 0, 0, 1, 0], 0, 0, RegionOfInterest(0, 0, 0, 0, False)))
                    # A real camera's pixels never repeat exactly (sensor noise); the server
                    # takes a bit-identical frame for a frozen camera and does not map it. So
                    # the first pixel carries a frame counter.
                    color[0] = (tick // 10) % 256
                    color_w.write(Image(cam, H, W, "rgb8", 0, W * 3, color))
                    depth_w.write(Image(cam, H, W, "32FC1", 0, W * 4, depth))
                imu_w.write(Imu(hdr, q, [0.001] * 9, Vector3(0, 0, 0), [0.0] * 9, Vector3(0, 0, 9.8), [0.0] * 9))
            for s in cmd_r.take(N=100):
                if isinstance(s, Twist):
                    self.commands.append((time.monotonic(), s.linear.x, s.angular.z))
            tick += 1
            time.sleep(0.02)


def test_a_cyclone_dds_peer_drives_and_is_driven(tmp_path):
    exe = binary()
    if exe is None:
        pytest.skip("no wayfaster binary (cargo build -p server first)")
    domain = 150 + os.getpid() % 80
    cfg = tmp_path / "peer.toml"
    cfg.write_text(ROBOT_TOML)
    peer = Peer(domain)
    thread = threading.Thread(target=peer.run, daemon=True)
    thread.start()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), WAYFASTER_WEB_DIR="/nonexistent", XDG_RUNTIME_DIR="/tmp")
    proc = subprocess.Popen(
        [str(exe), "run", "--robot", "ros2", "--robot-config", str(cfg), "--perception", "geometric",
         "--bind", "127.0.0.1:0", "--token", "peer", "--no-record", "--deadman-s", "30"],
        stdout=subprocess.PIPE, text=True, env=env,
    )
    try:
        addr = None
        for line in proc.stdout:
            if line.startswith("listening on "):
                addr = line.split()[-1]
                break
        assert addr, f"the server never said where it listens (peer: {peer.error!r})"
        threading.Thread(target=lambda: [None for _ in proc.stdout], daemon=True).start()
        ws = Ws(addr, "peer")
        ok, r = ws.call("/control/acquire", {"name": "peer"})
        assert ok, r
        ok, r = ws.call("/mission/set_waypoints", {"waypoints": [{"lat_deg": LAT0 + 10 / 111_320, "lon_deg": LON0}]})
        assert ok, r
        deadline = time.monotonic() + 40
        while True:
            ok, r = ws.call("/mission/start", {})
            if ok:
                break
            assert "cannot start" in r, r
            assert time.monotonic() < deadline, f"never startable: {r}"
            time.sleep(0.5)
        assert peer.error is None, repr(peer.error)
        started = time.monotonic()
        # Commands keep coming at the controller's rate, decoded with Cyclone's own Twist.
        time.sleep(3)
        seen = [c for c in peer.commands if c[0] >= started]
        assert seen and seen[0][0] - started < 1.0, f"no command within 1 s of the start: {peer.commands[-3:]}"
        assert any(abs(v) > 1e-3 or abs(w) > 1e-3 for _, v, w in seen), f"only zero commands: {seen[-5:]}"
        # The robot goes quiet: a zero command within the silence limit (1 s) and a margin.
        peer.publishing = False
        quiet = time.monotonic()
        time.sleep(2.5)
        late = [c for c in peer.commands if c[0] >= quiet]
        zero = [c for c in late if c[1] == 0.0 and c[2] == 0.0]
        assert zero, f"no zero command after the sensors stopped: {late[-5:]}"
        assert zero[0][0] - quiet < 1.5, f"the first zero came {zero[0][0] - quiet:.2f} s after silence"
        assert all(c[1] == 0.0 and c[2] == 0.0 for c in late if c[0] > zero[0][0]), "moved again while silent"
        # The sensors come back and the operator resumes: the robot moves again. Then the
        # server is stopped with SIGTERM (as systemd or docker stop does): its last words to
        # the robot are zeros.
        peer.publishing = True
        time.sleep(1.5)
        ok, r = ws.call("/mission/resume", {})
        assert ok, r
        resumed = time.monotonic()
        time.sleep(2.0)
        moving = [c for c in peer.commands if c[0] >= resumed and (c[1] != 0.0 or c[2] != 0.0)]
        assert moving, f"no motion after the resume: {peer.commands[-5:]}"
        stopped_at = time.monotonic()
        proc.terminate()
        proc.wait(timeout=15)
        time.sleep(0.5)
        tail = [c for c in peer.commands if c[0] >= stopped_at]
        assert tail and tail[-1][1] == 0.0 and tail[-1][2] == 0.0, f"the last command was not zero: {tail[-5:]}"
        zeros_at_exit = sum(1 for c in tail if c[1] == 0.0 and c[2] == 0.0)
        print(
            f"peer: {len(moving)} moving commands after the resume, {zeros_at_exit} zeros at SIGTERM"
        )
        print(
            f"peer: first command {seen[0][0] - started:.3f} s after the start, "
            f"{len(seen)} commands in 3 s (max v {max(v for _, v, _ in seen):.2f} m/s), "
            f"first zero {zero[0][0] - quiet:.3f} s after the sensors stopped"
        )
    finally:
        peer.stop = True
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
        thread.join(timeout=5)
