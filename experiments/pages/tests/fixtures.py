"""Small runs shaped like the ones each experiment leaves: the same file names and fields,
made-up figures. Each function fills `folder` and returns the arguments its page takes."""

import csv
import json
import os


def summary(success, spl, collisions, episodes, **extra):
    """A `neonav eval --json` summary with the fields the pages read."""
    return {"success": success, "spl": spl, "collisions": collisions, "episodes": episodes, **extra}


def write_json(path, value):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        json.dump(value, f)


def write_text(path, text):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        f.write(text)


def write_episodes(path, episodes):
    """Episodes [(success, actions, shortest_actions)] as `neonav eval --csv` writes them."""
    with open(path, "w", newline="") as f:
        out = csv.writer(f)
        out.writerow(["scene", "task", "success", "spl", "collisions", "actions", "shortest_actions"])
        for task, (success, actions, shortest) in enumerate(episodes):
            spl = shortest / max(actions, shortest) if success else 0.0
            out.writerow(["test_000", task, int(success), spl, task % 3, actions, shortest])


def write_metrics(path, evaluations, every=1):
    """A `metrics.jsonl` with a loss line every `every` steps and the evaluations {step: summary}."""
    lines = []
    last = max(evaluations) if evaluations else 0
    for step in range(every, last + 1, every):
        record = {"step": step, "loss": 1.0 / step}
        if step in evaluations:
            record["eval"] = evaluations[step]
        lines.append(json.dumps(record))
    write_text(path, "\n".join(lines) + "\n")


# Episodes across every shortest-path bucket of docs/results.md, with wrong stops among them.
EPISODES = [(True, 3, 3), (False, 100, 4), (True, 9, 6), (False, 5, 8), (True, 14, 12),
            (False, 100, 19), (False, 30, 25), (True, 40, 33)]


def results_runs(folder):
    for seed, (sr, spl) in enumerate([(0.1, 0.03), (0.12, 0.04), (0.08, 0.025)]):
        name = f"paper-s{seed}"
        write_json(f"{folder}/{name}.json", summary(sr, spl, 1.5 + seed, 8))
        write_episodes(f"{folder}/{name}.csv", EPISODES)
        write_text(f"{folder}/{name}.seconds", f"{600 + seed}\n")
        write_text(f"{folder}/{name}.args", f"--data data/benchmark --variant ours --preset small --seed {seed}\n")
    for seed, sr in enumerate([0.25, 0.3, 0.2]):
        name = f"recipe-no-vg-s{seed}"
        write_json(f"{folder}/{name}.json", summary(sr, sr / 3, 0.5, 8))
        write_text(f"{folder}/{name}.seconds", "900")
    write_json(f"{folder}/recipe-ours-s0.json", summary(0.22, 0.07, 0.75, 8))
    write_episodes(f"{folder}/recipe-ours-s0.csv", EPISODES[:4])
    write_json(f"{folder}/recipe-no-vg-depth-s0.json", summary(0.18, 0.05, 1.0, 8))
    write_json(f"{folder}/random.json", summary(0.02, 0.01, 3.25, 8))
    write_text(f"{folder}/collisions.md", "| run | steps 1–10 |\n|---|---:|\n| paper-s0 | 0.100 |\n")
    return [folder, "2000", "1000", "abc1234", "2", "docs/results-collisions.png"]


def one_home_runs(folder):
    write_json(f"{folder}/ours-centred.json", summary(0.25, 0.11, 0.4, 200))
    write_text(f"{folder}/ours-centred.seconds", "1234\n")
    write_metrics(f"{folder}/ours-centred/metrics.jsonl",
                  {500: summary(0.05, 0.01, 1.0, 100), 1000: summary(0.15, 0.05, 0.8, 100)}, every=250)
    write_json(f"{folder}/ours.json", summary(0.1, 0.04, 0.9, 200))
    write_metrics(f"{folder}/ours/metrics.jsonl", {500: summary(0.03, 0.01, 1.2, 100)}, every=500)
    write_json(f"{folder}/random.json", summary(0.02, 0.005, 2.0, 200))
    return [folder, "3000", "200", "0", "train_000", "4", "--loss balanced", "abc1234", "2"]


def long_runs(folder):
    for step, sr in [(4000, 0.07), (2000, 0.05)]:
        write_json(f"{folder}/homes8.eval-{step}.json", summary(sr, sr / 4, 1.1, 500))
    write_json(f"{folder}/homes32.eval-2000.json", summary(0.06, 0.02, 1.3, 500))
    write_json(f"{folder}/random.json", summary(0.024, 0.01, 3.0, 500))
    write_metrics(f"{folder}/homes8/metrics.jsonl",
                  {2000: summary(0.04, 0.01, 1.0, 200), 4000: summary(0.065, 0.02, 1.0, 200)}, every=1000)
    write_text(f"{folder}/homes8.probe-step", "4000\n")
    probe = {"controller_optimal_share": 0.41, "goal_blind_optimal_share": 0.33, "goal_sensitivity": 0.12,
             "stop_probability_inside": 0.3, "stop_probability_outside": 0.05}
    write_json(f"{folder}/homes8.probe-train.json",
               {**probe, "rollouts": {"reach_rate": 0.5, "random_walk_reach_rate": 0.2, "stop_auc": 0.8}})
    write_json(f"{folder}/homes8.probe-test.json", {**probe, "rollouts": {"reach_rate": 0.3, "random_walk_reach_rate": 0.2}})
    write_text(f"{folder}/homes8.seconds", "7000\n")
    return [folder, "16000", "500", "200", "0", "--loss balanced --center-input", "abc1234", "2"]


