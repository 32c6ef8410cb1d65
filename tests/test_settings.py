"""herdrl.sim.settings.EvalSettings: one typed object for how an evaluation is run, and the
results cache key built from it."""
from __future__ import annotations

from dataclasses import asdict

import numpy as np
import pytest

from herdrl.evaluation import results_cache as rc
from herdrl.sim.config import EnvConfig, Scenario
from herdrl.sim.settings import EvalSettings


def test_of_parses_the_scenario_and_keeps_the_defaults():
    s = EvalSettings.of("5h2o", humans_after_goal="stop", cases=np.int64(10), first=3)
    assert s == EvalSettings(Scenario(5, 2), "stop", "numba", "test", 3, 10)
    assert type(s.cases) is int and s.case_ids == range(3, 13) and s.variant == "multi"
    assert s.config() == EnvConfig(humans_after_goal="stop")
    assert EvalSettings.of(Scenario(5)).variant == "single"
    assert s.but(cases=2).cases == 2 and s.but(cases=2).scenario is s.scenario


@pytest.mark.parametrize("scenario, settings, message", [
    ("5X", {}, "cannot parse scenario '5X'"),
    ("0H", {}, "no humans"),
    ("5H", {"humans": 3}, "unknown evaluation setting.s. humans: expected humans_after_goal"),
    ("5H", {"humans_after_goal": "walk"}, "humans_after_goal must be one of new-goal, stop"),
    ("5H", {"backend": "c++"}, "backend must be one of numba, rvo2, got 'c[+][+]'"),
    ("5H", {"phase": "train"}, "phase must be one of test, val"),
    ("5H", {"cases": 0}, "case range out of range: the test phase has cases 0..999"),
    ("5H", {"first": -1}, "got first=-1"),
    ("5H", {"first": 999, "cases": 2}, "first [+] cases <= 1000"),
    ("5H", {"cases": 2.0}, "cases must be an integer, got 2.0"),
    ("5H", {"first": True}, "first must be an integer"),
])
def test_bad_settings_are_rejected_with_what_was_expected(scenario, settings, message):
    with pytest.raises(ValueError, match=message):
        EvalSettings.of(scenario, **settings)


def test_the_scenario_must_be_parsed_first():
    with pytest.raises(TypeError, match=r"EvalSettings.of\(text\)"):
        EvalSettings("5H")
    with pytest.raises(ValueError, match="unknown evaluation setting"):
        EvalSettings.of("5H").but(scenario_text="5H")


def test_the_cache_key_of_settings_has_the_stored_form():
    s = EvalSettings.of("5H2O", humans_after_goal="stop", first=5, cases=10)
    key = rc.CacheKey.of("0123456789abcdef", s, "paper")
    assert asdict(key) == {"checkpoint": "0123456789abcdef", "scenario": "5H2O",
                           "profile": "paper", "backend": "numba", "humans_after_goal": "stop",
                           "phase": "test", "first": 5, "cases": 10, "torch_seed": None,
                           "num_envs": None, "dropout": None}
    assert key.stem == "0123456789abcdef_5H2O_paper_numba_stop_test5-14"
    seeded = rc.CacheKey.of("0123456789abcdef", s, "authors", torch_seed=0, num_envs=100)
    assert seeded.stem.endswith("_test5-14_seed0_envs100")
    hashed = rc.CacheKey.of("0123456789abcdef", s, "authors", torch_seed=0, num_envs=100,
                            dropout="hashed")
    assert hashed.stem.endswith("_test5-14_seed0_envs100_hashed") and hashed != seeded


def test_lookup_takes_settings_not_a_scenario_string(tmp_path):
    with pytest.raises(TypeError, match="lookup takes EvalSettings"):
        rc.lookup(tmp_path / "none.pt", "5H2O")
