"""The tables of evaluated runs and training curves that more than one page prints: one row
per run, read from the `eval --json` output and training time each run left."""

import os

from .files import evaluations, load_json_if_present, read_text_if_present


def result_row(out, name, label):
    """(label, success, SPL, collisions, episodes, training time) of run `name` in `out`,
    or None where it has not been evaluated yet."""
    r = load_json_if_present(f"{out}/{name}.json")
    if r is None:
        return None
    secs = read_text_if_present(f"{out}/{name}.seconds")
    secs = secs + " s" if secs is not None else "–"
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
        curves.append((label, {step: e["success"] for step, e in evaluations(metrics)}))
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