def transfer_run(folder):
    write_metrics(f"{folder}/run/metrics.jsonl",
                  {2000: summary(0.1, 0.03, 0.5, 300), 4000: summary(0.14, 0.04, 0.4, 300),
                   6000: summary(0.14, 0.05, 0.45, 300), 8000: summary(0.14, 0.05, 0.3, 300)}, every=1000)
    write_text(f"{folder}/run.seconds", "2700\n")
    write_json(f"{folder}/model/meta.json", {"step": 6000})
    for name, sr in [("test", 0.14), ("random", 0.02), ("fresh", 0.12), ("fresh-random", 0.025)]:
        write_json(f"{folder}/{name}.json", summary(sr, sr / 4, 0.5, 1000))
    return [f"{folder}/run/metrics.jsonl", folder, f"{folder}/model", "abc1234", f"{folder}/run.seconds"]


def avd_random_runs(folder):
    for rule, base in [("paper", 0.024), ("default", 0.03)]:
        for seed in (0, 1, 2):
            write_json(f"{folder}/random-{rule}-{seed}.json", summary(base + seed * 0.002, 0.015, 0.4, 2500))
    return [folder, "abc1234"]


def sweep_folder(folder):
    diagnose = {"goal_sensitivity": 0.1, "controller_optimal_share": 0.4, "goal_blind_optimal_share": 0.35}
    write_json(f"{folder}/step-0000002000.eval.json", summary(0.05, 0.02, 1.0, 1000))
    write_json(f"{folder}/step-0000002000.diagnose.json", diagnose)
    write_json(f"{folder}/step-0000001000.eval.json", summary(0.03, 0.01, 1.0, 1000))
    write_json(f"{folder}/step-0000001000.diagnose.json",
               {**diagnose, "rollouts": {"reach_rate": 0.4, "random_walk_reach_rate": 0.2, "stop_auc": 0.7}})
    write_json(f"{folder}/random.eval.json", summary(0.024, 0.01, 3.0, 1000))
    return [folder, "test", "1000", "200", "0"]


def comparison_runs(folder):
    def with_paths(sr, spl, collisions, far):
        buckets = [{"actions": a, "success": v} for a, v in
                   (("1-4", 0.9), ("5-9", 0.8), ("10-19", sr), ("20+", far))]
        return summary(sr, spl, collisions, 1000, by_shortest_path=buckets,
                       outcomes={"timeouts": 200, "wrong_stops": 100})
    for seed, sr in enumerate([0.5, 0.56, 0.53]):
        name = f"nav-no-vg-s{seed}"
        write_json(f"{folder}/{name}.json", with_paths(sr, sr / 2, 2.5, sr - 0.2))
        write_text(f"{folder}/{name}.seconds", f"{1000 + seed}\n")
        write_text(f"{folder}/{name}.args", f"train --data data/homes200 --seed {seed}\n")
    write_json(f"{folder}/nav-ours-s0.json", with_paths(0.4, 0.2, 3.0, 0.1))
    write_json(f"{folder}/td-a3c-s0.json", with_paths(0.03, 0.01, 9.0, 0.0))
    write_text(f"{folder}/td-a3c-s0.args", "cluster local --recipe recipes/td-a3c.json\n")
    write_json(f"{folder}/random.json", summary(0.02, 0.01, 3.25, 1000, by_shortest_path=[
        {"actions": a, "success": v} for a, v in (("1-4", 0.1), ("5-9", 0.0), ("20+", 0.0))]))
    return [folder, "3000", "1000", "abc1234", "2"]


def scaling_runs(folder):
    for n, first in ((1, 0.21), (2, 0.18)):
        write_text(f"{folder}/w{n}.out", "\n".join([
            f"trained 500 updates in {60 + n} s: 130000 shards from {n} workers, 2100 samples/s, starved 0.5%, "
            "policy lag 3.0 versions (at most 4)",
            "steps: 130000 received, 128000 trained (1.02 received per step trained); intake held 40 times, 33.5 s in all",
            "| scene    | episodes | success |   spl | collisions |",
            "| overall  |      300 |   0.250 | 0.120 |       5.00 |",
            f"{90 + n} s end to end (generating, starting, training and evaluating)",
        ]) + "\n")
        write_text(f"{folder}/w{n}/logs/learner.log", "\n".join([
            "2026-12-25T10:00:00.000000Z  INFO learner run run_id=a",
            "2026-12-25T10:00:40.500000Z  INFO step{step=250}:checkpoint{step=250}: checkpoint written "
            "checkpoint=runs/w/learner/checkpoints/step-0000000250",
            "2026-12-25T10:01:10.000000Z  INFO step{step=500}:checkpoint{step=500}: checkpoint written "
            "checkpoint=runs/w/learner/checkpoints/step-0000000500",
        ]) + "\n")
        write_json(f"{folder}/w{n}.val-step-0000000250.json", summary(first, 0.05, 2.0, 300))
        write_json(f"{folder}/w{n}.val-step-0000000500.json", summary(0.19, 0.06, 2.0, 300))
    write_json(f"{folder}/ceiling.json", {"train_samples_per_s": 3151.2})
    return [folder, "0.20", "300", "250", "abc1234", "2", "1", "2"]


PAGES = {
    "scaling": scaling_runs,
    "comparison": comparison_runs,
    "results": results_runs,
    "one-home": one_home_runs,
    "long-runs": long_runs,
    "transfer": transfer_run,
    "avd-random": avd_random_runs,
    "sweep": sweep_folder,
}
