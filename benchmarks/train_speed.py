"""Time training episodes with the full schedule and extrapolate to a whole run.

    python benchmarks/train_speed.py [--episodes 500] [--methods her-drl lm-sarl st2]
                                     [--scenario 5H2O] [--num-envs 16]

For each method: runs `--episodes` training episodes of `herdrl.learn.train.Trainer` (50 updates of
100 per episode, epsilon-greedy acting over envs x 81 actions, replay, target copies; one
validation at episode 0 and one at the end) and splits the wall time into acting (environment,
lookahead, rotation, batched forward), updates (forward + backward + Adam), validation (what it
costs the training process: with validations in a second process, only waiting for them) and
the rest. The full-run estimate is

    episodes_total x (updates per episode) + steps_total x (acting per env step)
    + 30 x (a mid-run validation's cost on the critical path) + (the final validation)
    + other x episodes_total / episodes

where steps_total uses the authors' mean episode length over their whole run (data.txt column 5,
from ../shared/authors_release/<variant>/<Folder>/train_curve.txt; our measured mean when absent):
early episodes (collisions at epsilon 0.5) are short, so timing only the first episodes would
understate acting. The authors' measured wall times (reference §14.1) are printed beside it.
"""
from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np
import herdrl  # noqa: F401, I001  (before torch: herdrl/util/mkl_on_amd.py)
import torch

from herdrl.learn.train import TrainConfig, Trainer, validation_summary
from herdrl.policies.authors import AUTHORS_MODELS
from herdrl.sim.config import Scenario

SHARED = Path(__file__).resolve().parent.parent.parent / "shared" / "authors_release"
# Reference §14.1: the authors' 10,000-episode single-robot runs (incl. 21 validations) on their CPU
# machine; multi-robot wall times are unknown (logs missing).
AUTHORS_SINGLE_HOURS = {"gat-drl": 3 + 32 / 60, "hor-drl": 4 + 6 / 60, "her-drl": 18 + 47 / 60,
                        "lstm-rl": 7 + 54 / 60, "lm-sarl": 8 + 6 / 60, "st2": 9 + 19 / 60}


def authors_mean_steps(method: str, variant: str) -> float | None:
    for (var, folder), m in AUTHORS_MODELS.items():
        path = SHARED / variant / folder / "train_curve.txt"
        if var == variant and m == method and path.is_file():
            rows = np.loadtxt(path)[1:]  # row 0 is zeros
            return float(rows[:, 4].mean())
    return None


class Timed:
    """Wraps a bound method and accumulates its wall time."""

    def __init__(self, fn):
        self.fn, self.seconds, self.calls = fn, 0.0, 0

    def __call__(self, *args, **kwargs):
        t = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - t
            self.calls += 1


