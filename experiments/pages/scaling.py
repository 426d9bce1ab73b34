"""The scaling table of docs/benchmarks.md from the runs experiments/scaling.sh leaves in OUT:
for each worker count N, wN.out (`cluster local`'s output), wN/logs/learner.log and
wN.val-step-S.json (`neonav eval --json` of checkpoint S on the validation homes); and
ceiling.json (`neonav bench train --recipe --json`)."""

import glob
import os
import re
from datetime import datetime

from .files import load_json, read_text

TRAINED = re.compile(r"trained (\d+) updates in (\d+) s: (\d+) shards from (\d+) workers?, (\d+) samples/s, "
                     r"starved ([\d.]+)%")
STEPS = re.compile(r"steps: (\d+) received, (\d+) trained \(([\d.]+) received per step trained\); "
                   r"intake held (\d+) times, ([\d.]+) s in all")
END_TO_END = re.compile(r"(\d+) s end to end")
OVERALL = re.compile(r"^\| overall\s*\|\s*(\d+)\s*\|\s*([\d.]+)\s*\|\s*([\d.]+)\s*\|")
WRITTEN = re.compile(r"^(\S+)Z .*checkpoint written checkpoint=\S*step-(\d+)")


def match(pattern, text, path):
    """The first match of `pattern` among the lines of `text`, or an error naming `path`."""
    for line in text.splitlines():
        m = pattern.search(line)
        if m:
            return m
    raise SystemExit(f"{path}: no line like `{pattern.pattern[:40]}…`")


def checkpoint_seconds(log_path):
    """{step: seconds since the learner's first log line} for every checkpoint it wrote."""
    text = read_text(log_path)
    lines = text.splitlines()
    if not lines:
        raise SystemExit(f"{log_path}: empty")
    start = datetime.fromisoformat(lines[0].split()[0].rstrip("Z"))
    out = {}
    for line in lines:
        m = WRITTEN.search(line)
        if m:
            out[int(m.group(2))] = (datetime.fromisoformat(m.group(1)) - start).total_seconds()
    return out


def validation(out, n):
    """[(step, summary)] of the scored checkpoints of the run with n workers, by step."""
    found = []
    for path in glob.glob(os.path.join(out, f"w{n}.val-step-*.json")):
        step = int(path.rsplit("step-", 1)[1].split(".")[0])
        found.append((step, load_json(path)))
    if not found:
        raise SystemExit(f"{out}: no w{n}.val-step-*.json")
    return sorted(found, key=lambda s: s[0])


def page(out, target, val_tasks, checkpoint_every, commit, cores, workers):
    """Prints the part of docs/benchmarks.md between its "scaling" markers."""
    ceiling = load_json(os.path.join(out, "ceiling.json"))["train_samples_per_s"]
    print(f"**Scaling with workers** (`experiments/scaling.sh`: the main job, `cluster local --workers N`")
    print("with its other defaults, `recipes/main-job.json` on 64 training homes; this")
    print(f"{cores}-core machine, alone, one run each, commit `{commit}`). Every checkpoint a multiple of")
    print(f"{checkpoint_every:,} updates was scored on the first {val_tasks} tasks of the validation homes; the time to SR {target:.2f}")
    print("is from the learner's first log line to the checkpoint's \"checkpoint written\" line, so it")
    print("includes the workers' start-up and their cache of the homes' encoder inputs:\n")
    print(f"| workers | samples trained/s | steps received per step trained | intake held (s) | trainer starved "
          f"| first validation SR ≥ {target:.2f} | validation SR at the end | end to end | test SR / SPL (300 tasks) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for n in workers:
        out_path = os.path.join(out, f"w{n}.out")
        text = read_text(out_path)
        trained, steps = match(TRAINED, text, out_path), match(STEPS, text, out_path)
        end = match(END_TO_END, text, out_path)
        overall = match(OVERALL, text, out_path)
        seconds = checkpoint_seconds(os.path.join(out, f"w{n}", "logs", "learner.log"))
        scored = validation(out, n)
        first = next(((s, v) for s, v in scored if v["success"] >= target), None)
        if first is None:
            reached = f"not reached (best {max(v['success'] for _, v in scored):.3f})"
        else:
            step, v = first
            when = f"{seconds[step]:.0f} s" if step in seconds else "time not logged"
            reached = f"{v['success']:.3f} at {step:,} updates, {when}"
        last_step, last = scored[-1]
        print(f"| {n} | {int(trained.group(5)):,} | {float(steps.group(3)):.2f} | {float(steps.group(5)):.0f} "
              f"| {float(trained.group(6)):.1f}% | {reached} | {last['success']:.3f} ({last_step:,} updates) "
              f"| {end.group(1)} s | {float(overall.group(2)):.3f} / {float(overall.group(3)):.3f} |")
    print()
    print(f"The learner's own ceiling, one update of the recipe with its batch ready (`neonav bench train")
    print(f"--recipe recipes/main-job.json`, the same binary, right after): {ceiling:,.0f} samples/s.")
