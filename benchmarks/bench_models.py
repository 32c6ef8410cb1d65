"""Time the value networks: one training update at batch 100 and one acting forward pass.

update = forward + MSE backward + Adam step on a (100, N, D) batch (the authors' minibatch);
act = no-grad forward on 64 environments x 81 actions = 5,184 row sets. Modules stay in
train() mode (only ST2 has dropout; its authors' evaluation keeps dropout on).
Run with one thread, as training does:
    OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE python benchmarks/bench_models.py [method ...]
"""
from __future__ import annotations

import sys

import herdrl  # noqa: F401, I001  (before torch: herdrl/util/mkl_on_amd.py)
import torch

from herdrl.models import METHODS, MULTI_ONLY, build_model, input_dim
from herdrl.util.memory import keep_freed_memory
from timing import best_median_ms  # benchmarks/timing.py


def bench(method: str, variant: str) -> dict[str, float]:
    """ms for: fwd+bwd at batch 100; + Adam(fused=True) step; + default Adam step; act."""
    torch.manual_seed(0)
    humans, others = 5, (2 if variant == "multi" else 0)
    model = build_model(method, variant, humans, others)
    shape = (input_dim(method, variant),)
    shape = (3, humans + others) + shape if method == "st2" else (humans + others,) + shape
    batch, target = torch.randn(100, *shape), torch.randn(100)
    out = {}

    def fwd_bwd():
        model.zero_grad(set_to_none=True)
        torch.nn.functional.mse_loss(model(batch), target).backward()

    out["fwd+bwd@100"] = best_median_ms(fwd_bwd, 200, rounds=5, warmup=50)
    for name, kwargs in (("update@100 fused Adam", {"fused": True}), ("update@100 Adam", {})):
        opt = torch.optim.Adam(model.parameters(), lr=1e-3, **kwargs)

        def update():
            fwd_bwd()
            opt.step()

        out[name] = best_median_ms(update, 200, rounds=5, warmup=50)
    acting = torch.randn(64 * 81, *shape)

    def act():
        with torch.no_grad():
            model(acting)

    out["act@5184"] = best_median_ms(act, 5, rounds=5, warmup=2)
    return out


def main(argv: list[str]) -> None:
    torch.set_num_threads(1)
    keep_freed_memory()  # as the trainer and evaluation do (herdrl/util/memory.py)
    methods = argv or list(METHODS)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}; ms, lowest of 5 medians")
    header = None
    for variant in ("multi", "single"):
        for method in methods:
            if variant == "single" and method in MULTI_ONLY:
                continue
            res = bench(method, variant)
            if header is None:
                header = f"{'method':16s} {'variant':7s} " + " ".join(f"{k:>22s}" for k in res)
                print(header)
            print(f"{method:16s} {variant:7s} " + " ".join(f"{v:22.2f}" for v in res.values()),
                  flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
