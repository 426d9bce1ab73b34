"""docs/one-home.md from the runs experiments/one-home.sh leaves in OUT: `ours` with and
without input centring, `no-vg` with it and `random`, on one home with a few targets."""

from .tables import print_curves, print_table, result_row, training_curves

RUNS = [
    ("ours-centred", "`ours`, `--center-input`"),
    ("ours", "`ours`"),
    ("no-vg-centred", "`no-vg`, `--center-input`"),
    ("random", "`random`"),
]


def page(out, steps, tasks, seed, scene, targets, recipe, commit, cores, preset="small", eval_tasks=100):
    rows, evaluated, missing = [], [], []
    for name, label in RUNS:
        row = result_row(out, name, label)
        if row is None:
            missing.append(label)
            continue
        rows.append(row)
        evaluated.append((name, label))
    curves = training_curves(out, evaluated)
    print(f"# Learning one home: {scene} with {targets} targets\n")
    print(f"Produced by `experiments/one-home.sh` at commit `{commit}` on a {cores}-core machine (CPU, flex backend).")
    print(f"The dataset is the default benchmark's training home `{scene}` with its first {targets} targets,")
    print(f"the same {tasks} tasks in the train and test splits (`neonav scenes subset`): it asks whether the")
    print("model learns to navigate at all when each (view, target) pair is seen often enough, which the")
    print("whole benchmark's budget in docs/results.md does not give.\n")
    print(f"Budget: {steps} training updates per run (`{preset}` preset, training flags `{recipe}`); seed {seed};")
    print(f"evaluation on the {tasks} tasks, sampling actions, the same per-episode seeds for every run.\n")
    print_table("run", rows)
    if missing:
        print("Not run yet: " + ", ".join(missing) + ".\n")
    if any(points for _, points in curves):
        print("## Success during training\n")
        print(f"The short evaluation of `neonav train` (the first {eval_tasks} tasks) every few updates, from each")
        print("run's `metrics.jsonl`.\n")
        print_curves(curves, 2)
    print("Training time is wall-clock for the whole run and depends on what else the machine was")
    print("doing. One seed; docs/learning.md has the longer story.")
