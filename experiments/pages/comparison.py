"""The shipped recipe's comparison in docs/results.md, from the runs experiments/comparison.sh
leaves in OUT: for each run NAME, NAME.json (`neonav eval --json`), NAME.seconds (training
time) and NAME.args (how it was trained)."""

import statistics

from .results import load, mean_cell, seconds_cell

SEEDS = [0, 1, 2]
BUCKETS = ["1-4", "5-9", "10-19", "20+"]

# (label, runs), in the order of the table: the shipped recipe first, then one change each.
ROWS = [
    ("shipped recipe (`no-vg`: memory, learned encoder, DAgger)", [f"nav-no-vg-s{s}" for s in SEEDS]),
    ("with the generative module (`ours`)", [f"nav-ours-s{s}" for s in SEEDS]),
    ("without the memory", [f"nav-no-memory-s{s}" for s in SEEDS]),
    ("without the learned encoder (pooled grid alone)", [f"nav-no-encoder-s{s}" for s in SEEDS]),
    ("with the actor-critic term", [f"nav-actor-critic-s{s}" for s in SEEDS]),
    ("TD-A3C: reinforcement learning from scratch, 1 worker", ["td-a3c-s0"]),
    ("`random`", ["random"]),
]


def mean_or_dash(values):
    """The mean of the values to 3 places, or "–" where a run has none."""
    if any(v is None for v in values):
        return "–"
    return f"{statistics.mean(values):.3f}"


def bucket(summary, name):
    """The run's success rate on tasks whose shortest path falls in the bucket `name` (None
    where no task did)."""
    if "by_shortest_path" not in summary:
        raise SystemExit(f"{summary.get('policy', 'a summary')}: no success by shortest path")
    for b in summary["by_shortest_path"]:
        if b["actions"] == name:
            return b["success"]
    return None


def page(out, steps, tasks, commit, cores):
    """Prints the part of docs/results.md between its "comparison" markers."""
    found, missing = [], []
    for label, names in ROWS:
        loaded = {n: load(out, n) for n in names}
        runs = [r for r in loaded.values() if r is not None]
        missing.extend(n for n, r in loaded.items() if r is None)
        if runs:
            found.append((label, runs))
    print("# The shipped recipe's comparison under one budget\n")
    print(f"Written by `experiments/comparison.sh` at commit `{commit}` on a {cores}-core machine (CPU,")
    print(f"flex backend). Every model trained {steps} updates from scratch on 200 procedural homes,")
    print(f"its learning rate falling linearly to nothing over those {steps}; its last checkpoint was")
    print(f"evaluated once on the first {tasks} tasks of the default benchmark's test split (3 homes that")
    print("no run trained or selected on), acting as its recipe records: the target checker's")
    print("threshold 0.85, greedy moves, revisit penalty 1.\n")
    print("- **The shipped recipe** (`recipes/memory-encoder-service.json`, docs/learning.md): the")
    print("  pooled grid and the frozen CNN of `models/encoder`, the comparison fusion, RGB-D, a GRU")
    print("  state through each episode, 8 continued rollout segments of 16 steps labelled by the")
    print("  expert (a quarter of the executed moves the expert's) and 128 sampled expert states an")
    print("  update, by `neonav train` (the shipped model was made the same way through `cluster local`,")
    print("  16,000 updates). Its variant is `no-vg`; each other row changes one thing.")
    print("- **The generative module** (`ours`) samples its latent code with σ = s, as its KL term")
    print("  reads s (`--latent-std softplus`): with the reference's exp(s/2) the loss became")
    print("  infinite within 2 updates at the recipe's unclipped rate.")
    print("- **TD-A3C** (`recipes/td-a3c.json`, `cluster local`, one worker): the paper's TD-A3C")
    print("  network (`td-a3c-il`: its controller reads the fused views and goal alone, without the")
    print("  previous action or a memory) over the same frozen features and fusion, its")
    print("  moves trained by the actor-critic term alone (V-trace, habitat's image-goal reward; no")
    print("  imitation and no expert moves), 16 segments of 16 steps an update. Its collision head and")
    print("  target checker learn from what the environment reports (a blocked move, the success")
    print("  region), as the reward does.\n")
    print("Where a row has three seeds (0, 1, 2) it gives the mean ± the standard deviation over")
    print("seeds, then each seed's value. One standard error of an SR near 0.5 on")
    print(f"{tasks} tasks is about {((0.25 / max(int(tasks), 1)) ** 0.5):.3f}.\n")
    heads = " | ".join(f"{b.replace('-', '–')} actions" for b in BUCKETS)
    print("| model | seeds | SR | SPL | collisions / episode | " + heads + " | timeouts / wrong stops | training time |")
    print("|---|---:|---|---|---|" + "---:|" * len(BUCKETS) + "---:|---:|")
    for label, runs in found:
        summaries = [r["summary"] for r in runs]
        buckets = [mean_or_dash([bucket(s, b) for s in summaries]) for b in BUCKETS]
        outcomes = [s.get("outcomes") for s in summaries]
        ends = "–" if None in outcomes else (
            f"{statistics.mean(o['timeouts'] for o in outcomes):.0f} / "
            f"{statistics.mean(o['wrong_stops'] for o in outcomes):.0f}")
        print(f"| {label} | {len(runs)} | {mean_cell(runs, 'success', 3)} | {mean_cell(runs, 'spl', 3)} "
              f"| {mean_cell(runs, 'collisions', 2)} | " + " | ".join(buckets) + f" | {ends} | {seconds_cell(runs)} |")
    print()
    print("Success by the task's shortest path in actions and the timeouts and wrong stops are means")
    print("over a row's seeds; the table below has every run's.\n")
    print("Training time is wall-clock for the whole run, the encoder's cache of every training view")
    print("included, with two runs side by side on the 2 cores when the script was run that way; the")
    print("budget that is the same for every row is the number of updates.\n")
    print("| run | how it was trained | SR | SPL | collisions | " + heads + " | timeouts / wrong stops | training time |")
    print("|---|---|---:|---:|---:|" + "---:|" * len(BUCKETS) + "---:|---:|")
    for _, runs in found:
        for r in runs:
            s = r["summary"]
            if r["args"]:
                args = f"`neonav {r['args']}`"
            else:
                args = "`neonav eval --variant random`" if r["name"] == "random" else "–"
            buckets = " | ".join(mean_or_dash([bucket(s, b)]) for b in BUCKETS)
            o = s.get("outcomes")
            ends = f"{o['timeouts']} / {o['wrong_stops']}" if o else "–"
            secs = f"{r['seconds']} s" if r["seconds"] else "–"
            print(f"| {r['name']} | {args} | {s['success']:.3f} | {s['spl']:.3f} | {s['collisions']:.2f} "
                  f"| {buckets} | {ends} | {secs} |")
    print()
    if missing:
        print("Not run yet: " + ", ".join(f"`{n}`" for n in missing) + ".\n")
