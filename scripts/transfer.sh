#!/usr/bin/env bash
# The transfer recipe end to end, and the model shipped in models/navigator.
#
# Trains `no-vg` with the pooled encoder (every RGB-D channel averaged to 8×8, then two
# learned layers), the comparison fusion and expert-labelled states sampled around the goals
# of HOMES procedural training homes; evaluates a checkpoint every EVAL_EVERY updates on
# validation homes (a dataset of another seed, none of them a test home); exports the best
# of those, by validation SR, to MODEL (weights only, under 20 MB); then evaluates it once
# on the default benchmark's test split (1,000 tasks), on homes of a third seed that nobody
# trained or selected on, and writes docs/transfer.md.
#   scripts/transfer.sh                 # about 45 minutes on 2 cores, 9 GB of homes
#   STEPS=2000 HOMES=50 OUT=/tmp/t MODEL=/tmp/t/model DOC=/tmp/t/transfer.md scripts/transfer.sh
# STAGES picks what to do (default "train export evaluate"). BIN and COMMIT as
# scripts/common.sh says.
set -euo pipefail
cd "$(dirname "$0")/.."

HOMES=${HOMES:-200}
STEPS=${STEPS:-20000}
EVAL_EVERY=${EVAL_EVERY:-2000}
VAL_TASKS=${VAL_TASKS:-300}
TEST_TASKS=${TEST_TASKS:-1000}
SEED=${SEED:-0}
OUT=${OUT:-runs/transfer}
MODEL=${MODEL:-models/navigator}
DOC=${DOC:-docs/transfer.md}
TRAIN_DATA=data/homes$HOMES
VAL_DATA=data/validation
FRESH_DATA=${FRESH_DATA:-data/fresh}
STAGES=${STAGES:-train export evaluate}
source scripts/common.sh

TRANSFER_RECIPE="--variant $TRANSFER_VARIANT --modality $TRANSFER_MODALITY $TRANSFER_FLAGS"
ensure_datasets "$HOMES"
mkdir -p "$OUT"
RUN="$OUT/run"

case " $STAGES " in *" train "*)
  timed_train "$RUN" --data "$TRAIN_DATA" $TRANSFER_RECIPE --steps "$STEPS" --seed "$SEED" \
    --eval-every "$EVAL_EVERY" --eval-tasks "$VAL_TASKS" --eval-data "$VAL_DATA" \
    --checkpoint-every "$EVAL_EVERY" --keep-checkpoints 1000
esac

# The checkpoint with the best validation SR (SPL breaks ties; the earlier one wins).
best_step() {
  python3 - "$RUN/metrics.jsonl" <<'PY'
import json, sys
best = None
for line in open(sys.argv[1]):
    m = json.loads(line)
    e = m.get("eval")
    if e and (best is None or (e["success"], e["spl"]) > best[0]):
        best = ((e["success"], e["spl"]), m["step"])
if best is None:
    sys.exit("no evaluation in " + sys.argv[1])
print(best[1])
PY
}

case " $STAGES " in *" export "*)
  step=$(best_step)
  rm -rf "${MODEL:?}"
  "$BIN" checkpoint export --checkpoint "$(printf '%s/checkpoints/step-%010d' "$RUN" "$step")" --out "$MODEL"
  cat > "$MODEL.md" <<MD
# $(basename "$MODEL")

The checkpoint that \`scripts/transfer.sh\` ships (weights only; \`neonav checkpoint export\`).

- made by: \`scripts/transfer.sh\` at commit $COMMIT, seed $SEED
- recipe: \`neonav train --data $TRAIN_DATA $TRANSFER_RECIPE\`
- budget: $STEPS updates of 256 sampled states on $HOMES training homes, $(cat "$RUN.seconds") s of training on the machine that ran it ($(nproc) cores)
- chosen: step $step, the best SR of the checkpoints every $EVAL_EVERY updates on $VAL_TASKS tasks of the validation homes ($VAL_DATA, seed 1); the test split played no part
MD
esac

case " $STAGES " in *" evaluate "*)
  [ -f "$FRESH_DATA/dataset.json" ] || "$BIN" scenes generate --out "$FRESH_DATA" --seed 2 --train 1 --test 6 --tasks 500
  "$BIN" eval --checkpoint "$MODEL" --data data/benchmark --split test --tasks "$TEST_TASKS" --json > "$OUT/test.json"
  "$BIN" eval --variant random --data data/benchmark --split test --tasks "$TEST_TASKS" --json > "$OUT/random.json"
  "$BIN" eval --checkpoint "$MODEL" --data "$FRESH_DATA" --split test --tasks 500 --json > "$OUT/fresh.json"
  "$BIN" eval --variant random --data "$FRESH_DATA" --split test --tasks 500 --json > "$OUT/fresh-random.json"
  write_through "$DOC" python3 - "$RUN/metrics.jsonl" "$OUT" "$MODEL" "$COMMIT" "$RUN.seconds" <<'PY'
import json, sys, os
metrics, out, model, commit, seconds = sys.argv[1:]
evals = [(m["step"], m["eval"]) for m in map(json.loads, open(metrics)) if m.get("eval")]
meta = json.load(open(os.path.join(model, "meta.json")))
def load(name):
    return json.load(open(os.path.join(out, name)))
print("# Transfer to unseen homes\n")
print(f"Written by `scripts/transfer.sh` at commit {commit}: the recipe of docs/learning.md trained")
print(f"for {evals[-1][0] if evals else '?'} updates ({int(open(seconds).read())} s), checkpoints evaluated on validation homes (seed 1),")
print(f"the best of them ({meta['step']}) exported to `{model}` and evaluated once on the test split.\n")
print("## Validation homes, during training\n")
print("| updates | SR | SPL | collisions |")
print("|---:|---:|---:|---:|")
for step, e in evals:
    print(f"| {step} | {e['success']:.3f} | {e['spl']:.3f} | {e['collisions']:.2f} |")
print("\n## The shipped model\n")
print("| homes | policy | episodes | SR | SPL | collisions |")
print("|---|---|---:|---:|---:|---:|")
for homes, name, file in [("default benchmark, test split", model, "test.json"),
                          ("default benchmark, test split", "random", "random.json"),
                          ("fresh homes (seed 2)", model, "fresh.json"),
                          ("fresh homes (seed 2)", "random", "fresh-random.json")]:
    m = load(file)
    print(f"| {homes} | {name} | {m['episodes']} | {m['success']:.3f} | {m['spl']:.3f} | {m['collisions']:.2f} |")
PY
  echo "wrote $DOC"
esac
