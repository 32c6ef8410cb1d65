"""Robot-centric, rotated joint states: the value networks' input (reference §8).

One row per observed agent k (humans first, then other robots): the robot's full state joined
with agent k's observable state, rotated so that x points from the robot to its goal. The
rotation is the one home of this rule; its float32 torch operations follow the authors' `rotate`
so rows match theirs bit for bit.

Raw joint row (float32, as the authors' `torch.Tensor([robot + agent])`):
  single (14): px py vx vy r gx gy v_pref theta | px1 py1 vx1 vy1 r1
  multi  (16): px py vx vy r c=0 gx gy v_pref theta | px1 py1 vx1 vy1 r1 c1 (c1: 1 human, 0 robot)
Rotated row: [dg, v_pref, theta', r, vx', vy', px1', py1', vx1', vy1', r1, da, r + r1] (+ c1).

Profiles are data (`ObservationSpec`), not branches in the models:
- `authors`: what the released code computes. In the multi-robot layout it reads the robot's goal,
  v_pref and heading from columns shifted by the inserted category (goal x := 0, goal y := gx,
  v_pref := gy, theta := v_pref), and its lookahead sees the agents' *current* states; the single
  layout is correct and its lookahead sees the ORCA-propagated agents.
- `paper`: the state of the paper's Eq. 1 computed correctly in both layouts, agents propagated
  by ORCA in the lookahead, category flag last in the multi layout.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from herdrl.policies.profiles import PROFILES
from herdrl.sim.env import JointState, Lookahead


@dataclass(frozen=True)
class ObservationSpec:
    """How rows are built: profile (authors | paper), multi-robot layout (category columns),
    and whether the category flag is fed to the network (False for the `nocate` ablations)."""

    profile: str = "paper"
    multi: bool = True
    category: bool = True
    holonomic: bool = False  # holonomic robot (the paper's action set): heading feature 0

    def __post_init__(self) -> None:
        if self.profile not in PROFILES:
            raise ValueError(f"unknown profile {self.profile!r}: expected one of {PROFILES}")
        if self.category and not self.multi:
            object.__setattr__(self, "category", False)  # single layout has no category column

    @property
    def dim(self) -> int:
        """Row length D: 13, or 14 with the category flag."""
        return 13 + int(self.category)

    @property
    def shifted_columns(self) -> bool:
        """The authors' multi-robot column-shift bug (reference §8.3)."""
        return self.profile == "authors" and self.multi

    @property
    def propagated_lookahead(self) -> bool:
        """Does the lookahead show the agents' ORCA-propagated next states (reference §7)?"""
        return not (self.profile == "authors" and self.multi)


def joint_rows(robot_pos, robot_vel, robot_theta, robot_goal, robot_radius, robot_v_pref,
               agent_pos, agent_vel, agent_radius, agent_category, multi: bool) -> torch.Tensor:
    """Raw joint rows (..., M, 14 | 16) float32 from float64 arrays.

    robot_pos / robot_vel (..., 2), robot_theta (...,), robot_goal (..., 2) broadcastable to the
    robot's leading shape; agent_pos / agent_vel (..., M, 2) broadcastable; agent_radius and
    agent_category (M,).
    """
    lead = np.broadcast_shapes(np.shape(robot_theta), np.shape(robot_pos)[:-1],
                               np.shape(agent_pos)[:-2])
    num_agents = np.shape(agent_pos)[-2]

    def robot_col(x):  # (...,) -> (..., M)
        return np.broadcast_to(np.asarray(x, dtype=np.float64)[..., None], lead + (num_agents,))

    def agent_col(x):  # (..., M) or (M,)
        return np.broadcast_to(np.asarray(x, dtype=np.float64), lead + (num_agents,))

    goal = np.broadcast_to(robot_goal, lead + (2,))
    robot = [robot_col(robot_pos[..., 0]), robot_col(robot_pos[..., 1]),
             robot_col(robot_vel[..., 0]), robot_col(robot_vel[..., 1]),
             robot_col(np.full(lead, robot_radius))]
    if multi:
        robot.append(robot_col(np.zeros(lead)))  # the robot's own category (0)
    robot += [robot_col(goal[..., 0]), robot_col(goal[..., 1]),
              robot_col(np.full(lead, robot_v_pref)), robot_col(robot_theta)]
    agent = [agent_col(agent_pos[..., 0]), agent_col(agent_pos[..., 1]),
             agent_col(agent_vel[..., 0]), agent_col(agent_vel[..., 1]),
             agent_col(agent_radius)]
    if multi:
        agent.append(agent_col(agent_category))
    return torch.from_numpy(np.stack(robot + agent, axis=-1).astype(np.float32))


def rotate(joint: torch.Tensor, spec: ObservationSpec) -> torch.Tensor:
    """Rotate raw joint rows (..., 14 | 16) into network input rows (..., spec.dim)."""
    s = joint
    a = 10 if spec.multi else 9  # first agent column
    g = 5 if (spec.shifted_columns or not spec.multi) else 6  # goal-x column the code reads
    px, py, vx, vy, r = s[..., 0], s[..., 1], s[..., 2], s[..., 3], s[..., 4]
    gx, gy, v_pref, theta = s[..., g], s[..., g + 1], s[..., g + 2], s[..., g + 3]
    px1, py1, vx1, vy1, r1 = s[..., a], s[..., a + 1], s[..., a + 2], s[..., a + 3], s[..., a + 4]
    dx, dy = gx - px, gy - py
    rot = torch.atan2(gy - py, gx - px)
    cos, sin = torch.cos(rot), torch.sin(rot)
    dg = torch.norm(torch.stack([dx, dy], dim=-1), 2, dim=-1)
    heading = torch.zeros_like(rot) if spec.holonomic else theta - rot  # as CrowdNav's rotate
    cols = [dg, v_pref, heading, r,
            vx * cos + vy * sin, vy * cos - vx * sin,
            (px1 - px) * cos + (py1 - py) * sin, (py1 - py) * cos - (px1 - px) * sin,
            vx1 * cos + vy1 * sin, vy1 * cos - vx1 * sin,
            r1, torch.norm(torch.stack([px - px1, py - py1], dim=-1), 2, dim=-1), r + r1]
    if spec.category:
        cols.append(s[..., a + 5])
    return torch.stack(cols, dim=-1)


def current_rows(state: JointState, spec: ObservationSpec) -> torch.Tensor:
    """Rows of the current joint state (E, M, D): what replay stores (the authors' transform)."""
    joint = joint_rows(state.robot_pos, state.robot_vel, state.robot_theta, state.robot_goal,
                       state.robot_radius, state.robot_v_pref, state.agent_pos, state.agent_vel,
                       state.agent_radius, state.agent_category, spec.multi)
    return rotate(joint, spec)


def lookahead_rows(state: JointState, look: Lookahead, spec: ObservationSpec) -> torch.Tensor:
    """Rows of every candidate next state (E, A, M, D): the robot propagated by each action
    joined with the agents' next states (ORCA-propagated, or current under the authors' multi
    profile)."""
    if spec.propagated_lookahead:
        agent_pos, agent_vel = look.agent_pos, look.agent_vel
    else:
        agent_pos, agent_vel = state.agent_pos, state.agent_vel
    joint = joint_rows(look.robot_pos, look.robot_vel, look.robot_theta,
                       state.robot_goal[:, None, :], state.robot_radius, state.robot_v_pref,
                       agent_pos[:, None], agent_vel[:, None], state.agent_radius,
                       state.agent_category, spec.multi)
    return rotate(joint, spec)
