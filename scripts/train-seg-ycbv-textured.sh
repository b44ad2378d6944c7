#!/usr/bin/env bash
# Resumable: renders what is missing of the textured YCB-Video renders, then trains (or resumes)
# configs/train-seg-ycbv-textured.toml. Log: out/runs/ycbv-seg-textured/train.log
#   nohup bash scripts/train-seg-ycbv-textured.sh &
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
MODELS=${MODELS:-../shared/data/ycbv-sample/models}
RUN=out/runs/ycbv-seg-textured
mkdir -p "$RUN"
exec >>"$RUN/train.log" 2>&1
echo "== $(date -u +%FT%TZ) start"
"$BIN/csa6d" train-render out/data/ycbv-val3 --seeds 9001-9030 --frames 3 --models "$MODELS"
"$BIN/csa6d" train-render out/data/ycbv-train3 --seeds "${SEEDS:-1-2400}" --frames 3 --models "$MODELS"
if [ -f "$RUN/seg-state.pt" ]; then
  "$BIN/csa6d" train-seg --config configs/train-seg-ycbv-textured.toml --resume
else
  "$BIN/csa6d" train-seg --config configs/train-seg-ycbv-textured.toml
fi
echo "== $(date -u +%FT%TZ) done"
