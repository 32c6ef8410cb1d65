"""Collision, discomfort, goal, timeout and reward of one step: the one home of these rules.

Reference §4. For every environment and every candidate robot velocity at once:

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

Floating-point operations follow the authors' order, so rewards match theirs bit for bit
(compiled with numba, without fast-math: the same IEEE operations numpy did before).
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numba import njit

from herdrl.sim.config import EnvConfig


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


@njit(cache=True)
def _clearance(x1, y1, vx, vy, radius_sum, dt):
    """One agent: min over the segment (x1, y1) -> (x1, y1) + (vx, vy) dt of its distance to
    the origin, minus radius_sum (the authors' `point_to_segment_dist`, in their float order)."""
    x2 = x1 + vx * dt
    y2 = y1 + vy * dt
    px, py = x2 - x1, y2 - y1
    seg2 = px * px + py * py
    u = 0.0
    if seg2 != 0:
        u = min(max(((0.0 - x1) * px + (0.0 - y1) * py) / seg2, 0.0), 1.0)
    cx = x1 + u * px
    cy = y1 + u * py
    return np.sqrt(cx * cx + cy * cy) - radius_sum


@njit(cache=True)
def _segment_clearance(rel_pos, rel_vel, radius_sum, dt, out):
    for r in range(out.shape[0]):
        for k in range(out.shape[1]):
            out[r, k] = _clearance(rel_pos[r, k, 0], rel_pos[r, k, 1], rel_vel[r, k, 0],
                                   rel_vel[r, k, 1], radius_sum[k], dt)


def segment_clearance(rel_pos: np.ndarray, rel_vel: np.ndarray, radius_sum: np.ndarray,
                      dt: float) -> np.ndarray:
    """Closest boundary distance over one step between the robot and each agent.

    rel_pos (..., M, 2): agent minus robot position; rel_vel (..., M, 2): agent minus robot
    velocity; radius_sum (M,) or scalar. Returns (..., M): min over the segment rel_pos ->
    rel_pos + rel_vel dt of its distance to the origin, minus radius_sum.
    """
    shape = np.broadcast_shapes(np.shape(rel_pos), np.shape(rel_vel))
    num_agents = shape[-2]
    pos = np.broadcast_to(np.asarray(rel_pos, np.float64), shape).reshape(-1, num_agents, 2)
    vel = np.broadcast_to(np.asarray(rel_vel, np.float64), shape).reshape(-1, num_agents, 2)
    radius = np.broadcast_to(np.asarray(radius_sum, np.float64), (num_agents,))
    out = np.empty(pos.shape[:2])
    _segment_clearance(pos, vel, np.ascontiguousarray(radius), float(dt), out)
    return out.reshape(shape[:-1])


@njit(cache=True)
def _evaluate(robot_pos, robot_goal, end_pos, robot_vel, agent_pos, agent_vel, radius_sum,
              is_human, time, dt, robot_radius, timeout_time, discomfort_dist, success,
              collision_reward, goal_factor, discomfort_factor,
              reward, status, dmin, discomfort, count, other_min):
    """The rules above for every (environment e, candidate a); writes the outputs (E, A)."""
    num_env, num_cand = end_pos.shape[0], end_pos.shape[1]
    num_agents = agent_pos.shape[1]
    for e in range(num_env):
        px, py = robot_pos[e, 0], robot_pos[e, 1]
        gx, gy = robot_goal[e, 0], robot_goal[e, 1]
        dist_now = np.sqrt((px - gx) ** 2 + (py - gy) ** 2)
        timeout = time[e] >= timeout_time
        for a in range(num_cand):
            # 1-3: clearances; collision with anyone; discomfort from humans only
            collision = False
            human_min, others_min, safety, close = np.inf, np.inf, 0.0, 0
            for k in range(num_agents):
                d = _clearance(agent_pos[e, k, 0] - px, agent_pos[e, k, 1] - py,
                               agent_vel[e, k, 0] - robot_vel[e, a, 0],
                               agent_vel[e, k, 1] - robot_vel[e, a, 1], radius_sum[k], dt)
                collision |= d < 0
                if is_human[k]:
                    human_min = min(human_min, d)
                    if d < discomfort_dist:  # summed in human index order, as the authors do
                        safety += d - discomfort_dist
                        close += 1
                else:
                    others_min = min(others_min, d)
            # 4: progress towards the goal
            dist_end = np.sqrt((end_pos[e, a, 0] - gx) ** 2 + (end_pos[e, a, 1] - gy) ** 2)
            progress = dist_now - dist_end
            # 5: status, by priority
            state = RUNNING
            if dist_end < robot_radius:
                state = REACH_GOAL
            if collision:
                state = COLLISION
            if timeout:
                state = TIMEOUT
            # 6: reward
            terminal = collision_reward if state == COLLISION else (
                success if state == REACH_GOAL else 0.0)
            reward[e, a] = 1.0 * terminal + goal_factor * progress + discomfort_factor * safety
            status[e, a] = state
            dmin[e, a] = human_min
            discomfort[e, a] = state == RUNNING and human_min < discomfort_dist
            count[e, a] = close
            other_min[e, a] = others_min


RUNNING, REACH_GOAL, COLLISION, TIMEOUT = (int(Status.RUNNING), int(Status.REACH_GOAL),
                                           int(Status.COLLISION), int(Status.TIMEOUT))


def evaluate_step(robot_pos: np.ndarray, robot_goal: np.ndarray, end_pos: np.ndarray,
                  robot_vel: np.ndarray, agent_pos: np.ndarray, agent_vel: np.ndarray,
                  agent_radius: np.ndarray, is_human: np.ndarray, time: np.ndarray,
                  cfg: EnvConfig) -> StepOutcome:
    """Apply the rules above (compiled: one pass over environments x candidates x agents).

    robot_pos, robot_goal (E, 2); end_pos, robot_vel (E, A, 2) per candidate (robot_vel may be
    (E, 1, 2), shared); agent_pos and the agents' new ORCA velocities agent_vel (E, M, 2);
    agent_radius (M,); is_human (M,) bool; time (E,) global time before the step.
    """
    rw = cfg.reward
    num_env, num_cand = end_pos.shape[:2]
    shape = (num_env, num_cand)
    reward, dmin, other_min = np.empty(shape), np.empty(shape), np.empty(shape)
    status = np.empty(shape, np.int8)
    discomfort = np.empty(shape, bool)
    count = np.empty(shape, np.int64)
    _evaluate(np.asarray(robot_pos, np.float64), np.asarray(robot_goal, np.float64),
              np.asarray(end_pos, np.float64),
              np.broadcast_to(np.asarray(robot_vel, np.float64), shape + (2,)),
              np.asarray(agent_pos, np.float64), np.asarray(agent_vel, np.float64),
              np.asarray(agent_radius + cfg.robot_radius, np.float64),
              np.asarray(is_human, bool), np.asarray(time, np.float64), float(cfg.dt),
              float(cfg.robot_radius), float(cfg.timeout_time), float(rw.discomfort_dist),
              float(rw.success), float(rw.collision), float(rw.goal_factor),
              float(rw.discomfort_factor), reward, status, dmin, discomfort, count, other_min)
    return StepOutcome(reward=reward, status=status, min_human_dist=dmin, discomfort=discomfort,
                       discomfort_count=count, min_other_dist=other_min, end_pos=end_pos)
