"""Typed configuration with the paper's / authors' defaults, and scenario strings.

Every constant the simulator uses lives here (reference §2.1, §3, §4). Values are the authors'
released configuration unless a field's comment says otherwise.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Literal

HumansAfterGoal = Literal["new-goal", "stop"]
HUMANS_AFTER_GOAL_CHOICES: tuple[str, ...] = ("new-goal", "stop")


def check_choice(name: str, value, choices) -> None:
    """The one form of "not one of the known values" errors in settings objects."""
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(choices)}, got {value!r}")

# Base seeds of the authors' benchmark (reference §1): case c of a phase uses seed base + c.
TEST_SEED_BASE = 2100  # test case c -> np.random.seed(2100 + c), c in [0, 1000)
VAL_SEED_BASE = 10  # validation case c -> np.random.seed(10 + c), c in [0, 1000)
CASE_CAPACITY = {"test": 1000, "val": 1000}
# Our own training cases. The authors' training base (2010) makes training resets 90..1089
# replay test cases 0..999; ours starts far above every validation (10..1009) and test
# (2100..3099) seed, so training never sees an evaluation case.
TRAIN_SEED_BASE = 100_000
TRAIN_CASE_CAPACITY = 2**32 - 1 - TRAIN_SEED_BASE


@dataclass(frozen=True)
class RewardConfig:
    """Reward of reference §4.4:
    terminal + goal_factor * progress + discomfort_factor * safety."""

    success: float = 0.25
    collision: float = -0.25
    goal_factor: float = 0.2
    discomfort_factor: float = 1.0
    discomfort_dist: float = 0.2  # also the placement spacing of reference §1


@dataclass(frozen=True)
class EnvConfig:
    """Simulator constants (reference §2.1). Radii, speeds and lengths in m, m/s, s."""

    dt: float = 0.25
    time_limit: float = 30.0
    # The authors' env stops with Timeout when the time *before* a step is >= time_limit - 1
    # (29 s), so an episode lasts at most 117 steps and ends at 29.25 s.
    timeout_margin: float = 1.0
    circle_radius: float = 4.0
    square_width: float = 10.0
    robot_radius: float = 0.3
    robot_v_pref: float = 1.0
    human_radius: float = 0.3
    human_v_pref: float = 1.0
    other_robot_radius: float = 0.3
    other_robot_v_pref: float = 1.0
    # What a human does once at its goal: "new-goal" = the authors' non-stop rule (reference §5),
    # with which the paper's numbers were most likely produced; "stop" = the released config
    # (the human hovers at its goal).
    humans_after_goal: HumansAfterGoal = "new-goal"
    # ORCA (reference §3): every agent is inflated by this margin inside RVO2.
    orca_radius_margin: float = 0.01
    orca_neighbor_dist: float = 10.0
    orca_max_neighbors: int = 10
    orca_time_horizon: float = 5.0
    reward: RewardConfig = field(default_factory=RewardConfig)
    # Rejection sampling gives up on one agent after this many draws (the authors' loop can
    # spin forever when a scenario cannot be placed).
    max_placement_draws: int = 10_000

    def __post_init__(self) -> None:
        if self.humans_after_goal not in HUMANS_AFTER_GOAL_CHOICES:
            raise ValueError(f"humans_after_goal must be one of {HUMANS_AFTER_GOAL_CHOICES}, "
                             f"got {self.humans_after_goal!r}")
        for name in ("dt", "time_limit", "circle_radius", "square_width", "robot_radius",
                     "human_radius", "other_robot_radius", "robot_v_pref", "human_v_pref",
                     "other_robot_v_pref"):
            value = getattr(self, name)
            if not value > 0:
                raise ValueError(f"EnvConfig.{name} must be > 0, got {value!r}")

    @property
    def timeout_time(self) -> float:
        """Pre-step time at which an episode times out (29 s with the defaults)."""
        return self.time_limit - self.timeout_margin

    @property
    def max_steps(self) -> int:
        """Largest possible episode length in steps (117 with the defaults)."""
        steps, t = 0, 0.0
        while t < self.timeout_time:  # mirrors the env's float accumulation of time
            t += self.dt
            steps += 1
        return steps + 1


_SCENARIO_RE = re.compile(r"^(\d+)H(?:(\d+)O)?$")
SCENARIO_FORM = ("'<h>H' or '<h>H<o>O' with h >= 1 humans and o >= 0 other robots, "
                 "e.g. '5H', '5H2O', '8H2O'")


@dataclass(frozen=True)
class Scenario:
    """A circle-crossing scenario: `humans` humans and `other_robots` other (ORCA) robots.

    Agent order everywhere in herdrl: index 0 = the center robot, then the humans, then the
    other robots.
    """

    humans: int
    other_robots: int = 0

    def __post_init__(self) -> None:
        if self.humans < 1 or self.other_robots < 0:
            raise ValueError(f"scenario {self.humans}H{self.other_robots}O is invalid: "
                             f"expected {SCENARIO_FORM}")

    @classmethod
    def parse(cls, text: str | Scenario) -> Scenario:
        """Parse the paper's notation: '5H' -> (5, 0), '5H2O' -> (5, 2)."""
        if isinstance(text, Scenario):
            return text
        match = _SCENARIO_RE.match(str(text).strip().upper())
        if match is None:
            raise ValueError(f"cannot parse scenario {text!r}: expected {SCENARIO_FORM}")
        humans = int(match.group(1))
        other = int(match.group(2) or 0)
        if humans < 1:
            raise ValueError(f"scenario {text!r} has no humans: expected {SCENARIO_FORM}")
        return cls(humans, other)

    @property
    def num_agents(self) -> int:
        """Robot + humans + other robots."""
        return 1 + self.humans + self.other_robots

    @property
    def multi_robot(self) -> bool:
        return self.other_robots > 0

    def __str__(self) -> str:
        return f"{self.humans}H" + (f"{self.other_robots}O" if self.other_robots else "")
