"""Vectorised CrowdNav-style circle-crossing environment (reference §1-§5).

`VecCrowdEnv` holds `num_envs` environments as arrays shaped (num_envs, num_agents, ...), agent
order robot (index 0), humans, other robots. Per step (reference §4):

1. one U[0,1) draw from each environment's private RandomState (the authors' policy draws once
   per decision from the shared global stream; keeping it keeps the non-stop goal draws aligned);
2. ORCA velocities for every human and other robot from the pre-step state, once for all
   (humans see only humans; other robots see everyone, the center robot included);
3. collision / discomfort / goal / timeout and the reward (`herdrl.sim.reward.evaluate_step`);
4. the robot moves (unicycle: theta <- (theta + r) mod 2 pi, then v along theta), humans and
   other robots move holonomically; in "new-goal" mode humans that reached their goal twice get
   a new one (reference §5).

`lookahead()` gives the outcome of every candidate action of every environment without a step:
the agents' ORCA actions do not depend on the robot's candidate (nobody sees the robot's next
move), so this is exactly the authors' 81 `onestep_lookahead` calls.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from herdrl.sim import orca
from herdrl.sim.actions import ActionSet, authors_action_set
from herdrl.sim.config import EnvConfig, Scenario
from herdrl.sim.reward import Status, StepOutcome, evaluate_step
from herdrl.sim.scenarios import (
    case_seed,
    generate_case,
    regenerate_goal,
    uses_square_rule,
)


def orca_params(cfg: EnvConfig) -> orca.OrcaParams:
    """The ORCA parameters of every agent (reference §3)."""
    return orca.OrcaParams(time_step=cfg.dt, neighbor_dist=cfg.orca_neighbor_dist,
                           max_neighbors=cfg.orca_max_neighbors,
                           time_horizon=cfg.orca_time_horizon)


def preferred_velocity(to_goal: np.ndarray) -> np.ndarray:
    """CrowdNav's ORCA preferred velocity: the vector to the goal (..., 2), scaled to unit
    length when longer than 1 m (not scaled by v_pref; RVO2 then clips to the max speed)."""
    dist = np.sqrt(to_goal[..., 0] ** 2 + to_goal[..., 1] ** 2)[..., None]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(dist > 1.0, to_goal / dist, to_goal)


@dataclass(frozen=True)
class JointState:
    """What a policy observes (full observability, reference §2.2). Copies, never views.

    robot_*: (E, 2) or (E,); agent_pos / agent_vel (E, M, 2) with M = humans + other robots in
    that order; agent_radius (M,); agent_category (M,) 1 = human, 0 = other robot.
    """

    robot_pos: np.ndarray
    robot_vel: np.ndarray
    robot_theta: np.ndarray
    robot_goal: np.ndarray
    robot_radius: float
    robot_v_pref: float
    agent_pos: np.ndarray
    agent_vel: np.ndarray
    agent_radius: np.ndarray
    agent_category: np.ndarray


@dataclass(frozen=True)
class Lookahead:
    """One-step lookahead for every candidate action: `outcome` arrays are (E, A).

    robot_pos / robot_vel (E, A, 2) and robot_theta (E, A, unwrapped theta + r, as the authors'
    `propagate`) are the robot's next state per action; agent_pos / agent_vel (E, M, 2) are the
    agents' ORCA-propagated next states, the same for every action.
    """

    outcome: StepOutcome
    robot_pos: np.ndarray
    robot_vel: np.ndarray
    robot_theta: np.ndarray
    agent_pos: np.ndarray
    agent_vel: np.ndarray


@dataclass(frozen=True)
class StepResult:
    """Result of `step`, all (E,). `active` marks the environments that stepped (finished ones
    are frozen until reset). The robot_* fields are the state right after this step, before any
    auto-reset. terminated = goal or collision; truncated = timeout (Gymnasium's convention)."""

    active: np.ndarray
    reward: np.ndarray
    status: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    discomfort: np.ndarray
    discomfort_count: np.ndarray
    min_human_dist: np.ndarray
    min_other_dist: np.ndarray
    robot_pos: np.ndarray
    robot_vel: np.ndarray
    robot_theta: np.ndarray
    time: np.ndarray
    reset_envs: np.ndarray  # envs that were auto-reset after this step


class VecCrowdEnv:
    """`num_envs` circle-crossing environments stepped together.

    reset(case_ids=..., phase="test") or reset(seeds=...) starts episodes; step(actions) takes
    integer action ids (E,) into `action_set`, or float robot velocities (E, 2) (holonomic
    commands, used by the ORCA robot). With autoreset=True, finished environments restart at
    once on the next training case (phase "train", seeds 100000 + e).
    """

    def __init__(self, num_envs: int, scenario: Scenario | str, config: EnvConfig | None = None,
                 *, orca_backend: str = "numba", action_set: ActionSet | None = None,
                 autoreset: bool = False, decision_draw: bool = True):
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if orca_backend not in ("numba", "rvo2"):
            raise ValueError(f"orca_backend must be 'numba' or 'rvo2', got {orca_backend!r}")
        self.num_envs = int(num_envs)
        self.scenario = Scenario.parse(scenario)
        self.config = config or EnvConfig()
        self.orca_backend = orca_backend
        self.action_set = action_set or authors_action_set(self.config.robot_v_pref)
        self.autoreset = autoreset
        self.decision_draw = decision_draw
        cfg, sc = self.config, self.scenario
        E, N, H = self.num_envs, sc.num_agents, sc.humans
        self.num_agents = N
        self.radius = np.array([cfg.robot_radius] + [cfg.human_radius] * H
                               + [cfg.other_robot_radius] * sc.other_robots)
        self.v_pref = np.array([cfg.robot_v_pref] + [cfg.human_v_pref] * H
                               + [cfg.other_robot_v_pref] * sc.other_robots)
        self.is_human = np.zeros(N, dtype=bool)
        self.is_human[1:1 + H] = True
        self.square_human = uses_square_rule(H)
        self.visible = self._visibility()
        self.pos = np.zeros((E, N, 2))
        self.vel = np.zeros((E, N, 2))
        self.goal = np.zeros((E, N, 2))
        self.theta = np.zeros(E)
        self.time = np.zeros(E)
        self.steps = np.zeros(E, dtype=np.int64)
        self.done = np.ones(E, dtype=bool)
        self.reach_count = np.zeros((E, H), dtype=np.int64)
        self.seeds = np.full(E, -1, dtype=np.int64)
        self.rngs: list[np.random.RandomState | None] = [None] * E
        self._next_train_case = 0
        self._agent_action_cache: np.ndarray | None = None

    # ------------------------------------------------------------------ setup
    def _visibility(self) -> np.ndarray:
        """(N, N) bool, row i = agents that agent i's ORCA takes into account (reference §2.2)."""
        N, H = self.num_agents, self.scenario.humans
        vis = np.ones((N, N), dtype=bool)
        humans = slice(1, 1 + H)
        vis[humans, :] = False
        vis[humans, humans] = True  # humans react to humans only
        np.fill_diagonal(vis, False)
        return vis

    def reset(self, case_ids=None, *, seeds=None, phase: str = "test", env_ids=None) -> JointState:
        """Start new episodes in `env_ids` (default: all) from case ids of `phase` or seeds."""
        env_ids = np.arange(self.num_envs) if env_ids is None else np.atleast_1d(env_ids)
        if (case_ids is None) == (seeds is None):
            raise ValueError("reset needs exactly one of case_ids or seeds")
        if seeds is None:
            seeds = [case_seed(phase, c) for c in np.atleast_1d(case_ids)]
        seeds = np.atleast_1d(np.asarray(seeds, dtype=np.int64))
        if seeds.shape != env_ids.shape:
            raise ValueError(f"got {seeds.size} cases/seeds for {env_ids.size} environments")
        r = self.config.circle_radius
        for e, seed in zip(env_ids, seeds):
            layout, rng = generate_case(self.scenario, int(seed), self.config)
            self.pos[e] = layout.start
            self.goal[e] = layout.goal
            self.rngs[e] = rng
            self.seeds[e] = seed
        self.goal[env_ids, 0] = (0.0, r)
        self.vel[env_ids] = 0.0
        self.theta[env_ids] = np.pi / 2
        self.time[env_ids] = 0.0
        self.steps[env_ids] = 0
        self.reach_count[env_ids] = 0
        self.done[env_ids] = False
        self._agent_action_cache = None
        return self.observe()

    # ------------------------------------------------------------------ queries
    def observe(self) -> JointState:
        """Copy of the current joint state of all environments."""
        cfg = self.config
        return JointState(robot_pos=self.pos[:, 0].copy(), robot_vel=self.vel[:, 0].copy(),
                          robot_theta=self.theta.copy(), robot_goal=self.goal[:, 0].copy(),
                          robot_radius=cfg.robot_radius, robot_v_pref=cfg.robot_v_pref,
                          agent_pos=self.pos[:, 1:].copy(), agent_vel=self.vel[:, 1:].copy(),
                          agent_radius=self.radius[1:].copy(),
                          agent_category=self.is_human[1:].astype(np.float64))

    def agent_actions(self) -> np.ndarray:
        """(E, M, 2) ORCA velocities the humans and other robots take in the next step."""
        if self._agent_action_cache is None:
            cfg = self.config
            pref = preferred_velocity(self.goal - self.pos)
            pref[:, 0] = 0.0  # the robot's own ORCA answer is not used
            radii = np.broadcast_to(self.radius + cfg.orca_radius_margin, self.pos.shape[:2])
            speeds = np.broadcast_to(self.v_pref, self.pos.shape[:2])
            visible = np.broadcast_to(self.visible, (self.num_envs,) + self.visible.shape)
            new_vel = orca.compute_velocities(self.pos, self.vel, radii, speeds, pref,
                                              visible=visible, params=orca_params(cfg),
                                              backend=self.orca_backend)
            self._agent_action_cache = new_vel[:, 1:]
        return self._agent_action_cache

    def _robot_candidates(self, speed: np.ndarray, rotation: np.ndarray, per_env: bool):
        """Velocity used for collisions, end position and heading (unicycle: unwrapped
        theta + r; holonomic: the velocity's direction), in the authors' float order.
        per_env=False: candidates (A,) shared by all envs -> (E, A, 2) / (E, A);
        per_env=True: one action per env (E,) -> (E, 2) / (E,)."""
        dt = self.config.dt
        theta = self.theta if per_env else self.theta[:, None]
        px, py = (self.pos[:, 0, 0], self.pos[:, 0, 1]) if per_env else \
            (self.pos[:, 0, None, 0], self.pos[:, 0, None, 1])
        if self.action_set.holonomic:
            heading = np.broadcast_to(rotation, np.broadcast_shapes(theta.shape, rotation.shape))
            cos, sin = np.cos(heading), np.sin(heading)
            vel = np.stack([speed * cos, speed * sin], axis=-1)
            end = np.stack([px + vel[..., 0] * dt, py + vel[..., 1] * dt], axis=-1)
            heading = np.where(speed > 0, heading, theta)
        else:
            heading = theta + rotation
            cos, sin = np.cos(heading), np.sin(heading)
            vel = np.stack([speed * cos, speed * sin], axis=-1)
            end = np.stack([px + cos * speed * dt, py + sin * speed * dt], axis=-1)
        return vel, end, heading

    def _outcome(self, robot_vel: np.ndarray, end: np.ndarray) -> StepOutcome:
        return evaluate_step(self.pos[:, 0], self.goal[:, 0], end, robot_vel, self.pos[:, 1:],
                             self.agent_actions(), self.radius[1:], self.is_human[1:],
                             self.time, self.config)

    def lookahead(self) -> Lookahead:
        """Outcome and next robot state of every action of `action_set` in every environment."""
        acts = self.action_set
        vel, end, heading = self._robot_candidates(acts.speed, acts.rotation, per_env=False)
        agent_vel = self.agent_actions()
        return Lookahead(outcome=self._outcome(vel, end), robot_pos=end, robot_vel=vel,
                         robot_theta=heading,
                         agent_pos=self.pos[:, 1:] + agent_vel * self.config.dt,
                         agent_vel=agent_vel.copy())

    # ------------------------------------------------------------------ dynamics
    def step(self, actions) -> StepResult:
        """Advance every unfinished environment by one step (see module docstring)."""
        actions = np.asarray(actions)
        E, dt = self.num_envs, self.config.dt
        if np.issubdtype(actions.dtype, np.integer):
            if actions.shape != (E,):
                raise ValueError(f"action ids must have shape ({E},), got {actions.shape}")
            ids = self.action_set.check_ids(actions)
            speed, rotation = self.action_set.speed[ids], self.action_set.rotation[ids]
            robot_vel, end, heading = self._robot_candidates(speed, rotation, per_env=True)
            if self.action_set.holonomic:
                new_theta, new_vel = heading, robot_vel
            else:
                new_theta = np.mod(heading, 2 * np.pi)
                new_vel = np.stack([speed * np.cos(new_theta), speed * np.sin(new_theta)],
                                   axis=-1)
        elif actions.shape == (E, 2) and np.issubdtype(actions.dtype, np.floating):
            if not np.isfinite(actions).all():
                raise ValueError("robot velocity commands must be finite")
            robot_vel = actions.astype(np.float64)
            end = self.pos[:, 0] + robot_vel * dt
            moving = (robot_vel != 0).any(axis=-1)
            new_theta = np.where(moving, np.arctan2(robot_vel[:, 1], robot_vel[:, 0]), self.theta)
            new_vel = robot_vel
        else:
            raise ValueError(f"actions must be integer ids of shape ({E},) or float velocities "
                             f"of shape ({E}, 2), got dtype {actions.dtype} shape {actions.shape}")

        active = ~self.done
        if self.decision_draw:
            for e in np.flatnonzero(active):
                self.rngs[e].random_sample()
        out = self._outcome(robot_vel[:, None], end[:, None])
        agent_vel = self.agent_actions()
        a = active
        self.pos[a, 0] = end[a]
        self.vel[a, 0] = new_vel[a]
        self.theta[a] = new_theta[a]
        self.pos[a, 1:] += agent_vel[a] * dt
        self.vel[a, 1:] = agent_vel[a]
        self.time[a] += dt
        self.steps[a] += 1
        if self.config.humans_after_goal == "new-goal":
            self._renew_goals(active)
        status = np.where(active, out.status[:, 0], Status.RUNNING).astype(np.int8)
        self.done |= status != Status.RUNNING
        self._agent_action_cache = None
        result = StepResult(
            active=active, reward=np.where(active, out.reward[:, 0], 0.0), status=status,
            terminated=(status == Status.REACH_GOAL) | (status == Status.COLLISION),
            truncated=status == Status.TIMEOUT, discomfort=active & out.discomfort[:, 0],
            discomfort_count=np.where(active, out.discomfort_count[:, 0], 0),
            min_human_dist=out.min_human_dist[:, 0], min_other_dist=out.min_other_dist[:, 0],
            robot_pos=self.pos[:, 0].copy(), robot_vel=self.vel[:, 0].copy(),
            robot_theta=self.theta.copy(), time=self.time.copy(),
            reset_envs=np.flatnonzero(self.done) if self.autoreset else np.zeros(0, np.int64))
        if self.autoreset and result.reset_envs.size:
            n = result.reset_envs.size
            cases = np.arange(self._next_train_case, self._next_train_case + n)
            self._next_train_case += n
            self.reset(cases, phase="train", env_ids=result.reset_envs)
        return result

    def _renew_goals(self, active: np.ndarray) -> None:
        """Non-stop humans (reference §5): a human whose centre has been within its radius of its
        goal on two steps gets a new goal, velocity 0, and its counter restarts."""
        H = self.scenario.humans
        humans = slice(1, 1 + H)
        gap = self.pos[:, humans] - self.goal[:, humans]
        inside = np.sqrt(gap[..., 0] ** 2 + gap[..., 1] ** 2) < self.radius[humans]
        self.reach_count += inside & active[:, None]
        renew = self.reach_count == 2
        for e, i in zip(*np.nonzero(renew)):  # index order within each environment
            idx = 1 + i
            goals = self.goal[e, :1 + H]
            new = regenerate_goal(self.rngs[e], self.config, bool(self.square_human[i]),
                                  self.radius[idx], goals, self.radius[:1 + H])
            self.goal[e, idx] = new
            self.vel[e, idx] = 0.0
            self.reach_count[e, i] = 0

    # ------------------------------------------------------------------ checkpoints
    STATE_ARRAYS = ("pos", "vel", "goal", "theta", "time", "steps", "done", "reach_count",
                    "seeds")

    def state_dict(self) -> dict:
        """What changes while the environments run, as plain data (a trainer's last.pt keeps
        it): copies of the STATE_ARRAYS, each environment's RandomState as a dict (key, pos,
        has_gauss, cached_gaussian; None before its first reset) and the next autoreset case.
        What built the environments (scenario, config, action set) is not in it: load it into
        environments built the same way. The ORCA cache is left out (a function of the rest)."""
        rngs = []
        for rng in self.rngs:
            if rng is None:
                rngs.append(None)
                continue
            _, key, pos, has_gauss, cached = rng.get_state()
            rngs.append({"key": key.copy(), "pos": int(pos), "has_gauss": int(has_gauss),
                         "cached_gaussian": float(cached)})
        return {**{name: getattr(self, name).copy() for name in self.STATE_ARRAYS},
                "rngs": rngs, "next_train_case": int(self._next_train_case)}

    def load_state_dict(self, state: dict) -> None:
        """Continue from `state_dict()`'s result (arrays may be numpy arrays or CPU tensors):
        the next steps draw and move exactly as those of the environments it came from."""
        missing = [k for k in (*self.STATE_ARRAYS, "rngs", "next_train_case") if k not in state]
        if missing:
            raise ValueError(f"VecCrowdEnv state lacks {', '.join(missing)}")
        for name in self.STATE_ARRAYS:
            value, current = np.asarray(state[name]), getattr(self, name)
            if value.shape != current.shape:
                raise ValueError(f"VecCrowdEnv state '{name}' has shape {value.shape}, but these "
                                 f"{self.num_envs} {self.scenario} environments have "
                                 f"{current.shape}")
            current[...] = value
        if len(state["rngs"]) != self.num_envs:
            raise ValueError(f"VecCrowdEnv state holds {len(state['rngs'])} random states for "
                             f"{self.num_envs} environments")
        self.rngs = [None if s is None else _random_state(s) for s in state["rngs"]]
        self._next_train_case = int(state["next_train_case"])
        self._agent_action_cache = None


def _random_state(state: dict) -> np.random.RandomState:
    """A RandomState in the state VecCrowdEnv.state_dict recorded."""
    rng = np.random.RandomState()
    rng.set_state(("MT19937", np.asarray(state["key"]).astype(np.uint32), int(state["pos"]),
                   int(state["has_gauss"]), float(state["cached_gaussian"])))
    return rng
