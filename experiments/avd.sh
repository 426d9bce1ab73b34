#!/usr/bin/env bash
# The paper's own benchmark on AVD homes, end to end (docs/avd.md).
#
#   experiments/avd.sh AVD_ROOT LISTS [OUT]
#
# AVD_ROOT holds the paper's eleven homes, Home_001_1 … Home_016_1, each with AVD's
# annotations.json and image_structs.mat (the paper's code repository publishes both under
# jsonfile/) and, where the images are at hand, jpg_rgb/ and high_res_depth/. LISTS is the
# paper's testdata/ folder (Onediff … Fivediff, Python pickles read as they are). OUT
# defaults to runs/avd.
#
# Imports every home at 64×64 (with blank stand-in images of AVD's size for a home without
# jpg_rgb/), assembles the paper's split (train 001, 002, 003, 004, 006, 010, 014, 015;
# test 011, 013, 016) under the paper's success rule, with the paper's 2,500 test tasks (the
# first 500 of each list) and 1,000 sampled training tasks, and a second dataset with the
# same tasks under neonav's default rule; runs the random baseline on both with three seeds
# and writes OUT/random.md. When every home has its images, it also evaluates MODEL (the
# shipped models/navigator) on the paper's test tasks and trains the transfer recipe on the
# paper's training homes for STEPS updates, evaluating that run the same way.
# BIN and COMMIT as experiments/common.sh says.
set -euo pipefail
cd "$(dirname "$0")/.."

AVD_ROOT=${1:?usage: experiments/avd.sh AVD_ROOT LISTS [OUT]}
LISTS=${2:?usage: experiments/avd.sh AVD_ROOT LISTS [OUT]}
OUT=${3:-runs/avd}
MODEL=${MODEL:-models/navigator}
STEPS=${STEPS:-2000}
source experiments/common.sh
use_binary

TRAIN_HOMES="001 002 003 004 006 010 014 015"
TEST_HOMES="011 013 016"
LIST_FILES="Onediff Twodiff Threediff Fourdiff Fivediff"
mkdir -p "$OUT/scenes"

all_images=yes
for home in $TRAIN_HOMES $TEST_HOMES; do
  src="$AVD_ROOT/Home_${home}_1"
  dst="$OUT/scenes/Home_${home}_1"
  [ -f "$dst/scene.json" ] && continue
  if [ -d "$src/jpg_rgb" ]; then
    "$BIN" scenes import-avd "$src" --out "$dst"
  else
    all_images=no
    "$BIN" scenes import-avd "$src" --out "$dst" --placeholder-images
  fi
done
for home in $TRAIN_HOMES $TEST_HOMES; do
  grep -q '"placeholder_images": true' "$OUT/scenes/Home_${home}_1/scene.json" && all_images=no
done

dirs() { local out=""; for h in "$@"; do out="$out${out:+,}$OUT/scenes/Home_${h}_1"; done; echo "$out"; }
lists=()
for f in $LIST_FILES; do lists+=(--task-list "test=$LISTS/$f"); done
for rule in paper default; do
  "$BIN" scenes assemble --out "$OUT/$rule" --force --rule "$rule" \
    --split "train=$(dirs $TRAIN_HOMES)" --split "test=$(dirs $TEST_HOMES)" \
    "${lists[@]}" --list-take 500 --tasks 1000
done

for rule in paper default; do
  for seed in 0 1 2; do
    "$BIN" scenes baseline "$OUT/$rule" --policy random --split test --seed "$seed" --json \
      > "$OUT/random-$rule-$seed.json"
  done
done
write_through "$OUT/random.md" pages avd-random "$OUT" "$COMMIT"
cat "$OUT/random.md"

if [ "$all_images" = yes ]; then
  "$BIN" eval --checkpoint "$MODEL" --data "$OUT/paper" --split test --tasks 2500 --json \
    > "$OUT/shipped-model-paper.json"
  timed_train "$OUT/train" --data "$OUT/paper" --variant "$TRANSFER_VARIANT" \
    --modality "$TRANSFER_MODALITY" $TRANSFER_FLAGS --steps "$STEPS"
  "$BIN" eval --checkpoint "$OUT/train" --data "$OUT/paper" --split test --tasks 2500 --json \
    > "$OUT/trained-paper.json"
else
  echo "some homes have stand-in images: the learned policies are not evaluated" >&2
fi
