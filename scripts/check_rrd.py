#!/usr/bin/env python3
"""Checks a `wayfaster export rerun` file against its recording, with readers we did not write:
the `.rrd` with Rerun's own Python SDK (`rerun-sdk`, `rerun.experimental.RrdReader`), the MCAP
with the official `mcap` reader.

It prints one JSON line: {"rrd", "recordings", "blueprints", "entities": {path: rows},
"static": [paths], "timelines": {path: [names]}, "checks": [{name, ok, want, got}], "ok"}
and exits non-zero when a check fails. The checks:
- the file holds one recording and one blueprint;
- the robot's pose (`world/body`) has one row per `/tf` message;
- the depth image and the point cloud have one row per `/raw/camera/depth` message, and the
  colour image one per `/camera/color` (JPEG) message, or per `/raw/camera/color` message in a
  recording without JPEG frames (plus the pinhole's rows);
- the BEV μ map has one row per `/bev/grid` message;
- `rhe/mu` has one row per `/rhe/estimate` message with a μ, with the same values at the same
  log times (nanoseconds, on the `time` timeline);
- every non-static entity is on both timelines, `time` and `frame`.

With --at-most (a live run's file, whose sink may drop when it falls behind), each count must
be above zero and at most the recording's, and the `rhe/mu` rows must be among the recording's.

Usage: check_rrd.py FILE.rrd RECORDING.mcap [--at-most]
"""

import json
import sys

import pyarrow as pa
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from rerun.experimental import RrdReader


def mcap_side(path):
    counts = {}
    mu = []
    pinholes = 0
    last_k = None
    factory = DecoderFactory()
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/rhe/estimate":
                v = json.loads(message.data)
                if isinstance(v.get("mu"), (int, float)):
                    mu.append((message.log_time, float(v["mu"])))
            elif channel.topic == "/raw/camera/calibration":
                # The export logs the pinhole when the intrinsics change.
                decoded = factory.decoder_for(channel.message_encoding, schema)(message.data)
                k = (tuple(decoded.K), decoded.width, decoded.height)
                if k != last_k:
                    pinholes += 1
                    last_k = k
    mu.sort()
    return counts, mu, pinholes


def rrd_side(path):
    reader = RrdReader(path)
    entities, static, timelines = {}, set(), {}
    mu = []
    for chunk in reader.stream():
        p = chunk.entity_path
        if chunk.is_static:
            static.add(p)
            continue
        entities[p] = entities.get(p, 0) + chunk.num_rows
        timelines.setdefault(p, set()).update(chunk.timeline_names)
        if p == "/rhe/mu":
            batch = chunk.to_record_batch()
            t = batch.column(batch.schema.get_field_index("time")).cast(pa.int64()).to_pylist()
            v = batch.column(batch.schema.get_field_index("Scalars:scalars")).to_pylist()
            mu.extend((ti, vi[0]) for ti, vi in zip(t, v))
    mu.sort()
    return reader, entities, sorted(static), {k: sorted(v) for k, v in timelines.items()}, mu


def main() -> int:
    args = [a for a in sys.argv[1:] if a != "--at-most"]
    at_most = "--at-most" in sys.argv[1:]
    if len(args) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    rrd, recording = args
    counts, mcap_mu, pinholes = mcap_side(recording)
    reader, entities, static, timelines, rrd_mu = rrd_side(rrd)
    checks = []

    def check(name, want, got):
        checks.append({"name": name, "ok": want == got, "want": want, "got": got})

    def count(name, want, got):
        if at_most:
            ok = 0 < got <= want
            checks.append({"name": name + " (at most)", "ok": ok, "want": want, "got": got})
        else:
            check(name, want, got)

    check("recordings", 1, len(reader.recordings()))
    check("blueprints", 1, len(reader.blueprints()))
    rows = lambda p: entities.get(p, 0)  # noqa: E731
    count("world/body rows = /tf messages", counts.get("/tf", 0), rows("/world/body"))
    depth = counts.get("/raw/camera/depth", 0)
    count("depth rows = /raw/camera/depth messages", depth, rows("/world/body/camera/image/depth"))
    count("point cloud rows = /raw/camera/depth messages", depth, rows("/world/body/camera/points"))
    # The image shown is the JPEG frame when the recording has them, else the raw one.
    colour = counts.get("/camera/color") or counts.get("/raw/camera/color", 0)
    count(
        "image rows = colour frames + pinholes",
        colour + pinholes,
        rows("/world/body/camera/image"),
    )
    count("BEV μ rows = /bev/grid messages", counts.get("/bev/grid", 0), rows("/world/bev/mu"))
    count("rhe/mu rows = /rhe/estimate messages with μ", len(mcap_mu), rows("/rhe/mu"))
    if at_most:
        recorded = dict(mcap_mu)
        same = bool(rrd_mu) and all(
            t in recorded and abs(recorded[t] - v) < 1e-9 for t, v in rrd_mu
        )
    else:
        same = len(mcap_mu) == len(rrd_mu) and all(
            a[0] == b[0] and abs(a[1] - b[1]) < 1e-9 for a, b in zip(mcap_mu, rrd_mu)
        )
    check("rhe/mu series equals the recording's (log time, μ)", True, same)
    off = sorted(p for p, t in timelines.items() if not {"time", "frame"} <= set(t))
    check("every entity on the time and frame timelines", [], off)
    ok = all(c["ok"] for c in checks)
    print(
        json.dumps(
            {
                "rrd": rrd,
                "recordings": len(reader.recordings()),
                "blueprints": len(reader.blueprints()),
                "entities": entities,
                "static": static,
                "timelines": timelines,
                "checks": checks,
                "ok": ok,
            }
        )
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
