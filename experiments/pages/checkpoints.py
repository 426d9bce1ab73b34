"""Pages of experiments that evaluate every kept checkpoint on validation homes, ship or
report the best, and evaluate that once on the other splits: actor-critic.sh, encoder.sh
and navigator.sh. Each evaluation is an `neonav eval --json` summary."""

import glob
import os
import re

from .files import load_json, read_text

BY_DISTANCE_HEAD = (
    "| {first} | episodes | SR | SPL | collisions | SR 1-4 | SR 5-9 | SR 10-19 | SR 20+ |\n"
    "|---|---|---|---|---|---|---|---|---|"
)
# The splits every best checkpoint is evaluated on, as the scripts name their files.
OTHER_SPLITS = (
    ("test", "default test split"),
    ("fresh", "homes of seed 2"),
    ("noisy", "homes of seed 2 with depth noise"),
)
STEP = re.compile(r"step-(\d+)\.json$")


def validation_files(prefix):
    """[(checkpoint name, file)] of the evaluations `{prefix}step-*.json`, by step."""
    found = []
    for path in glob.glob(f"{prefix}step-*.json"):
        m = STEP.search(path)
        if m:
            found.append((int(m.group(1)), f"step-{m.group(1)}", path))
    return [(name, path) for _, name, path in sorted(found)]


def best_checkpoint(prefix):
    """The checkpoint with the best validation SR among `{prefix}step-*.json`; SPL breaks
    ties, then the earlier step."""
    scored = []
    for step, (name, path) in enumerate(validation_files(prefix)):
        d = load_json(path)
        scored.append((d["success"], d["spl"], -step, name))
    if not scored:
        raise SystemExit(f"{prefix}step-*.json: no evaluation")
    return max(scored)[3]


def row(label, path):
    """A table row: episodes, SR, SPL, collisions and SR by the task's shortest path."""
    d = load_json(path)
    paths = {g["actions"]: g["success"] for g in d["by_shortest_path"]}
    cells = " | ".join(f"{paths.get(k, 0):.3f}" for k in ("1-4", "5-9", "10-19", "20+"))
    return (f"| {label} | {d['episodes']} | {d['success']:.3f} | {d['spl']:.3f} | "
            f"{d['collisions']:.2f} | {cells} |")


def arms_tables(out, arms, first, start=None):
    """The validation table of every checkpoint of every arm, then each arm's best on the
    other splits (`start`: a row of the model the arms started from, in every table)."""
    print(f"\n### validation homes (seed 1), the choice\n\n{BY_DISTANCE_HEAD.format(first=first)}")
    if start:
        print(row(f"start ({start})", f"{out}/start.val.json"))
    for arm in arms:
        for name, path in validation_files(f"{out}/{arm}.val-"):
            print(row(f"{arm} {name}", path))
    for split, what in OTHER_SPLITS:
        print(f"\n### {what}\n\n{BY_DISTANCE_HEAD.format(first=first)}")
        if start:
            print(row(f"start ({start})", f"{out}/start.{split}.json"))
        for arm in arms:
            best = read_text(f"{out}/{arm}.best")
            seconds = read_text(f"{out}/{arm}.seconds")
            print(row(f"{arm} {best} ({seconds} s)", f"{out}/{arm}.{split}.json"))


def actor_critic_page(out, commit, steps, workers, arms):
    print("# On-policy fine-tuning, with and without the actor-critic term\n")
    print(f"Written by `experiments/actor-critic.sh` (commit {commit}): {steps} updates through "
          f"`cluster local` with {workers} workers per arm, from models/navigator; the best "
          "checkpoint of each arm by validation SR goes on to the other tables. Seconds are the "
          "arm's `cluster local` wall-clock on the machine that ran it. docs/learning.md, "
          "\"On-policy fine-tuning\", reads them.")
    arms_tables(out, arms, "model", start="models/navigator")


def encoder_summary(encoder):
    """How the encoder's CNN was trained and how it scored, from its backbone.json."""
    meta = load_json(f"{encoder}/backbone.json")
    t = meta["trained"]
    held = t.get("held_out") or {}
    return (f"The CNN (width {meta['backbone']['cnn_width']}, {meta['backbone']['feature']} "
            f"features, {meta['modality']}) was pre-trained for {t['steps']} updates of "
            f"{t['batch']} view/goal pairs on {t['homes']} training homes in {t['seconds']:.0f} s. "
            f"On {held.get('pairs', 0)} pairs of the validation homes its distance class is right "
            f"for {held.get('accuracy', 0):.3f} of them (within one class "
            f"{held.get('within_one', 0):.3f}; always answering the commonest class gives "
            f"{held.get('majority', 0):.3f}).")


