"""Collision, discomfort, goal, timeout and reward of one step: the one home of these rules.

Spec §1.4. For every environment and every candidate robot velocity at once:

1. each agent k moves with its ORCA velocity a_k and the robot with candidate velocity u; in the
   robot's frame agent k travels the segment p_k -> p_k + (a_k - u) dt, and its clearance is
   d_k = dist(segment, robot centre) - r_k - r_robot;
2. collision if any d_k < 0 (humans and other robots);
3. discomfort from humans only: dmin = min_k d_k, safety = sum over humans with d_k < 0.2 of
   (d_k - 0.2), num_discomfort = how many such humans (colliding ones included);
4. progress = |p - g| - |p_end - g|; reaching the goal if |p_end - g| < r_robot;
5. status priority: Timeout (time before the step >= time_limit - 1) > Collision > ReachGoal;
   a running step with dmin < 0.2 is a Discomfort step;
6. reward = terminal (+0.25 goal / -0.25 collision / 0 timeout) + 0.2 progress + 1.0 safety.

Floating-point operations follow the authors' order, so rewards match theirs bit for bit.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from herdrl.config import EnvConfig


class Status(IntEnum):
    """Episode status after a step (int8 arrays hold these values)."""

    RUNNING = 0
    REACH_GOAL = 1
    COLLISION = 2
    TIMEOUT = 3


STATUS_NAMES = {Status.RUNNING: "running", Status.REACH_GOAL: "success",
                Status.COLLISION: "collision", Status.TIMEOUT: "timeout"}


@dataclass(frozen=True)
class StepOutcome:
    """Outcome of a step for every (environment, candidate); all arrays shaped (E, A).

    min_human_dist is dmin (+inf without humans); discomfort is True for a running step with
    dmin < discomfort_dist (the authors' Discomfort info); discomfort_count counts the humans
    within discomfort_dist; min_other_dist is the clearance to the closest other robot.
    """

    reward: np.ndarray
    status: np.ndarray
    min_human_dist: np.ndarray
    discomfort: np.ndarray
    discomfort_count: np.ndarray
    min_other_dist: np.ndarray
    end_pos: np.ndarray  # (E, A, 2) robot position after the step


def segment_clearance(rel_pos: np.ndarray, rel_vel: np.ndarray, radius_sum: np.ndarray,
                      dt: float) -> np.ndarray:
    """Closest boundary distance over one step between the robot and each agent.

    rel_pos (..., M, 2): agent minus robot position; rel_vel (..., M, 2): agent minus robot
    velocity; radius_sum (M,). Returns (..., M): min over the segment rel_pos -> rel_pos +
    rel_vel dt of its distance to the origin, minus radius_sum (`point_to_segment_dist`).
    """
    x1, y1 = rel_pos[..., 0], rel_pos[..., 1]
    x2 = x1 + rel_vel[..., 0] * dt
    y2 = y1 + rel_vel[..., 1] * dt
    px, py = x2 - x1, y2 - y1
    seg2 = px * px + py * py
    still = seg2 == 0
    with np.errstate(invalid="ignore", divide="ignore"):
        u = ((0.0 - x1) * px + (0.0 - y1) * py) / seg2
    u = np.clip(np.where(still, 0.0, u), 0.0, 1.0)
    cx = x1 + u * px
    cy = y1 + u * py
    return np.sqrt(cx * cx + cy * cy) - radius_sum


def evaluate_step(robot_pos: np.ndarray, robot_goal: np.ndarray, end_pos: np.ndarray,
                  robot_vel: np.ndarray, agent_pos: np.ndarray, agent_vel: np.ndarray,
                  agent_radius: np.ndarray, is_human: np.ndarray, time: np.ndarray,
                  cfg: EnvConfig) -> StepOutcome:
    """Apply the rules above.

    robot_pos, robot_goal (E, 2); end_pos, robot_vel (E, A, 2) per candidate; agent_pos and the
    agents' new ORCA velocities agent_vel (E, M, 2); agent_radius (M,); is_human (M,) bool;
    time (E,) global time before the step.
    """
    rw = cfg.reward
    num_env, num_cand = end_pos.shape[:2]
    rel_pos = (agent_pos - robot_pos[:, None, :])[:, None]  # (E, 1, M, 2)
    rel_vel = agent_vel[:, None] - robot_vel[:, :, None]  # (E, A, M, 2)
    clearance = segment_clearance(rel_pos, rel_vel, agent_radius + cfg.robot_radius, cfg.dt)
    collision = (clearance < 0).any(axis=-1)

    inf = np.full((num_env, num_cand), np.inf)
    human_d = clearance[..., is_human]
    other_d = clearance[..., ~is_human]
    dmin = human_d.min(axis=-1) if human_d.shape[-1] else inf
    other_min = other_d.min(axis=-1) if other_d.shape[-1] else inf
    close = human_d < rw.discomfort_dist
    if human_d.shape[-1]:
        # sequential sum in human index order, as the authors' loop adds them
        safety = np.cumsum(np.where(close, human_d - rw.discomfort_dist, 0.0), axis=-1)[..., -1]
    else:
        safety = np.zeros((num_env, num_cand))
    count = close.sum(axis=-1)

    to_goal_now = robot_pos - robot_goal
    dist_now = np.sqrt(to_goal_now[:, 0] ** 2 + to_goal_now[:, 1] ** 2)[:, None]
    to_goal_end = end_pos - robot_goal[:, None, :]
    dist_end = np.sqrt(to_goal_end[..., 0] ** 2 + to_goal_end[..., 1] ** 2)
    progress = dist_now - dist_end
    reaching = dist_end < cfg.robot_radius

    timeout = (time >= cfg.timeout_time)[:, None] & np.ones((1, num_cand), dtype=bool)
    status = np.full((num_env, num_cand), Status.RUNNING, dtype=np.int8)
    status[reaching] = Status.REACH_GOAL
    status[collision] = Status.COLLISION
    status[timeout] = Status.TIMEOUT
    terminal = np.where(status == Status.COLLISION, rw.collision,
                        np.where(status == Status.REACH_GOAL, rw.success, 0.0))
    reward = 1.0 * terminal + rw.goal_factor * progress + rw.discomfort_factor * safety
    discomfort = (status == Status.RUNNING) & (dmin < rw.discomfort_dist)
    return StepOutcome(reward=reward, status=status, min_human_dist=dmin, discomfort=discomfort,
                       discomfort_count=count, min_other_dist=other_min, end_pos=end_pos)
