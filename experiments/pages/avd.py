"""OUT/random.md of experiments/avd.sh (quoted in docs/avd.md): the random baseline on the
paper's 2,500 AVD test tasks under both success rules, from OUT/random-RULE-SEED.json."""

import statistics

from .files import load_json

SEEDS = (0, 1, 2)
RULES = [("paper", "paper (`senv3.py`)"), ("default", "neonav default")]


def random_page(out, commit):
    print(f"Random baseline on the paper's 2,500 AVD test tasks (commit {commit}, seeds 0, 1, 2).\n")
    print("| success rule | SR | SPL | collisions | per seed SR |")
    print("|---|---|---|---|---|")
    for rule, label in RULES:
        runs = [load_json(f"{out}/random-{rule}-{s}.json") for s in SEEDS]
        sr = [r["success"] for r in runs]
        spl = [r["spl"] for r in runs]
        col = [r["collisions"] for r in runs]
        print(f"| {label} | {statistics.mean(sr):.4f} ± {statistics.stdev(sr):.4f} | "
              f"{statistics.mean(spl):.4f} | {statistics.mean(col):.2f} | "
              + ", ".join(f"{x:.4f}" for x in sr) + " |")
    print("| the paper's Table (random) | 0.028 | 0.018 | – | – |")
