#!/usr/bin/env bash
# The paper's comparison rerun under one budget, and written into docs/results.md (its part
# between the "transfer" markers; experiments/comparison.sh writes the shipped recipe's):
#   - the paper-faithful model (`ours`, `small` preset, docs/design.md's training on the default
#     benchmark's 8 training homes), three seeds;
#   - every variant under the transfer recipe (pooled encoder, comparison fusion,
#     expert-labelled states on 200 homes; experiments/transfer.sh), the recipe's own variant
#     (`no-vg`) with three seeds and with depth, RGB and RGB-D input;
#   - the random policy.
# Every run trains STEPS updates from scratch and its last checkpoint is evaluated once on
# the first TASKS tasks of the default benchmark's test split, which nothing here selects on.
# The table gives SR, SPL, collisions and success by shortest path; the collision curves
# go to docs/results-collisions.png.
#   experiments/results.sh                              # about 100 minutes on 2 cores
#   STEPS=100 TASKS=50 OUT=/tmp/r DOC=/tmp/r/results.md PLOT=/tmp/r/c.png experiments/results.sh
# Two single-threaded instances share a 2-core machine, then one writes the table:
#   RUNS="paper-s0 paper-s1 paper-s2" STAGES=train RAYON_NUM_THREADS=1 experiments/results.sh &
#   RUNS="$(experiments/results.sh --list-recipe)" STAGES=train RAYON_NUM_THREADS=1 experiments/results.sh; wait
#   STAGES=table experiments/results.sh
# RUNS picks which runs to (re)make, STAGES what to do (default "train table"); BIN and
# COMMIT as experiments/common.sh says.
set -euo pipefail
cd "$(dirname "$0")/.."

STEPS=${STEPS:-2000}
TASKS=${TASKS:-1000}
HOMES=${HOMES:-200}
OUT=${OUT:-runs/results}
DOC=${DOC:-docs/results.md}
PLOT=${PLOT:-docs/results-collisions.png}
STAGES=${STAGES:-train table}

PAPER_RUNS="paper-s0 paper-s1 paper-s2"
RECIPE_RUNS="recipe-ours-s0 recipe-no-vg-s0 recipe-no-cp-s0 recipe-no-tc-s0 recipe-neonav-s0 recipe-td-a3c-il-s0 recipe-no-vg-s1 recipe-no-vg-s2 recipe-no-vg-depth-s0 recipe-no-vg-rgb-s0"
if [ "${1:-}" = --list-recipe ]; then
  echo "$RECIPE_RUNS random"
  exit 0
fi
RUNS=${RUNS:-$PAPER_RUNS $RECIPE_RUNS random}
source experiments/common.sh
use_binary

# train_args RUN: the `neonav train` arguments a run's name stands for:
# paper-sSEED, or recipe-VARIANT[-MODALITY]-sSEED (the recipe's RGB-D when none is named).
train_args() {
  local name=$1 seed=${1##*-s} rest
  case "$name" in
    paper-s*)
      echo "--data data/benchmark --variant ours --preset small --seed $seed" ;;
    recipe-*)
      rest=${name#recipe-}
      rest=${rest%-s*}
      local modality=$TRANSFER_MODALITY variant=$rest
      case "$rest" in
        *-depth) modality=depth variant=${rest%-depth} ;;
        *-rgb) modality=rgb variant=${rest%-rgb} ;;
      esac
      echo "--data data/homes$HOMES --variant $variant --modality $modality $TRANSFER_FLAGS --seed $seed" ;;
    *)
      echo "results.sh: unknown run $name" >&2
      return 1 ;;
  esac
}

ensure_datasets "$HOMES"
mkdir -p "$OUT"

case " $STAGES " in *" train "*)
  for run in $RUNS; do
    if [ "$run" = random ]; then
      test_run random --variant random
      continue
    fi
    args=$(train_args "$run")
    # shellcheck disable=SC2086 # the arguments are words by design
    timed_train "$OUT/$run" $args --steps "$STEPS" --eval-every 0 --checkpoint-every "$STEPS"
    echo "$args" > "$OUT/$run.args"
    test_run "$run" --checkpoint "$OUT/$run"
  done
  echo "$COMMIT" > "$OUT/commit"
esac

case " $STAGES " in *" table "*)
  # The collision curves of one seed of each model, in one picture.
  curves=()
  for run in paper-s0 $(for v in ours no-vg no-cp no-tc neonav td-a3c-il; do echo "recipe-$v-s0"; done) random; do
    [ -f "$OUT/$run.json" ] || continue
    pages collision-curve "$OUT/$run.json" "$OUT/$run.csv" "$OUT/$run.curve.json"
    curves+=("$run=$OUT/$run.curve.json")
  done
  if [ ${#curves[@]} -gt 0 ]; then
    "$BIN" collision-curves --out "$PLOT" "${curves[@]}" > "$OUT/collisions.md"
  fi
  pages results "$OUT" "$STEPS" "$TASKS" \
    "$(cat "$OUT/commit" 2>/dev/null || echo "$COMMIT")" "$(nproc)" "$PLOT" > "$OUT/results.md"
  pages splice "$DOC" transfer "$OUT/results.md"
  echo "wrote the transfer recipe's comparison into $DOC"
esac
