#!/usr/bin/env bash
# Trains the model where the embedded benchmark's CPU budget is enough for it to learn:
# one training home with four of its targets, the same tasks in both splits. It tells
# "the model cannot learn to navigate" apart from "it has not seen enough of each
# (view, target) pair": docs/results.md is the second case, this is the first. Writes
# docs/one-home.md with SR / SPL / collisions for `ours` with and without input centring,
# `no-vg` with centring, and `random`, and the SR the runs reached along the way.
#   STEPS=3000 scripts/one_home.sh
# BIN and COMMIT as in scripts/results.sh. RUNS picks which runs to (re)make, so that two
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
# The recipe of docs/learning.md.
RECIPE="--loss balanced --near-probability 0.5 --detach-neo-target --segments 20 --segment-len 3 --latent-std softplus"
if [ -z "${BIN:-}" ]; then
  cargo build --release -p neonav-cli
  BIN=target/release/neonav
fi
COMMIT=${COMMIT:-$(git rev-parse --short HEAD)}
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
    "$BIN" eval --variant random --data "$DATA" --split test --tasks "$TASKS" --seed "$SEED" \
      --json > "$OUT/random.json.part"
    mv "$OUT/random.json.part" "$OUT/random.json"
    continue
  fi
  flags=$(run_flags "$run")
  rm -rf "${OUT:?}/$run"
  start=$(date +%s)
  "$BIN" train --data "$DATA" --out "$OUT/$run" --preset small --steps "$STEPS" \
    --checkpoint-every "$STEPS" --eval-every "$EVAL_EVERY" --eval-tasks 100 --seed "$SEED" \
    $RECIPE $flags
  echo $(( $(date +%s) - start )) > "$OUT/$run.seconds"
  "$BIN" eval --checkpoint "$OUT/$run" --data "$DATA" --split test --tasks "$TASKS" \
    --seed "$SEED" --json > "$OUT/$run.json.part"
  mv "$OUT/$run.json.part" "$OUT/$run.json"
done
echo "$COMMIT" > "$OUT/commit"
fi

python3 - "$OUT" "$STEPS" "$TASKS" "$SEED" "$SCENE" "$TARGETS" "$RECIPE" \
  "$(cat "$OUT/commit" 2>/dev/null || echo "$COMMIT")" "$(nproc)" > docs/one-home.md <<'PY'
import json, os, sys
sys.path.insert(0, "scripts")
from run_table import print_table, result_row
out, steps, tasks, seed, scene, targets, recipe, commit, cores = sys.argv[1:]
runs = [
    ("ours-centred", "`ours`, `--center-input`"),
    ("ours", "`ours`"),
    ("no-vg-centred", "`no-vg`, `--center-input`"),
    ("random", "`random`"),
]
rows, curves, missing = [], [], []
for name, label in runs:
    row = result_row(out, name, label)
    if row is None:
        missing.append(label)
        continue
    rows.append(row)
    metrics = f"{out}/{name}/metrics.jsonl"
    if os.path.exists(metrics):
        points = []
        for line in open(metrics):
            m = json.loads(line)
            if m.get("eval"):
                points.append((m["step"], m["eval"]["success"]))
        curves.append((label, points))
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
if curves:
    steps_seen = sorted({s for _, points in curves for s, _ in points})
    print("## Success during training\n")
    print("The short evaluation of `neonav train` (the first 100 tasks) every few updates, from each")
    print("run's `metrics.jsonl`.\n")
    print("| run | " + " | ".join(str(s) for s in steps_seen) + " |")
    print("|---|" + "---|" * len(steps_seen))
    for label, points in curves:
        by_step = dict(points)
        print(f"| {label} | " + " | ".join(f"{by_step[s]:.2f}" if s in by_step else "–" for s in steps_seen) + " |")
    print()
print("Training time is wall-clock for the whole run and depends on what else the machine was")
print("doing. One seed; docs/learning.md has the longer story.")
PY
echo "wrote docs/one-home.md"
