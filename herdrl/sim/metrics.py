"""Per-episode records and the paper's aggregate metrics (reference §11), plus our extra metrics.

`EpisodeRecorder` accumulates step results of a `VecCrowdEnv` without per-environment Python
loops and emits one `EpisodeRecord` per finished episode. `summarize` aggregates records exactly
as the authors' `Explorer.run_k_episodes`:

- success / collision / timeout rate over all episodes;
- nav time = mean time of the successful episodes (time_limit when there are none);
- total reward = sum over episodes of the undiscounted reward (a test timeout has its last
  reward reduced by 0.25, as the authors' test phase does);
- average return = mean over episodes of the mean over t of G_t = sum_k gamma^(dt v_pref k) r_{t+k};
- danger frequency = #Discomfort steps / total_time, total_time = (sum of success and collision
  times + time_limit * #timeouts) / dt (a timeout counts 120 steps although it runs 117);
- min distance in danger = mean of dmin over the Discomfort steps.
Humans only count for discomfort; other robots only for collisions (and our min_other_robot_dist).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np

from herdrl.sim.config import EnvConfig
from herdrl.sim.reward import STATUS_NAMES, Status

GAMMA = 0.9  # the authors' discount; applied per step as gamma ** (dt * v_pref)
TEST_TIMEOUT_PENALTY = 0.25  # subtracted from a test timeout's last reward (logged returns only)


@dataclass(frozen=True)
class EpisodeRecord:
    """One finished episode. Times in s, distances in m (clearances between boundaries)."""

    case: int
    seed: int
    status: str  # success | collision | timeout
    steps: int
    nav_time: float
    total_reward: float
    discounted_return: float
    average_return: float
    discomfort_steps: int
    discomfort_count: int
    danger_dist_sum: float  # sum of dmin over the Discomfort steps
    min_separation: float  # min over all steps of the clearance to the nearest human
    min_other_robot_dist: float  # same for other robots (+inf without any)
    path_length: float
    heading_change: float  # sum of |wrapped heading change| per step, rad
    mean_abs_accel: float  # mean |dv/dt| of the robot, m/s^2 (v = 0 before the first step)
    mean_abs_jerk: float  # mean |da/dt|, m/s^3

    @classmethod
    def columns(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    def as_row(self) -> dict:
        return asdict(self)


def discounted_returns(rewards: np.ndarray, factor: float) -> np.ndarray:
    """G_t = sum_k factor^k r_{t+k} for a 1-D reward sequence."""
    out = np.empty_like(rewards)
    acc = 0.0
    for t in range(rewards.shape[0] - 1, -1, -1):
        acc = rewards[t] + factor * acc
        out[t] = acc
    return out


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles (rad) wrapped into [-pi, pi)."""
    return (angle + np.pi) % (2 * np.pi) - np.pi


