# What the experiments share; each sources it from the repository root. Sourcing defines
# settings and functions only: use_binary builds when the script needs the binary.

# The training flags of the recipe docs/learning.md settles on.
RECIPE="--loss balanced --near-probability 0.5 --detach-neo-target --segments 20 --segment-len 3 --latent-std softplus"

# use_binary: sets BIN and COMMIT. BIN names a prebuilt binary (a copy, so that rebuilding
# the tree during a run cannot change the program half-way) and COMMIT the commit it was
# built from; without BIN the tree is built and its HEAD named.
use_binary() {
  if [ -z "${BIN:-}" ]; then
    cargo build --release -p neonav-cli
    BIN=target/release/neonav
  fi
  use_commit
}

# use_commit: sets COMMIT alone, for a script that only writes its page.
use_commit() {
  COMMIT=${COMMIT:-$(git rev-parse --short HEAD)}
}

# pages SUBCOMMAND ARGS...: the page writers of experiments/pages (python3 -m pages --help).
pages() {
  PYTHONPATH=experiments python3 -m pages "$@"
}

# write_through FILE COMMAND...: COMMAND's output into FILE through a temporary file, so that
# a second instance rendering its table never reads half of one.
write_through() {
  local file=$1
  shift
  "$@" > "$file.part.$$"
  mv "$file.part.$$" "$file"
}

# timed_train RUN ARGS...: a fresh `neonav train --out RUN ARGS...`, its wall-clock seconds
# left in RUN.seconds for the tables.
timed_train() {
  local run=$1
  shift
  rm -rf "${run:?}"
  local start
  start=$(date +%s)
  "$BIN" train --out "$run" "$@"
  echo $(( $(date +%s) - start )) > "$run.seconds"
}

# The transfer recipe (docs/learning.md says how it was found), the file models/navigator
# was trained with. Its variant and modality are spelt out too, because the result table
# varies them with flags, which override the file.
TRANSFER_FLAGS="--recipe recipes/transfer.json"
TRANSFER_VARIANT=no-vg
TRANSFER_MODALITY=rgb-d

# ensure_datasets HOMES: the default benchmark, HOMES training homes in data/homesHOMES
# and the validation homes, each generated unless it is there. The training homes share the
# default benchmark's seed, so its test homes are their test split, which training never
# reads; the validation homes come from another seed.
ensure_datasets() {
  local homes=$1
  [ -f data/benchmark/dataset.json ] || "$BIN" scenes generate --out data/benchmark
  [ -f "data/homes$homes/dataset.json" ] || "$BIN" scenes generate --out "data/homes$homes" --train "$homes" --test 3 --tasks 200
  [ -f data/validation/dataset.json ] || "$BIN" scenes generate --out data/validation --seed 1 --train 1 --test 6 --tasks 500
}

# ensure_fresh_homes: homes of a third seed (2) that nobody trains or selects on, in
# FRESH_DATA, and the same with the generator's depth noise in NOISY_DATA, each generated
# unless it is there.
ensure_fresh_homes() {
  [ -f "$FRESH_DATA/dataset.json" ] || "$BIN" scenes generate --out "$FRESH_DATA" --seed 2 --train 1 --test 6 --tasks 500
  [ -f "$NOISY_DATA/dataset.json" ] || "$BIN" scenes generate --out "$NOISY_DATA" --seed 2 --train 1 --test 6 --tasks 500 --noise
}

# evaluate CHECKPOINT DATA TASKS FILE: `neonav eval --json` of DATA's test split into FILE.
evaluate() {
  "$BIN" eval --checkpoint "$1" --data "$2" --split test --tasks "$3" --json \
    ${STOP_THRESHOLD:+--stop-threshold "$STOP_THRESHOLD"} \
    ${REVISIT_PENALTY:+--revisit-penalty "$REVISIT_PENALTY"} ${GREEDY:+--greedy} > "$4"
}

# test_run NAME EVAL_ARGS...: `neonav eval EVAL_ARGS` on the first TASKS tasks of the default
# benchmark's test split, its summary in OUT/NAME.json and its episodes in OUT/NAME.csv, the
# files the result pages read.
test_run() {
  local name=$1
  shift
  write_through "$OUT/$name.json" "$BIN" eval "$@" --data data/benchmark --split test \
    --tasks "$TASKS" --json --csv "$OUT/$name.csv"
}

# pretrain_encoder HOMES ENCODER_HOMES STEPS SEED ENCODER LOG: the learned encoder's CNN
# (`neonav encoder train`) into ENCODER, scored on the validation homes; its output in LOG
# and its wall-clock seconds in LOG's folder as encoder.seconds.
pretrain_encoder() {
  local homes=$1 encoder_homes=$2 steps=$3 seed=$4 encoder=$5 log=$6
  rm -rf "${encoder:?}"
  local start
  start=$(date +%s)
  "$BIN" encoder train --data "data/homes$homes" --eval-data data/validation \
    --homes "$encoder_homes" --steps "$steps" --eval-every 1000 --seed "$seed" \
    --out "$encoder" | tee "$log"
  echo $(( $(date +%s) - start )) > "$(dirname "$log")/encoder.seconds"
}
