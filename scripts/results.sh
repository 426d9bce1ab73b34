#!/usr/bin/env bash
# Trains every variant of the paper's comparison with the `small` preset under the same
# budget (updates), evaluates each and the random baseline on the same test tasks, and
# writes docs/results.md. Rerun with other budgets and training flags through the
# environment, e.g.
#   STEPS=1000 TASKS=500 TRAIN_FLAGS="--loss balanced --near-probability 0.5 --detach-neo-target" scripts/results.sh
# BIN and COMMIT as scripts/common.sh says. VARIANTS picks which
# runs to (re)make, so that two single-threaded instances can share a 2-core machine:
#   VARIANTS="ours no-cp neonav random" RAYON_NUM_THREADS=1 scripts/results.sh &
#   VARIANTS="no-vg no-tc td-a3c-il" RAYON_NUM_THREADS=1 scripts/results.sh; wait
# Each instance rewrites docs/results.md from whatever runs $OUT holds; the last one to
# finish (or RENDER_ONLY=1) writes the complete table.
set -euo pipefail
cd "$(dirname "$0")/.."

STEPS=${STEPS:-200}
TASKS=${TASKS:-200}
SEED=${SEED:-0}
DATA=${DATA:-data/benchmark}
OUT=${OUT:-runs/results}
# Extra `neonav train` flags, the same for every variant (default: none, the reference recipe).
TRAIN_FLAGS=${TRAIN_FLAGS:-}
source scripts/common.sh
[ -f "$DATA/dataset.json" ] || "$BIN" scenes generate --out "$DATA"
mkdir -p "$OUT"

# RENDER_ONLY=1 rewrites docs/results.md from the runs already in $OUT.
VARIANTS=${VARIANTS:-ours no-vg no-cp no-tc neonav td-a3c-il random}
if [ -z "${RENDER_ONLY:-}" ]; then
for variant in $VARIANTS; do
  if [ "$variant" = random ]; then
    write_through "$OUT/random.json" "$BIN" eval --variant random --data "$DATA" --split test \
      --tasks "$TASKS" --seed "$SEED" --json --csv "$OUT/random.csv"
    continue
  fi
  timed_train "$OUT/$variant" --data "$DATA" --variant "$variant" --preset small \
    --steps "$STEPS" --eval-every 0 --checkpoint-every "$STEPS" --seed "$SEED" $TRAIN_FLAGS
  write_through "$OUT/$variant.json" "$BIN" eval --checkpoint "$OUT/$variant" --data "$DATA" \
    --split test --tasks "$TASKS" --seed "$SEED" --json --csv "$OUT/$variant.csv"
done
echo "$TRAIN_FLAGS" > "$OUT/train_flags"
echo "$COMMIT" > "$OUT/commit"
fi

python3 - "$OUT" "$STEPS" "$TASKS" "$SEED" "$(cat "$OUT/commit" 2>/dev/null || echo "$COMMIT")" "$(nproc)" > docs/results.md <<'PY'
import csv, os, sys
sys.path.insert(0, "scripts")
from run_table import print_table, result_row
out, steps, tasks, seed, commit, cores = sys.argv[1:]
try:
    flags = open(f"{out}/train_flags").read().strip()
except FileNotFoundError:
    flags = ""
variants = ["ours", "no-vg", "no-cp", "no-tc", "neonav", "td-a3c-il", "random"]
# Shortest-path length of the task, in actions: where the successes come from.
buckets = [(1, 4), (5, 9), (10, 19), (20, 100)]
rows, by_distance, missing = [], [], []
for v in variants:
    row = result_row(out, v, f"`{v}`")
    if row is None:
        missing.append(v)
        continue
    rows.append(row)
    if os.path.exists(f"{out}/{v}.csv"):
        episodes = list(csv.DictReader(open(f"{out}/{v}.csv")))
        cells = []
        for lo, hi in buckets:
            sel = [e for e in episodes if lo <= int(e["shortest_actions"]) <= hi]
            sr = sum(int(e["success"]) for e in sel) / len(sel) if sel else float("nan")
            cells.append(f"{sr:.3f} ({len(sel)})")
        # An episode ends on stop or after 100 actions; a failed one that ended earlier
        # stopped outside the success region.
        wrong_stops = sum(1 for e in episodes if e["success"] == "0" and int(e["actions"]) < 100)
        by_distance.append((v, cells, wrong_stops / max(len(episodes), 1)))
print("# Results on the embedded benchmark\n")
print(f"Produced by `scripts/results.sh` at commit `{commit}` on a {cores}-core machine (CPU, flex backend).")
print(f"Budget: {steps} training updates per variant (`small` preset, on-policy with expert relabelling,")
print("RMSprop with the paper's settings unless the flags say otherwise, " + (f"training flags `{flags}`" if flags else "reference loss weights, 60 steps from 6 trajectories per update") + f"); seed {seed};")
print(f"evaluation on the first {tasks} tasks of the default benchmark's test file (3 unseen homes),")
print("sampling actions, the same per-episode seeds for every variant.\n")
print_table("variant", rows)
if missing:
    print("Not run yet: " + ", ".join(f"`{v}`" for v in missing) + ".\n")
print("Training time is wall-clock for the whole run (rollouts, updates, checkpoints) and depends")
print("on what else the machine was doing; the budget that is the same for every variant is the")
print("number of updates. `random` collides rarely because it stops (ends the episode) with")
print("probability 1/7 at every step. One seed: runs of one recipe spread by about ±0.02 in")
print("success at these budgets (docs/learning.md has several seeds, longer runs and probes).")
if by_distance:
    print("\n## Success by the task's shortest path\n")
    print("Success rate (episodes) by the length of the task's shortest path in actions, and the")
    print("share of all episodes that ended with a stop outside the success region.\n")
    print("| variant | " + " | ".join(f"{lo}–{hi} actions" if hi < 100 else f"{lo}+ actions" for lo, hi in buckets) + " | wrong stops |")
    print("|---|" + "---|" * (len(buckets) + 1))
    for v, cells, wrong in by_distance:
        print(f"| `{v}` | " + " | ".join(cells) + f" | {wrong:.3f} |")
PY
echo "wrote docs/results.md"
