"""models/MODELS.sha256 names every model file kept in the tree, with its SHA-256.

A model that changes without the manifest, or arrives without being listed, fails here. After a
retrain, write the manifest again (models/README.md, "What this folder holds"):

    cd models && git ls-files --cached --others --exclude-standard -- '*.onnx' | LC_ALL=C sort | xargs sha256sum > MODELS.sha256
"""

from __future__ import annotations

import hashlib
import re
import subprocess
from pathlib import Path

MODELS = Path(__file__).resolve().parents[1]
MANIFEST = MODELS / "MODELS.sha256"
# sha256sum's format: the hex digest, a space, then a space (text) or '*' (binary), then the path.
LINE = re.compile(r"^([0-9a-f]{64}) [ *](.+)$")


def read_manifest() -> dict[str, str]:
    entries: dict[str, str] = {}
    for number, line in enumerate(MANIFEST.read_text().splitlines(), start=1):
        m = LINE.match(line)
        assert m, f"MODELS.sha256 line {number} is not '<sha256>  <path>': {line!r}"
        digest, path = m.groups()
        assert path not in entries, f"MODELS.sha256 lists {path} twice (line {number})"
        assert not Path(path).is_absolute() and ".." not in Path(path).parts, (
            f"MODELS.sha256 line {number}: {path} must be relative to models/ and stay inside it"
        )
        entries[path] = digest
    return entries


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def onnx_files_under_models() -> set[str]:
    """The .onnx files git tracks or would add under models/ (ignored scratch exports, such as
    the random-weight ones `bench perceive` writes, are left out). Outside a git checkout, every
    .onnx file on disk but the training runs' checkpoints."""
    try:
        out = subprocess.run(
            ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard", "--", "*.onnx"],
            cwd=MODELS,
            capture_output=True,
            check=True,
        ).stdout
        return {p for p in out.decode().split("\0") if p and (MODELS / p).is_file()}
    except (OSError, subprocess.CalledProcessError):
        return {p.relative_to(MODELS).as_posix() for p in MODELS.rglob("*.onnx") if "runs" not in p.relative_to(MODELS).parts}


def test_every_listed_model_file_exists_with_its_hash():
    entries = read_manifest()
    assert entries, "MODELS.sha256 lists no file"
    missing = sorted(p for p in entries if not (MODELS / p).is_file())
    assert not missing, f"MODELS.sha256 lists files that are not there: {missing}"
    changed = sorted(p for p, digest in entries.items() if sha256(MODELS / p) != digest)
    assert not changed, (
        f"these files do not match their SHA-256 in MODELS.sha256: {changed}; "
        "if the change is meant, write the manifest again (see this test's docstring)"
    )


def test_every_onnx_file_under_models_is_listed():
    unlisted = sorted(onnx_files_under_models() - set(read_manifest()))
    assert not unlisted, (
        f"these .onnx files are not in models/MODELS.sha256: {unlisted}; add a model there "
        "(see this test's docstring), or delete it if it is a scratch export"
    )


def test_the_shipped_model_and_its_twins_are_listed():
    entries = read_manifest()
    shipped = [f"lite{part}.onnx" for part in ("", ".image", ".compress", ".fusion", ".frame")]
    twins = [f"trained/ablation/lite-{v}{part}.onnx" for v in ("vision", "voxel") for part in ("", ".image", ".compress", ".fusion", ".frame")]
    absent = [p for p in shipped + twins if p not in entries]
    assert not absent, f"MODELS.sha256 lacks part of the shipped model or its twins: {absent}"
