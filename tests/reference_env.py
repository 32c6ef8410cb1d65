"""A deliberately plain, one-environment re-statement of the authors' CrowdSim step (reference §4,
§5), written agent by agent in their loop order with scalar Python floats and the real RVO2
(pyrvo) in a per-agent simulator as CrowdNav builds it. Tests compare `VecCrowdEnv` against it.
It reuses nothing from herdrl except case placement (tested separately against the spec).
"""
from __future__ import annotations

import math

import numpy as np

from herdrl.sim.reward import Status
from herdrl.sim.scenarios import generate_case


def point_to_segment_dist(x1, y1, x2, y2, x3, y3):
    px, py = x2 - x1, y2 - y1
    if px == 0 and py == 0:
        return math.sqrt((x3 - x1) ** 2 + (y3 - y1) ** 2)
    u = ((x3 - x1) * px + (y3 - y1) * py) / (px * px + py * py)
    u = min(max(u, 0.0), 1.0)
    x, y = x1 + u * px, y1 + u * py
    return math.sqrt((x - x3) ** 2 + (y - y3) ** 2)


def orca_action(pyrvo, me, others):
    """CrowdNav ORCA.predict: ego first (radius + 0.01, max speed v_pref), then the observed
    agents (radius + 0.01, max speed 1, preferred velocity 0); one doStep."""
    sim = pyrvo.RVOSimulator(0.25, 10.0, 10, 5.0, 5.0, 0.3, 1.0)
    sim.add_agent((me["px"], me["py"]), 10.0, 10, 5.0, 5.0, me["r"] + 0.01, 1.0,
                  (me["vx"], me["vy"]))
    for o in others:
        sim.add_agent((o["px"], o["py"]), 10.0, 10, 5.0, 5.0, o["r"] + 0.01, 1.0,
                      (o["vx"], o["vy"]))
    gx, gy = me["gx"] - me["px"], me["gy"] - me["py"]
    speed = math.sqrt(gx * gx + gy * gy)
    pref = (gx / speed, gy / speed) if speed > 1 else (gx, gy)
    sim.set_agent_pref_velocity(0, pref)
    for k in range(len(others)):
        sim.set_agent_pref_velocity(k + 1, (0.0, 0.0))
    sim.do_step()
    return sim.get_agent_velocity(0).to_tuple()


