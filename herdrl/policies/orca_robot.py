"""The `orca` robot policy: the center robot driven by ORCA towards its goal, as CrowdNav's
ORCA baseline. It is holonomic (it returns (E, 2) velocity commands) and sees every human and
other robot, each inflated by `safety_space` on top of the usual 0.01 m (CrowdNav's test
scripts use 0.2 m). It needs no lookahead and no learned parameters.
"""
from __future__ import annotations

import numpy as np

from herdrl.sim import orca
from herdrl.sim.config import EnvConfig
from herdrl.sim.env import JointState, Lookahead, orca_params, preferred_velocity


class OrcaRobotPolicy:
    """ORCA for the center robot; `act(state)` -> (E, 2) velocity commands."""

    name = "orca"
    needs_lookahead = False

    def __init__(self, config: EnvConfig | None = None, safety_space: float = 0.2,
                 backend: str = "numba"):
        if safety_space < 0:
            raise ValueError(f"safety_space must be >= 0, got {safety_space}")
        self.config = config or EnvConfig()
        self.safety_space = float(safety_space)
        self.backend = backend

    def reset(self, env_ids) -> None:
        """Stateless: nothing to forget between episodes."""

    def act(self, state: JointState, lookahead: Lookahead | None = None,
            active: np.ndarray | None = None) -> np.ndarray:
        """(E, 2) velocities of every environment (`active` is not needed: ORCA is cheap)."""
        cfg = self.config
        num_env, num_agents = state.agent_pos.shape[0], state.agent_pos.shape[1] + 1
        pos = np.concatenate([state.robot_pos[:, None], state.agent_pos], axis=1)
        vel = np.concatenate([state.robot_vel[:, None], state.agent_vel], axis=1)
        margin = cfg.orca_radius_margin
        radii = np.concatenate([[state.robot_radius + margin],
                                state.agent_radius + margin + self.safety_space])
        speeds = np.full(num_agents, state.robot_v_pref)
        pref = np.zeros_like(pos)
        pref[:, 0] = preferred_velocity(state.robot_goal - state.robot_pos)
        visible = np.zeros((num_env, num_agents, num_agents), dtype=bool)
        visible[:, 0, 1:] = True  # only the robot's own answer is used
        new_vel = orca.compute_velocities(pos, vel, np.broadcast_to(radii, (num_env, num_agents)),
                                          np.broadcast_to(speeds, (num_env, num_agents)), pref,
                                          visible=visible, params=orca_params(cfg),
                                          backend=self.backend)
        return new_vel[:, 0]
