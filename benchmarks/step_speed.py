"""Every method's learning step and acting forward, side by side in one run: what the fast
paths buy over autograd, and how far each is from this machine's matrix-product rate.

    OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE python benchmarks/step_speed.py \
        [--methods her-drl lm-sarl ...] [--scenarios 5H2O 5H] [--quick]

Per method and scenario it prints:
- MFLOP per update: forward + backward of one minibatch of 100, counted by
  torch.utils.flop_counter.FlopCounterMode on the autograd path (matrix products only; the
  counter does not see inside nn.LSTM's fused kernel, so LSTM-RL's count is a lower bound);
- ms per update (forward, loss, backward, Adam) with autograd (the baseline of the ratio) and
  with the trainer's default path (`--backward auto`; for LM-SARL and ST2 also bfloat16
  products; for ST2 also autograd with the hashed dropout masks);
- GFLOP/s achieved by each, against the GEMM rates measured here at the start (float32 sgemm_
  and bfloat16 at one training-shaped product);
- acting: ms per env-step of the no-gradient forward over 16 envs x 81 candidates, divided by
  16: the model's own forward (for HeR/HoR-DRL that is already the compiled one), and the
  trainer's faster one ("fast": LM-SARL's, GAT-DRL's and ST2's compiled forward; ST2 acts in
  train mode, dropout on, as in training, and its row also gives torch's layers with the
  hashed dropout masks);
- the full run these give: 750,000 (5H2O) or 500,000 (5H) updates plus the authors' mean
  episode length x episodes env-steps (41.3 / 44 steps; benchmarks/train_speed.py measures
  whole episodes, with validation and the environment, and says where the rest goes).
Times are the best of 3 medians; say what else ran on the machine beside any figure you quote.
"""
from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np
import herdrl  # noqa: F401, I001  (before torch: herdrl/util/mkl_on_amd.py)
import torch
from torch.utils.flop_counter import FlopCounterMode

from herdrl.learn.updates import AutogradUpdate, make_update
from herdrl.models import FRAMES, METHODS, build_model, input_dim
from herdrl.models.blas import HAVE_BF16_GEMM, HAVE_SGEMM, _scratch, mm
from herdrl.models.compiled_step import use_compiled_inference
from herdrl.models.fast_dropout import use_fast_dropout
from herdrl.util import mkl_on_amd
from herdrl.util.memory import keep_freed_memory
from timing import best_median_ms  # benchmarks/timing.py

EPISODES = {"5H2O": 15_000, "5H": 10_000}
STEPS_PER_EPISODE = {"5H2O": 41.3, "5H": 44.0}  # the authors' mean episode lengths (data.txt)


def gemm_rates() -> dict[str, float]:
    """GFLOP/s of one (700 x 150) @ (150 x 100) product, float32 and bfloat16 (blas.mm)."""
    m, k, n = 700, 150, 100
    rng = np.random.default_rng(0)
    a = rng.standard_normal(m * k).astype(np.float32)
    b = rng.standard_normal(n * k).astype(np.float32)
    c = np.zeros(m * n, np.float32)
    s = _scratch()
    rates = {}
    for name, low in (("float32", False), ("bfloat16", True)):
        if low and not HAVE_BF16_GEMM:
            continue
        ms = best_median_ms(lambda: mm(False, True, m, n, k, a, k, b, k, c, n, 0.0, low, s), 200)
        rates[name] = 2 * m * k * n / ms / 1e6
    return rates


def _shape(method: str, variant: str, agents: int) -> tuple[int, ...]:
    d = input_dim(method, variant)
    return (FRAMES[method], agents, d) if method in FRAMES else (agents, d)


