"""Environment throughput: environment steps per second of VecCrowdEnv.

Each step = one `lookahead()` over all 81 actions (what a value-based policy needs), the ORCA
robot policy's decision, and one `step()`; finished environments restart on the next test case,
so the figure includes resets. Prints one table for 5H and 5H2O and num_envs 1, 16, 64, 256.

    python benchmarks/env_speed.py [--seconds 2]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from herdrl.policies.orca_robot import OrcaRobotPolicy
from herdrl.sim.env import VecCrowdEnv
from herdrl.sim.reward import Status


def steps_per_second(scenario: str, num_envs: int, seconds: float, lookahead: bool = True):
    env = VecCrowdEnv(num_envs, scenario)
    policy = OrcaRobotPolicy()
    next_case = num_envs
    env.reset(range(num_envs), phase="test")

    def one_step():
        nonlocal next_case
        if lookahead:
            env.lookahead()
        res = env.step(policy.act(env.observe()))
        ended = np.flatnonzero(res.status != Status.RUNNING)
        if ended.size:
            cases = (np.arange(ended.size) + next_case) % 1000
            next_case += ended.size
            env.reset(cases, phase="test", env_ids=ended)

    for _ in range(5):  # warm-up (numba compile is cached on disk)
        one_step()
    batches, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        one_step()
        batches += 1
    elapsed = time.perf_counter() - start
    return batches * num_envs / elapsed, elapsed / batches


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="timing window per cell")
    args = parser.parse_args()
    print(f"{'scenario':>8} {'num_envs':>8} {'env steps/s':>12} {'ms/batch':>9} "
          f"{'no-lookahead steps/s':>21}")
    for scenario in ("5H", "5H2O"):
        for num_envs in (1, 16, 64, 256):
            sps, per_batch = steps_per_second(scenario, num_envs, args.seconds)
            sps_nl, _ = steps_per_second(scenario, num_envs, args.seconds / 2, lookahead=False)
            print(f"{scenario:>8} {num_envs:>8} {sps:>12,.0f} {per_batch * 1e3:>9.2f} "
                  f"{sps_nl:>21,.0f}")
    print("target: >= 10,000 env steps/s at num_envs=64 on 5H2O, lookahead included")


if __name__ == "__main__":
    main()
