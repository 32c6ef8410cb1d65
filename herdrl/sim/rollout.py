"""The episode loop: run a policy on fixed cases with many environments at once.

A policy is any object with `name`, `needs_lookahead`, `reset(env_ids)` and
`act(state: JointState, lookahead: Lookahead | None) -> actions` (integer ids (E,) or
velocities (E, 2)). Policies never call the environment.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np
from tqdm import tqdm

from herdrl.sim.config import EnvConfig, Scenario
from herdrl.sim.env import JointState, Lookahead, VecCrowdEnv
from herdrl.sim.metrics import EpisodeRecord, EpisodeRecorder
from herdrl.sim.scenarios import case_seed


class Policy(Protocol):
    name: str
    needs_lookahead: bool

    def reset(self, env_ids) -> None: ...

    def act(self, state: JointState, lookahead: Lookahead | None) -> np.ndarray: ...


def run_episodes(policy: Policy, scenario: Scenario | str, case_ids, *, phase: str = "test",
                 num_envs: int = 64, config: EnvConfig | None = None,
                 orca_backend: str = "numba", progress: bool = True) -> list[EpisodeRecord]:
    """Run one episode per case id; returns records in case-id order."""
    cfg = config or EnvConfig()
    case_ids = [int(c) for c in case_ids]
    if not case_ids:
        raise ValueError("run_episodes needs at least one case")
    if len(set(case_ids)) != len(case_ids):
        raise ValueError("case ids must be unique")
    seeds = [case_seed(phase, c) for c in case_ids]  # validates the range up front
    num_envs = max(1, min(int(num_envs), len(case_ids)))
    env = VecCrowdEnv(num_envs, scenario, cfg, orca_backend=orca_backend)
    recorder = EpisodeRecorder(num_envs, cfg, test_phase=(phase == "test"))
    first = np.arange(num_envs)
    env.reset(seeds=seeds[:num_envs])
    recorder.start(first, case_ids[:num_envs], seeds[:num_envs], env.pos[:, 0], env.theta)
    policy.reset(first)
    pending = list(range(num_envs, len(case_ids)))[::-1]
    records: list[EpisodeRecord] = []
    bar = tqdm(total=len(case_ids), desc=f"{policy.name} {env.scenario}", unit="case",
               disable=not progress, leave=False)
    while len(records) < len(case_ids):
        lookahead = env.lookahead() if policy.needs_lookahead else None
        actions = policy.act(env.observe(), lookahead)
        result = env.step(actions)
        finished = recorder.record(result)
        bar.update(len(finished))
        for e, rec in finished:
            records.append(rec)
            if pending:
                k = pending.pop()
                env.reset(seeds=[seeds[k]], env_ids=[e])
                recorder.start([e], [case_ids[k]], [seeds[k]], env.pos[:, 0], env.theta)
                policy.reset([e])
    bar.close()
    order = {c: i for i, c in enumerate(case_ids)}
    return sorted(records, key=lambda r: order[r.case])
