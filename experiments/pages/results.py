"""docs/results.md from the runs experiments/results.sh leaves in OUT: for each run NAME,
NAME.json (`neonav eval --json`), NAME.csv (its episodes), NAME.seconds (training time)
and NAME.args (its `neonav train` arguments); OUT/collisions.md is the table
`neonav collision-curves` printed."""

import csv
import json
import os
import statistics

from .files import load_json, read_text, read_text_if_present

VARIANTS = ["ours", "no-vg", "no-cp", "no-tc", "neonav", "td-a3c-il"]
WINNER = "no-vg"
SEEDS = [0, 1, 2]
# Shortest-path length of the task, in actions: where the successes come from.
BUCKETS = [(1, 4), (5, 9), (10, 19), (20, 100)]
MAX_ACTIONS = 100


def load(out, name):
    """The run's summary with its episodes, seconds and arguments; None where not evaluated."""
    path = os.path.join(out, name + ".json")
    if not os.path.exists(path):
        return None
    run = {"name": name, "summary": load_json(path)}
    run["episodes"] = read_episodes(os.path.join(out, name + ".csv"))
    for key in ("seconds", "args"):
        run[key] = read_text_if_present(os.path.join(out, f"{name}.{key}"))
    return run


def read_episodes(path):
    """The rows of an episode CSV (`neonav eval --csv`), or none where there is no such file."""
    if not os.path.exists(path):
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def mean_cell(runs, key, digits):
    """One value, or the mean ± sample standard deviation with every seed's value after it."""
    values = [r["summary"][key] for r in runs]
    if len(values) == 1:
        return f"{values[0]:.{digits}f}"
    each = ", ".join(f"{v:.{digits}f}" for v in values)
    return f"{statistics.mean(values):.{digits}f} ± {statistics.stdev(values):.{digits}f} ({each})"


def seconds_cell(runs):
    secs = [int(r["seconds"]) for r in runs if r["seconds"]]
    return f"{round(statistics.mean(secs))} s" if secs else "–"


def by_distance(run):
    """Success rate (episodes) per shortest-path bucket, and the share of wrong stops."""
    episodes = run["episodes"]
    cells = []
    for lo, hi in BUCKETS:
        sel = [e for e in episodes if lo <= int(e["shortest_actions"]) <= hi]
        sr = sum(int(e["success"]) for e in sel) / len(sel) if sel else float("nan")
        cells.append(f"{sr:.3f} ({len(sel)})")
    # An episode ends on stop or after MAX_ACTIONS actions; a failed one that ended earlier
    # stopped outside the success region.
    wrong = sum(1 for e in episodes if e["success"] == "0" and int(e["actions"]) < MAX_ACTIONS)
    return cells, wrong / max(len(episodes), 1)


def collision_curve(summary_path, episodes_path, out_path):
    """The summary at `summary_path` with `running_per_step` (how many episodes were still
    running at each step), written to `out_path` for `neonav collision-curves`. Summaries from
    before that field get it from their episodes (an episode runs at step t when it took more
    than t actions), so that thin late steps are left out of the curve."""
    s = load_json(summary_path)
    if "running_per_step" not in s:
        if not os.path.exists(episodes_path):
            raise SystemExit(f"{summary_path} has no running_per_step and {episodes_path} is missing")
        actions = [int(e["actions"]) for e in read_episodes(episodes_path)]
        s["running_per_step"] = [sum(a > t for a in actions) for t in range(len(s["collision_rate_per_step"]))]
    with open(out_path, "w") as f:
        json.dump(s, f)


