"""Evaluation time of every released checkpoint, per 1000 test cases.

    OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE python benchmarks/eval_speed.py [--cases 100]
        [--methods lm-sarl st2 ...] [--variants single multi] [--threads 1 2]

For each of the authors' checkpoints imported by `python -m herdrl import-authors` (under
data/checkpoints/authors/), after a one-case warm-up, runs the first `--cases` test cases on
the checkpoint's own scenario (5H / 5H2O) and profile, 64 environments at a time, as
`herdrl evaluate` does, and prints the wall time scaled to 1000 cases (the first cases are a
fair sample: case lengths do not trend with the case id, but with few cases the last round
of 64 environments waits for its longest episode: 128 cases read 1.5-2x the per-case time of
1000, so quote --cases 1000). ST2 under the authors' profile keeps dropout on, as they
evaluate; its time is the one the ST2 target of the speed issue speaks of. Its torch row
draws torch's own dropout masks, its compiled row (evaluation's default) fast_dropout's
hashed masks: the same dropout with other random draws, so the two rows' outcomes differ by
chance. With --st2-eval-mode the released ST2 is also timed without dropout (as a paper-profile ST2
is evaluated), its whole stacks through the compiled forward against its history frames
encoded once per environment (FrameStackValuePolicy.share_history).

HeR/HoR-DRL run their fused forward (bitwise torch's) in chunks, once per `--threads`
count. For LM-SARL, GAT-DRL and LSTM-RL it times both forwards side by side: torch's layers
(load_policy(..., compiled=False)) and evaluation's default, the compiled float32 forward with
near-ties settled by torch's layers, and says whether the two gave the same outcome in every
case and how many environment-steps were recomputed with torch. The compiled forward runs once
per `--threads` count (default 1 and 2: its chunks shared out among that many threads); each
row after the first says whether its outcomes equal the one-thread row's.
"""
from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import herdrl  # noqa: F401, I001  (before torch: herdrl/util/mkl_on_amd.py)
import torch

