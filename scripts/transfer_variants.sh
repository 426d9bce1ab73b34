#!/usr/bin/env bash
# The paper's variants under the transfer recipe: each trained with the recipe's data,
# encoder and fusion (scripts/transfer.sh) for STEPS updates, then evaluated once on TASKS
# tasks of the default benchmark's test split beside random; writes docs/transfer-variants.md.
#   scripts/transfer_variants.sh
# Two single-threaded instances share a 2-core machine:
#   VARIANTS="ours no-vg no-cp" RAYON_NUM_THREADS=1 scripts/transfer_variants.sh &
#   VARIANTS="no-tc neonav td-a3c-il" RAYON_NUM_THREADS=1 scripts/transfer_variants.sh; wait
#   STAGES=table scripts/transfer_variants.sh
# STAGES picks what to do (default "train table"). BIN and COMMIT as scripts/common.sh says.
set -euo pipefail
cd "$(dirname "$0")/.."

STEPS=${STEPS:-4000}
TASKS=${TASKS:-1000}
SEED=${SEED:-0}
OUT=${OUT:-runs/transfer-variants}
DOC=${DOC:-docs/transfer-variants.md}
TRAIN_DATA=${TRAIN_DATA:-data/homes200}
VARIANTS=${VARIANTS:-ours no-vg no-cp no-tc neonav td-a3c-il}
STAGES=${STAGES:-train table}
source scripts/common.sh
# The recipe's flags without the variant (scripts/transfer.sh has the whole recipe).
RECIPE_FLAGS="--preset pooled --modality rgb-d --fusion compare --expert-states --segments 256 --segment-len 1 --lr 1e-3 --max-grad-norm none --stop-weight 2"

[ -f "$TRAIN_DATA/dataset.json" ] || "$BIN" scenes generate --out "$TRAIN_DATA" --train 200 --test 3 --tasks 200
[ -f data/benchmark/dataset.json ] || "$BIN" scenes generate --out data/benchmark
mkdir -p "$OUT"

case " $STAGES " in *" train "*)
  for v in $VARIANTS; do
    timed_train "$OUT/$v" --data "$TRAIN_DATA" --variant "$v" $RECIPE_FLAGS --steps "$STEPS" \
      --seed "$SEED" --eval-every 0 --checkpoint-every "$STEPS"
    write_through "$OUT/$v.json" "$BIN" eval --checkpoint "$OUT/$v" --data data/benchmark \
      --split test --tasks "$TASKS" --json
  done
esac

case " $STAGES " in *" table "*)
  [ -f "$OUT/random.json" ] || write_through "$OUT/random.json" "$BIN" eval --variant random \
    --data data/benchmark --split test --tasks "$TASKS" --json
  write_through "$DOC" python3 - "$OUT" "$STEPS" "$COMMIT" <<'PY'
import json, os, sys
out, steps, commit = sys.argv[1:]
order = ["ours", "no-vg", "no-cp", "no-tc", "neonav", "td-a3c-il", "random"]
print("# The paper's variants under the transfer recipe\n")
print(f"Written by `scripts/transfer_variants.sh` at commit {commit}: every variant trained with the")
print(f"transfer recipe's data, encoder and fusion for {steps} updates (seed 0, one seed each), then")
print("evaluated once on the default benchmark's test split. Seconds are wall-clock of training")
print("on the machine that ran it.\n")
print("| variant | episodes | SR | SPL | collisions | training s |")
print("|---|---:|---:|---:|---:|---:|")
for v in order:
    path = os.path.join(out, v + ".json")
    if not os.path.exists(path):
        continue
    m = json.load(open(path))
    secs = os.path.join(out, v + ".seconds")
    secs = open(secs).read().strip() if os.path.exists(secs) else "-"
    print(f"| {v} | {m['episodes']} | {m['success']:.3f} | {m['spl']:.3f} | {m['collisions']:.2f} | {secs} |")
PY
  echo "wrote $DOC"
esac
