#!/usr/bin/env bash
# Resumable: renders what is missing of the flat-clutter renders, then trains (or resumes)
# configs/train-seg-ycbv-flat.toml (needs the textured renders of scripts/train-seg-ycbv-textured.sh).
# Log: out/runs/ycbv-seg-flat/train.log
#   nohup bash scripts/train-seg-ycbv-flat.sh &
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
MODELS=${MODELS:-../shared/data/ycbv-sample/models}
RUN=out/runs/ycbv-seg-flat
mkdir -p "$RUN"
exec >>"$RUN/train.log" 2>&1
echo "== $(date -u +%FT%TZ) start"
"$BIN/csa6d" train-render out/data/ycbv-train-flat --seeds "${SEEDS:-5001-5600}" --frames 3 --models "$MODELS" --flat-clutter 3
if [ -f "$RUN/seg-state.pt" ]; then
  "$BIN/csa6d" train-seg --config configs/train-seg-ycbv-flat.toml --resume
else
  "$BIN/csa6d" train-seg --config configs/train-seg-ycbv-flat.toml
fi
echo "== $(date -u +%FT%TZ) done"
