#!/usr/bin/env bash
# TensorBoard reads what a run writes: a tiny `cluster local` run, then TensorBoard's own
# reader (EventAccumulator, from the tensorboard package on PyPI, in a venv) over its
# directory. Every scalar tag the learner and the evaluator write must be there, the
# learner's at every update in order, and the evaluator's success, SPL and collisions equal
# to the final evaluation the command printed.
#   tests/tensorboard/check.sh                 # BIN=target/debug/neonav VENV=target/tensorboard-venv
set -euo pipefail
cd "$(dirname "$0")/../.."

BIN=${BIN:-target/debug/neonav}
VENV=${VENV:-target/tensorboard-venv}
STEPS=${STEPS:-12}

if [ ! -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c "import tensorboard" 2>/dev/null; then
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install --quiet tensorboard==2.20.0
fi

out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
"$BIN" scenes generate --out "$out/bench" --preset tiny --train 2 --test 1 --tasks 50 > /dev/null
NEONAV_LOG=warn "$BIN" cluster local --data "$out/bench" --run "$out/run" \
  --recipe recipes/transfer.json --preset tiny \
  --workers 1 --steps "$STEPS" --eval-tasks 10 | tee "$out/printed"
grep -q "^watch it: tensorboard --logdir $out/run\$" "$out/printed"
"$VENV/bin/python" tests/tensorboard/read_events.py "$out/run" "$out/printed"
