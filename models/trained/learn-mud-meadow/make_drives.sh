#!/usr/bin/env bash
# The drives behind this folder's card: 8 exploring drives of 150 s on random routes (seeds
# 201–208) in mud-meadow.toml, a scenario the shipped model never saw (open-field with its tall
# grass and mud moved and more of both), labelled by label-shard, then `learn` from models/lite.onnx.
# Usage: models/trained/learn-mud-meadow/make_drives.sh OUT_DIR [BUDGET_MIN=8]
set -euo pipefail
out=$(realpath -m "${1:?usage: make_drives.sh OUT_DIR [BUDGET_MIN]}")
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../../.." && pwd)"
bin="${WAYFASTER_BIN:-$root/target/release/wayfaster}"
py="${WAYFASTER_VENV:-$HOME/.cache/wayfaster/venv}/bin/python"
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
mkdir -p "$out/raw" "$out/labelled"
for seed in 201 202 203 204 205 206 207 208; do
  [[ -f "$out/raw/mud-meadow-random-$seed.mcap" ]] && continue
  nice "$bin" sim record --scenario "$here/mud-meadow.toml" --route random --seed "$seed" --perception oracle --explore \
    --lighting random --duration-s 150 --out "$out/raw/mud-meadow-random-$seed.mcap" --plain-progress 2>/dev/null | tail -n1
done
cd "$root/models"
nice "$py" -m wayfaster_train label-shard --bin "$bin" --out "$out/labelled" --jobs 2 --quiet "$out/raw" | tail -n1
nice "$py" -m wayfaster_train learn --data "$out/labelled" --from lite.onnx --out "$out/learn" --name lite-mud \
  --budget-min "${2:-8}" --val-fraction 0.25 --max-eval-samples 300 --threads 2