def encoder_page(out, commit, steps, arms, encoder):
    print("# The learned encoder against the pooled one\n")
    print(f"Written by `experiments/encoder.sh` (commit {commit}). {encoder_summary(encoder)} "
          f"Both arms then trained the transfer recipe for {steps} updates with the same seed; "
          "`encoder` adds the frozen CNN's features beside the pooled grid. Seconds are each "
          "arm's `train` wall-clock, caching included, on the machine that ran it. "
          "docs/learning.md, \"The learned encoder\", reads the tables.")
    arms_tables(out, arms, "arm")


def acting_summary(path):
    """How the evaluation in `path` acted ("stop threshold 0.85, revisit penalty 1, greedy"),
    or None where the file is missing or names none of it."""
    if not os.path.exists(path):
        return None
    e = load_json(path)
    if e.get("stop_threshold") is None:
        return None
    parts = [f"stop threshold {e['stop_threshold']:g}"]
    if e.get("revisit_penalty"):
        parts.append(f"revisit penalty {e['revisit_penalty']:g}")
    parts.append("greedy moves" if e.get("greedy") else "sampled moves")
    return ", ".join(parts)


def verdict(out, shipped):
    """What became of the chosen checkpoint: shipped because it beat the model before it on
    the validation tasks the choice did not see, shipped although it did not (the script's
    REPLACE=always, which leaves `replaced-anyway` in OUT), or left as a candidate."""
    if shipped.endswith("/candidate"):
        return ("It did not beat the shipped model on the validation tasks the choice did not "
                f"see, so that model stays and this one is in {shipped}.")
    if os.path.exists(f"{out}/replaced-anyway"):
        return ("It did not beat the model shipped before it on the validation tasks the choice "
                f"did not see ({read_text(f'{out}/confirm.txt')}), and replaced it all the same "
                f"(`REPLACE=always`: the shipped model comes through the service); it is now {shipped}.")
    return ("It beat the model shipped before it on the validation tasks the choice did not "
            f"see and is now {shipped}.")


def navigator_page(out, commit, steps, workers, encoder, recipe="recipes/navigator.json"):
    best = read_text(f"{out}/best")
    seconds = read_text(f"{out}/cluster.seconds")
    shipped = read_text(f"{out}/shipped")
    print("# The model made through the service\n")
    if encoder == "none":
        trained = (f"No learned encoder (`ENCODER=none`): {steps} updates of `{recipe}` on "
                   "the pooled grid alone")
    else:
        trained = (f"{encoder_summary(encoder)} Then {steps} updates of `{recipe}` with it "
                   "frozen")
    print(f"Written by `experiments/navigator.sh` (commit {commit}). {trained}, from scratch, "
          f"through `cluster local` with {workers} workers, {seconds} s. The chosen checkpoint is "
          f"{best}, the best on the validation homes; the test split played no part. "
          + verdict(out, shipped))
    acting = acting_summary(f"{out}/test.json")
    if acting:
        print(f"\nEvery evaluation below acts with {acting}.")
    print(f"\n### validation homes (seed 1), the choice\n\n{BY_DISTANCE_HEAD.format(first='checkpoint')}")
    for name, path in validation_files(f"{out}/val-"):
        print(row(name, path))
    confirmations = [(name, f"{out}/{file}") for name, file in
                     [(best, "candidate.confirm.json"), ("the model shipped before", "shipped.confirm.json")]
                     if os.path.exists(f"{out}/{file}")]
    if confirmations:
        print("\n### validation homes, every task (the confirmation compares the tasks after the "
              f"choice's; `neonav eval --csv` beside each file has them one by one)\n\n"
              f"{BY_DISTANCE_HEAD.format(first='model')}")
        for name, path in confirmations:
            print(row(name, path))
    for split, what in OTHER_SPLITS:
        print(f"\n### {what}\n\n{BY_DISTANCE_HEAD.format(first='checkpoint')}")
        print(row(best, f"{out}/{split}.json"))
