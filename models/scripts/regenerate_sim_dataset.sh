#!/usr/bin/env bash
# The dataset the shipped model's evaluation in models/README.md was measured on: 8 held-out
# exploring drives and 29 training drives (13 careful oracle drives, 16 exploring), 240 s each,
# recorded with `wayfaster sim record` and labelled with `wayfaster label`. An exploring drive
# that is stopped head-on by a trunk gives up on its waypoint after 10 s and backs off.
# Usage: models/scripts/regenerate_sim_dataset.sh OUT_DIR [JOBS]   (writes OUT_DIR/heldout, OUT_DIR/train)
# JOBS drives are recorded at once (default 1; 2 on a 2-core machine takes about 20 min in all).
# Runs already there are skipped, so an interrupted build resumes.
set -uo pipefail
out=$(realpath -m "${1:?usage: regenerate_sim_dataset.sh OUT_DIR}")
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
bin="${WAYFASTER_BIN:-${CARGO_TARGET_DIR:-$root/target}/release/wayfaster}"
[[ -x "$bin" ]] || { echo "no $bin: build it with cargo build --release -p server" >&2; exit 2; }
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
secs=240
jobs_max=${2:-1}
[[ $jobs_max =~ ^[1-9][0-9]*$ ]] || { echo "JOBS must be a positive whole number, not '$jobs_max'" >&2; exit 2; }
one() { # DIR NAME sim-record-args...
  local dir=$1 name=$2; shift 2
  [[ -f $dir/$name.mcap ]] && return
  mkdir -p "$dir/raw"
  while (($(jobs -rp | wc -l) >= jobs_max)); do wait -n; done
  (
    "$bin" sim record "$@" --duration-s $secs --out "$dir/raw/$name.mcap" --plain-progress 2>/dev/null | tail -n1
    "$bin" label "$dir/raw/$name.mcap" --out "$dir/$name.mcap" 2>&1 | tail -n1
    rm -f "$dir/raw/$name.mcap"
  ) &
}
ex() { one "$1" "$2-$3-$4" --scenario "$2" --route "$3" --seed "$4" --perception oracle --explore --stall-timeout-s 10 --lighting random; }
H=$out/heldout T=$out/train
ex "$H" belltower random 103
ex "$H" forest-loop random 102
ex "$H" forest-loop scripted 102
ex "$H" open-field random 102
# 4 more held out, so that differences of 0.01 between the ablation models can be told from noise.
ex "$H" belltower scripted 103; ex "$H" belltower random 104
ex "$H" forest-loop scripted 105; ex "$H" open-field scripted 103
for s in 1 2 3 4; do one "$T" careful-belltower-random-$s --scenario belltower --route random --seed $s --perception oracle --lighting fixed; done
for s in 5 6 7 8 9; do one "$T" careful-belltower-random-$s --scenario belltower --route random --seed $s --perception oracle --lighting random; done
for s in 1 2; do one "$T" careful-belltower-scripted-$s --scenario belltower --route scripted --seed $s --perception oracle --lighting random; done
ex "$T" belltower scripted 101; ex "$T" belltower scripted 102
ex "$T" belltower random 101; ex "$T" belltower random 102
ex "$T" forest-loop scripted 101; ex "$T" forest-loop random 101
ex "$T" open-field scripted 101; ex "$T" open-field scripted 102; ex "$T" open-field random 101
# More forest and open field, so that belltower (13 of the first 20) does not dominate.
for s in 1 2; do one "$T" careful-forest-loop-random-$s --scenario forest-loop --route random --seed $s --perception oracle --lighting random; done
for s in 103 104 105; do ex "$T" forest-loop random $s; done
for s in 103 104; do ex "$T" forest-loop scripted $s; done
for s in 103 104; do ex "$T" open-field random $s; done
wait
echo "dataset: $(ls "$H"/*.mcap | wc -l) held out, $(ls "$T"/*.mcap | wc -l) for training, in $out" >&2
