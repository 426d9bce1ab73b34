#!/usr/bin/env bash
# The shipped model, made through the service: models/navigator and models/encoder.
#
# 1. `neonav encoder train` pre-trains the learned encoder's CNN on ENCODER_HOMES training
#    homes (docs/model.md, "Learned encoder") and scores it on validation pairs.
# 2. `neonav cluster local` trains the transfer recipe with that CNN frozen beside the
#    pooled grid (recipes/navigator.json) from scratch: a learner, WORKERS workers sending
#    expert-labelled states of HOMES training homes, and an evaluator, for STEPS updates,
#    every CHECKPOINT_EVERY-th checkpoint kept.
# 3. Every CHECKPOINT_EVERY-th checkpoint is evaluated on VAL_TASKS tasks of the
#    validation homes (seed 1); the best by validation SR is exported (weights only) and
#    replaces MODEL, with the CNN copied to ENCODER_MODEL, only if it beats MODEL on the same
#    tasks; otherwise it stays in OUT/candidate. The test split plays no part in the choice.
# 4. The export is evaluated once on the default benchmark's test split (TEST_TASKS), and on
#    homes of a third seed with and without depth noise; DOC (docs/navigator.md) gets the
#    tables and MODEL.md the budget, seed and commit.
#   experiments/navigator.sh                 # about 2 hours on 2 cores
#   ENCODER_STEPS=50 STEPS=200 CHECKPOINT_EVERY=100 OUT=/tmp/nav MODEL=/tmp/nav/model ENCODER_MODEL=/tmp/nav/encoder DOC=/tmp/nav/page.md experiments/navigator.sh
# STAGES picks what to do (default "pretrain train export evaluate page"); RECIPE another
# pooled recipe to train with the encoder (recipes/memory.json for the recurrent policy).
# BIN and COMMIT as experiments/common.sh says.
set -euo pipefail
cd "$(dirname "$0")/.."

HOMES=${HOMES:-200}
ENCODER_HOMES=${ENCODER_HOMES:-64}
ENCODER_STEPS=${ENCODER_STEPS:-5000}
STEPS=${STEPS:-14000}
CHECKPOINT_EVERY=${CHECKPOINT_EVERY:-2000}
WORKERS=${WORKERS:-2}
VAL_TASKS=${VAL_TASKS:-300}
TEST_TASKS=${TEST_TASKS:-1000}
FRESH_TASKS=${FRESH_TASKS:-500}
SEED=${SEED:-0}
OUT=${OUT:-runs/navigator}
ENCODER=${ENCODER:-$OUT/encoder}
MODEL=${MODEL:-models/navigator}
ENCODER_MODEL=${ENCODER_MODEL:-models/encoder}
DOC=${DOC:-docs/navigator.md}
FRESH_DATA=${FRESH_DATA:-data/fresh}
NOISY_DATA=${NOISY_DATA:-data/fresh-noise}
STAGES=${STAGES:-pretrain train export evaluate page}
RECIPE=${RECIPE:-recipes/navigator.json}
source experiments/common.sh
RUN="$OUT/cluster"

case " $STAGES " in *" pretrain "*|*" train "*|*" export "*|*" evaluate "*)
use_binary
ensure_datasets "$HOMES"
ensure_fresh_homes
mkdir -p "$OUT"
esac

case " $STAGES " in *" pretrain "*)
  pretrain_encoder "$HOMES" "$ENCODER_HOMES" "$ENCODER_STEPS" "$SEED" "$ENCODER" "$OUT/encoder.out"
esac

case " $STAGES " in *" train "*)
  rm -rf "${RUN:?}"
  start=$(date +%s)
  "$BIN" cluster local --data "data/homes$HOMES" --run "$RUN" --recipe "$RECIPE" \
    --backbone "$ENCODER" --steps "$STEPS" --workers "$WORKERS" \
    --checkpoint-every "$CHECKPOINT_EVERY" --keep-checkpoints 1000 --eval-tasks 100 \
    | tee "$RUN.out"
  echo $(( $(date +%s) - start )) > "$RUN.seconds"
