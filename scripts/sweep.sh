#!/usr/bin/env bash
# Evaluates every checkpoint of a training run on the same test tasks and probes each with
# `neonav diagnose`, so that a run's progress can be read off one table: success rate and
# SPL, the controller's reach against a random walk, the target checker's AUC, and whether
# the controller uses the goal (goal sensitivity, optimal share against its goal-blind self).
#   scripts/sweep.sh RUN [DATA]        (TASKS=1000 PROBE_TASKS=200 SPLIT=test SEED=0)
# Prints a Markdown table; the last row is the random baseline on the same tasks.
set -euo pipefail
cd "$(dirname "$0")/.."

RUN=${1:?usage: scripts/sweep.sh RUN [DATA]}
DATA=${2:-data/benchmark}
TASKS=${TASKS:-1000}
PROBE_TASKS=${PROBE_TASKS:-200}
SPLIT=${SPLIT:-test}
SEED=${SEED:-0}
BIN=target/release/neonav
[ -x "$BIN" ] || cargo build --release -p neonav-cli

shopt -s nullglob
checkpoints=("$RUN"/checkpoints/step-*)
[ ${#checkpoints[@]} -gt 0 ] || { echo "no checkpoints in $RUN/checkpoints" >&2; exit 1; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
for c in "${checkpoints[@]}"; do
  name=$(basename "$c")
  "$BIN" eval --checkpoint "$c" --data "$DATA" --split "$SPLIT" --tasks "$TASKS" --seed "$SEED" \
    --json > "$tmp/$name.eval.json"
  "$BIN" diagnose --checkpoint "$c" --data "$DATA" --split "$SPLIT" --tasks "$PROBE_TASKS" \
    --seed "$SEED" --json > "$tmp/$name.diagnose.json"
done
"$BIN" eval --variant random --data "$DATA" --split "$SPLIT" --tasks "$TASKS" --seed "$SEED" \
  --json > "$tmp/random.eval.json"

python3 - "$tmp" "$SPLIT" "$TASKS" "$PROBE_TASKS" "$SEED" <<'PY'
import glob, json, os, sys
tmp, split, tasks, probe_tasks, seed = sys.argv[1:]
print(f"{split} split, {tasks} tasks for SR/SPL and {probe_tasks} for the walks, seed {seed}\n")
print("| checkpoint | success | SPL | reach | random walk reach | stop AUC | goal sensitivity | optimal share | goal-blind share |")
print("|---|---|---|---|---|---|---|---|---|")
for path in sorted(glob.glob(f"{tmp}/step-*.eval.json")):
    name = os.path.basename(path)[: -len(".eval.json")]
    e = json.load(open(path))
    d = json.load(open(f"{tmp}/{name}.diagnose.json"))
    r = d.get("rollouts") or {}
    auc = r.get("stop_auc")
    cells = [
        name, f"{e['success']:.3f}", f"{e['spl']:.3f}",
        f"{r['reach_rate']:.3f}" if r else "–",
        f"{r['random_walk_reach_rate']:.3f}" if r else "–",
        f"{auc:.3f}" if auc is not None else "–",
        f"{d['goal_sensitivity']:.3f}",
        f"{d['controller_optimal_share']:.3f}", f"{d['goal_blind_optimal_share']:.3f}",
    ]
    print("| " + " | ".join(cells) + " |")
e = json.load(open(f"{tmp}/random.eval.json"))
print(f"| random | {e['success']:.3f} | {e['spl']:.3f} | | | | | | |")
PY
