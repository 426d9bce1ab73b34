#!/usr/bin/env bash
# On-policy fine-tuning through the service, with and without the actor-critic term.
#
# Both arms start from the reactive imitation model of the transfer recipe (START, by
# default what experiments/transfer.sh leaves in runs/transfer/navigator; it was the shipped
# model when these runs were made) and train through `neonav cluster local`: a learner, WORKERS
# workers acting with the newest policy on HOMES training homes, and an evaluator. Each
# update is 8 rollout segments of 16 steps (episodes continued across updates), labelled
# by the expert (DAgger; the expert's share of executed actions falls from 0.25 to 0 over
# 1,500 updates), beside 128 expert-labelled sampled states. The `actor-critic` arm adds
# IMPALA's V-trace policy gradient, value regression and entropy bonus over habitat's
# image-goal reward (recipes/actor-critic.json); the `dagger` arm is the same recipe
# without it.
#
# Every kept checkpoint (each CHECKPOINT_EVERY updates) is evaluated on VAL_TASKS tasks of
# the validation homes (data/validation, seed 1); the best by validation SR of each arm is
# evaluated once on the default benchmark's test split (TEST_TASKS tasks) and on homes of a
# third seed with and without depth noise. The test split plays no part in the choice.
# Results go to DOC (docs/actor-critic.md) and OUT/*.json.
#   experiments/actor-critic.sh              # about 35 minutes per arm on 2 cores
#   STEPS=200 CHECKPOINT_EVERY=100 ARMS=actor-critic OUT=/tmp/ac DOC=/tmp/ac/page.md experiments/actor-critic.sh
# STAGES picks what to do (default "train page": `page` alone rewrites DOC from OUT's
# results). BIN and COMMIT as experiments/common.sh says.
set -euo pipefail
cd "$(dirname "$0")/.."

HOMES=${HOMES:-200}
STEPS=${STEPS:-2000}
CHECKPOINT_EVERY=${CHECKPOINT_EVERY:-400}
WORKERS=${WORKERS:-2}
VAL_TASKS=${VAL_TASKS:-300}
TEST_TASKS=${TEST_TASKS:-1000}
FRESH_TASKS=${FRESH_TASKS:-500}
ARMS=${ARMS:-actor-critic dagger}
START=${START:-runs/transfer/navigator}
OUT=${OUT:-runs/actor-critic}
DOC=${DOC:-docs/actor-critic.md}
FRESH_DATA=${FRESH_DATA:-data/fresh}
NOISY_DATA=${NOISY_DATA:-data/fresh-noise}
STAGES=${STAGES:-train page}
source experiments/common.sh
case " $STAGES " in *" train "*)
  if [ ! -f "$START/meta.json" ]; then
    echo "START=$START is not a checkpoint: run experiments/transfer.sh first, or name a model of recipes/actor-critic.json's network (the reactive transfer recipe)" >&2
    exit 2
  fi
esac
case " $STAGES " in *" train "*)
use_binary
ensure_datasets "$HOMES"
ensure_fresh_homes
mkdir -p "$OUT"

# The recipe of an arm: the actor-critic file, or the same without its term.
recipe_of() {
  case $1 in
    actor-critic) echo recipes/actor-critic.json ;;
    dagger)
      python3 -c 'import json,sys; r=json.load(open("recipes/actor-critic.json")); r.pop("actor_critic"); json.dump(r, sys.stdout, indent=2)' > "$OUT/dagger.json"
      echo "$OUT/dagger.json" ;;
    *) echo "unknown arm $1" >&2; return 1 ;;
  esac
}

for arm in $ARMS; do
  run="$OUT/$arm"
  recipe=$(recipe_of "$arm")
  rm -rf "${run:?}"
  start=$(date +%s)
  "$BIN" cluster local --data "data/homes$HOMES" --run "$run" --recipe "$recipe" \
    --init-from "$START" --steps "$STEPS" --workers "$WORKERS" \
    --checkpoint-every "$CHECKPOINT_EVERY" --keep-checkpoints 1000 --eval-tasks 100 \
    | tee "$run.out"
  echo $(( $(date +%s) - start )) > "$run.seconds"
  for ckpt in "$run"/learner/checkpoints/step-*; do
    evaluate "$ckpt" data/validation "$VAL_TASKS" "$run.val-$(basename "$ckpt").json"
  done
  evaluate "$START" data/validation "$VAL_TASKS" "$OUT/start.val.json"
  best=$(pages best-checkpoint "$run.val-")
  echo "$best" > "$run.best"
  evaluate "$run/learner/checkpoints/$best" data/benchmark "$TEST_TASKS" "$run.test.json"
  evaluate "$run/learner/checkpoints/$best" "$FRESH_DATA" "$FRESH_TASKS" "$run.fresh.json"
  evaluate "$run/learner/checkpoints/$best" "$NOISY_DATA" "$FRESH_TASKS" "$run.noisy.json"
done
evaluate "$START" data/benchmark "$TEST_TASKS" "$OUT/start.test.json"
evaluate "$START" "$FRESH_DATA" "$FRESH_TASKS" "$OUT/start.fresh.json"
evaluate "$START" "$NOISY_DATA" "$FRESH_TASKS" "$OUT/start.noisy.json"
esac

case " $STAGES " in *" page "*)
use_commit

# shellcheck disable=SC2086 # the arms are words
write_through "$DOC" pages actor-critic "$OUT" "$COMMIT" "$STEPS" "$WORKERS" $ARMS
echo "wrote $DOC"
esac
