#!/usr/bin/env bash
# Builds a labelled sim dataset: `wayfaster sim record` over the scenarios (scripted and random
# routes, exploring driver, random sun per seed), then `wayfaster label` on each recording.
# Usage: models/scripts/make_sim_dataset.sh OUT_DIR [SECONDS_PER_RUN] [RUNS_PER_ROUTE]
# Writes OUT_DIR/<scenario>-<route>-<seed>.mcap (labelled); skips runs already there, so an
# interrupted build resumes. The raw recording is deleted once its labelled copy is complete.
set -euo pipefail
out=$(realpath -m "${1:?usage: make_sim_dataset.sh OUT_DIR [SECONDS_PER_RUN] [RUNS_PER_ROUTE]}")
secs=${2:-300}
runs=${3:-4}
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
bin="${WAYFASTER_BIN:-${CARGO_TARGET_DIR:-$root/target}/release/wayfaster}"
[[ -x "$bin" ]] || { echo "no $bin: build it with cargo build --release -p server" >&2; exit 2; }
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
mkdir -p "$out/raw"
plan=()
for scenario in belltower forest-loop open-field; do
  for route in scripted random; do
    for ((i = 1; i <= runs; i++)); do plan+=("$scenario $route $((i + 100))"); done
  done
done
n=0
for item in "${plan[@]}"; do
  read -r scenario route seed <<<"$item"
  n=$((n + 1))
  name="$scenario-$route-$seed"
  [[ -f "$out/$name.mcap" ]] && continue
  echo "[$n/${#plan[@]}] $name" >&2
  nice "$bin" sim record --scenario "$scenario" --route "$route" --seed "$seed" --perception oracle \
    --explore --lighting random --duration-s "$secs" --out "$out/raw/$name.mcap" --plain-progress 2>/dev/null | tail -n1
  nice "$bin" label "$out/raw/$name.mcap" --out "$out/$name.mcap" 2>&1 | tail -n1
  rm -f "$out/raw/$name.mcap"
done
echo "dataset: $(ls "$out"/*.mcap | wc -l) labelled recordings in $out" >&2