class EpisodeRecorder:
    """Running per-environment accumulators; arrays shaped (E,) or (E, max_steps)."""

    def __init__(self, num_envs: int, config: EnvConfig | None = None, gamma: float = GAMMA,
                 test_phase: bool = True):
        self.cfg = config or EnvConfig()
        self.factor = gamma ** (self.cfg.dt * self.cfg.robot_v_pref)
        self.test_phase = test_phase
        E, T = num_envs, self.cfg.max_steps + 1
        self.rewards = np.zeros((E, T))
        self.case = np.full(E, -1, dtype=np.int64)
        self.seed = np.full(E, -1, dtype=np.int64)
        self.recording = np.zeros(E, dtype=bool)
        self._zero = dict(steps=np.int64, disc_steps=np.int64, disc_count=np.int64,
                          danger_sum=float, path=float, heading=float, acc_sum=float,
                          jerk_sum=float)
        for name, dtype in self._zero.items():
            setattr(self, name, np.zeros(E, dtype=dtype))
        self.min_sep = np.full(E, np.inf)
        self.min_other = np.full(E, np.inf)
        self.last_pos = np.zeros((E, 2))
        self.last_vel = np.zeros((E, 2))
        self.last_acc = np.zeros((E, 2))
        self.last_theta = np.zeros(E)

    def start(self, env_ids, case_ids, seeds, robot_pos: np.ndarray, robot_theta: np.ndarray):
        """Begin recording new episodes in env_ids; robot_pos (E, 2) / theta (E,) of all envs."""
        env_ids = np.atleast_1d(env_ids)
        self.case[env_ids] = case_ids
        self.seed[env_ids] = seeds
        self.recording[env_ids] = True
        self.rewards[env_ids] = 0.0
        for name in self._zero:
            getattr(self, name)[env_ids] = 0
        self.min_sep[env_ids] = np.inf
        self.min_other[env_ids] = np.inf
        self.last_pos[env_ids] = robot_pos[env_ids]
        self.last_vel[env_ids] = 0.0
        self.last_acc[env_ids] = 0.0
        self.last_theta[env_ids] = robot_theta[env_ids]

    def add_step(self, res) -> list[tuple[int, EpisodeRecord]]:
        """Add one `StepResult`; return (env id, record) of the episodes it finished."""
        a = res.active & self.recording
        dt = self.cfg.dt
        t = self.steps[a]
        self.rewards[a, t] = res.reward[a]
        self.steps[a] += 1
        self.disc_steps[a] += res.discomfort[a]
        self.disc_count[a] += res.discomfort_count[a]
        self.danger_sum[a] += np.where(res.discomfort[a], res.min_human_dist[a], 0.0)
        self.min_sep[a] = np.minimum(self.min_sep[a], res.min_human_dist[a])
        self.min_other[a] = np.minimum(self.min_other[a], res.min_other_dist[a])
        self.path[a] += np.linalg.norm(res.robot_pos[a] - self.last_pos[a], axis=-1)
        self.heading[a] += np.abs(wrap_angle(res.robot_theta[a] - self.last_theta[a]))
        acc = (res.robot_vel[a] - self.last_vel[a]) / dt
        self.acc_sum[a] += np.linalg.norm(acc, axis=-1)
        # jerk needs two accelerations: from the second step on
        jerk = np.where((t >= 1)[:, None], (acc - self.last_acc[a]) / dt, 0.0)
        self.jerk_sum[a] += np.linalg.norm(jerk, axis=-1)
        self.last_pos[a] = res.robot_pos[a]
        self.last_vel[a] = res.robot_vel[a]
        self.last_acc[a] = acc
        self.last_theta[a] = res.robot_theta[a]
        finished = np.flatnonzero(a & (res.status != Status.RUNNING))
        records = [(int(e), self._finish(e, int(res.status[e]))) for e in finished]
        self.recording[finished] = False
        return records

    def _finish(self, e: int, status: int) -> EpisodeRecord:
        steps = int(self.steps[e])
        rewards = self.rewards[e, :steps].copy()
        if self.test_phase and status == Status.TIMEOUT:
            rewards[-1] -= TEST_TIMEOUT_PENALTY
        returns = discounted_returns(rewards, self.factor)
        return EpisodeRecord(
            case=int(self.case[e]), seed=int(self.seed[e]), status=STATUS_NAMES[Status(status)],
            steps=steps, nav_time=steps * self.cfg.dt, total_reward=float(rewards.sum()),
            discounted_return=float(returns[0]), average_return=float(returns.mean()),
            discomfort_steps=int(self.disc_steps[e]), discomfort_count=int(self.disc_count[e]),
            danger_dist_sum=float(self.danger_sum[e]), min_separation=float(self.min_sep[e]),
            min_other_robot_dist=float(self.min_other[e]), path_length=float(self.path[e]),
            heading_change=float(self.heading[e]),
            mean_abs_accel=float(self.acc_sum[e] / steps),
            mean_abs_jerk=float(self.jerk_sum[e] / max(steps - 1, 1)))

    def _state_arrays(self) -> tuple[str, ...]:
        return ("rewards", "case", "seed", "recording", *self._zero, "min_sep", "min_other",
                "last_pos", "last_vel", "last_acc", "last_theta")

    def state_dict(self) -> dict:
        """The running accumulators as plain data (copies of its arrays, by name): what a
        trainer's last.pt keeps of the episodes in progress. The settings it was built with
        (config, gamma, test_phase) are not in it: load it into a recorder built the same way."""
        return {name: getattr(self, name).copy() for name in self._state_arrays()}

    def load_state_dict(self, state: dict) -> None:
        """Continue recording from `state_dict()`'s result (numpy arrays or CPU tensors)."""
        for name in self._state_arrays():
            if name not in state:
                raise ValueError(f"EpisodeRecorder state lacks '{name}'")
            value, current = np.asarray(state[name]), getattr(self, name)
            if value.shape != current.shape:
                raise ValueError(f"EpisodeRecorder state '{name}' has shape {value.shape}, but "
                                 f"this recorder has {current.shape}")
            current[...] = value


def summarize(records: list[EpisodeRecord], config: EnvConfig | None = None) -> dict:
    """Aggregate metrics of reference §11 (keys named as in the paper's tables) plus extras."""
    cfg = config or EnvConfig()
    if not records:
        raise ValueError("summarize needs at least one episode record")
    status = np.array([r.status for r in records])
    times = np.array([r.nav_time for r in records])
    k = len(records)
    ok, coll, tout = status == "success", status == "collision", status == "timeout"
    disc_steps = sum(r.discomfort_steps for r in records)
    total_time = (times[ok].sum() + times[coll].sum() + cfg.time_limit * tout.sum()) / cfg.dt

    def mean_of(name: str, mask=None) -> float:
        vals = np.array([getattr(r, name) for r in records], dtype=float)
        vals = vals if mask is None else vals[mask]
        vals = vals[np.isfinite(vals)]
        return float(vals.mean()) if vals.size else float("nan")

    return {
        "episodes": k,
        "success_rate": float(ok.mean()),
        "collision_rate": float(coll.mean()),
        "timeout_rate": float(tout.mean()),
        "nav_time": float(times[ok].mean()) if ok.any() else cfg.time_limit,
        "total_reward": float(sum(r.total_reward for r in records)),
        "average_return": mean_of("average_return"),
        "discounted_return": mean_of("discounted_return"),
        "danger_frequency": float(disc_steps / total_time),
        "min_dist_in_danger": (float(sum(r.danger_dist_sum for r in records) / disc_steps)
                               if disc_steps else float("nan")),
        "discomfort_steps": int(disc_steps),
        "discomfort_count": int(sum(r.discomfort_count for r in records)),
        "steps": int(sum(r.steps for r in records)),
        "min_separation": mean_of("min_separation"),
        "min_other_robot_dist": mean_of("min_other_robot_dist"),
        "path_length_success": mean_of("path_length", ok),
        "heading_change_success": mean_of("heading_change", ok),
        "mean_abs_accel": mean_of("mean_abs_accel"),
        "mean_abs_jerk": mean_of("mean_abs_jerk"),
    }
