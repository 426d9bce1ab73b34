#!/usr/bin/env bash
# The learned encoder against the pooled one, under the transfer recipe.
#
# First a CNN is pre-trained on ENCODER_HOMES of the training homes' views (`neonav encoder
# train`: for a view and a goal image of one home, how many actions apart they are, in six
# classes, and which object classes lie in each quarter of each image), scored on pairs of
# the validation homes, and saved to ENCODER. Then two arms train `neonav train` with the
# transfer recipe (recipes/transfer.json) for STEPS updates on HOMES training homes, the
# same seed: `pooled` as it is, and `encoder` with the frozen CNN's features beside the
# pooled grid (`--backbone ENCODER`, cached per view before training). Each checkpoint
# (every EVAL_EVERY updates) is evaluated on VAL_TASKS tasks of the validation homes; the
# best of each arm by validation SR is evaluated once on the default benchmark's test split
# and on homes of a third seed with and without depth noise. Results go to DOC
# (docs/encoder.md) and OUT/*.json.
#   experiments/encoder.sh                  # about 35 minutes on 2 cores
#   ENCODER_STEPS=50 STEPS=200 EVAL_EVERY=100 OUT=/tmp/enc DOC=/tmp/enc/page.md experiments/encoder.sh
# STAGES picks what to do (default "pretrain train page"). BIN and COMMIT as
# experiments/common.sh says.
set -euo pipefail
cd "$(dirname "$0")/.."

HOMES=${HOMES:-200}
ENCODER_HOMES=${ENCODER_HOMES:-64}
ENCODER_STEPS=${ENCODER_STEPS:-5000}
STEPS=${STEPS:-4000}
EVAL_EVERY=${EVAL_EVERY:-1000}
VAL_TASKS=${VAL_TASKS:-300}
TEST_TASKS=${TEST_TASKS:-1000}
FRESH_TASKS=${FRESH_TASKS:-500}
SEED=${SEED:-0}
ARMS=${ARMS:-pooled encoder}
OUT=${OUT:-runs/encoder-arms}
ENCODER=${ENCODER:-$OUT/encoder}
DOC=${DOC:-docs/encoder.md}
FRESH_DATA=${FRESH_DATA:-data/fresh}
NOISY_DATA=${NOISY_DATA:-data/fresh-noise}
STAGES=${STAGES:-pretrain train page}
source experiments/common.sh

case " $STAGES " in *" pretrain "*|*" train "*)
use_binary
ensure_datasets "$HOMES"
ensure_fresh_homes
mkdir -p "$OUT"
esac

case " $STAGES " in *" pretrain "*)
  pretrain_encoder "$HOMES" "$ENCODER_HOMES" "$ENCODER_STEPS" "$SEED" "$ENCODER" "$OUT/encoder.out"
esac

case " $STAGES " in *" train "*)
for arm in $ARMS; do
  run="$OUT/$arm"
  extra=()
  [ "$arm" = encoder ] && extra=(--backbone "$ENCODER")
  timed_train "$run" --data "data/homes$HOMES" --recipe recipes/transfer.json "${extra[@]}" \
    --steps "$STEPS" --seed "$SEED" --eval-every 0 \
    --checkpoint-every "$EVAL_EVERY" --keep-checkpoints 1000
  for ckpt in "$run"/checkpoints/step-*; do
    evaluate "$ckpt" data/validation "$VAL_TASKS" "$run.val-$(basename "$ckpt").json"
  done
  best=$(pages best-checkpoint "$run.val-")
  echo "$best" > "$run.best"
  evaluate "$run/checkpoints/$best" data/benchmark "$TEST_TASKS" "$run.test.json"
  evaluate "$run/checkpoints/$best" "$FRESH_DATA" "$FRESH_TASKS" "$run.fresh.json"
  evaluate "$run/checkpoints/$best" "$NOISY_DATA" "$FRESH_TASKS" "$run.noisy.json"
done
esac

case " $STAGES " in *" page "*)
use_commit
# shellcheck disable=SC2086 # the arms are words
write_through "$DOC" pages encoder "$OUT" "$COMMIT" "$STEPS" "$ENCODER" $ARMS
echo "wrote $DOC"
esac
