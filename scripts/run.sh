#!/usr/bin/env bash
# Runs the main job: the console on the simulator. Extra arguments go to `wayfaster run`.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
source scripts/setup.sh
if [[ -f web/package.json ]]; then
  (cd web && npm run --silent build)
fi
cargo build --release --locked -p server
exec "${CARGO_TARGET_DIR:-$root/target}/release/wayfaster" run "$@"
