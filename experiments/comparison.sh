#!/usr/bin/env bash
# The shipped recipe's comparison under one budget, written into docs/results.md (its part
# between the "comparison" markers; experiments/results.sh writes the transfer recipe's):
#   - the shipped recipe (recipes/memory-encoder-service.json: memory, the learned encoder,
#     DAgger rollouts with sampled states; its variant is `no-vg`) and the same recipe with
#     the generative module (`ours`), three seeds each;
#   - the recipe without the memory, without the learned encoder, and with the actor-critic
#     term, three seeds each;
#   - TD-A3C, reinforcement learning from scratch through the workers (`cluster local
#     --recipe recipes/td-a3c.json`: the paper's TD-A3C network over the same frozen
#     features, its moves trained by the reward alone), seed 0;
#   - the random policy.
# Every run trains STEPS updates from scratch by `neonav train` (TD-A3C by `cluster local`),
# its learning rate falling to nothing over those STEPS, and its last checkpoint is
# evaluated once on the first TASKS tasks of the default benchmark's test split, which
# nothing here selects on, acting as its recipe records (threshold 0.85, greedy moves,
# revisit penalty 1).
#   experiments/comparison.sh                          # the 17 runs one after another
#   STEPS=20 TASKS=20 OUT=/tmp/c DOC=/tmp/c/results.md experiments/comparison.sh
# Two single-threaded instances share a 2-core machine (95 minutes for docs/results.md's
# runs, TD-A3C as a third beside them), then one writes the table:
#   RUNS="$(experiments/comparison.sh --list 0)" STAGES=train RAYON_NUM_THREADS=1 experiments/comparison.sh &
#   RUNS="$(experiments/comparison.sh --list 1)" STAGES=train RAYON_NUM_THREADS=1 experiments/comparison.sh; wait
#   STAGES=table experiments/comparison.sh
# RUNS picks which runs to (re)make, STAGES what to do (default "train table"); BIN and
# COMMIT as experiments/common.sh says.
set -euo pipefail
cd "$(dirname "$0")/.."

STEPS=${STEPS:-3000}
TASKS=${TASKS:-1000}
HOMES=${HOMES:-200}
OUT=${OUT:-runs/comparison}
DOC=${DOC:-docs/results.md}
STAGES=${STAGES:-train table}
RECIPE_FILE=${RECIPE_FILE:-recipes/memory-encoder-service.json}
TD_A3C_RECIPE=${TD_A3C_RECIPE:-recipes/td-a3c.json}
# The generative module's KL reads its s as a standard deviation; sampling with σ = s
# (`softplus`) as the KL does keeps the term finite, where the default exp(s/2) made the
# loss infinite within 2 updates at the recipe's unclipped rate of 1e-3.
OURS_FLAGS="--variant ours --latent-std softplus"

# Two queues of about the same length for two instances side by side.
QUEUES=("nav-no-vg-s0 nav-no-vg-s1 nav-no-vg-s2 nav-no-memory-s0 nav-no-encoder-s0 random nav-no-memory-s1 nav-no-encoder-s1 nav-actor-critic-s1"
  "nav-ours-s0 nav-ours-s1 nav-ours-s2 nav-actor-critic-s0 td-a3c-s0 nav-no-memory-s2 nav-no-encoder-s2 nav-actor-critic-s2")
if [ "${1:-}" = --list ]; then
  echo "${QUEUES[${2:?--list needs 0 or 1}]}"
  exit 0
fi
RUNS=${RUNS:-${QUEUES[0]} ${QUEUES[1]}}
source experiments/common.sh
use_binary

# train_args RUN: the `neonav train` arguments a run's name stands for.
train_args() {
  local name=$1 seed=${1##*-s}
  local base="--data data/homes$HOMES --recipe $RECIPE_FILE --lr-decay-steps $STEPS --seed $seed"
  case "$name" in
    nav-no-vg-s*) echo "$base" ;;
    nav-ours-s*) echo "$base $OURS_FLAGS" ;;
    nav-no-memory-s*) echo "$base --memory none" ;;
    nav-no-encoder-s*) echo "$base --backbone none" ;;
    nav-actor-critic-s*) echo "$base --actor-critic" ;;
    *)
      echo "comparison.sh: unknown run $name" >&2
      return 1 ;;
  esac
}

ensure_datasets "$HOMES"
mkdir -p "$OUT"

case " $STAGES " in *" train "*)
  for run in $RUNS; do
    case "$run" in
      random)
        test_run random --variant random
        continue ;;
      td-a3c-s*)
        # `cluster local` seeds its learner and workers itself: one run, named seed 0.
        args="--data data/homes$HOMES --recipe $TD_A3C_RECIPE --lr-decay-steps $STEPS --workers 1"
        rm -rf "${OUT:?}/$run"
        start=$(date +%s)
        # shellcheck disable=SC2086 # the arguments are words by design
        "$BIN" cluster local --run "$OUT/$run" $args --steps "$STEPS" \
          --checkpoint-every "$STEPS" --eval-tasks 20 | tee "$OUT/$run.out"
        echo $(( $(date +%s) - start )) > "$OUT/$run.seconds"
        echo "cluster local $args" > "$OUT/$run.args"
        checkpoint="$OUT/$run/learner/checkpoints/step-$(printf %010d "$STEPS")" ;;
      *)
        args=$(train_args "$run")
        # shellcheck disable=SC2086 # the arguments are words by design
        timed_train "$OUT/$run" $args --steps "$STEPS" --eval-every 0 --checkpoint-every "$STEPS"
        echo "train $args" > "$OUT/$run.args"
        checkpoint="$OUT/$run" ;;
    esac
    test_run "$run" --checkpoint "$checkpoint"
  done
  echo "$COMMIT" > "$OUT/commit"
esac

case " $STAGES " in *" table "*)
  pages comparison "$OUT" "$STEPS" "$TASKS" "$(cat "$OUT/commit" 2>/dev/null || echo "$COMMIT")" \
    "$(nproc)" > "$OUT/comparison.md"
  pages splice "$DOC" comparison "$OUT/comparison.md"
  echo "wrote the comparison into $DOC"
esac
