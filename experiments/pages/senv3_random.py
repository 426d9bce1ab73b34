"""The random baseline under the paper's own environment code, for comparison with neonav's.

A transcription of what `senv3.py` and `eva_checkpointd1.py` (github: wqynew/Enhanced-NeoNav)
do for one episode, driven by a uniform random choice of the 7 actions: a blocked move keeps
the agent in place, `stop` ends the episode, success is a stop with squared distance between
the camera centres (`world_pos` x and z, `scale` unused) at most 1.0 and a heading difference
under 61°, and SPL divides the shortest path (nodes) from the start to where the agent
stopped by max(steps taken, that path). At most 100 steps.

    PYTHONPATH=experiments python3 -m pages senv3-random AVD_ROOT LISTS [--seed SEED]

Needs scipy (with numpy) to read image_structs.mat; nothing else in `pages` does, so it is
imported only here.
"""
import collections
import json
import math
import pickle
import random

ACTIONS = ["right", "rotate_cw", "rotate_ccw", "forward", "left", "backward", "stop"]


def load_world(root, world):
    try:
        import scipy.io as sio
    except ImportError:
        raise SystemExit("senv3-random reads AVD's image_structs.mat with scipy: pip install scipy") from None
    with open(f"{root}/{world}/annotations.json") as f:
        graph = json.loads(f.read().replace(".jpg", ""))
    structs = sio.loadmat(f"{root}/{world}/image_structs.mat")["image_structs"]
    names = [n[0][:-4] for n in structs["image_name"][0]]
    pos, direction = structs["world_pos"][0], structs["direction"][0]
    poses = {
        name: (pos[i][0][0], pos[i][2][0], direction[i][0][0], direction[i][2][0])
        for i, name in enumerate(names)
    }
    return graph, poses


def success(poses, here, goal):
    a, b = poses[here], poses[goal]
    dist2 = (a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2
    cos = (a[2] * b[2] + a[3] * b[3]) / (math.hypot(a[2], a[3]) * math.hypot(b[2], b[3]))
    angle = math.acos(max(-1.0, min(1.0, cos))) * 180 / 3.14159
    return dist2 <= 1.0 and angle < 61


def path_nodes(graph, start, end):
    seen, queue = {start: 1}, collections.deque([start])
    while queue:
        v = queue.popleft()
        if v == end:
            return seen[v]
        for action in ACTIONS[:-1]:
            w = graph[v][action]
            if w and w not in seen:
                seen[w] = seen[v] + 1
                queue.append(w)
    raise ValueError(f"{end} is unreachable from {start}")


def run(root, lists, seed):
    """Prints the random baseline's episodes, success and SPL over the paper's test lists."""
    rng = random.Random(seed)
    tasks = []
    for name in ["Onediff", "Twodiff", "Threediff", "Fourdiff", "Fivediff"]:
        with open(f"{lists}/{name}", "rb") as f:
            tasks.extend(pickle.load(f)[:500])
    worlds = {w: load_world(root, w) for w in sorted({t[0] for t in tasks})}
    successes, spl = 0, 0.0
    for world, start, goal in tasks:
        graph, poses = worlds[world]
        here = start
        for step in range(1, 101):
            action = ACTIONS[rng.randrange(7)]
            if action == "stop":
                if success(poses, here, goal):
                    successes += 1
                    shortest = path_nodes(graph, start, here)
                    spl += shortest / max(step, shortest)
                break
            here = graph[here][action] or here
    n = len(tasks)
    print(json.dumps({"episodes": n, "success": successes / n, "spl": spl / n}))
