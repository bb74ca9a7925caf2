#!/usr/bin/env bash
# The `paper` config on a GPU machine, in one command: sim drives recorded and labelled, the
# paper config trained under torchrun (DDP, one process per GPU, AMP), its ablation table on the
# drives its split held out, then `learn` from it for a short fine-tune, which writes the card.
# Usage: models/scripts/train_paper.sh OUT_DIR [TRAIN_MINUTES] [SECONDS_PER_RUN] [RUNS_PER_ROUTE]
# Env: GPUS (default: every GPU nvidia-smi lists, else 1), LEARN_MINUTES (default 10),
# WAYFASTER_BIN (the release binary make_sim_dataset.sh records and labels with), DATA (an
# already labelled dataset to use instead of recording one).
# Writes OUT_DIR/data (labelled drives), OUT_DIR/paper (paper.onnx + parts, curve, run summary,
# paper.eval.md) and OUT_DIR/card (paper-ft.onnx + parts, card.md, card.json, curve.png).
set -euo pipefail
out=$(realpath -m "${1:?usage: train_paper.sh OUT_DIR [TRAIN_MINUTES] [SECONDS_PER_RUN] [RUNS_PER_ROUTE]}")
minutes=${2:-120}
secs=${3:-300}
runs=${4:-4}
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
py="${WAYFASTER_VENV:-$HOME/.cache/wayfaster/venv}/bin/python"
torchrun="$(dirname "$py")/torchrun"
gpus=${GPUS:-$( (nvidia-smi -L 2>/dev/null || true) | grep -c '^GPU' || true)}
[[ "$gpus" -ge 1 ]] || gpus=1
data=${DATA:-$out/data}
cd "$root/models"
if [[ -z "${DATA:-}" ]]; then
  echo "[paper] 1/4: recording and labelling sim drives into $data" >&2
  bash scripts/make_sim_dataset.sh "$data" "$secs" "$runs"
fi
echo "[paper] 2/4: training the paper config on $gpus GPU(s) for $minutes min" >&2
"$torchrun" --standalone --nproc_per_node "$gpus" -m wayfaster_train train --config paper --data "$data" \
  --out "$out/paper" --name paper --max-minutes "$minutes" --val-fraction 0.2 --seed 0 --batch-size 4 --workers 4
echo "[paper] 3/4: the ablation table on the held-out drives" >&2
"$py" -m wayfaster_train eval --model "$out/paper/paper.onnx" --data "$data" --split val --val-fraction 0.2 --seed 0 \
  --max-samples "${EVAL_SAMPLES:-1200}" --threads 8 --table "$out/paper/paper.eval.md" --quiet
echo "[paper] 4/4: learn from it (${LEARN_MINUTES:-10} min) and write the card" >&2
"$torchrun" --standalone --nproc_per_node "$gpus" -m wayfaster_train learn --data "$data" --from "$out/paper/paper.onnx" \
  --config paper --out "$out/card" --name paper-ft --budget-min "${LEARN_MINUTES:-10}" --val-fraction 0.2 --seed 0 \
  --max-eval-samples "${EVAL_SAMPLES:-1200}" --threads 8 --batch-size 4 --freeze-bn 0 --workers 4
