#!/usr/bin/env bash
# Trains the model where the embedded benchmark's CPU budget is enough for it to learn:
# one training home with four of its targets, the same tasks in both splits. It tells
# "the model cannot learn to navigate" apart from "it has not seen enough of each
# (view, target) pair": docs/results.md is the second case, this is the first. Writes
# docs/one-home.md with SR / SPL / collisions for `ours` with and without input centring,
# `no-vg` with centring, and `random`, and the SR the runs reached along the way.
#   STEPS=3000 experiments/one-home.sh          # 3 runs of about 1,460 s, two at a time, on 2 cores
#   PRESET=tiny STEPS=20 TASKS=20 OUT=/tmp/o DOC=/tmp/o.md experiments/one-home.sh
# BIN and COMMIT as experiments/common.sh says. RUNS picks which runs to (re)make, so that two
# single-threaded instances can share a 2-core machine:
#   RUNS="ours-centred random" RAYON_NUM_THREADS=1 experiments/one-home.sh &
#   RUNS="ours no-vg-centred" RAYON_NUM_THREADS=1 experiments/one-home.sh; wait
# Each instance rewrites docs/one-home.md from whatever runs $OUT holds; the last one to
# finish (or RENDER_ONLY=1) writes the complete table. DOC names another page to write.
set -euo pipefail
cd "$(dirname "$0")/.."

STEPS=${STEPS:-3000}
EVAL_EVERY=${EVAL_EVERY:-500}
EVAL_TASKS=${EVAL_TASKS:-100}
PRESET=${PRESET:-small}
TASKS=${TASKS:-200}
SEED=${SEED:-0}
SCENE=${SCENE:-train_000}
TARGETS=${TARGETS:-4}
SOURCE=${SOURCE:-data/benchmark}
DATA=${DATA:-data/onehome$TARGETS}
OUT=${OUT:-runs/one-home}
DOC=${DOC:-docs/one-home.md}
source experiments/common.sh
mkdir -p "$OUT"

# name -> variant and the flags beyond the recipe.
run_flags() {
  case "$1" in
    ours-centred) echo "--variant ours --center-input" ;;
    ours) echo "--variant ours" ;;
    no-vg-centred) echo "--variant no-vg --center-input" ;;
    *) echo "unknown run $1 (expected ours-centred, ours, no-vg-centred or random)" >&2; exit 2 ;;
  esac
}

RUNS=${RUNS:-ours-centred ours no-vg-centred random}
if [ -n "${RENDER_ONLY:-}" ]; then
  use_commit
else
  use_binary
  [ -f "$SOURCE/dataset.json" ] || "$BIN" scenes generate --out "$SOURCE"
  [ -f "$DATA/dataset.json" ] || "$BIN" scenes subset "$SOURCE" --out "$DATA" --scenes "$SCENE" \
    --targets "$TARGETS" --tasks "$TASKS"
  for run in $RUNS; do
    if [ "$run" = random ]; then
      write_through "$OUT/random.json" "$BIN" eval --variant random --data "$DATA" --split test \
        --tasks "$TASKS" --seed "$SEED" --json
      continue
    fi
    flags=$(run_flags "$run")
    # shellcheck disable=SC2086 # the flags are words by design
    timed_train "$OUT/$run" --data "$DATA" --preset "$PRESET" --steps "$STEPS" \
      --checkpoint-every "$STEPS" --eval-every "$EVAL_EVERY" --eval-tasks "$EVAL_TASKS" \
      --seed "$SEED" $RECIPE $flags
    write_through "$OUT/$run.json" "$BIN" eval --checkpoint "$OUT/$run" --data "$DATA" \
      --split test --tasks "$TASKS" --seed "$SEED" --json
  done
  echo "$COMMIT" > "$OUT/commit"
fi

write_through "$DOC" pages one-home --preset "$PRESET" --eval-tasks "$EVAL_TASKS" \
  "$OUT" "$STEPS" "$TASKS" "$SEED" "$SCENE" "$TARGETS" "$RECIPE" "$(cat "$OUT/commit" 2>/dev/null || echo "$COMMIT")" "$(nproc)"
echo "wrote $DOC"
