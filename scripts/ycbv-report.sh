#!/usr/bin/env bash
# The real-frame and held-out tables of models/ycbv/README.md, from a clean checkout (~10 min on 2 cores).
# Writes out/eval/*.mcap (converted ycbv-sample videos, held-out renders) and models/ycbv/report-*.md/json.
# A candidate model instead of the shipped one: CKPT=... SEG_RGBD=... REPORT=out/report-dir scripts/ycbv-report.sh [NAME...]
# (only the reports named, e.g. real-default real-seg-regions heldout-default).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
M=../shared/data/ycbv-sample/models
CKPT=${CKPT:-models/ycbv/csa6d-ycbv.pt}
SEG_RGBD=${SEG_RGBD:-models/ycbv/seg-ycbv-rgbd.pt}
REPORT=${REPORT:-models/ycbv}
ONLY=" $* "
want() { [ "$ONLY" = "  " ] || [[ "$ONLY" == *" $1 "* ]]; }
mkdir -p out/eval "$REPORT"
for v in 0000 0001; do
  [ -f out/eval/ycbv-$v.mcap ] || $BIN/csa6d convert ycbv ../shared/data/ycbv-sample/data/$v out/eval/ycbv-$v.mcap
done
# held-out renders: seeds never used for training (1-3000) or validation (9001-9040); 20005/20006
# put the objects the random choice of 20001-20004 left out into the set
for s in 20001 20002 20003 20004; do
  [ -f out/eval/heldout-$s.mcap ] || $BIN/csa6d synth out/eval/heldout-$s.mcap --models $M --seed $s --frames 15
done
[ -f out/eval/heldout-20005.mcap ] || $BIN/csa6d synth out/eval/heldout-20005.mcap --models $M --seed 20005 --frames 15 \
  --objects 002_master_chef_can,003_cracker_box,004_sugar_box,006_mustard_bottle,007_tuna_fish_can
[ -f out/eval/heldout-20006.mcap ] || $BIN/csa6d synth out/eval/heldout-20006.mcap --models $M --seed 20006 --frames 15 \
  --objects 008_pudding_box,010_potted_meat_can,035_power_drill,040_large_marker,003_cracker_box
SAMPLE=002_master_chef_can,003_cracker_box,004_sugar_box,006_mustard_bottle,009_gelatin_box,025_mug,061_foam_brick
OTHER=005_tomato_soup_can,007_tuna_fish_can,008_pudding_box,010_potted_meat_can,011_banana,019_pitcher_base,021_bleach_cleanser,024_bowl,035_power_drill,036_wood_block,037_scissors,040_large_marker,051_large_clamp,052_extra_large_clamp
REAL=(--recording out/eval/ycbv-0000.mcap --recording out/eval/ycbv-0001.mcap)
HELD=(); for s in 20001 20002 20003 20004 20005 20006; do HELD+=(--recording out/eval/heldout-$s.mcap); done
export CSA6D_THREADS=1 OMP_NUM_THREADS=1
run() {  # name, args...
  local name=$1; shift
  want "$name" || return 0
  local seg=(--seg models/ycbv/seg-ycbv.pt)
  if [ "${*: -2:1}" = "--seg-override" ]; then seg=(--seg "${*: -1}"); set -- "${@:1:$(($#-2))}"; fi
  if [ "${*: -1}" = "--no-seg" ]; then seg=(); set -- "${@:1:$(($#-1))}"; fi
  $BIN/csa6d holdout --checkpoint $CKPT "${seg[@]}" --icp \
    --json $REPORT/report-$name.json "$@" > $REPORT/report-$name.md
  echo "wrote $REPORT/report-$name.md"
}
run real-network "${REAL[@]}" --refine-iterations 0
run real-refiner "${REAL[@]}"
run real-hypotheses "${REAL[@]}" --refine-iterations 0 --hypotheses 8   # hypotheses verified by fit, then ICP
run real-default "${REAL[@]}" --refine-iterations 0 --hypotheses 8 --verify   # what pipeline/config.toml runs: + flip search
[ -f $SEG_RGBD ] && run real-seg-rgbd "${REAL[@]}" --refine-iterations 0 --hypotheses 8 --verify --seg-override $SEG_RGBD
# the segment stage's default: depth regions classified by the network (+ the objects known to be there)
run real-seg-regions "${REAL[@]}" --refine-iterations 0 --hypotheses 8 --verify --regions --seg-override $SEG_RGBD
run real-seg-regions-known "${REAL[@]}" --refine-iterations 0 --hypotheses 8 --verify --regions --known-objects \
  --seg-override $SEG_RGBD
for how in pixels regions; do   # held-out renders: per-pixel labels against depth regions (network alone)
  want heldout-seg-$how || continue
  flag=(); [ $how = regions ] && flag=(--regions)
  $BIN/csa6d holdout --checkpoint $CKPT --seg $SEG_RGBD --refine-iterations 0 "${flag[@]}" \
    "${HELD[@]}" --json $REPORT/report-heldout-seg-$how.json > $REPORT/report-heldout-seg-$how.md
done

run heldout "${HELD[@]}" --group "ycbv-sample objects=$SAMPLE" --group "other objects=$OTHER"
run heldout-default "${HELD[@]}" --refine-iterations 0 --hypotheses 8 --verify \
  --group "ycbv-sample objects=$SAMPLE" --group "other objects=$OTHER" --no-seg
# time per frame, 5 objects at 640x480, one core
if want timing; then
  taskset -c 0 $BIN/csa6d holdout --checkpoint $CKPT --seg models/ycbv/seg-ycbv.pt --icp \
    --recording out/eval/heldout-20005.mcap --json $REPORT/report-timing.json > $REPORT/report-timing.md
  echo "wrote $REPORT/report-timing.md"
fi