from herdrl.models import POSITIONAL
from herdrl.models.compiled_step import EVALUATION_COMPILED
from herdrl.policies.authors import AUTHORS_MODELS
from herdrl.policies.loader import TIE_MARGIN, load_policy
from herdrl.policies.registry import authors_path
from herdrl.sim.config import EnvConfig
from herdrl.sim.rollout import run_episodes
from herdrl.sim.variants import TRAIN_SCENARIO
from herdrl.util.memory import keep_freed_memory


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", type=int, default=100)
    parser.add_argument("--st2-cases", type=int, default=20,
                        help="cases for ST2, ~100x slower per case (default 20)")
    parser.add_argument("--methods", nargs="+", default=None)
    parser.add_argument("--variants", nargs="+", default=["multi", "single"])
    parser.add_argument("--threads", nargs="+", type=int, default=[1, 2],
                        help="thread counts for the compiled forward (default 1 2)")
    parser.add_argument("--st2-eval-mode", action="store_true",
                        help="also time ST2 without dropout (model.eval(), as the paper-profile "
                             "ST2 is evaluated): whole stacks against the history frames "
                             "encoded once per environment")
    parser.add_argument("--no-torch", action="store_true",
                        help="skip torch's layers where a compiled forward exists")
    args = parser.parse_args()
    if not (1 <= args.cases <= 1000 and 1 <= args.st2_cases <= 1000):
        parser.error("--cases and --st2-cases must be in 1..1000")
    if min(args.threads) < 1:
        parser.error("--threads must be >= 1")
    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))
    keep_freed_memory()  # as the trainer and evaluation do (herdrl/util/memory.py)
    print(f"{'checkpoint':28s} {'scenario':8s} {'forward':8s} {'cases':>5s} {'wall s':>7s} "
          f"{'s / 1000 cases':>14s}  notes")
    for (variant, folder), method in sorted(AUTHORS_MODELS.items()):
        if variant not in args.variants or (args.methods and method not in args.methods):
            continue
        path = authors_path(method, variant)
        if path is None or not path.exists():
            print(f"{variant}/{folder:20s} not imported (python -m herdrl import-authors "
                  f"../shared/authors_release)")
            continue
        scenario = TRAIN_SCENARIO[variant]
        cases = args.st2_cases if method == "st2" else args.cases
        if method in EVALUATION_COMPILED:
            forwards = [("torch", 1)][args.no_torch:] + [("compiled", t) for t in args.threads]
        elif method in POSITIONAL:  # HeR/HoR-DRL: the fused forward, bitwise torch's
            forwards = [("fused", t) for t in args.threads]
        else:
            forwards = [("torch", 1)]
        if method == "st2" and args.st2_eval_mode:
            forwards += [(f"eval-{share}", t) for share in ("whole", "shared")
                         for t in args.threads]
        outcomes = {}
        for forward, threads in forwards:
            loaded = load_policy(path, scenario, compiled=(forward != "torch"),
                                 threads=threads)
            policy = loaded.policy
            if forward.startswith("eval-"):  # dropout off: deterministic, near-ties by torch
                policy.model.eval()
                policy.tie_margin = TIE_MARGIN
                policy.share_history = forward == "eval-shared"
            run_episodes(policy, scenario, range(1), phase="test", num_envs=1,
                         config=EnvConfig(), progress=False)  # warm-up: compilation, first calls
            policy.torch_rechecks = 0
            torch.manual_seed(0)
            start = time.perf_counter()
            records = run_episodes(policy, scenario, range(cases), phase="test", num_envs=64,
                                   config=EnvConfig(), progress=False)
            wall = time.perf_counter() - start
            outcomes.setdefault(forward, [(r.status, r.steps, r.total_reward) for r in records])
            same_as_one = outcomes[forward] == [(r.status, r.steps, r.total_reward)
                                                for r in records]
            note = ""
            if forward == "eval-shared":
                same = outcomes["eval-shared"] == outcomes["eval-whole"]
                note = (f"no dropout, history encoded once; same outcomes as whole stacks: "
                        f"{'yes' if same else 'NO'}; {policy.torch_rechecks} env-steps settled "
                        f"by torch")
            elif forward == "eval-whole":
                note = "no dropout, whole stacks"
            elif forward == "fused" and (forward, threads) != forwards[0]:
                note = f"same outcomes as the first row: {'yes' if same_as_one else 'NO'}"
            elif forward == "compiled" and threads != args.threads[0]:
                note = f"same outcomes as the first compiled row: {'yes' if same_as_one else 'NO'}"
            elif forward == "compiled" and "torch" not in outcomes:
                note = "torch's layers not run (--no-torch)"
            elif forward == "compiled" and loaded.dropout_masks:  # the authors' ST2
                note = (f"dropout masks {loaded.dropout_masks} (torch's row: torch's masks): "
                        f"other draws, so other outcomes; SR "
                        f"{sum(o[0] == 'success' for o in outcomes['torch']) / cases:.2f} "
                        f"torch, {sum(o[0] == 'success' for o in outcomes['compiled']) / cases:.2f}"
                        f" here")
            elif forward == "compiled":
                same = outcomes["compiled"] == outcomes["torch"]
                steps = sum(r.steps for r in records)
                note = (f"same outcomes as torch's: {'yes' if same else 'NO'}; "
                        f"{policy.torch_rechecks} of ~{steps} env-steps settled by torch")
            label = {"torch": "torch", "compiled": f"comp x{threads}",
                     "fused": f"fused x{threads}", "eval-whole": f"whole x{threads}",
                     "eval-shared": f"hist1 x{threads}"}[forward]
            print(f"{variant + '/' + folder:28s} {scenario:8s} {label:8s} {cases:5d} "
                  f"{wall:7.1f} {wall * 1000 / cases:14.0f}  {note}", flush=True)


if __name__ == "__main__":
    main()
