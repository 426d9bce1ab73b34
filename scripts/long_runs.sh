#!/usr/bin/env bash
# Long runs on the whole benchmark. docs/results.md compares variants at 1,500 updates and
# docs/learning.md finds SR on the unseen test homes flat at 0.05-0.08 from 2,000 to 8,000
# updates; this asks whether it keeps rising further out, and whether more training homes
# help at such a budget. It trains `ours` with the recipe and `--center-input` on the
# default benchmark (8 training homes) and on one with 32 training homes and the same test
# homes and tasks, to STEPS updates with a checkpoint every 1,000; evaluates the
# checkpoints at EVAL_AT (every 2,000 updates) on TASKS test tasks, probes the last one on both splits
# (`neonav diagnose`), and writes docs/long-runs.md.
#   STEPS=16000 scripts/long_runs.sh
# Two single-threaded instances can share a 2-core machine (about 9,000 updates an hour
# each there):
#   RUNS=homes8 RAYON_NUM_THREADS=1 scripts/long_runs.sh &
#   RUNS=homes32 RAYON_NUM_THREADS=1 scripts/long_runs.sh; wait
# STAGES picks what to do (default "train eval"): "eval" alone evaluates runs already in
# $OUT, also one still training or stopped early (steps without a checkpoint are left
# out), and keeps the evaluations and probe it made before. RENDER_ONLY=1 only writes the
# page; PROBE=0 leaves the probe out. BIN and COMMIT as scripts/common.sh says.
set -euo pipefail
cd "$(dirname "$0")/.."

STEPS=${STEPS:-16000}
EVAL_AT=${EVAL_AT:-$(seq -s ' ' 2000 2000 "$STEPS")}
TASKS=${TASKS:-500}
PROBE_TASKS=${PROBE_TASKS:-200}
PROBE=${PROBE:-1}
SEED=${SEED:-0}
OUT=${OUT:-runs/long}
STAGES=${STAGES:-train eval}
RUNS=${RUNS:-homes8 homes32}
source scripts/common.sh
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

python3 - "$OUT" "$STEPS" "$TASKS" "$PROBE_TASKS" "$SEED" "$RECIPE" \
  "$(cat "$OUT/commit" 2>/dev/null || echo "$COMMIT")" "$(nproc)" > docs/long-runs.md <<'PY'
import glob, json, os, re, sys
sys.path.insert(0, "scripts")
from run_table import print_curves, training_curves
out, steps, tasks, probe_tasks, seed, recipe, commit, cores = sys.argv[1:]
runs = [("homes8", "8 training homes (the default benchmark)"),
        ("homes32", "32 training homes")]

def load(path):
    return json.load(open(path)) if os.path.exists(path) else None

print("# Long runs on the whole benchmark\n")
print(f"Produced by `scripts/long_runs.sh` with `neonav` built at commit `{commit}`, on a {cores}-core machine (CPU, flex")
print("backend).")
print(f"`ours`, `small` preset, up to {steps} training updates, training flags `{recipe}`; seed {seed}.")
print("Both datasets have the default benchmark's 3 test homes and test task file; the second adds")
print("24 training homes (`neonav scenes generate --train 32 --test 3`).\n")
print("## Success on the test split\n")
print(f"Checkpoints evaluated on the first {tasks} test tasks (unseen homes), sampling actions, the")
print("same per-episode seeds for every checkpoint.\n")
print("| run | updates | success | SPL | collisions / episode | episodes |")
print("|---|---|---|---|---|---|")
for name, label in runs:
    found = []
    for path in glob.glob(f"{out}/{name}.eval-*.json"):
        found.append((int(re.search(r"eval-(\d+)\.json$", path).group(1)), load(path)))
    for step, r in sorted(found):
        print(f"| {label} | {step} | {r['success']:.3f} | {r['spl']:.3f} | {r['collisions']:.2f} | {r['episodes']} |")
random = load(f"{out}/random.json")
if random:
    print(f"| `random` | – | {random['success']:.3f} | {random['spl']:.3f} | {random['collisions']:.2f} | {random['episodes']} |")
print()
print("## Success during training\n")
print("The short evaluation of `neonav train` (the first 200 test tasks) every 2,000 updates,")
print("from each run's `metrics.jsonl`.\n")
if not print_curves(training_curves(out, runs), 3):
    print("No evaluation yet.\n")
print("## Probe of the last evaluated checkpoint\n")
print(f"`neonav diagnose` on each split ({probe_tasks} tasks for the walks). Optimal share: how often the")
print("controller's most likely move is optimal, against its goal-blind average's; reach: how often")
print("100 moves that never stop enter the success region, against a uniform random walk's.\n")
print("| run | updates | split | optimal share | goal-blind | goal sensitivity | reach | random walk | p(stop) inside | p(stop) outside | checker AUC |")
print("|---|---|---|---|---|---|---|---|---|---|---|")
for name, label in runs:
    step_file = f"{out}/{name}.probe-step"
    if not os.path.exists(step_file):
        continue
    step = open(step_file).read().strip()
    for split in ("train", "test"):
        d = load(f"{out}/{name}.probe-{split}.json")
        if not d:
            continue
        r = d.get("rollouts") or {}
        auc = r.get("stop_auc")
        print(f"| {label} | {step} | {split} | {d['controller_optimal_share']:.3f} | {d['goal_blind_optimal_share']:.3f} | "
              f"{d['goal_sensitivity']:.3f} | {r.get('reach_rate', float('nan')):.3f} | {r.get('random_walk_reach_rate', float('nan')):.3f} | "
              f"{d['stop_probability_inside']:.3f} | {d['stop_probability_outside']:.3f} | "
              + (f"{auc:.3f}" if auc is not None else "–") + " |")
print()
times = []
for name, label in runs:
    p = f"{out}/{name}.seconds"
    if os.path.exists(p):
        times.append(f"{label}: {open(p).read().strip()} s")
if times:
    print("Training time (wall-clock, whole run; it depends on what else the machine was doing): " + "; ".join(times) + ".\n")
print("One seed per run; docs/learning.md has the story around these numbers.")
PY
echo "wrote docs/long-runs.md"