def measure(method: str, scenario: str, quick: bool) -> dict:
    variant, humans, others = ("multi", 5, 2) if scenario == "5H2O" else ("single", 5, 0)
    options = {"authors_attention": False} if method == "st2" else {}  # the paper profile
    torch.manual_seed(0)
    shape = _shape(method, variant, humans + others)
    states, targets = torch.randn(100, *shape), torch.randn(100)
    heavy = method == "st2"
    repeats = 3 if heavy and quick else (10 if heavy else (30 if quick else 200))

    model = build_model(method, variant, humans, others, **options)
    with FlopCounterMode(display=False) as counter:
        torch.nn.functional.mse_loss(model(states), targets).backward()
    flops = counter.get_total_flops()
    out = {"method": method, "scenario": scenario, "mflop": flops / 1e6, "paths": {}}

    baseline = AutogradUpdate(build_model(method, variant, humans, others, **options), 1e-3)
    out["paths"]["autograd"] = best_median_ms(lambda: baseline.step(states, targets), repeats)
    fast = make_update(build_model(method, variant, humans, others, **options), 1e-3, "auto")
    if not isinstance(fast, AutogradUpdate):
        out["paths"][type(fast).__name__] = best_median_ms(lambda: fast.step(states, targets),
                                                           repeats)
    if method == "st2":  # the trainer's ST2: hashed dropout masks
        hashed = build_model(method, variant, humans, others, **options)
        use_fast_dropout(hashed)
        learner = AutogradUpdate(hashed, 1e-3)
        out["paths"]["hashed dropout"] = best_median_ms(lambda: learner.step(states, targets),
                                                        repeats)
    if method in ("lm-sarl", "st2") and HAVE_SGEMM and HAVE_BF16_GEMM:
        low = make_update(build_model(method, variant, humans, others, **options), 1e-3, "auto",
                          "bfloat16")
        out["paths"]["compiled bfloat16"] = best_median_ms(lambda: low.step(states, targets),
                                                           repeats)

    candidates = torch.randn(16 * 81, *shape)
    act_repeats = 2 if heavy else (5 if quick else 20)
    net = build_model(method, variant, humans, others, **options)
    net.train(method == "st2")  # ST2 acts with dropout on in training, as the authors did
    with torch.no_grad():
        out["act_torch"] = best_median_ms(lambda: net(candidates), act_repeats) / 16
        if method == "st2":  # torch's layers with the hashed masks
            use_fast_dropout(net)
            out["act_hashed"] = best_median_ms(lambda: net(candidates), act_repeats) / 16
        if use_compiled_inference(net):
            out["act_compiled"] = best_median_ms(lambda: net(candidates), act_repeats) / 16
    return out


def full_run_minutes(scenario: str, update_ms: float, act_ms: float) -> float:
    updates = EPISODES[scenario] * 50
    steps = EPISODES[scenario] * STEPS_PER_EPISODE[scenario]
    return (updates * update_ms + steps * act_ms) / 60_000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    parser.add_argument("--scenarios", nargs="+", default=["5H2O", "5H"], choices=list(EPISODES))
    parser.add_argument("--quick", action="store_true", help="fewer repeats (a smoke run)")
    args = parser.parse_args()
    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))
    keep_freed_memory()  # as the trainer and evaluation do (herdrl/util/memory.py)
    torch.set_flush_denormal(True)
    if not HAVE_SGEMM:
        print("note: this torch exports no sgemm_: the compiled paths are off, autograd only")
    rates = gemm_rates()
    print("GEMM rate here, (700 x 150) @ (150 x 100): "
          + ", ".join(f"{k} {v:.0f} GFLOP/s" for k, v in rates.items()))
    print(f"MKL: {mkl_on_amd.STATUS}; its code branch: {mkl_on_amd.mkl_branch()}")
    header = (f"{'method':16s} {'scen':5s} {'MFLOP':>7s} | {'path':18s} {'ms/upd':>7s} "
              f"{'GFLOP/s':>7s} {'x autograd':>10s} | {'act ms/step':>11s} | {'full run':>9s}")
    print(header)
    print("-" * len(header))
    for scenario in args.scenarios:
        for method in args.methods:
            if scenario == "5H" and "nocate" in method:
                continue  # the -nocate ablations are multi-robot only
            r = measure(method, scenario, args.quick)
            act = r.get("act_compiled", r["act_torch"])
            base = r["paths"]["autograd"]
            for k, (path, ms) in enumerate(r["paths"].items()):
                acting = (f"{r['act_torch']:5.2f} torch" if k == 0 else
                          (f"{act:5.2f} fast" if "act_compiled" in r and k == 1 else
                           (f"{r['act_hashed']:5.2f} hashed" if path == "hashed dropout"
                            else "")))
                mflop = f"{r['mflop']:7.1f}" if k == 0 else ""
                print(f"{method if k == 0 else '':16s} {scenario if k == 0 else '':5s} "
                      f"{mflop:>7s} | {path:18s} {ms:7.2f} "
                      f"{r['mflop'] / ms:7.1f} {base / ms:9.2f}x | {acting:>11s} | "
                      f"{full_run_minutes(scenario, ms, act if k else r['act_torch']):6.0f} min")
    print("full run = updates x ms/update + env-steps x acting ms/step (the rest of a run, "
          "environment, validation, lookahead, is in benchmarks/train_speed.py)")


if __name__ == "__main__":
    main()
