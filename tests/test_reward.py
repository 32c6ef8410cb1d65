"""The step rules of herdrl.sim.reward (compiled) against their former vectorised numpy form."""
from __future__ import annotations

import numpy as np

from herdrl.sim.config import EnvConfig
from herdrl.sim.reward import evaluate_step, segment_clearance
from tests.reference_env import evaluate_step_numpy, segment_clearance_numpy


def test_compiled_step_rules_are_bitwise_the_vectorised_numpy_ones():
    """evaluate_step (numba) against its former numpy form (reference_env), on random scenes
    with goals within reach, zero relative velocities, no humans / no other robots, timeouts,
    and one shared candidate (what env.step passes)."""
    cfg = EnvConfig()
    rng = np.random.default_rng(0)
    for trial in range(150):
        num_env, num_cand, num_agents = rng.integers(1, 12), (1, 81)[trial % 2], rng.integers(1, 9)
        robot = rng.normal(0, 3, (num_env, 2))
        goal = robot + rng.normal(0, 0.2 if trial % 7 == 0 else 3, (num_env, 2))
        vel = rng.normal(0, 1, (num_env, num_cand, 2)) * (trial % 5 != 0)
        end = robot[:, None] + vel * cfg.dt
        agent_pos = robot[:, None] + rng.normal(0, 1, (num_env, num_agents, 2))
        agent_vel = rng.normal(0, 1, (num_env, num_agents, 2))
        if trial % 3 == 0:
            agent_vel[:, 0] = vel[:, 0]  # no relative motion: the zero-length segment
        human = rng.random(num_agents) < (0.0, 1.0, 0.6)[trial % 3]
        args = (robot, goal, end, vel, agent_pos, agent_vel, rng.uniform(0.2, 0.4, num_agents),
                human, rng.choice([0.0, 5.0, 29.0, 29.5], num_env), cfg)
        got, want = evaluate_step(*args), evaluate_step_numpy(*args)
        for name, expected in want.items():
            value = getattr(got, name)
            assert value.dtype == expected.dtype and np.array_equal(value, expected), (trial, name)
    rel = rng.normal(0, 1, (4, 81, 7, 2))
    assert np.array_equal(segment_clearance(rel, rel[::-1], 0.6, 0.25),
                          segment_clearance_numpy(rel, rel[::-1], 0.6, 0.25))
