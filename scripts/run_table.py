"""The table of evaluated runs that scripts/results.sh and scripts/one_home.sh both print:
one row per run, read from the `eval --json` output and training time each run left."""

import json
import os


def result_row(out, name, label):
    """(label, success, SPL, collisions, episodes, training time) of run `name` in `out`,
    or None where it has not been evaluated yet."""
    path = f"{out}/{name}.json"
    if not os.path.exists(path):
        return None
    r = json.load(open(path))
    try:
        secs = open(f"{out}/{name}.seconds").read().strip() + " s"
    except FileNotFoundError:
        secs = "–"
    return (label, r["success"], r["spl"], r["collisions"], r["episodes"], secs)


def print_table(first_column, rows):
    print(f"| {first_column} | success | SPL | collisions / episode | episodes | training time |")
    print("|---|---|---|---|---|---|")
    for label, s, spl, c, n, secs in rows:
        print(f"| {label} | {s:.3f} | {spl:.3f} | {c:.2f} | {n} | {secs} |")
    print()


def training_curves(out, runs):
    """[(label, {step: success})] of the short evaluations `neonav train` wrote into each run's
    metrics.jsonl, for the runs of `runs` ([(name, label)]) that have one in `out`."""
    curves = []
    for name, label in runs:
        metrics = f"{out}/{name}/metrics.jsonl"
        if not os.path.exists(metrics):
            continue
        points = {}
        for line in open(metrics):
            m = json.loads(line)
            if m.get("eval"):
                points[m["step"]] = m["eval"]["success"]
        curves.append((label, points))
    return curves


def print_curves(curves, digits):
    """The curves as a table, one row per run and one column per step any run evaluated at;
    False (and nothing printed) when there is none."""
    steps = sorted({s for _, points in curves for s in points})
    if not steps:
        return False
    print("| run | " + " | ".join(str(s) for s in steps) + " |")
    print("|---|" + "---|" * len(steps))
    for label, points in curves:
        cells = (f"{points[s]:.{digits}f}" if s in points else "–" for s in steps)
        print(f"| {label} | " + " | ".join(cells) + " |")
    print()
    return True
