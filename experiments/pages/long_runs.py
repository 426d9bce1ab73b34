"""docs/long-runs.md from the runs experiments/long-runs.sh leaves in OUT: for each run NAME,
NAME.eval-STEP.json (its checkpoints evaluated on the test split), NAME.probe-SPLIT.json
(`neonav diagnose` of the last one, whose step is in NAME.probe-step), NAME.seconds and
NAME/metrics.jsonl; OUT/random.json is the random baseline on the same tasks."""

import glob
import re

from .files import load_json, load_json_if_present, read_text_if_present
from .tables import print_curves, training_curves

RUNS = [("homes8", "8 training homes (the default benchmark)"), ("homes32", "32 training homes")]


def checkpoint_evaluations(out, name):
    """[(step, summary)] of run `name`'s evaluated checkpoints, by step."""
    found = []
    for path in glob.glob(f"{out}/{name}.eval-*.json"):
        step = re.search(r"eval-(\d+)\.json$", path)
        if step is not None:
            found.append((int(step.group(1)), load_json(path)))
    return sorted(found, key=lambda pair: pair[0])


def page(out, steps, tasks, probe_tasks, seed, recipe, commit, cores):
    print("# Long runs on the whole benchmark\n")
    print(f"Produced by `experiments/long-runs.sh` with `neonav` built at commit `{commit}`, on a {cores}-core machine (CPU, flex")
    print("backend).")
    print(f"`ours`, `small` preset, up to {steps} training updates, training flags `{recipe}`; seed {seed}.")
    print("Both datasets have the default benchmark's 3 test homes and test task file; the second adds")
    print("24 training homes (`neonav scenes generate --train 32 --test 3`).\n")
    print("## Success on the test split\n")
    print(f"Checkpoints evaluated on the first {tasks} test tasks (unseen homes), sampling actions, the")
    print("same per-episode seeds for every checkpoint.\n")
    print("| run | updates | success | SPL | collisions / episode | episodes |")
    print("|---|---|---|---|---|---|")
    for name, label in RUNS:
        for step, r in checkpoint_evaluations(out, name):
            print(f"| {label} | {step} | {r['success']:.3f} | {r['spl']:.3f} | {r['collisions']:.2f} | {r['episodes']} |")
    random = load_json_if_present(f"{out}/random.json")
    if random:
        print(f"| `random` | – | {random['success']:.3f} | {random['spl']:.3f} | {random['collisions']:.2f} | {random['episodes']} |")
    print()
    print("## Success during training\n")
    print("The short evaluation of `neonav train` (the first 200 test tasks) every 2,000 updates,")
    print("from each run's `metrics.jsonl`.\n")
    if not print_curves(training_curves(out, RUNS), 3):
        print("No evaluation yet.\n")
    print("## Probe of the last evaluated checkpoint\n")
    print(f"`neonav diagnose` on each split ({probe_tasks} tasks for the walks). Optimal share: how often the")
    print("controller's most likely move is optimal, against its goal-blind average's; reach: how often")
    print("100 moves that never stop enter the success region, against a uniform random walk's.\n")
    print("| run | updates | split | optimal share | goal-blind | goal sensitivity | reach | random walk | p(stop) inside | p(stop) outside | checker AUC |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, label in RUNS:
        step = read_text_if_present(f"{out}/{name}.probe-step")
        if step is None:
            continue
        for split in ("train", "test"):
            d = load_json_if_present(f"{out}/{name}.probe-{split}.json")
            if not d:
                continue
            r = d.get("rollouts") or {}
            auc = r.get("stop_auc")
            print(f"| {label} | {step} | {split} | {d['controller_optimal_share']:.3f} | {d['goal_blind_optimal_share']:.3f} | "
                  f"{d['goal_sensitivity']:.3f} | {r.get('reach_rate', float('nan')):.3f} | {r.get('random_walk_reach_rate', float('nan')):.3f} | "
                  f"{d['stop_probability_inside']:.3f} | {d['stop_probability_outside']:.3f} | "
                  + (f"{auc:.3f}" if auc is not None else "–") + " |")
    print()
    times = []
    for name, label in RUNS:
        seconds = read_text_if_present(f"{out}/{name}.seconds")
        if seconds is not None:
            times.append(f"{label}: {seconds} s")
    if times:
        print("Training time (wall-clock, whole run; it depends on what else the machine was doing): " + "; ".join(times) + ".\n")
    print("One seed per run; docs/learning.md has the story around these numbers.")

