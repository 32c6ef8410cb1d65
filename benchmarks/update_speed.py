"""One learning step (minibatch of 100, MSE, Adam): autograd, the torch kernel, the fused call.

    python benchmarks/update_speed.py [--steps 3000] [--rounds 3]
                                      [--methods her-drl hor-drl lm-sarl]

The implementations of herdrl.learn.updates run side by side in this process, on the same replay
contents (a 100,000-state buffer; minibatches drawn at random as in training), one torch
thread, denormals flushed (as the trainer sets), in interleaved rounds (the best round counts,
so a noisy moment on the machine hits all of them alike). Prints ms per step and the speed-up
over autograd. `kernel` and `fused` exist for HeR/HoR-DRL only.
"""
from __future__ import annotations

import argparse
import copy
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np
import herdrl  # noqa: F401, I001  (before torch: herdrl/util/mkl_on_amd.py)
import torch

from herdrl.learn.updates import AutogradUpdate, FusedUpdate, KernelUpdate
from herdrl.models import build_model, input_dim
from herdrl.models.graph_conv import RelationalValueNet
from herdrl.models.relational_fused import fused_available


def time_steps(update, states, targets, steps: int, rng) -> float:
    """ms per `step_rows` (what the trainer calls: gather a minibatch of replay rows, step)."""
    def one():
        return update.step_rows(states, targets, rng.integers(0, len(states), 100))

    for _ in range(200):  # warm-up
        one()
    start = time.perf_counter()
    losses = [one() for _ in range(steps)]
    sum(losses)
    return 1e3 * (time.perf_counter() - start) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--methods", nargs="+", default=["her-drl", "hor-drl", "lm-sarl"])
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    print(f"{args.steps} steps each, batch 100, 1 torch thread, best of {args.rounds} "
          "interleaved rounds")
    print("method    variant | autograd ms | kernel ms | fused ms | kernel / fused speed-up")
    for method in args.methods:
        for variant, humans, others in (("multi", 5, 2), ("single", 5, 0)):
            torch.manual_seed(0)
            model = build_model(method, variant, humans, others)
            gen = torch.Generator().manual_seed(0)
            states = torch.randn(100_000, 1, humans + others, input_dim(method, variant),
                                 generator=gen)  # replay storage: (C, frames, N, D)
            targets = torch.randn(100_000, generator=gen)
            kinds = {"autograd": AutogradUpdate}
            if isinstance(model, RelationalValueNet):
                kinds["kernel"] = KernelUpdate
                if fused_available():
                    kinds["fused"] = FusedUpdate
            updates = {k: cls(copy.deepcopy(model), 1e-3) for k, cls in kinds.items()}
            best = dict.fromkeys(kinds, float("inf"))
            for _ in range(args.rounds):
                for k, upd in updates.items():
                    best[k] = min(best[k], time_steps(upd, states, targets, args.steps,
                                                      np.random.default_rng(0)))
            cells = [f"{best[k]:>{w}.2f}" if k in best else f"{'-':>{w}}"
                     for k, w in (("autograd", 11), ("kernel", 9), ("fused", 8))]
            ups = " / ".join(f"{best['autograd'] / best[k]:.2f}x" for k in ("kernel", "fused")
                             if k in best) or "-"
            print(f"{method:<9} {variant:<7} | {' | '.join(cells)} | {ups}")


if __name__ == "__main__":
    main()
