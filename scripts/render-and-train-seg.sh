#!/usr/bin/env bash
# Resumable: renders what is missing of each render set, then trains (or resumes) a segmentation
# config. Log: RUN_DIR/train.log
#   scripts/render-and-train-seg.sh CONFIG RUN_DIR "OUT_DIR SEEDS [train-render options]" ...
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
MODELS=${MODELS:-../shared/data/ycbv-sample/models}
CONFIG=$1 RUN=$2
shift 2
mkdir -p "$RUN"
exec >>"$RUN/train.log" 2>&1
echo "== $(date -u +%FT%TZ) start"
for set in "$@"; do
  read -r out seeds opts <<<"$set"
  # shellcheck disable=SC2086
  "$BIN/csa6d" train-render "$out" --seeds "$seeds" --frames 3 --models "$MODELS" $opts
done
if [ -f "$RUN/seg-state.pt" ]; then
  "$BIN/csa6d" train-seg --config "$CONFIG" --resume
else
  "$BIN/csa6d" train-seg --config "$CONFIG"
fi
echo "== $(date -u +%FT%TZ) done"
