#!/usr/bin/env bash
# Resumable: renders what is missing of the flat-clutter renders, then trains (or resumes)
# configs/train-seg-ycbv-flat.toml (it also reads the textured renders of
# scripts/train-seg-ycbv-textured.sh). Log: out/runs/ycbv-seg-flat/train.log
#   nohup bash scripts/train-seg-ycbv-flat.sh &
exec "$(dirname "$0")/render-and-train-seg.sh" configs/train-seg-ycbv-flat.toml out/runs/ycbv-seg-flat \
  "out/data/ycbv-train-flat ${SEEDS:-5001-5600} --flat-clutter 3"
