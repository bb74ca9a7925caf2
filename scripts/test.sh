#!/usr/bin/env bash
# Runs every test: formatting, lints, Rust unit and end-to-end tests, Python tests, and the
# console's unit and browser tests. This is what `.ci/run` runs.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
source scripts/setup.sh
# A clean run gains nothing from incremental caches, and they double the size of the build on disk.
export CARGO_INCREMENTAL="${CARGO_INCREMENTAL:-0}"

step() { printf '\n== %s\n' "$*" >&2; }

step "cargo fmt --check"
cargo fmt --all -- --check
step "cargo clippy -D warnings"
cargo clippy --workspace --all-targets --locked -- -D warnings
if [[ -f web/package.json ]]; then
  step "web: build"
  (cd web && npm run --silent build)
fi
step "cargo test"
cargo test --workspace --locked
if [[ -f models/pyproject.toml ]]; then
  step "models: pytest"
  (cd models && "$WAYFASTER_VENV/bin/python" -m pytest -q)
fi
if [[ -f web/package.json ]]; then
  step "web: vitest"
  (cd web && npm run --silent test)
  step "web: browser tests (Playwright + Chromium) against the real server"
  # The test profile's binary, which the Rust end-to-end tests built already; it lands in target/debug.
  cargo build --profile test -p server --bin wayfaster --locked
  (cd web && npm run --silent e2e)
fi
printf '\nall tests passed\n' >&2
