#!/usr/bin/env bash
# Trains every variant of the paper's comparison with the `small` preset under the same
# budget (updates), evaluates each and the random baseline on the same test tasks, and
# writes docs/results.md. Rerun with other budgets and training flags through the
# environment, e.g.
#   STEPS=1000 TASKS=500 TRAIN_FLAGS="--loss balanced --near-probability 0.5 --detach-neo-target" scripts/results.sh
# BIN names a prebuilt binary (a copy, so that rebuilding the tree during the run cannot
# change the program half-way); COMMIT the commit it was built from.
set -euo pipefail
cd "$(dirname "$0")/.."

STEPS=${STEPS:-200}
TASKS=${TASKS:-200}
SEED=${SEED:-0}
DATA=${DATA:-data/benchmark}
OUT=${OUT:-runs/results}
# Extra `neonav train` flags, the same for every variant (default: none, the reference recipe).
TRAIN_FLAGS=${TRAIN_FLAGS:-}
if [ -z "${BIN:-}" ]; then
  cargo build --release -p neonav-cli
  BIN=target/release/neonav
fi
COMMIT=${COMMIT:-$(git rev-parse --short HEAD)}
[ -f "$DATA/dataset.json" ] || "$BIN" scenes generate --out "$DATA"
mkdir -p "$OUT"

# RENDER_ONLY=1 rewrites docs/results.md from the runs already in $OUT.
if [ -z "${RENDER_ONLY:-}" ]; then
for variant in ours no-vg no-cp no-tc neonav td-a3c-il; do
  rm -rf "${OUT:?}/$variant"
  start=$(date +%s)
  "$BIN" train --data "$DATA" --out "$OUT/$variant" --variant "$variant" --preset small \
    --steps "$STEPS" --eval-every 0 --checkpoint-every "$STEPS" --seed "$SEED" $TRAIN_FLAGS
  echo $(( $(date +%s) - start )) > "$OUT/$variant.seconds"
  "$BIN" eval --checkpoint "$OUT/$variant" --data "$DATA" --split test --tasks "$TASKS" \
    --seed "$SEED" --json > "$OUT/$variant.json"
done
"$BIN" eval --variant random --data "$DATA" --split test --tasks "$TASKS" --seed "$SEED" \
  --json > "$OUT/random.json"
echo "$TRAIN_FLAGS" > "$OUT/train_flags"
echo "$COMMIT" > "$OUT/commit"
fi

python3 - "$OUT" "$STEPS" "$TASKS" "$SEED" "$(cat "$OUT/commit" 2>/dev/null || echo "$COMMIT")" "$(nproc)" > docs/results.md <<'PY'
import json, sys
out, steps, tasks, seed, commit, cores = sys.argv[1:]
try:
    flags = open(f"{out}/train_flags").read().strip()
except FileNotFoundError:
    flags = ""
rows = []
for v in ["ours", "no-vg", "no-cp", "no-tc", "neonav", "td-a3c-il", "random"]:
    r = json.load(open(f"{out}/{v}.json"))
    try:
        secs = open(f"{out}/{v}.seconds").read().strip() + " s"
    except FileNotFoundError:
        secs = "–"
    rows.append((v, r["success"], r["spl"], r["collisions"], r["episodes"], secs))
print("# Results on the embedded benchmark\n")
print(f"Produced by `scripts/results.sh` at commit `{commit}` on a {cores}-core machine (CPU, flex backend).")
print(f"Budget: {steps} training updates per variant (`small` preset, on-policy with expert relabelling,")
print(f"RMSprop lr 1e-4, " + (f"training flags `{flags}`" if flags else "reference loss weights, 60 steps from 6 trajectories per update") + f"); seed {seed};")
print(f"evaluation on the first {tasks} tasks of the default benchmark's test file (3 unseen homes),")
print("sampling actions, the same per-episode seeds for every variant.\n")
print("| variant | success | SPL | collisions / episode | episodes | training time |")
print("|---|---|---|---|---|---|")
for v, s, spl, c, n, secs in rows:
    print(f"| `{v}` | {s:.3f} | {spl:.3f} | {c:.2f} | {n} | {secs} |")
print()
print("Training time is wall-clock for the whole run (rollouts, updates, checkpoints) and depends")
print("on what else the machine was doing; the budget that is the same for every variant is the")
print("number of updates. `random` collides rarely because it stops (ends the episode) with")
print("probability 1/7 at every step.")
PY
echo "wrote docs/results.md"