def page(out, steps, tasks, commit, cores, plot):
    """Prints docs/results.md: `steps` updates per run, `tasks` test tasks, the plot's path."""
    runs = {}
    for name in (
        [f"paper-s{s}" for s in SEEDS]
        + [f"recipe-{v}-s0" for v in VARIANTS]
        + [f"recipe-{WINNER}-s{s}" for s in SEEDS[1:]]
        + [f"recipe-{WINNER}-{m}-s0" for m in ("depth", "rgb")]
        + ["random"]
    ):
        run = load(out, name)
        if run is not None:
            runs[name] = run
    missing_note = []

    def group(names):
        found = [runs[n] for n in names if n in runs]
        missing_note.extend(n for n in names if n not in runs)
        return found

    rows = [
        ("paper-faithful `ours` (`small` CNN, 8 homes, docs/design.md's training)", group([f"paper-s{s}" for s in SEEDS])),
        (f"`{WINNER}`, transfer recipe", group([f"recipe-{WINNER}-s{s}" for s in SEEDS])),
    ]
    rows += [(f"`{v}`, transfer recipe", group([f"recipe-{v}-s0"])) for v in VARIANTS if v != WINNER]
    rows.append(("`random`", group(["random"])))

    print("# The paper's comparison under one budget\n")
    print(f"Written by `experiments/results.sh` at commit `{commit}` on a {cores}-core machine (CPU, flex")
    print(f"backend). Every model trained {steps} updates from scratch; its last checkpoint was")
    print(f"evaluated once on the first {tasks} tasks of the default benchmark's test split (3 homes that")
    print("no run trained or selected on), acting as `neonav eval` does: actions sampled, the same")
    print("per-episode seeds for every model.\n")
    print("- **Paper-faithful**: docs/design.md's model (`ours`, `small` preset, the CNN) and training: the")
    print("  default benchmark's 8 training homes, on-policy rollouts relabelled by the expert, 60")
    print("  steps from 6 trajectories an update, RMSprop with the paper's settings.")
    print("- **Transfer recipe** (docs/learning.md, `experiments/transfer.sh`): the pooled encoder, the")
    print("  comparison fusion, RGB-D, 256 expert-labelled states an update sampled around the goals")
    print(f"  of 200 procedural training homes, RMSprop at lr 1e-3 without a clip. `{WINNER}` is the")
    print("  recipe's own variant; every variant of the paper is trained with it.\n")
    print("Where a row has three seeds (0, 1, 2) it gives the mean ± the standard deviation over")
    print("seeds, then each seed's value; the other rows are seed 0. One standard error of an SR")
    print(f"near 0.25 on {tasks} tasks is about {((0.25 * 0.75 / max(int(tasks), 1)) ** 0.5):.3f}.\n")
    print("| model | seeds | SR | SPL | collisions / episode | training time |")
    print("|---|---:|---|---|---|---:|")
    for label, found in rows:
        if not found:
            continue
        print(f"| {label} | {len(found)} | {mean_cell(found, 'success', 3)} | {mean_cell(found, 'spl', 3)} "
              f"| {mean_cell(found, 'collisions', 2)} | {seconds_cell(found)} |")
    print()
    print("The paper reports SR 28.7% and SPL 8.8% for `ours` on unseen AVD homes and 2.8% for a")
    print("random policy; these homes are procedural, so only the ordering and the gap to random")
    print("compare. Training time is wall-clock for the whole run on the machine that ran it (with")
    print("two runs side by side when the script was run that way); the budget that is the same for")
    print("every model is the number of updates.\n")

    modality = [(m, runs.get(f"recipe-{WINNER}{suffix}-s0")) for m, suffix in
                (("depth", "-depth"), ("RGB", "-rgb"), ("RGB-D", ""))]
    if any(r for _, r in modality):
        print(f"## Input: depth, RGB, RGB-D (`{WINNER}`, transfer recipe, seed 0)\n")
        print("| input | SR | SPL | collisions / episode |")
        print("|---|---:|---:|---:|")
        for m, r in modality:
            if r is None:
                missing_note.append(f"{WINNER} with {m}")
                continue
            s = r["summary"]
            print(f"| {m} | {s['success']:.3f} | {s['spl']:.3f} | {s['collisions']:.2f} |")
        print()

    with_episodes = [r for r in runs.values() if r["episodes"]]
    if with_episodes:
        print("## Success by the task's shortest path\n")
        print("Success rate (episodes) by the length of the task's shortest path in actions, and the")
        print("share of all episodes that ended with a stop outside the success region; every run.\n")
        print("| run | " + " | ".join(f"{lo}–{hi} actions" if hi < MAX_ACTIONS else f"{lo}+ actions"
                                      for lo, hi in BUCKETS) + " | wrong stops |")
        print("|---|" + "---:|" * (len(BUCKETS) + 1))
        for r in with_episodes:
            cells, wrong = by_distance(r)
            print(f"| {r['name']} | " + " | ".join(cells) + f" | {wrong:.3f} |")
        print()

    collisions = os.path.join(out, "collisions.md")
    if os.path.exists(collisions):
        print("## Collisions over an episode\n")
        print("The share of running episodes whose action at step t collided (the paper's collision")
        print(f"curve), seed 0 of each model: `{plot}`, drawn by `neonav collision-curves`. Its")
        print("averages over three spans of steps:\n")
        print(f"![collision curves]({os.path.relpath(plot, 'docs') if plot.startswith('docs/') else plot})\n")
        print(read_text(collisions) + "\n")

    print("## Every run\n")
    print("| run | `neonav train` arguments | SR | SPL | collisions | episodes | training time |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for r in runs.values():
        s = r["summary"]
        args = f"`{r['args']}`" if r["args"] else "–"
        secs = f"{r['seconds']} s" if r["seconds"] else "–"
        print(f"| {r['name']} | {args} | {s['success']:.3f} | {s['spl']:.3f} | {s['collisions']:.2f} "
              f"| {s['episodes']} | {secs} |")
    print()
    if missing_note:
        print("Not run yet: " + ", ".join(f"`{n}`" for n in dict.fromkeys(missing_note)) + ".\n")
