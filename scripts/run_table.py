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
