#!/usr/bin/env python3
"""Writes docs/plan-example-map.png, the input of the `wayfaster plan` example in the README.

A 100x100 grey map at 0.1 m per pixel, forward up, the robot at pixel row 80 (x = 0):
open ground (255 -> mu = nu = 1), a wall (0), a post (0) and a band of tall grass
(204 -> mu = nu = 0.8). Standard library only (zlib + struct).
Usage: python3 scripts/make_plan_example_map.py [OUT.png]
"""
import struct
import sys
import zlib

W = H = 100
CELL = 0.1
X_MIN = -2.0


def grey_at(x, y):
    """Traction (0-255) at ego (x forward, y left) in metres."""
    if 3.0 <= x <= 3.5 and -0.5 <= y <= 2.5:
        return 0  # a wall across the left of the route
    if 5.0 <= x <= 5.6 and -2.2 <= y <= -1.4:
        return 0  # a post on the right
    if 6.2 <= x <= 7.0:
        return 204  # tall grass across the whole map
    return 255


def main(out):
    rows = []
    for row in range(H):
        x = X_MIN + (H - 1 - row + 0.5) * CELL
        line = bytearray([0])  # filter type: none
        for col in range(W):
            y = (W / 2 - col - 0.5) * CELL
            line.append(grey_at(x, y))
        rows.append(bytes(line))

    def chunk(kind, data):
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)

    png = b"\x89PNG\r\n\x1a\n"
    png += chunk(b"IHDR", struct.pack(">IIBBBBB", W, H, 8, 0, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(b"".join(rows), 9))
    png += chunk(b"IEND", b"")
    with open(out, "wb") as f:
        f.write(png)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "docs/plan-example-map.png")
