"""Do the numba ORCA and the real RVO2 (pyrvo) give the same episodes?

Runs the ORCA robot policy on the same test cases with both backends (humans, other robots and
the ORCA robot all use the chosen backend) and prints the share of cases with the same status,
the same status and time, and the largest difference in total reward.

    python benchmarks/backend_agreement.py [--scenario 5H2O] [--cases 1000]
"""
from __future__ import annotations

import argparse
import time

from herdrl.policies.orca_robot import OrcaRobotPolicy
from herdrl.sim.rollout import run_episodes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="5H2O")
    parser.add_argument("--cases", type=int, default=1000)
    parser.add_argument("--humans-after-goal", default="new-goal", choices=("new-goal", "stop"))
    args = parser.parse_args()
    from dataclasses import replace

    from herdrl.sim.config import EnvConfig

    cfg = replace(EnvConfig(), humans_after_goal=args.humans_after_goal)
    runs, seconds = {}, {}
    for backend in ("numba", "rvo2"):
        start = time.perf_counter()
        runs[backend] = run_episodes(OrcaRobotPolicy(cfg, backend=backend), args.scenario,
                                     range(args.cases), config=cfg, orca_backend=backend)
        seconds[backend] = time.perf_counter() - start
    pairs = list(zip(runs["numba"], runs["rvo2"]))
    same_status = sum(a.status == b.status for a, b in pairs)
    same_time = sum(a.status == b.status and a.steps == b.steps for a, b in pairs)
    max_dr = max(abs(a.total_reward - b.total_reward) for a, b in pairs)
    print(f"{args.scenario}, {args.cases} test cases, ORCA robot, humans after goal: "
          f"{args.humans_after_goal}")
    print(f"same status: {same_status}/{len(pairs)} ({100 * same_status / len(pairs):.2f}%)")
    print(f"same status and time: {same_time}/{len(pairs)}")
    print(f"max |total reward difference|: {max_dr:.3g}")
    for a, b in pairs:
        if a.status != b.status or a.steps != b.steps:
            print(f"  case {a.case}: numba {a.status} {a.nav_time:.2f} s, "
                  f"rvo2 {b.status} {b.nav_time:.2f} s")
    print(f"wall time: numba {seconds['numba']:.1f} s, rvo2 {seconds['rvo2']:.1f} s")


if __name__ == "__main__":
    main()
