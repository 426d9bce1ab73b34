#!/usr/bin/env python3
"""PyTorch re-creation of a training recipe's update, for side-by-side speed.

`torch_reference.py` times the paper preset; this times what a recipe file trains (the
shipped model's: recipes/memory-encoder-service.json; recipes/navigator.json and
recipes/transfer.json, the sampled-state recipes before it), as `neonav bench train --recipe
FILE` does: the same network, loss and batch.

- Network: a pooled encoder's learned layers (Linear + ReLU twice) over each image's cached
  frozen input (C·8·8 pooled values, plus the backbone's features when the recipe names
  one), the fusion of each of the 4 views with the goal (`concat` or `compare`), `no-vg`'s
  controller [φ(current), ReLU(projection(xx)), ReLU(embedding(previous))], the collision
  head on the 4 views and the target checker on xx. The fusion's first layer applies its
  goal rows once per sample, as neonav's does. With `"memory": "gru"`, a GRU cell of width f
  over [xx, previous] (`nn.GRUCell`'s equations and weights) unrolled through the update's
  segments (each from a zero state, time-major, the segments still running at step t in one
  call, longest first), its input projection taken for every row at once before the steps,
  as neonav's `memory::unroll` runs it; its state is read by the controller after its other
  inputs. So both sides compute the same matrix products.
- Loss: cross-entropy + 0.4 · BCE(collision) + 0.4 · BCE(target checker) with the stop
  rows weighted by the recipe's stop_weight.
- Batch: segments × segment_len + sampled_states samples (with memory: `segments` segments
  of segment_len steps, then every sampled state a segment of one), each 6 distinct images
  (4 views, the goal, the next view) as rows of cached inputs; RMSprop with the recipe's
  learning rate, alpha, epsilon and gradient clip (none when null). `no-vg` reads no next
  view, so neither implementation encodes those rows (neonav's batch puts them last).

  pip install torch
  python3 torch_recipe.py --recipe ../recipes/memory-encoder-service.json --threads 2 --iters 20

Prints one JSON line with the training samples/s (median update).
"""
import argparse
import json
import statistics
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

from torch_reference import mlp

A = 7  # actions
CHANNELS = {"depth": 2, "rgb": 3, "rgb-d": 5}
PRESETS = {"pooled": (256, 8), "tiny-pooled": (16, 4)}


def segment_schedule(lengths):
    """Per time step the batch rows of the segments still running, longest segment first,
    and for each batch row its place in the outputs concatenated step by step."""
    starts = [sum(lengths[:i]) for i in range(len(lengths))]
    by_length = sorted(range(len(lengths)), key=lambda i: -lengths[i])
    steps = [torch.tensor([starts[i] + t for i in by_length if lengths[i] > t])
             for t in range(max(lengths))]
    order = torch.empty(sum(lengths), dtype=torch.long)
    order[torch.cat(steps)] = torch.arange(sum(lengths))
    return steps, order


