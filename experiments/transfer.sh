#!/usr/bin/env bash
# The transfer recipe end to end: the reactive model that was shipped in models/navigator
# until the memory recipe with the learned encoder replaced it (models/navigator.md).
#
# Trains `no-vg` with the pooled encoder (every RGB-D channel averaged to 8×8, then two
# learned layers), the comparison fusion and expert-labelled states sampled around the goals
# of HOMES procedural training homes; evaluates a checkpoint every EVAL_EVERY updates on
# validation homes (a dataset of another seed, none of them a test home); exports the best
# of those, by validation SR, to MODEL (weights only, under 20 MB); then evaluates it once
# on the default benchmark's test split (1,000 tasks), on homes of a third seed that nobody
# trained or selected on, and writes docs/transfer.md.
#   experiments/transfer.sh                 # about 45 minutes on 2 cores, 9 GB of homes
#   STEPS=2000 HOMES=50 OUT=/tmp/t MODEL=/tmp/t/model DOC=/tmp/t/transfer.md experiments/transfer.sh
# STAGES picks what to do (default "train export evaluate"). BIN and COMMIT as
# experiments/common.sh says.
set -euo pipefail
cd "$(dirname "$0")/.."

HOMES=${HOMES:-200}
STEPS=${STEPS:-20000}
EVAL_EVERY=${EVAL_EVERY:-2000}
VAL_TASKS=${VAL_TASKS:-300}
TEST_TASKS=${TEST_TASKS:-1000}
SEED=${SEED:-0}
OUT=${OUT:-runs/transfer}
MODEL=${MODEL:-$OUT/navigator}
DOC=${DOC:-docs/transfer.md}
TRAIN_DATA=data/homes$HOMES
VAL_DATA=data/validation
FRESH_DATA=${FRESH_DATA:-data/fresh}
STAGES=${STAGES:-train export evaluate}
source experiments/common.sh
use_binary

TRANSFER_RECIPE="--variant $TRANSFER_VARIANT --modality $TRANSFER_MODALITY $TRANSFER_FLAGS"
ensure_datasets "$HOMES"
mkdir -p "$OUT"
RUN="$OUT/run"

case " $STAGES " in *" train "*)
  timed_train "$RUN" --data "$TRAIN_DATA" $TRANSFER_RECIPE --steps "$STEPS" --seed "$SEED" \
    --eval-every "$EVAL_EVERY" --eval-tasks "$VAL_TASKS" --eval-data "$VAL_DATA" \
    --checkpoint-every "$EVAL_EVERY" --keep-checkpoints 1000
esac

case " $STAGES " in *" export "*)
  # The checkpoint with the best validation SR (SPL breaks ties; the earlier one wins).
  step=$(pages best-step "$RUN/metrics.jsonl")
  rm -rf "${MODEL:?}"
  "$BIN" checkpoint export --checkpoint "$(printf '%s/checkpoints/step-%010d' "$RUN" "$step")" --out "$MODEL"
  cat > "$MODEL.md" <<MD
# $(basename "$MODEL")

The checkpoint that \`experiments/transfer.sh\` ships (weights only; \`neonav checkpoint export\`).

- made by: \`experiments/transfer.sh\` at commit $COMMIT, seed $SEED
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
  write_through "$DOC" pages transfer "$RUN/metrics.jsonl" "$OUT" "$MODEL" "$COMMIT" "$RUN.seconds"
  echo "wrote $DOC"
esac
