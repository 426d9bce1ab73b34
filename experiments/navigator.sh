#!/usr/bin/env bash
# The shipped model, made through the service: models/navigator and models/encoder.
#
# 1. `neonav encoder train` pre-trains the learned encoder's CNN on ENCODER_HOMES training
#    homes (docs/model.md, "Learned encoder") and scores it on validation pairs.
# 2. `neonav cluster local` trains the transfer recipe with that CNN frozen beside the
#    pooled grid (recipes/navigator.json) from scratch: a learner, WORKERS workers sending
#    expert-labelled states of HOMES training homes, and an evaluator, for STEPS updates,
#    every CHECKPOINT_EVERY-th checkpoint kept.
# 3. Every CHECKPOINT_EVERY-th checkpoint is evaluated on the first VAL_TASKS tasks of the
#    validation homes (seed 1); the best by validation SR is exported (weights only) and
#    replaces MODEL, with the CNN copied to ENCODER_MODEL, only if it beats MODEL on the
#    validation tasks the choice did not see (VAL_TASKS+1 to CONFIRM_TASKS): the best of
#    many on one set of tasks scores high there by luck as well as by merit. Otherwise it
#    stays in OUT/candidate. The test split plays no part in the choice.
# 4. The export is evaluated once on the default benchmark's test split (TEST_TASKS), and on
#    homes of a third seed with and without depth noise; DOC (docs/navigator.md) gets the
#    tables and MODEL.md the budget, seed and commit.
#   experiments/navigator.sh                 # about 2 hours on 2 cores
#   ENCODER_STEPS=50 STEPS=200 CHECKPOINT_EVERY=100 OUT=/tmp/nav MODEL=/tmp/nav/model ENCODER_MODEL=/tmp/nav/encoder DOC=/tmp/nav/page.md experiments/navigator.sh
# STAGES picks what to do (default "pretrain train export evaluate page"); RECIPE another
# pooled recipe to train with the encoder (recipes/memory.json for the recurrent policy);
# STOP_THRESHOLD the stop threshold every checkpoint is evaluated at and the export records
# (empty: each checkpoint's own, its recipe's); REVISIT_PENALTY likewise the revisit penalty
# (`neonav eval --revisit-penalty`; empty: each checkpoint's own); GREEDY=1 acts greedily
# (`--greedy`) in every evaluation and records it in the export; REPLAY_MB the learner's replay in MiB;
# REPLACE=always ships the candidate even where MODEL beats it on validation (a MODEL made
# another way, when the shipped model must come from this path; the comparison is still
# printed and the page shows both); POLICY_EVERY how many updates apart the learner publishes its weights; ENCODER=models/encoder
# trains with the shipped CNN (no pre-training: leave pretrain out of STAGES); ENCODER=none trains the recipe on the pooled grid
# alone (no CNN: nothing is pre-trained, and ENCODER_MODEL is left as it is when it ships).
# BIN and COMMIT as experiments/common.sh says.
set -euo pipefail
cd "$(dirname "$0")/.."

