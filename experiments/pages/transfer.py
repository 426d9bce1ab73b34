"""docs/transfer.md, and the choice of the checkpoint to ship, from the run
experiments/transfer.sh leaves: its `metrics.jsonl` (validation SR during training), the
exported model's meta.json, and the four evaluations in OUT (test.json, random.json,
fresh.json, fresh-random.json)."""

import os

from .files import evaluations, load_json, read_text


def best_step(metrics):
    """The step of the checkpoint with the best validation SR; SPL breaks ties and the
    earlier checkpoint wins an exact tie."""
    best = None
    for step, e in evaluations(metrics):
        if best is None or (e["success"], e["spl"]) > best[0]:
            best = ((e["success"], e["spl"]), step)
    if best is None:
        raise SystemExit("no evaluation in " + metrics)
    return best[1]


def page(metrics, out, model, commit, seconds):
    evals = evaluations(metrics)
    meta = load_json(os.path.join(model, "meta.json"))

    def load(name):
        return load_json(os.path.join(out, name))

    print("# Transfer to unseen homes\n")
    print(f"Written by `experiments/transfer.sh` at commit {commit}: the recipe of docs/learning.md trained")
    print(f"for {evals[-1][0] if evals else '?'} updates ({int(read_text(seconds))} s), checkpoints evaluated on validation homes (seed 1),")
    print(f"the best of them ({meta['step']}) exported to `{model}` and evaluated once on the test split.\n")
    print("## Validation homes, during training\n")
    print("| updates | SR | SPL | collisions |")
    print("|---:|---:|---:|---:|")
    for step, e in evals:
        print(f"| {step} | {e['success']:.3f} | {e['spl']:.3f} | {e['collisions']:.2f} |")
    print("\n## The shipped model\n")
    print("| homes | policy | episodes | SR | SPL | collisions |")
    print("|---|---|---:|---:|---:|---:|")
    for homes, name, file in [("default benchmark, test split", model, "test.json"),
                              ("default benchmark, test split", "random", "random.json"),
                              ("fresh homes (seed 2)", model, "fresh.json"),
                              ("fresh homes (seed 2)", "random", "fresh-random.json")]:
        m = load(file)
        print(f"| {homes} | {name} | {m['episodes']} | {m['success']:.3f} | {m['spl']:.3f} | {m['collisions']:.2f} |")