esac

case " $STAGES " in *" export "*)
  # The learner also checkpoints on a timer; only every CHECKPOINT_EVERY-th update and the
  # last are candidates, so that the choice is among a number fixed in advance.
  for ckpt in "$RUN"/learner/checkpoints/step-*; do
    step=$((10#${ckpt##*step-}))
    if (( step % CHECKPOINT_EVERY == 0 || step == STEPS )); then
      evaluate "$ckpt" data/validation "$VAL_TASKS" "$OUT/val-$(basename "$ckpt").json"
    fi
  done
  best=$(pages best-checkpoint "$OUT/val-")
  echo "$best" > "$OUT/best"
  # The export replaces MODEL only when it beats it on the same validation tasks (SR, then
  # SPL); otherwise it stays in OUT/candidate beside the model it did not beat.
  candidate="$OUT/candidate"
  rm -rf "${candidate:?}"
  "$BIN" checkpoint export --checkpoint "$RUN/learner/checkpoints/$best" --out "$candidate"
  if [ -d "$MODEL" ]; then
    evaluate "$MODEL" data/validation "$VAL_TASKS" "$OUT/shipped.val.json"
  fi
  if [ ! -d "$MODEL" ] || python3 - "$OUT/val-$best.json" "$OUT/shipped.val.json" <<'PY'
import json, sys
new, old = (json.load(open(f)) for f in sys.argv[1:3])
sys.exit(0 if (new["success"], new["spl"]) > (old["success"], old["spl"]) else 1)
PY
  then
    rm -rf "${MODEL:?}" "${ENCODER_MODEL:?}"
    cp -r "$candidate" "$MODEL"
    mkdir -p "$ENCODER_MODEL"
    cp "$ENCODER/backbone.json" "$ENCODER/backbone.safetensors" "$ENCODER_MODEL/"
    echo "$MODEL" > "$OUT/shipped"
    cat > "$MODEL.md" <<MD
# $(basename "$MODEL")

The checkpoint that \`experiments/navigator.sh\` ships (weights only, the frozen CNN inside;
\`neonav checkpoint export\`), and the CNN alone in \`$ENCODER_MODEL\` for new runs.

- made by: \`experiments/navigator.sh\` at commit $COMMIT, seed $SEED
- encoder: \`neonav encoder train --data data/homes$HOMES --homes $ENCODER_HOMES --steps $ENCODER_STEPS --seed $SEED\`, $(cat "$OUT/encoder.seconds" 2>/dev/null || echo "?") s
- recipe: \`neonav cluster local --data data/homes$HOMES --recipe $RECIPE --backbone ENCODER --workers $WORKERS\`
- budget: $STEPS updates through the service, $(cat "$RUN.seconds") s on the machine that ran it ($(nproc) cores)
- chosen: $best, the best SR of the checkpoints every $CHECKPOINT_EVERY updates on $VAL_TASKS tasks of the validation homes (data/validation, seed 1); the test split played no part
MD
  else
    echo "$candidate" > "$OUT/shipped"
    echo "$best does not beat $MODEL on the validation homes; $MODEL stays, the export is in $candidate"
  fi
esac

case " $STAGES " in *" evaluate "*)
  # The chosen checkpoint, shipped or not (OUT/shipped says where its export is).
  chosen=$(cat "$OUT/shipped")
  evaluate "$chosen" data/benchmark "$TEST_TASKS" "$OUT/test.json"
  evaluate "$chosen" "$FRESH_DATA" "$FRESH_TASKS" "$OUT/fresh.json"
  evaluate "$chosen" "$NOISY_DATA" "$FRESH_TASKS" "$OUT/noisy.json"
esac

case " $STAGES " in *" page "*)
use_commit
write_through "$DOC" pages navigator "$OUT" "$COMMIT" "$STEPS" "$WORKERS" "$ENCODER" --recipe "$RECIPE"
echo "wrote $DOC"
esac