HOMES=${HOMES:-200}
ENCODER_HOMES=${ENCODER_HOMES:-64}
ENCODER_STEPS=${ENCODER_STEPS:-5000}
STEPS=${STEPS:-14000}
CHECKPOINT_EVERY=${CHECKPOINT_EVERY:-2000}
WORKERS=${WORKERS:-2}
# The learner's replay in MiB (empty: the learner's 512). Smaller holds fresher steps.
REPLAY_MB=${REPLAY_MB:-}
# The learner publishes its weights every this many updates (empty: the learner's 5).
POLICY_EVERY=${POLICY_EVERY:-}
VAL_TASKS=${VAL_TASKS:-300}
# The validation tasks up to this one that the choice did not see confirm it against MODEL.
CONFIRM_TASKS=${CONFIRM_TASKS:-500}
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
REPLACE=${REPLACE:-}
# Read before common.sh, whose RECIPE is the flag set of the single-process experiments.
RECIPE_FILE=${RECIPE:-recipes/navigator.json}
source experiments/common.sh
RUN="$OUT/cluster"
if [ "$ENCODER" = none ]; then
  BACKBONE_FLAG=()
  STAGES=${STAGES// pretrain / }
  STAGES=${STAGES#pretrain }
else
  BACKBONE_FLAG=(--backbone "$ENCODER")
fi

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
  "$BIN" cluster local --data "data/homes$HOMES" --run "$RUN" --recipe "$RECIPE_FILE" \
    "${BACKBONE_FLAG[@]}" --steps "$STEPS" --workers "$WORKERS" \
    --checkpoint-every "$CHECKPOINT_EVERY" --keep-checkpoints 1000 --eval-tasks 100 \
    ${REPLAY_MB:+--replay-mb "$REPLAY_MB"} ${POLICY_EVERY:+--policy-every "$POLICY_EVERY"} \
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
  # The export replaces MODEL only when it beats it (SR, then SPL) on the validation tasks
  # after the first VAL_TASKS, which chose it; otherwise it stays in OUT/candidate.
  candidate="$OUT/candidate"
  rm -rf "${candidate:?}"
  "$BIN" checkpoint export --checkpoint "$RUN/learner/checkpoints/$best" --out "$candidate" \
    ${STOP_THRESHOLD:+--stop-threshold "$STOP_THRESHOLD"} \
    ${REVISIT_PENALTY:+--revisit-penalty "$REVISIT_PENALTY"} ${GREEDY:+--greedy true}
  # Each model as it acts by what its meta.json records: to compare at one setting, export
  # MODEL with it first.
  confirm() {
    "$BIN" eval --checkpoint "$1" --data data/validation --split test --tasks "$CONFIRM_TASKS" \
      --csv "$2.csv" --json > "$2"
  }
  confirm "$candidate" "$OUT/candidate.confirm.json"
  if [ -d "$MODEL" ]; then
    confirm "$MODEL" "$OUT/shipped.confirm.json"
  fi
  # 0 when the candidate beats MODEL on the tasks the choice did not see (or there is none).
  beats=0
  if [ -d "$MODEL" ]; then
    python3 - "$VAL_TASKS" "$OUT/candidate.confirm.json.csv" "$OUT/shipped.confirm.json.csv" data/validation/tasks/test.json > "$OUT/confirm.txt" <<'PY' || beats=1
import csv, json, sys
seen = int(sys.argv[1])
order = {(t["scene"], str(t["id"])): i for i, t in enumerate(json.load(open(sys.argv[4]))["tasks"])}
def unseen(path):
    rows = [r for r in csv.DictReader(open(path)) if order[(r["scene"], r["task"])] >= seen]
    n = len(rows)
    return sum(float(r["success"]) for r in rows) / n, sum(float(r["spl"]) for r in rows) / n, n
new, old = unseen(sys.argv[2]), unseen(sys.argv[3])
print(f"on the {new[2]} validation tasks the choice did not see: candidate SR {new[0]:.3f} / SPL {new[1]:.3f}, shipped {old[0]:.3f} / {old[1]:.3f}")
sys.exit(0 if new[:2] > old[:2] else 1)
PY
    cat "$OUT/confirm.txt"
  fi
  if [ "$beats" = 0 ] || [ "$REPLACE" = always ]; then
    if [ ! -d "$MODEL" ]; then
      verdict="the first model shipped there"
    elif [ "$beats" = 0 ]; then
      verdict="confirmed against the model it replaced on tasks $((VAL_TASKS + 1))-$CONFIRM_TASKS there"
    else
      verdict="shipped over the model it replaced although it did not beat it on tasks $((VAL_TASKS + 1))-$CONFIRM_TASKS there ($(cat "$OUT/confirm.txt"); REPLACE=always)"
    fi
    rm -rf "${MODEL:?}"
    cp -r "$candidate" "$MODEL"
    # An ENCODER that already is ENCODER_MODEL (a run reusing the shipped CNN) stays.
    if [ "$ENCODER" != none ] && [ "$(realpath "$ENCODER")" != "$(realpath -m "$ENCODER_MODEL")" ]; then
      rm -rf "${ENCODER_MODEL:?}"
      mkdir -p "$ENCODER_MODEL"
      cp "$ENCODER/backbone.json" "$ENCODER/backbone.safetensors" "$ENCODER_MODEL/"
    fi
    echo "$MODEL" > "$OUT/shipped"
    rm -f "$OUT/replaced-anyway"
    if [ "$beats" != 0 ]; then
      touch "$OUT/replaced-anyway"
    fi
    if [ "$ENCODER" = none ]; then
      made_of="the pooled grid alone, no CNN"
      encoder_line="- encoder: none (the pooled grid alone)"
      backbone_flag=""
    else
      made_of="the frozen CNN inside; the CNN alone in \`$ENCODER_MODEL\` for new runs"
      encoder_line="- encoder: \`neonav encoder train --data data/homes$HOMES --homes $ENCODER_HOMES --steps $ENCODER_STEPS --seed $SEED\`, $(cat "$OUT/encoder.seconds" 2>/dev/null || echo "?") s"
      if [ "$(realpath "$ENCODER")" = "$(realpath "$ENCODER_MODEL")" ]; then
        encoder_line="- encoder: the shipped \`$ENCODER_MODEL\`, not trained again (\`$ENCODER_MODEL.md\` says how it was made)"
      fi
      backbone_flag=" --backbone ENCODER"
    fi
    cat > "$MODEL.md" <<MD
# $(basename "$MODEL")

The checkpoint that \`experiments/navigator.sh\` ships (weights only, \`neonav checkpoint
export\`; $made_of).

- made by: \`experiments/navigator.sh\` at commit $COMMIT, seed $SEED
$encoder_line
- recipe: \`neonav cluster local --data data/homes$HOMES --recipe $RECIPE_FILE$backbone_flag --workers $WORKERS${REPLAY_MB:+ --replay-mb $REPLAY_MB}${POLICY_EVERY:+ --policy-every $POLICY_EVERY}\`
- stop threshold: $(python3 -c "import json,sys; print(json.load(open(sys.argv[1])).get('stop_threshold', 0.5))" "$MODEL/meta.json"), revisit penalty: $(python3 -c "import json,sys; print(json.load(open(sys.argv[1])).get('revisit_penalty', 0))" "$MODEL/meta.json"), greedy: $(python3 -c "import json,sys; print(json.load(open(sys.argv[1])).get('greedy', False))" "$MODEL/meta.json"), recorded in its meta.json
- budget: $STEPS updates through the service, $(cat "$RUN.seconds") s on the machine that ran it ($(nproc) cores)
- chosen: $best, the best SR of the checkpoints every $CHECKPOINT_EVERY updates on the first $VAL_TASKS tasks of the validation homes (data/validation, seed 1)${STOP_THRESHOLD:+ at stop threshold $STOP_THRESHOLD}${REVISIT_PENALTY:+, revisit penalty $REVISIT_PENALTY}${GREEDY:+, greedy}, $verdict; the test split played no part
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
write_through "$DOC" pages navigator "$OUT" "$COMMIT" "$STEPS" "$WORKERS" "$ENCODER" --recipe "$RECIPE_FILE"
echo "wrote $DOC"
esac
