"""The table experiments/sweep.sh prints: every checkpoint of a run evaluated
(STEP.eval.json) and probed (STEP.diagnose.json), and the random baseline
(random.eval.json) on the same tasks, all in one folder."""

import glob
import os

from .files import load_json


def table(folder, split, tasks, probe_tasks, seed):
    print(f"{split} split, {tasks} tasks for SR/SPL and {probe_tasks} for the walks, seed {seed}\n")
    print("| checkpoint | success | SPL | reach | random walk reach | stop AUC | goal sensitivity | optimal share | goal-blind share |")
    print("|---|---|---|---|---|---|---|---|---|")
    for path in sorted(glob.glob(f"{folder}/step-*.eval.json")):
        name = os.path.basename(path)[: -len(".eval.json")]
        e = load_json(path)
        d = load_json(f"{folder}/{name}.diagnose.json")
        r = d.get("rollouts") or {}
        auc = r.get("stop_auc")
        cells = [
            name, f"{e['success']:.3f}", f"{e['spl']:.3f}",
            f"{r['reach_rate']:.3f}" if r else "–",
            f"{r['random_walk_reach_rate']:.3f}" if r else "–",
            f"{auc:.3f}" if auc is not None else "–",
            f"{d['goal_sensitivity']:.3f}",
            f"{d['controller_optimal_share']:.3f}", f"{d['goal_blind_optimal_share']:.3f}",
        ]
        print("| " + " | ".join(cells) + " |")
    e = load_json(f"{folder}/random.eval.json")
    print(f"| random | {e['success']:.3f} | {e['spl']:.3f} | | | | | | |")
