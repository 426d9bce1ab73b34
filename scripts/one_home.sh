#!/usr/bin/env bash
# Trains the model where the embedded benchmark's CPU budget is enough for it to learn:
# one training home with four of its targets, the same tasks in both splits. It tells
# "the model cannot learn to navigate" apart from "it has not seen enough of each
# (view, target) pair": docs/results.md is the second case, this is the first. Writes
# docs/one-home.md with SR / SPL / collisions for `ours` with and without input centring,
# `no-vg` with centring, and `random`, and the SR the runs reached along the way.
#   STEPS=3000 scripts/one_home.sh
# BIN and COMMIT as scripts/common.sh says. RUNS picks which runs to (re)make, so that two
# single-threaded instances can share a 2-core machine:
#   RUNS="ours-centred random" RAYON_NUM_THREADS=1 scripts/one_home.sh &
#   RUNS="ours no-vg-centred" RAYON_NUM_THREADS=1 scripts/one_home.sh; wait
# Each instance rewrites docs/one-home.md from whatever runs $OUT holds; the last one to
# finish (or RENDER_ONLY=1) writes the complete table.
set -euo pipefail
cd "$(dirname "$0")/.."

STEPS=${STEPS:-3000}
EVAL_EVERY=${EVAL_EVERY:-500}
TASKS=${TASKS:-200}
SEED=${SEED:-0}
SCENE=${SCENE:-train_000}
TARGETS=${TARGETS:-4}
SOURCE=${SOURCE:-data/benchmark}
DATA=${DATA:-data/onehome$TARGETS}
OUT=${OUT:-runs/one-home}
source scripts/common.sh
[ -f "$SOURCE/dataset.json" ] || "$BIN" scenes generate --out "$SOURCE"
[ -f "$DATA/dataset.json" ] || "$BIN" scenes subset "$SOURCE" --out "$DATA" --scenes "$SCENE" \
  --targets "$TARGETS" --tasks "$TASKS"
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
if [ -z "${RENDER_ONLY:-}" ]; then
for run in $RUNS; do
  if [ "$run" = random ]; then
    write_through "$OUT/random.json" "$BIN" eval --variant random --data "$DATA" --split test \
      --tasks "$TASKS" --seed "$SEED" --json
    continue
  fi
  flags=$(run_flags "$run")
  timed_train "$OUT/$run" --data "$DATA" --preset small --steps "$STEPS" \
    --checkpoint-every "$STEPS" --eval-every "$EVAL_EVERY" --eval-tasks 100 --seed "$SEED" \
    $RECIPE $flags
  write_through "$OUT/$run.json" "$BIN" eval --checkpoint "$OUT/$run" --data "$DATA" \
    --split test --tasks "$TASKS" --seed "$SEED" --json
done
echo "$COMMIT" > "$OUT/commit"
fi

python3 - "$OUT" "$STEPS" "$TASKS" "$SEED" "$SCENE" "$TARGETS" "$RECIPE" \
  "$(cat "$OUT/commit" 2>/dev/null || echo "$COMMIT")" "$(nproc)" > docs/one-home.md <<'PY'
import sys
sys.path.insert(0, "scripts")
from run_table import print_curves, print_table, result_row, training_curves
out, steps, tasks, seed, scene, targets, recipe, commit, cores = sys.argv[1:]
runs = [
    ("ours-centred", "`ours`, `--center-input`"),
    ("ours", "`ours`"),
    ("no-vg-centred", "`no-vg`, `--center-input`"),
    ("random", "`random`"),
]
rows, evaluated, missing = [], [], []
for name, label in runs:
    row = result_row(out, name, label)
    if row is None:
        missing.append(label)
        continue
    rows.append(row)
    evaluated.append((name, label))
curves = training_curves(out, evaluated)
print(f"# Learning one home: {scene} with {targets} targets\n")
print(f"Produced by `scripts/one_home.sh` at commit `{commit}` on a {cores}-core machine (CPU, flex backend).")
print(f"The dataset is the default benchmark's training home `{scene}` with its first {targets} targets,")
print(f"the same {tasks} tasks in the train and test splits (`neonav scenes subset`): it asks whether the")
print("model learns to navigate at all when each (view, target) pair is seen often enough, which the")
print("whole benchmark's budget in docs/results.md does not give.\n")
print(f"Budget: {steps} training updates per run (`small` preset, training flags `{recipe}`); seed {seed};")
print(f"evaluation on the {tasks} tasks, sampling actions, the same per-episode seeds for every run.\n")
print_table("run", rows)
if missing:
    print("Not run yet: " + ", ".join(missing) + ".\n")
if any(points for _, points in curves):
    print("## Success during training\n")
    print("The short evaluation of `neonav train` (the first 100 tasks) every few updates, from each")
    print("run's `metrics.jsonl`.\n")
    print_curves(curves, 2)
print("Training time is wall-clock for the whole run and depends on what else the machine was")
print("doing. One seed; docs/learning.md has the longer story.")
PY
echo "wrote docs/one-home.md"
