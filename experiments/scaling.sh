#!/usr/bin/env bash
# Scaling with workers: the main job (`neonav cluster local` with its defaults:
# recipes/main-job.json on 64 training homes, 2,500 updates) with WORKERS workers, one run
# each, alone on the machine. Every CHECKPOINT_EVERY-th checkpoint is scored on the first
# VAL_TASKS tasks of the validation homes (seed 1), for the time the learner took to first
# reach SR TARGET there (from its log's "checkpoint written" times); the closing lines give
# samples trained per second, steps received per step trained and how long the intake was
# held; the final line the test SR. Beside them, the learner's own ceiling: one update with
# its batch ready (`neonav bench train --recipe recipes/main-job.json`). The table goes
# into docs/benchmarks.md, between its "scaling" markers.
#   experiments/scaling.sh                          # about 25 minutes on 2 cores
#   WORKERS="1 2" STEPS=100 CHECKPOINT_EVERY=50 VAL_TASKS=20 OUT=/tmp/s DOC=/tmp/s/b.md experiments/scaling.sh
# STAGES picks what to do (default "train table"); BIN and COMMIT as experiments/common.sh says.
set -euo pipefail
cd "$(dirname "$0")/.."

WORKERS=${WORKERS:-1 2 4}
STEPS=${STEPS:-2500}
CHECKPOINT_EVERY=${CHECKPOINT_EVERY:-250}
VAL_TASKS=${VAL_TASKS:-300}
TARGET=${TARGET:-0.20}
OUT=${OUT:-runs/scaling}
DOC=${DOC:-docs/benchmarks.md}
STAGES=${STAGES:-train table}
source experiments/common.sh
use_binary

mkdir -p "$OUT"
[ -f data/validation/dataset.json ] || "$BIN" scenes generate --out data/validation --seed 1 --train 1 --test 6 --tasks 500

case " $STAGES " in *" train "*)
  for n in $WORKERS; do
    run="$OUT/w$n"
    rm -rf "${run:?}"
    "$BIN" cluster local --workers "$n" --run "$run" --steps "$STEPS" \
      --checkpoint-every "$CHECKPOINT_EVERY" --keep-checkpoints 1000 | tee "$run.out"
    for ckpt in "$run"/learner/checkpoints/step-*; do
      step=$((10#${ckpt##*step-}))
      if (( step % CHECKPOINT_EVERY == 0 || step == STEPS )); then
        evaluate "$ckpt" data/validation "$VAL_TASKS" "$run.val-$(basename "$ckpt").json"
      fi
    done
  done
  "$BIN" bench train --recipe recipes/main-job.json --json | tail -n 1 > "$OUT/ceiling.json"
  nproc > "$OUT/cores"
  echo "$COMMIT" > "$OUT/commit"
esac

case " $STAGES " in *" table "*)
  pages scaling "$OUT" "$TARGET" "$VAL_TASKS" "$CHECKPOINT_EVERY" "$(cat "$OUT/commit")" "$(cat "$OUT/cores")" $WORKERS \
    > "$OUT/scaling.md"
  pages splice "$DOC" scaling "$OUT/scaling.md"
  echo "wrote the scaling table into $DOC"
esac
