"""Loads models/scripts/make_fixture.py (a script, not a package) for the tests."""

from __future__ import annotations

import importlib.util
from pathlib import Path

_path = Path(__file__).resolve().parents[1] / "scripts" / "make_fixture.py"
_spec = importlib.util.spec_from_file_location("make_fixture", _path)
make_fixture_module = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make_fixture_module)

make_fixture = make_fixture_module.make_fixture
make_mcap_fixture = make_fixture_module.make_mcap_fixture
mu_field = make_fixture_module.mu_field
