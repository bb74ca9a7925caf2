"""No tracked file outside models/ is over 10 MB.

Git keeps every version of every file it was given, so one large file committed by mistake (a
recording, a build output, a model in the wrong folder) stays in every clone for good. Models
belong in models/, where MODELS.sha256 lists each one (test_manifest.py).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LIMIT_BYTES = 10 * 1000 * 1000  # 10 MB


def tracked_files() -> list[str]:
    """Paths relative to the repository root, as `git ls-files` lists them (the index, so a
    file added but not yet committed counts)."""
    try:
        inside = subprocess.run(
            ["git", "rev-parse", "--is-inside-work-tree"], cwd=ROOT, capture_output=True, text=True
        )
    except OSError as e:
        pytest.skip(f"git is not installed ({e}), so the tracked files cannot be listed")
    if inside.returncode != 0 or inside.stdout.strip() != "true":
        pytest.skip(f"{ROOT} is not a git checkout, so there are no tracked files to check")
    out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    return [p for p in out.decode().split("\0") if p]


def test_no_tracked_file_outside_models_is_over_10_mb():
    files = tracked_files()
    assert files, "git ls-files listed nothing"
    large = []
    for rel in files:
        if rel.startswith("models/"):
            continue
        path = ROOT / rel
        # A file deleted from the work tree but still in the index, or a submodule, has no size here.
        if path.is_file() and not path.is_symlink():
            size = path.stat().st_size
            if size > LIMIT_BYTES:
                large.append(f"{rel} ({size / 1e6:.1f} MB)")
    assert not large, (
        f"tracked files over {LIMIT_BYTES / 1e6:.0f} MB outside models/: {', '.join(large)}; "
        "keep large data out of git (recordings are git-ignored), or put a model under models/ "
        "and list it in models/MODELS.sha256"
    )
