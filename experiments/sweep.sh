#!/usr/bin/env bash
# Evaluates every checkpoint of a training run on the same test tasks and probes each with
# `neonav diagnose`, so that a run's progress can be read off one table: success rate and
# SPL, the controller's reach against a random walk, the target checker's AUC, and whether
# the controller uses the goal (goal sensitivity, optimal share against its goal-blind self).
#   experiments/sweep.sh RUN [DATA]        (TASKS=1000 PROBE_TASKS=200 SPLIT=test SEED=0)
# Prints a Markdown table; the last row is the random baseline on the same tasks.
set -euo pipefail
cd "$(dirname "$0")/.."

RUN=${1:?usage: experiments/sweep.sh RUN [DATA]}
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

PYTHONPATH=experiments python3 -m pages sweep "$tmp" "$SPLIT" "$TASKS" "$PROBE_TASKS" "$SEED"
