#!/usr/bin/env bash
# Long runs on the whole benchmark. docs/results.md compares variants at 1,500 updates and
# docs/learning.md finds SR on the unseen test homes flat at 0.05-0.08 from 2,000 to 8,000
# updates; this asks whether it keeps rising further out, and whether more training homes
# help at such a budget. It trains `ours` with the recipe and `--center-input` on the
# default benchmark (8 training homes) and on one with 32 training homes and the same test
# homes and tasks, to STEPS updates with a checkpoint every 1,000; evaluates the
# checkpoints at EVAL_AT (every 2,000 updates) on TASKS test tasks, probes the last one on both splits
# (`neonav diagnose`), and writes docs/long-runs.md.
#   STEPS=16000 experiments/long-runs.sh
# Two single-threaded instances can share a 2-core machine (about 9,000 updates an hour
# each there):
#   RUNS=homes8 RAYON_NUM_THREADS=1 experiments/long-runs.sh &
#   RUNS=homes32 RAYON_NUM_THREADS=1 experiments/long-runs.sh; wait
# STAGES picks what to do (default "train eval"): "eval" alone evaluates runs already in
# $OUT, also one still training or stopped early (steps without a checkpoint are left
# out), and keeps the evaluations and probe it made before. RENDER_ONLY=1 only writes the
# page (DOC, default docs/long-runs.md); PROBE=0 leaves the probe out. BIN and COMMIT as
# experiments/common.sh says.
set -euo pipefail
cd "$(dirname "$0")/.."

STEPS=${STEPS:-16000}
EVAL_AT=${EVAL_AT:-$(seq -s ' ' 2000 2000 "$STEPS")}
TASKS=${TASKS:-500}
PROBE_TASKS=${PROBE_TASKS:-200}
PROBE=${PROBE:-1}
SEED=${SEED:-0}
OUT=${OUT:-runs/long}
DOC=${DOC:-docs/long-runs.md}
STAGES=${STAGES:-train eval}
RUNS=${RUNS:-homes8 homes32}
source experiments/common.sh
if [ -n "${RENDER_ONLY:-}" ]; then use_commit; else use_binary; fi
# The recipe of docs/learning.md, with input centring.
RECIPE="$RECIPE --center-input"
mkdir -p "$OUT"

# use_data RUN: DATA, the run's dataset, generated when missing. Both share the default
# benchmark's seed, so their test homes and task files are the same files.
use_data() {
  local extra
  case "$1" in
    homes8) DATA=data/benchmark extra= ;;
    homes32) DATA=data/bench32 extra="--train 32 --test 3" ;;
    *) echo "unknown run $1 (expected homes8 or homes32)" >&2; exit 2 ;;
  esac
  [ -f "$DATA/dataset.json" ] || "$BIN" scenes generate --out "$DATA" $extra
}
checkpoint_at() { printf '%s/%s/checkpoints/step-%010d' "$OUT" "$1" "$2"; }

if [ -z "${RENDER_ONLY:-}" ]; then
for run in $RUNS; do
  use_data "$run"
  if [[ " $STAGES " == *" train "* ]]; then
    rm -f "$OUT/$run".eval-*.json "$OUT/$run".probe-*
    timed_train "$OUT/$run" --data "$DATA" --preset small --steps "$STEPS" \
      --checkpoint-every 1000 --keep-checkpoints $((STEPS / 1000 + 1)) --eval-every 2000 \
      --eval-tasks 200 --seed "$SEED" $RECIPE
  fi
  if [[ " $STAGES " == *" eval "* ]]; then
    last=
    for step in $EVAL_AT; do
      ckpt=$(checkpoint_at "$run" "$step")
      [ -d "$ckpt" ] || continue
      last=$step
      [ -f "$OUT/$run.eval-$step.json" ] && continue
      write_through "$OUT/$run.eval-$step.json" "$BIN" eval --checkpoint "$ckpt" --data "$DATA" \
        --split test --tasks "$TASKS" --seed "$SEED" --json
    done
    if [ "$PROBE" = 1 ] && [ -n "$last" ] && [ "$(cat "$OUT/$run.probe-step" 2>/dev/null)" != "$last" ]; then
      for split in train test; do
        write_through "$OUT/$run.probe-$split.json" "$BIN" diagnose \
          --checkpoint "$(checkpoint_at "$run" "$last")" --data "$DATA" --split "$split" \
          --tasks "$PROBE_TASKS" --seed "$SEED" --json
      done
      echo "$last" > "$OUT/$run.probe-step"
    fi
    [ -f "$OUT/random.json" ] || write_through "$OUT/random.json" "$BIN" eval --variant random \
      --data "$DATA" --split test --tasks "$TASKS" --seed "$SEED" --json
  fi
done
echo "$COMMIT" > "$OUT/commit"
fi

write_through "$DOC" pages long-runs "$OUT" "$STEPS" "$TASKS" "$PROBE_TASKS" "$SEED" \
  "$RECIPE" "$(cat "$OUT/commit" 2>/dev/null || echo "$COMMIT")" "$(nproc)"
echo "wrote $DOC"
