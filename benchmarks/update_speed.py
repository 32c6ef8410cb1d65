"""One learning step (minibatch of 100, MSE, Adam) with autograd and with the hand-written kernel.

    python benchmarks/update_speed.py [--steps 3000] [--methods her-drl hor-drl lm-sarl]

Both implementations of herdrl.updates run side by side in this process, on the same replay
contents (a 100,000-state buffer; minibatches drawn at random as in training), one torch
thread, denormals flushed (as the trainer sets). Prints ms per step and the ratio.
"""
from __future__ import annotations

import argparse
import copy
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np
import torch

from herdrl.models import build_model, input_dim
from herdrl.models.graph_conv import RelationalValueNet
from herdrl.updates import AutogradUpdate, KernelUpdate


def time_steps(update, states, targets, steps: int, rng) -> float:
    def one():
        idx = torch.from_numpy(rng.integers(0, len(states), 100))
        return update.step(states.index_select(0, idx), targets.index_select(0, idx))

    for _ in range(200):  # warm-up
        one()
    start = time.perf_counter()
    losses = [one() for _ in range(steps)]
    torch.stack(losses).sum().item()
    return 1e3 * (time.perf_counter() - start) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--methods", nargs="+", default=["her-drl", "hor-drl", "lm-sarl"])
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    print(f"{args.steps} steps each, batch 100, 1 torch thread")
    print("method    variant | autograd ms | kernel ms | speed-up")
    for method in args.methods:
        for variant, humans, others in (("multi", 5, 2), ("single", 5, 0)):
            torch.manual_seed(0)
            model = build_model(method, variant, humans, others)
            gen = torch.Generator().manual_seed(0)
            states = torch.randn(100_000, humans + others, input_dim(method, variant),
                                 generator=gen)
            targets = torch.randn(100_000, generator=gen)
            slow = time_steps(AutogradUpdate(copy.deepcopy(model), 1e-3), states, targets,
                              args.steps, np.random.default_rng(0))
            if isinstance(model, RelationalValueNet):
                fast = time_steps(KernelUpdate(copy.deepcopy(model), 1e-3), states, targets,
                                  args.steps, np.random.default_rng(0))
                print(f"{method:<9} {variant:<7} | {slow:>11.2f} | {fast:>9.2f} | "
                      f"{slow / fast:>7.2f}x")
            else:
                print(f"{method:<9} {variant:<7} | {slow:>11.2f} | {'-':>9} | {'-':>8}")


if __name__ == "__main__":
    main()