class ReferenceCrowdSim:
    def __init__(self, scenario, seed, nonstop=True, cfg=None):
        import pyrvo

        self.pyrvo = pyrvo
        layout, self.rng = generate_case(scenario, seed, cfg)
        self.nonstop = nonstop
        h = layout.scenario.humans

        def mk(k):
            return dict(px=float(layout.start[k, 0]), py=float(layout.start[k, 1]),
                        gx=float(layout.goal[k, 0]), gy=float(layout.goal[k, 1]),
                        vx=0.0, vy=0.0, r=0.3, reach=0)
        self.robot = dict(mk(0), theta=math.pi / 2)
        self.humans = [mk(k) for k in range(1, 1 + h)]
        self.others = [mk(k) for k in range(1 + h, layout.start.shape[0])]
        self.time = 0.0

    def _new_goal(self, human, square):
        rng = self.rng
        if square:
            sign = -1 if rng.random_sample() > 0.5 else 1
        while True:
            if square:
                gx = rng.random_sample() * 10.0 * 0.5 * (-sign)
                gy = (rng.random_sample() - 0.5) * 10.0
            else:
                angle = rng.random_sample() * np.pi * 2
                gxn = (rng.random_sample() - 0.5) * 1.0
                gyn = (rng.random_sample() - 0.5) * 1.0
                gx = 4.0 * np.cos(angle) + gxn
                gy = 4.0 * np.sin(angle) + gyn
            if all(math.sqrt((gx - a["gx"]) ** 2 + (gy - a["gy"]) ** 2) >= 0.3 + a["r"] + 0.2
                   for a in [self.robot] + self.humans):
                human.update(gx=float(gx), gy=float(gy), vx=0.0, vy=0.0)
                return

    def step(self, v, r):
        """One robot decision (one RNG draw) and env step; returns (reward, info, dmin)."""
        self.rng.random_sample()  # the policy's decision draw
        rob = self.robot
        h_act = [orca_action(self.pyrvo, h, [o for o in self.humans if o is not h])
                 for h in self.humans]
        o_act = [orca_action(self.pyrvo, o, self.humans + [x for x in self.others if x is not o]
                             + [rob]) for o in self.others]
        dmin, collision, safety, num = float("inf"), False, 0.0, 0
        for h, (ax, ay) in zip(self.humans, h_act):
            px, py = h["px"] - rob["px"], h["py"] - rob["py"]
            vx = ax - v * np.cos(r + rob["theta"])
            vy = ay - v * np.sin(r + rob["theta"])
            d = point_to_segment_dist(px, py, px + vx * 0.25, py + vy * 0.25, 0, 0) - 0.3 - 0.3
            collision |= d < 0
            dmin = min(dmin, d)
            if d < 0.2:
                safety, num = safety + (d - 0.2), num + 1
        for o, (ax, ay) in zip(self.others, o_act):
            px, py = o["px"] - rob["px"], o["py"] - rob["py"]
            vx = ax - v * np.cos(r + rob["theta"])
            vy = ay - v * np.sin(r + rob["theta"])
            d = point_to_segment_dist(px, py, px + vx * 0.25, py + vy * 0.25, 0, 0) - 0.3 - 0.3
            collision |= d < 0
        theta = rob["theta"] + r
        ex = rob["px"] + np.cos(theta) * v * 0.25
        ey = rob["py"] + np.sin(theta) * v * 0.25
        d_now = math.sqrt((rob["px"] - rob["gx"]) ** 2 + (rob["py"] - rob["gy"]) ** 2)
        d_end = math.sqrt((ex - rob["gx"]) ** 2 + (ey - rob["gy"]) ** 2)
        if self.time >= 29.0:
            info, terminal = "timeout", 0.0
        elif collision:
            info, terminal = "collision", -0.25
        elif d_end < 0.3:
            info, terminal = "success", 0.25
        else:
            info, terminal = ("discomfort" if dmin < 0.2 else "nothing"), 0.0
        reward = 1.0 * terminal + 0.2 * (d_now - d_end) + 1.0 * safety
        rob.update(px=ex, py=ey, theta=(rob["theta"] + r) % (2 * np.pi))
        rob.update(vx=v * np.cos(rob["theta"]), vy=v * np.sin(rob["theta"]))
        square = len(self.humans) > 5
        for i, (h, (ax, ay)) in enumerate(zip(self.humans, h_act)):
            h.update(px=h["px"] + ax * 0.25, py=h["py"] + ay * 0.25, vx=ax, vy=ay)
            if self.nonstop and math.sqrt((h["px"] - h["gx"]) ** 2
                                          + (h["py"] - h["gy"]) ** 2) < 0.3:
                h["reach"] += 1
                if h["reach"] == 2:
                    self._new_goal(h, square and i >= 5)
                    h["reach"] = 0
        for o, (ax, ay) in zip(self.others, o_act):
            o.update(px=o["px"] + ax * 0.25, py=o["py"] + ay * 0.25, vx=ax, vy=ay)
        self.time += 0.25
        return reward, info, dmin, num

    def positions(self):
        agents = [self.robot] + self.humans + self.others
        return np.array([[a["px"], a["py"]] for a in agents])

    def goals(self):
        agents = [self.robot] + self.humans + self.others
        return np.array([[a["gx"], a["gy"]] for a in agents])


# ---------------------------------------------------------------------------------------------
# herdrl.sim.reward.evaluate_step as it was written in numpy (vectorised over environments x
# candidates) before it was compiled: the compiled version must give the same bits.
def segment_clearance_numpy(rel_pos: np.ndarray, rel_vel: np.ndarray, radius_sum: np.ndarray,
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


def evaluate_step_numpy(robot_pos: np.ndarray, robot_goal: np.ndarray, end_pos: np.ndarray,
                  robot_vel: np.ndarray, agent_pos: np.ndarray, agent_vel: np.ndarray,
                  agent_radius: np.ndarray, is_human: np.ndarray, time: np.ndarray,
                  cfg) -> dict:
    """Apply the rules above.

    robot_pos, robot_goal (E, 2); end_pos, robot_vel (E, A, 2) per candidate; agent_pos and the
    agents' new ORCA velocities agent_vel (E, M, 2); agent_radius (M,); is_human (M,) bool;
    time (E,) global time before the step.
    """
    rw = cfg.reward
    num_env, num_cand = end_pos.shape[:2]
    rel_pos = (agent_pos - robot_pos[:, None, :])[:, None]  # (E, 1, M, 2)
    rel_vel = agent_vel[:, None] - robot_vel[:, :, None]  # (E, A, M, 2)
    clearance = segment_clearance_numpy(rel_pos, rel_vel, agent_radius + cfg.robot_radius, cfg.dt)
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
    return dict(reward=reward, status=status, min_human_dist=dmin, discomfort=discomfort,
                discomfort_count=count, min_other_dist=other_min)
