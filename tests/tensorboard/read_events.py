"""Reads a `cluster local` run's event files with TensorBoard's own reader and checks them
against what the command printed (see check.sh)."""

import math
import pathlib
import re
import sys

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

LEARNER_TAGS = [
    "loss/total", "loss/action", "loss/collision", "loss/target_check",
    "train/samples_per_s", "train/updates_per_s", "train/starved_fraction",
    "train/policy_lag", "train/policy_lag_max", "replay/steps", "replay/fill",
    "intake/shards_accepted", "intake/shards_duplicate", "intake/shards_rejected",
    "intake/steps_received", "intake/steps_trained",
]


def scalars(directory):
    files = sorted(directory.glob("events.out.tfevents.*"))
    assert files, f"no event file in {directory}"
    found = {}
    for f in files:
        acc = EventAccumulator(str(f), size_guidance={"scalars": 0})
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            found.setdefault(tag, []).extend(acc.Scalars(tag))
    return found


def main(run, printed):
    run = pathlib.Path(run)
    text = pathlib.Path(printed).read_text()
    updates = int(re.search(r"^trained (\d+) updates", text, re.M).group(1))
    overall = re.search(r"^\|\s*overall\s*\|\s*(\d+)\s*\|\s*([\d.]+)\s*\|\s*([\d.]+)\s*\|\s*([\d.]+)\s*\|", text, re.M)
    assert overall, "the final evaluation's overall row"
    episodes, success, spl, collisions = int(overall[1]), *map(float, overall.groups()[1:])

    learner = scalars(run / "learner" / "tensorboard")
    missing = [t for t in LEARNER_TAGS if t not in learner]
    assert not missing, f"learner tags missing: {missing} (found {sorted(learner)})"
    for tag in LEARNER_TAGS:
        steps = [e.step for e in learner[tag]]
        assert steps == list(range(1, updates + 1)), f"{tag}: steps {steps}, {updates} updates"
        assert all(math.isfinite(e.value) for e in learner[tag]), tag
    fill = [e.value for e in learner["replay/fill"]]
    assert all(0.0 <= v <= 1.0 for v in fill), fill
    trained = [e.value for e in learner["intake/steps_trained"]]
    assert trained == sorted(trained) and trained[-1] > 0, trained

    evaluator = scalars(run / "evaluator" / "tensorboard")
    for tag, want in [("success", success), ("spl", spl), ("collisions", collisions)]:
        events = evaluator.get(f"eval/test/{tag}")
        assert events, f"eval/test/{tag} missing (found {sorted(evaluator)})"
        last = events[-1]
        assert last.step == updates, f"eval/test/{tag} at step {last.step}, trained {updates}"
        # The printed table rounds to 3 decimals (collisions to 2).
        assert abs(last.value - want) <= 0.006, f"eval/test/{tag}: {last.value} against {want}"
    print(f"tensorboard reads {len(learner)} learner tags at {updates} updates and the "
          f"evaluation of {episodes} episodes (success {success}, spl {spl}, collisions {collisions})")


if __name__ == "__main__":
    main(*sys.argv[1:3])
