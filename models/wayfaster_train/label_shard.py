"""``label-shard``: this process's share of the labelling, for a ``torchrun`` job's workers.

``python -m wayfaster_train label-shard --bin PATH/wayfaster --out DIR RECORDINGS...`` sorts the
recordings (files, or folders of ``*.mcap``) by path, so that every process sees the same list,
takes recording i when ``i % WORLD_SIZE == RANK`` (``torchrun`` sets both; alone it is 0 of 1),
and runs ``wayfaster label IN --out DIR/<IN's name>`` on each, ``--jobs`` at a time. An output that
is already complete (``wayfaster label`` writes by rename, so a file there with the MCAP magic
at both ends is whole) is skipped, so a rerun of a killed job redoes only what is missing. No
scheduler beyond that modulo split: ``torchrun`` starts and restarts the processes.

A recording that cannot be labelled (no GNSS, not an MCAP) is named with the labeller's reason,
and the others go on; the exit status is 0 then too, so that ``torchrun`` does not stop the
other workers. Two inputs with one file name would write one output: refused (exit 2).
The last line on stdout is ``{"label_shard": {"rank", "world"}, "labelled", "complete",
"failed": [{"recording", "reason"}], "seconds"}``; a line per recording goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

MCAP_MAGIC = b"\x89MCAP0\r\n"


def shard(items: list, rank: int, world: int) -> list:
    """The items of process ``rank`` of ``world``: every ``world``-th one from ``rank``."""
    if world < 1 or not 0 <= rank < world:
        raise ValueError(f"rank {rank} of world {world}")
    return [x for i, x in enumerate(items) if i % world == rank]


def recordings(args: list[str]) -> list[Path]:
    """The recordings named: files as given, folders as their ``*.mcap`` (recursively), sorted
    by path and without repeats."""
    out: set[Path] = set()
    for a in map(Path, args):
        if a.is_dir():
            out.update(p.resolve() for p in a.rglob("*.mcap"))
        else:
            out.add(a.resolve())
    return sorted(out, key=str)


def complete(path: Path) -> bool:
    """Whether ``path`` is a whole MCAP file (the magic at its start and at its end)."""
    try:
        size = path.stat().st_size
        if size < 2 * len(MCAP_MAGIC):
            return False
        with open(path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
            f.seek(size - len(MCAP_MAGIC))
            return head == MCAP_MAGIC and f.read() == MCAP_MAGIC
    except OSError:
        return False


def label_one(binary: str, src: Path, dst: Path) -> tuple[str, str]:
    """Runs the labeller; returns ("labelled", its last line) or ("failed", the reason)."""
    try:
        p = subprocess.run([binary, "label", str(src), "--out", str(dst)], capture_output=True, text=True)
    except OSError as e:
        return "failed", f"cannot run {binary}: {e}"
    text = [ln for ln in (p.stdout + "\n" + p.stderr).splitlines() if ln.strip()]
    if p.returncode != 0:
        return "failed", (text[-1] if text else f"exit status {p.returncode}")
    return "labelled", (text[-1] if text else "")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bin", required=True, help="the wayfaster binary")
    ap.add_argument("--out", required=True, help="the folder for the labelled copies")
    ap.add_argument("--jobs", type=int, default=1, help="labellers run at once by this process")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("recordings", nargs="+", help="recordings (*.mcap) or folders of them")
    return ap


def main(argv: list[str] | None = None) -> None:
    a = build_parser().parse_args(argv)
    rank, world = int(os.environ.get("RANK", "0")), int(os.environ.get("WORLD_SIZE", "1"))
    tag = f"[label-shard {rank}/{world}]"
    binary = str(Path(a.bin).resolve()) if Path(a.bin).exists() else a.bin
    if not (Path(binary).is_file() and os.access(binary, os.X_OK)):
        print(f"{tag} error: {a.bin} is not an executable wayfaster binary", file=sys.stderr)
        sys.exit(2)
    recs = recordings(a.recordings)
    if not recs:
        print(f"{tag} error: no recording in {' '.join(a.recordings)}", file=sys.stderr)
        sys.exit(2)
    names: dict[str, Path] = {}
    for r in recs:
        if r.name in names:
            print(f"{tag} error: {names[r.name]} and {r} would both be written to {Path(a.out) / r.name}", file=sys.stderr)
            sys.exit(2)
        names[r.name] = r
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    mine = shard(recs, rank, world)
    t0 = time.monotonic()
    result = {"label_shard": {"rank": rank, "world": world}, "labelled": [], "complete": [], "failed": []}
    todo = []
    for r in mine:
        if complete(out / r.name):
            result["complete"].append(r.name)
            print(f"{tag} {r.name}: already labelled in {out}, skipped", file=sys.stderr)
        else:
            todo.append(r)
    from tqdm import tqdm

    bar = tqdm(total=len(todo), desc=f"label {rank}/{world}", disable=a.quiet, file=sys.stderr)
    with ThreadPoolExecutor(max_workers=max(1, a.jobs)) as pool:
        for r, (status, line) in zip(todo, pool.map(lambda r: label_one(binary, r, out / r.name), todo)):
            bar.update(1)
            if status == "labelled":
                result["labelled"].append(r.name)
                print(f"{tag} {r.name}: {line}", file=sys.stderr)
            else:
                result["failed"].append({"recording": r.name, "reason": line})
                print(f"{tag} {r.name}: not labelled: {line}", file=sys.stderr)
    bar.close()
    result["seconds"] = round(time.monotonic() - t0, 2)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