class Navigator(nn.Module):
    def __init__(self, frozen_width, f, compare, memory):
        super().__init__()
        self.f, self.compare = f, compare
        self.gru = nn.GRUCell(4 * f + A, f) if memory else None
        self.stem, self.fc = nn.Linear(frozen_width, f), nn.Linear(f, f)
        self.fuse1 = nn.Linear((4 if compare else 2) * f, f)
        self.fuse2 = nn.Linear(f, f)
        self.projection = nn.Linear(4 * f, f)
        self.previous = nn.Linear(A, f)
        self.ctrl = mlp((4 if memory else 3) * f, 2 * f, f, max(f // 2, 1), A)
        self.cpm = mlp(4 * f, 2 * f, f, A)
        self.tcm = mlp(4 * f, 2 * f, f, 2)

    def unroll(self, inputs, steps, order, segments):
        # The input projection of every row at once, then per step the hidden one and the
        # gates, as neonav's `memory::unroll` computes them (and as nn.GRU does inside).
        g = self.gru
        projected = F.linear(inputs, g.weight_ih, g.bias_ih)
        state, outputs = torch.zeros(segments, self.f), []
        for rows in steps:
            running = rows.shape[0]
            # neonav multiplies the carried state by 1 (carry) or 0 (an episode begins).
            keep = torch.ones(running, 1)
            carried = state[:running] * keep
            ir, iz, in_ = projected[rows].chunk(3, 1)
            hr, hz, hn = F.linear(carried, g.weight_hh, g.bias_hh).chunk(3, 1)
            reset, update = torch.sigmoid(ir + hr), torch.sigmoid(iz + hz)
            candidate = torch.tanh(in_ + reset * hn)
            nxt = candidate + update * (carried - candidate)
            outputs.append(nxt)
            state = torch.cat([nxt, state[running:]]) if running < segments else nxt
        return torch.cat(outputs)[order]

    def fuse_first_layer(self, fv, fg):
        """fc1 over [view, goal, ...] per view, its goal rows applied once per sample (as
        neonav's `fuse_first_layer` does): the same numbers as fc1 on every view's whole input."""
        f, w = self.f, self.fuse1.weight
        goal_part = F.linear(fg, w[:, f:2 * f])[:, None]
        if self.compare:
            g = fg[:, None].expand_as(fv)
            view_in, view_w = torch.cat([fv, (fv - g).abs(), fv * g], -1), torch.cat([w[:, :f], w[:, 2 * f:]], 1)
        else:
            view_in, view_w = fv, w[:, :f]
        return F.linear(view_in, view_w, self.fuse1.bias) + goal_part

    def forward(self, images, views, target, prev, schedule=None):
        b, f = target.shape[0], self.f
        # The next views' rows (the last b) are not read: encode the 4 views and the goal.
        phi = F.relu(self.fc(F.relu(self.stem(images[: 5 * b]))))
        fv = phi[views].view(b, 4, f)
        fg = phi[target]
        h = F.relu(self.fuse2(F.relu(self.fuse_first_layer(fv, fg))))
        xx = torch.cat([h[:, 1], h[:, 2], h[:, 3], h[:, 0]], -1)
        parts = [fv[:, 0], F.relu(self.projection(xx)), F.relu(self.previous(prev))]
        if self.gru is not None:
            steps, order, segments = schedule
            parts.append(self.unroll(torch.cat([xx, prev], -1), steps, order, segments))
        controller_in = torch.cat(parts, -1)
        return self.ctrl(controller_in), self.cpm(fv.flatten(1)), self.tcm(xx)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--recipe", required=True)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--iters", type=int, default=20)
    args = ap.parse_args()
    recipe = json.load(open(args.recipe))
    preset = recipe.get("preset", "small")
    if preset not in PRESETS or recipe.get("variant") != "no-vg":
        raise SystemExit(f"{args.recipe}: only pooled presets with variant no-vg are re-created here")
    memory = recipe.get("memory", "none")
    if memory not in ("none", "gru") or recipe.get("actor_critic"):
        raise SystemExit(f"{args.recipe}: only recipes without an actor-critic term are re-created here")
    f, grid = PRESETS[preset]
    channels = CHANNELS[recipe.get("modality", "depth")]
    backbone = recipe.get("backbone")
    frozen_width = channels * grid * grid + ((backbone or {}).get("feature", 128) if backbone else 0)
    rollout = recipe.get("rollout", {})
    b = rollout.get("segments", 6) * rollout.get("segment_len", 10) + rollout.get("sampled_states", 0)
    optim = recipe.get("optim", {})
    lr = optim.get("learning_rate", 1e-4)
    clip = optim.get("max_grad_norm", 0.5) if "max_grad_norm" in optim else 0.5
    stop_weight = recipe.get("stop_weight") or 1.0

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = Navigator(frozen_width, f, recipe.get("fusion", "concat") == "compare", memory == "gru")
    lengths = [rollout.get("segment_len", 10)] * rollout.get("segments", 6) + [1] * rollout.get("sampled_states", 0)
    steps, order = segment_schedule(lengths)
    schedule = (steps, order, len(lengths)) if memory == "gru" else None
    opt = torch.optim.RMSprop(
        model.parameters(), lr=lr, alpha=optim.get("alpha", 0.99), eps=optim.get("epsilon", 1e-5)
    )
    images = torch.rand(6 * b, frozen_width)
    views = torch.arange(4 * b)
    target = torch.arange(4 * b, 5 * b)
    labels = torch.tensor([(i * 5 + 3) % A for i in range(b)])
    prev = F.one_hot(torch.tensor([(i * 3) % A for i in range(b)]), A).float()
    colli = (torch.rand(b, A) < 0.3).float()
    stop = (labels == A - 1).float()
    check_target = torch.stack([1 - stop, stop], -1)
    row_weight = 1 + (stop_weight - 1) * stop

    def step():
        logits, cpm, tcm = model(images, views, target, prev, schedule)
        checker = F.binary_cross_entropy_with_logits(tcm, check_target, reduction="none").mean(1)
        loss = (
            F.cross_entropy(logits, labels)
            + 0.4 * F.binary_cross_entropy_with_logits(cpm, colli)
            + 0.4 * (checker * row_weight).sum() / row_weight.sum()
        )
        opt.zero_grad()
        loss.backward()
        if clip is not None:
            torch.nn.utils.clip_grad_norm_(model.parameters(), clip)
        opt.step()
        return loss.item()

    step()
    times = []
    for _ in range(args.iters):
        t = time.perf_counter()
        step()
        times.append(time.perf_counter() - t)
    print(json.dumps({
        "impl": "pytorch", "torch": torch.__version__, "threads": args.threads,
        "recipe": args.recipe, "batch": b, "frozen_width": frozen_width, "memory": memory,
        "train_samples_per_s": round(b / statistics.median(times), 2),
    }))


if __name__ == "__main__":
    main()
