"""Test, validation and training cases, generated exactly as the authors' benchmark does.

Reference §1: case c of a phase re-seeds the legacy MT19937 stream with `base + c` and then places,
in order, every human (circle crossing; humans with index >= 5 use the square rule when there are
more than 5) and then every other robot (circle crossing), by rejection sampling. We use a private
`numpy.random.RandomState` per case instead of the global RNG; the environment keeps consuming the
same stream during the episode (one draw per robot decision, then the non-stop goal draws), so
episodes can match the authors' case by case.

Seeds (documented in README): test c -> 2100 + c, validation c -> 10 + c (both the authors'),
training e -> 100000 + e (ours; disjoint from every validation and test seed).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from herdrl.sim.config import (
    CASE_CAPACITY,
    TEST_SEED_BASE,
    TRAIN_CASE_CAPACITY,
    TRAIN_SEED_BASE,
    VAL_SEED_BASE,
    EnvConfig,
    Scenario,
)

Phase = Literal["train", "val", "test"]
PHASES: tuple[str, ...] = ("train", "val", "test")
_SEED_BASE = {"train": TRAIN_SEED_BASE, "val": VAL_SEED_BASE, "test": TEST_SEED_BASE}
_CAPACITY = {"train": TRAIN_CASE_CAPACITY, **CASE_CAPACITY}
SQUARE_RULE_FIRST_INDEX = 5  # humans with index >= 5 use square crossing when humans > 5


def case_seed(phase: str, case: int) -> int:
    """Seed of case `case` of `phase` (test: 2100 + c, val: 10 + c, train: 100000 + e)."""
    if phase not in _SEED_BASE:
        raise ValueError(f"unknown phase {phase!r}: expected one of {PHASES}")
    case = int(case)
    if not 0 <= case < _CAPACITY[phase]:
        raise ValueError(f"{phase} case {case} is out of range: expected 0 <= case < "
                         f"{_CAPACITY[phase]}")
    return _SEED_BASE[phase] + case


@dataclass(frozen=True)
class CaseLayout:
    """Start and goal of every agent of one case. Agent order: robot, humans, other robots.

    start, goal: (N, 2) float64 with N = 1 + humans + other_robots.
    """

    scenario: Scenario
    seed: int
    start: np.ndarray
    goal: np.ndarray

    @property
    def humans(self) -> slice:
        return slice(1, 1 + self.scenario.humans)

    @property
    def other_robots(self) -> slice:
        return slice(1 + self.scenario.humans, self.scenario.num_agents)

    def to_json(self) -> dict:
        """Plain-JSON form used by `python -m herdrl cases`."""
        def pairs(rows: np.ndarray) -> list[dict]:
            return [{"start": [float(s[0]), float(s[1])], "goal": [float(g[0]), float(g[1])]}
                    for s, g in rows]
        both = np.stack([self.start, self.goal], axis=1)  # (N, 2, 2)
        return {"seed": self.seed,
                "robot": pairs(both[:1])[0],
                "humans": pairs(both[self.humans]),
                "other_robots": pairs(both[self.other_robots])}


def _too_close(x: float, y: float, points: list[tuple[float, float]],
               radius: float, radii: list[float], spacing: float) -> bool:
    """True if (x, y) is within radius + radii[k] + spacing of any points[k].

    Computed like the authors' `norm((px - a.px, py - a.py)) < r + r_a + discomfort_dist`.
    """
    for (ax, ay), ra in zip(points, radii):
        dx, dy = x - ax, y - ay
        if math.sqrt(dx * dx + dy * dy) < radius + ra + spacing:
            return True
    return False


class _Placer:
    """Rejection sampler holding the agents placed so far (robot first)."""

    def __init__(self, rng: np.random.RandomState, cfg: EnvConfig, scenario: Scenario, seed: int):
        self.rng, self.cfg, self.scenario, self.seed = rng, cfg, scenario, seed
        r = cfg.circle_radius
        self.pos: list[tuple[float, float]] = [(0.0, -r)]
        self.goal: list[tuple[float, float]] = [(0.0, r)]
        self.radii: list[float] = [cfg.robot_radius]

    def _give_up(self, what: str) -> ValueError:
        return ValueError(
            f"scenario '{self.scenario}' cannot be placed: {what} was rejected "
            f"{self.cfg.max_placement_draws} times in a row (seed {self.seed}); every agent "
            f"needs r + r_other + {self.cfg.reward.discomfort_dist} m of clearance on a circle "
            f"of radius {self.cfg.circle_radius} m, so use fewer agents")

    def circle(self, radius: float, v_pref: float, what: str) -> tuple[float, float]:
        """Circle crossing: start on the circle plus noise, goal = -start (reference §1)."""
        rng, cfg = self.rng, self.cfg
        for _ in range(cfg.max_placement_draws):
            angle = rng.random_sample() * np.pi * 2
            px_noise = (rng.random_sample() - 0.5) * v_pref
            py_noise = (rng.random_sample() - 0.5) * v_pref
            px = cfg.circle_radius * np.cos(angle) + px_noise
            py = cfg.circle_radius * np.sin(angle) + py_noise
            spacing = cfg.reward.discomfort_dist
            if not (_too_close(px, py, self.pos, radius, self.radii, spacing)
                    or _too_close(px, py, self.goal, radius, self.radii, spacing)):
                self._add((px, py), (-px, -py), radius)
                return px, py
        raise self._give_up(what)

    def square(self, radius: float, what: str) -> None:
        """Square crossing (humans >= 5 when there are more than 5): start in one half of the
        square, goal in the other half, each placed by its own rejection loop."""
        rng, cfg = self.rng, self.cfg
        w, spacing = cfg.square_width, cfg.reward.discomfort_dist
        sign = -1 if rng.random_sample() > 0.5 else 1
        for _ in range(cfg.max_placement_draws):
            px = rng.random_sample() * w * 0.5 * sign
            py = (rng.random_sample() - 0.5) * w
            if not _too_close(px, py, self.pos, radius, self.radii, spacing):
                break
        else:
            raise self._give_up(what + " (start)")
        for _ in range(cfg.max_placement_draws):
            gx = rng.random_sample() * w * 0.5 * (-sign)
            gy = (rng.random_sample() - 0.5) * w
            if not _too_close(gx, gy, self.goal, radius, self.radii, spacing):
                break
        else:
            raise self._give_up(what + " (goal)")
        self._add((px, py), (gx, gy), radius)

    def _add(self, pos, goal, radius) -> None:
        self.pos.append((float(pos[0]), float(pos[1])))
        self.goal.append((float(goal[0]), float(goal[1])))
        self.radii.append(radius)


def uses_square_rule(num_humans: int) -> np.ndarray:
    """(H,) bool: which humans are square-crossing (index >= 5 when there are more than 5)."""
    idx = np.arange(num_humans)
    return (num_humans > SQUARE_RULE_FIRST_INDEX) & (idx >= SQUARE_RULE_FIRST_INDEX)


def generate_case(scenario: Scenario | str, seed: int, cfg: EnvConfig | None = None
                  ) -> tuple[CaseLayout, np.random.RandomState]:
    """Place all agents of one case from `seed`; return the layout and the RandomState, which
    the environment keeps drawing from during the episode."""
    scenario = Scenario.parse(scenario)
    cfg = cfg or EnvConfig()
    rng = np.random.RandomState(int(seed))
    placer = _Placer(rng, cfg, scenario, int(seed))
    square = uses_square_rule(scenario.humans)
    for i in range(scenario.humans):
        if square[i]:
            placer.square(cfg.human_radius, f"human {i}")
        else:
            placer.circle(cfg.human_radius, cfg.human_v_pref, f"human {i}")
    for j in range(scenario.other_robots):
        placer.circle(cfg.other_robot_radius, cfg.other_robot_v_pref, f"other robot {j}")
    layout = CaseLayout(scenario, int(seed), np.array(placer.pos, dtype=np.float64),
                        np.array(placer.goal, dtype=np.float64))
    return layout, rng


def regenerate_goal(rng: np.random.RandomState, cfg: EnvConfig, square: bool, radius: float,
                    goals: np.ndarray, radii: np.ndarray) -> tuple[float, float]:
    """Non-stop rule (reference §5): draw a new goal for a human that reached its goal twice.

    goals (N, 2) / radii (N,): the robot and all humans (the human itself with its old goal),
    which the new goal must clear by radius + radii + discomfort_dist. Unlike placement this
    checks goals only, as the authors' code does.
    """
    spacing = cfg.reward.discomfort_dist
    points = [(float(g[0]), float(g[1])) for g in goals]
    rads = [float(r) for r in radii]
    if square:
        sign = -1 if rng.random_sample() > 0.5 else 1
    for _ in range(cfg.max_placement_draws):
        if square:
            gx = rng.random_sample() * cfg.square_width * 0.5 * (-sign)
            gy = (rng.random_sample() - 0.5) * cfg.square_width
        else:
            angle = rng.random_sample() * np.pi * 2
            gx_noise = (rng.random_sample() - 0.5) * cfg.human_v_pref
            gy_noise = (rng.random_sample() - 0.5) * cfg.human_v_pref
            gx = cfg.circle_radius * np.cos(angle) + gx_noise
            gy = cfg.circle_radius * np.sin(angle) + gy_noise
        if not _too_close(gx, gy, points, radius, rads, spacing):
            return float(gx), float(gy)
    raise ValueError(f"could not draw a new goal clear of the other goals in "
                     f"{cfg.max_placement_draws} draws")
