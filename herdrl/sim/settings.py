"""How one evaluation is run: `EvalSettings`, the scenario and the simulator settings that,
with a checkpoint and an observation profile, decide every case's outcome.

    settings = EvalSettings.of("5H2O", humans_after_goal="stop", cases=100)

The scenario string is parsed once, where it enters (a command-line argument, a plan file, a
notebook parameter); everything below takes the typed object. The results cache builds its key
from it (herdrl.evaluation.results_cache.CacheKey.of), the rollout its EnvConfig (`config()`)
and case ids (`case_ids`). The observation profile is not part of it: profiles belong to the
policies layer, and a lookup's default profile is the checkpoint's own, which only the cache
knows once it has read the checkpoint.
"""
from __future__ import annotations

import operator
from dataclasses import dataclass, fields, replace

from herdrl.sim.config import HUMANS_AFTER_GOAL_CHOICES, EnvConfig, Scenario, check_choice
from herdrl.sim.scenarios import _CAPACITY

ORCA_BACKENDS: tuple[str, ...] = ("numba", "rvo2")
EVAL_PHASES: tuple[str, ...] = ("test", "val")  # training cases are never evaluated


@dataclass(frozen=True)
class EvalSettings:
    """Scenario, humans-after-goal rule, ORCA backend and case range (phase, first, cases:
    cases first .. first + cases - 1 of the phase) of one evaluation."""

    scenario: Scenario
    humans_after_goal: str = EnvConfig.humans_after_goal
    backend: str = "numba"
    phase: str = "test"
    first: int = 0
    cases: int = 1000

    def __post_init__(self) -> None:
        if not isinstance(self.scenario, Scenario):
            raise TypeError(f"EvalSettings.scenario must be a Scenario, got "
                            f"{self.scenario!r}: build the settings with EvalSettings.of(text)")
        check_choice("humans_after_goal", self.humans_after_goal, HUMANS_AFTER_GOAL_CHOICES)
        check_choice("backend", self.backend, ORCA_BACKENDS)
        check_choice("phase", self.phase, EVAL_PHASES)
        for name in ("first", "cases"):
            value = getattr(self, name)
            try:
                if isinstance(value, bool):
                    raise TypeError
                object.__setattr__(self, name, operator.index(value))  # numpy ints -> int
            except TypeError:
                raise ValueError(f"{name} must be an integer, got {value!r}") from None
        capacity = _CAPACITY[self.phase]
        if self.first < 0 or self.cases < 1 or self.first + self.cases > capacity:
            raise ValueError(f"case range out of range: the {self.phase} phase has cases "
                             f"0..{capacity - 1} (first >= 0, cases >= 1, first + cases <= "
                             f"{capacity}), got first={self.first}, cases={self.cases}")

    @classmethod
    def of(cls, scenario: str | Scenario, **settings) -> EvalSettings:
        """Settings for `scenario` ('5H2O' or a Scenario), parsed here once; the other fields
        by keyword. An unknown keyword is a ValueError naming the known ones."""
        known = [f.name for f in fields(cls) if f.name != "scenario"]
        unknown = sorted(set(settings) - set(known))
        if unknown:
            raise ValueError(f"unknown evaluation setting(s) {', '.join(unknown)}: expected "
                             f"{', '.join(known)}")
        return cls(Scenario.parse(scenario), **settings)

    def but(self, **changes) -> EvalSettings:
        """A copy with `changes` (checked like `of`'s keywords)."""
        unknown = sorted(set(changes) - {f.name for f in fields(self)})
        if unknown:
            raise ValueError(f"unknown evaluation setting(s) {', '.join(unknown)}")
        return replace(self, **changes)

    @property
    def variant(self) -> str:
        """"multi" where the scenario has other robots, else "single"."""
        return "multi" if self.scenario.multi_robot else "single"

    @property
    def case_ids(self) -> range:
        return range(self.first, self.first + self.cases)

    def config(self) -> EnvConfig:
        """The simulator configuration: the defaults with this humans-after-goal rule."""
        return replace(EnvConfig(), humans_after_goal=self.humans_after_goal)

