"""The episode loop: run a policy on fixed cases with many environments at once.

A policy is any object with `name`, `needs_lookahead`, `reset(env_ids)` and
`act(state: JointState, lookahead: Lookahead | None, active=None) -> actions` (integer ids
(E,) or velocities (E, 2)). `active` (E,) bool, if given, marks the environments whose episode
is still running: the others' actions are ignored, so the policy need not compute them.
Policies never call the environment.

This is the only loop that runs evaluation episodes: evaluations, the trainer's validation,
the rerun replays (herdrl.repro.replays) and Figure 5's trajectories (herdrl.repro.trajectories)
all go through `run_episodes`; the last two watch it through its hooks, `on_start` (after
episodes begin) and `on_step` (after every env step, see `Step`).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from tqdm import tqdm

from herdrl.sim.config import EnvConfig, Scenario
from herdrl.sim.env import JointState, Lookahead, StepResult, VecCrowdEnv
from herdrl.sim.metrics import EpisodeRecord, EpisodeRecorder
from herdrl.sim.scenarios import case_seed


class Policy(Protocol):
    name: str
    needs_lookahead: bool

    def reset(self, env_ids) -> None: ...

    def act(self, state: JointState, lookahead: Lookahead | None,
            active: np.ndarray | None = None) -> np.ndarray: ...


@dataclass(frozen=True)
class Step:
    """One env step as `run_episodes`' on_step hook sees it, before any finished environment
    is reset for the next case: `env` holds the state after the step in every environment.

    actions: what the policy chose in the state before the step (ids (E,) or velocities
    (E, 2)); result: the env's StepResult (result.active: the environments that stepped);
    finished: (env id, record) of the episodes this step ended."""

    env: VecCrowdEnv
    actions: np.ndarray
    result: StepResult
    finished: list[tuple[int, EpisodeRecord]]


OnStart = Callable[[VecCrowdEnv, np.ndarray], None]  # (env, ids of the envs just reset)
OnStep = Callable[[Step], None]


def run_episodes(policy: Policy, scenario: Scenario | str, case_ids, *, phase: str = "test",
                 num_envs: int = 64, config: EnvConfig | None = None,
                 orca_backend: str = "numba", progress: bool = True,
                 on_start: OnStart | None = None,
                 on_step: OnStep | None = None,
                 skip_finished: bool = False) -> list[EpisodeRecord]:
    """Run one episode per case id; returns records in case-id order.

    Case k runs from seed case_seed(phase, k); the first `num_envs` cases start together and
    each finished environment is reset for the next pending case. Every step is
    lookahead (value policies only) -> act -> step -> record. on_start(env, env_ids) is called
    after each reset (the initial states), on_step(Step) after each step.

    skip_finished: pass the policy `active`, so that it computes only the environments still
    running. Once no case is left to start, the finished ones wait for the last: with 100 cases
    on 100 environments (the trainer's validation) that is 33-52 % of the environment-steps of
    a trained policy, with 1000 cases on 64 environments 3-5 %. Off by default: a smaller batch
    can round a value differently in its last bit, and that can settle an exact tie between
    two actions the other way (with it on, the released LM-SARL's cases 603 (5H2O) and 909 (5H)
    of 1000 ended otherwise), so test evaluations keep the batches that made the committed
    results."""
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
    if on_start is not None:
        on_start(env, first)
    pending = list(range(num_envs, len(case_ids)))[::-1]
    records: list[EpisodeRecord] = []
    bar = tqdm(total=len(case_ids), desc=f"{policy.name} {env.scenario}", unit="case",
               disable=not progress, leave=False)
    while len(records) < len(case_ids):
        lookahead = env.lookahead() if policy.needs_lookahead else None
        state = env.observe()
        actions = (policy.act(state, lookahead, active=~env.done) if skip_finished
                   else policy.act(state, lookahead))
        result = env.step(actions)
        finished = recorder.add_step(result)
        if on_step is not None:
            on_step(Step(env, np.asarray(actions), result, finished))
        bar.update(len(finished))
        for e, rec in finished:
            records.append(rec)
            if pending:
                k = pending.pop()
                env.reset(seeds=[seeds[k]], env_ids=[e])
                recorder.start([e], [case_ids[k]], [seeds[k]], env.pos[:, 0], env.theta)
                policy.reset([e])
                if on_start is not None:
                    on_start(env, np.array([e]))
    bar.close()
    order = {c: i for i, c in enumerate(case_ids)}
    return sorted(records, key=lambda r: order[r.case])