def bench(method: str, scenario: str, episodes: int, num_envs: int, val_workers: int,
          val_cases: int) -> dict:
    out = Path(tempfile.mkdtemp(prefix=f"bench_{method}_"))
    try:
        cfg = TrainConfig(method=method, scenario=scenario, episodes=episodes, num_envs=num_envs,
                          val_every=max(1, episodes // 2), checkpoint_every=10**6,
                          val_workers=val_workers, val_cases=val_cases)
        trainer = Trainer(cfg, out, progress=True)
        trainer.update = Timed(trainer.update)
        trainer._act = Timed(trainer._act)
        # validation's share of the critical path: submitting, and waiting for (or, with
        # val_workers = 0, running) the validations
        trainer.validate = Timed(trainer.validate)
        trainer._collect = Timed(trainer._collect)
        trainer.save = Timed(trainer.save)
        env_step = trainer.env.step = Timed(trainer.env.step)
        start = time.perf_counter()
        trainer.run()
        wall = time.perf_counter() - start
        t = time.perf_counter()  # one validation on its own: its cost in the second process
        validation_summary(cfg, trainer.model.state_dict())
        val_alone = time.perf_counter() - t
    finally:
        shutil.rmtree(out, ignore_errors=True)
    steps = env_step.calls * num_envs  # env-steps (upper bound: includes idle envs at the end)
    val_path = trainer.validate.seconds + trainer._collect.seconds
    # validations at 0, episodes / 2 and the end; the last one is always waited for in full
    val_each = max(val_path - val_alone, 0.0) / max(trainer.validate.calls - 1, 1)
    update_ms = 1e3 * trainer.update.seconds / trainer.update.calls
    acting = trainer._act.seconds + env_step.seconds
    other = wall - trainer.update.seconds - acting - val_path
    scale = 100 / val_cases  # the schedule validates on 100 cases (cost ~ proportional)
    val_each, val_alone, val_path = val_each * scale, val_alone * scale, val_path * scale
    return {"method": method, "wall": wall, "update_ms": update_ms, "updates": trainer.update.calls,
            "acting_s": acting, "act_s": trainer._act.seconds, "env_s": env_step.seconds,
            "val_s": val_each, "val_alone_s": val_alone, "val_path_s": val_path, "other_s": other,
            "batched_steps": env_step.calls, "env_steps": steps,
            "mean_steps": float(np.mean([r["steps"] for r in trainer.log_rows] or [np.nan])),
            "episodes": episodes, "val_workers": val_workers, "val_cases": val_cases}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--methods", nargs="+", default=["her-drl", "lm-sarl", "st2"])
    parser.add_argument("--scenario", default="5H2O")
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--val-workers", type=int, default=1, choices=(0, 1),
                        help="1: validations in a second process, as training runs them")
    parser.add_argument("--val-cases", type=int, default=100,
                        help="validate on fewer cases and scale the cost to 100 (for ST2)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    sc = Scenario.parse(args.scenario)
    variant = "multi" if sc.multi_robot else "single"
    total = 15_000 if sc.multi_robot else 10_000
    print(f"{args.episodes} training episodes per method, {args.scenario}, {args.num_envs} envs, "
          f"1 torch thread, {os.cpu_count()} cores; full run = {total} episodes")
    rows = []
    for method in args.methods:
        r = bench(method, args.scenario, args.episodes, args.num_envs, args.val_workers,
                  args.val_cases)
        # acting cost per env-step; episodes of a whole run are longer than the first ones
        act_per_step = r["acting_s"] / r["env_steps"]
        mean_steps = authors_mean_steps(method, variant) or r["mean_steps"]
        parts = {"updates": total * 50 * r["update_ms"] / 1e3,
                 "acting": total * mean_steps * act_per_step,
                 "validation": (total // 500) * r["val_s"] + r["val_alone_s"],
                 "other": r["other_s"] * total / r["episodes"]}
        est = sum(parts.values())
        r.update(est_min=est / 60, mean_steps_full=mean_steps, act_ms_per_step=1e3 * act_per_step,
                 parts=parts)
        rows.append(r)
        print(f"\n{method}: {r['wall']:.1f} s for {r['episodes']} episodes "
              f"({r['episodes'] / r['wall']:.2f} ep/s)")
        print(f"  updates    {r['updates']:>7} x {r['update_ms']:.2f} ms = "
              f"{r['updates'] * r['update_ms'] / 1e3:.1f} s")
        print(f"  acting     {r['acting_s']:.1f} s (policy {r['act_s']:.1f} s incl. lookahead and "
              f"forward, env.step {r['env_s']:.1f} s) = {r['act_ms_per_step']:.2f} ms per "
              f"env-step over {r['env_steps']} env-steps (mean episode {r['mean_steps']:.1f} "
              "steps)")
        scaled = "" if r["val_cases"] == 100 else f" (scaled from {r['val_cases']})"
        where = "in the second process" if r["val_workers"] else "in this process"
        print(f"  validation {r['val_path_s']:.1f} s of the critical path for 3 validations, "
              f"{r['val_s']:.1f} s per mid-run one (one alone: {r['val_alone_s']:.1f} s for 100 "
              f"cases{scaled}, {where}); "
              f"other {r['other_s']:.1f} s")
        source = "the authors' mean" if authors_mean_steps(method, variant) else "ours"
        print(f"  full run estimate: {r['est_min']:.0f} min (episode length {mean_steps:.1f} "
              f"steps, {source}): " + ", ".join(f"{k} {v / 60:.1f} min ({100 * v / est:.0f} %)"
                                                for k, v in parts.items()))
    print("\nmethod      | ours, full run (est.) | authors' single-robot 10k run (reference §14.1)")
    for r in rows:
        a = AUTHORS_SINGLE_HOURS.get(r["method"])
        print(f"{r['method']:<11} | {r['est_min']:>14.0f} min | "
              f"{f'{a:.1f} h' if a else 'unknown':>10}")
    print("targets (speed issue): 15,000-episode 5H2O run: HeR/HoR-DRL and their -nocate "
          "variants <= 20 min,\n  LM-SARL, LSTM-RL, GAT-DRL <= 30 min, ST2 <= 3 h; "
          "10,000-episode 5H run: LM-SARL, LSTM-RL, GAT-DRL <= 20 min")


if __name__ == "__main__":
    main()
