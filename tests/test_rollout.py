"""herdrl.sim.rollout.run_episodes' hooks: on_start sees every episode's first state, on_step
every step before a finished environment is reset; watching changes nothing."""
from __future__ import annotations

import numpy as np

from herdrl.policies.orca_robot import OrcaRobotPolicy
from herdrl.sim.config import EnvConfig
from herdrl.sim.rollout import Step, run_episodes


def test_hooks_see_every_start_and_step():
    cfg = EnvConfig()
    cases = [4, 0, 9, 2, 7]
    plain = run_episodes(OrcaRobotPolicy(cfg), "3H", cases, num_envs=2, config=cfg,
                         progress=False)
    starts: list[tuple[int, np.ndarray]] = []
    steps: dict[int, int] = {}
    ended: list[tuple[int, int, np.ndarray]] = []

    def on_start(env, env_ids):
        starts.extend((int(e), env.pos[e, 0].copy()) for e in env_ids)

    def on_step(step: Step):
        assert step.actions.shape == (2, 2) and step.result.active.shape == (2,)
        for e in np.flatnonzero(step.result.active):
            steps[int(e)] = steps.get(int(e), 0) + 1
        for e, record in step.finished:
            assert step.result.active[e]
            # the env still holds the final state: the robot where the record ends
            np.testing.assert_array_equal(step.env.pos[e, 0], step.result.robot_pos[e])
            ended.append((e, record.case, step.env.pos[e, 0].copy()))

    watched = run_episodes(OrcaRobotPolicy(cfg), "3H", cases, num_envs=2, config=cfg,
                           progress=False, on_start=on_start, on_step=on_step)
    assert watched == plain
    assert len(starts) == len(cases) and [e for e, _ in starts[:2]] == [0, 1]
    assert sorted(case for _, case, _ in ended) == sorted(cases)
    assert sum(steps.values()) == sum(r.steps for r in plain)
    # every episode starts with the robot at (0, -circle_radius)
    for _, pos in starts:
        np.testing.assert_allclose(pos, [0.0, -cfg.circle_radius], atol=1e-6)
