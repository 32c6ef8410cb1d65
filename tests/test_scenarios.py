"""Scenario strings and benchmark case generation against the spec's reference vectors."""
import numpy as np
import pytest

from herdrl.sim.config import EnvConfig, Scenario
from herdrl.sim.scenarios import case_seed, generate_case

# reference §14.2 (from an independent re-derivation, case 0 checked against the
# authors' env): human starts H0..H4 then other robots O0, O1.
REFERENCE = {
    ("test", 0): [(1.817673, -3.689622), (3.627272, -1.277360), (3.186422, 2.066907),
                  (-1.992358, -3.532930), (-3.997541, -1.276902), (-2.794803, -3.401499),
                  (-2.787531, 3.083873)],
    ("test", 1): [(3.487838, -1.411114), (2.152823, 3.693840), (2.827607, -3.206209),
                  (3.517157, 0.802941), (1.560975, -3.465150), (-3.165294, -2.206595),
                  (1.350225, 3.347621)],
    ("val", 0): [(1.542809, 3.458011), (3.584845, 2.561355), (4.010961, 0.411842),
                 (-2.819443, -2.806414), (3.692510, -1.933303), (1.381875, -3.352970),
                 (-2.541419, 3.149527)],
}


@pytest.mark.parametrize("phase,case", sorted(REFERENCE))
def test_multi_robot_reference_cases(phase, case):
    layout, _ = generate_case("5H2O", case_seed(phase, case))
    np.testing.assert_allclose(layout.start[1:], REFERENCE[phase, case], atol=1e-6)
    np.testing.assert_array_equal(layout.goal[1:], -layout.start[1:])  # antipodal goals
    np.testing.assert_array_equal(layout.start[0], [0.0, -4.0])
    np.testing.assert_array_equal(layout.goal[0], [0.0, 4.0])


def test_single_robot_case_equals_humans_of_multi_case():
    single, _ = generate_case("5H", case_seed("test", 7))
    multi, _ = generate_case("5H2O", case_seed("test", 7))
    np.testing.assert_array_equal(single.start, multi.start[:6])


def test_square_crossing_humans_of_ten_human_case():
    layout, _ = generate_case("10H", 2100)
    np.testing.assert_allclose(layout.start[1:6], REFERENCE["test", 0][:5], atol=1e-6)
    np.testing.assert_allclose(layout.start[6], (3.633923, -4.113015), atol=1e-6)
    np.testing.assert_allclose(layout.goal[6], (-3.217494, -3.134706), atol=1e-6)
    np.testing.assert_allclose(layout.start[7], (4.217286, 1.345267), atol=1e-6)
    np.testing.assert_allclose(layout.goal[7], (-0.771409, -0.394785), atol=1e-6)
    # square humans cross from one half of the square to the other
    assert np.all(np.sign(layout.start[6:, 0]) == -np.sign(layout.goal[6:, 0]))


def test_placement_clearance_rule_holds():
    cfg = EnvConfig()
    for case in range(50):
        layout, _ = generate_case("5H4O", case_seed("test", case))
        n = layout.start.shape[0]
        for i in range(1, n):
            for j in range(i):
                gap = 0.3 + 0.3 + cfg.reward.discomfort_dist
                assert np.linalg.norm(layout.start[i] - layout.start[j]) >= gap
                assert np.linalg.norm(layout.start[i] - layout.goal[j]) >= gap


def test_generation_does_not_touch_global_rng():
    np.random.seed(123)
    expected = np.random.random_sample()
    np.random.seed(123)
    generate_case("5H2O", 2100)
    assert np.random.random_sample() == expected


def test_case_seeds_and_disjoint_training_seeds():
    assert case_seed("test", 0) == 2100 and case_seed("test", 999) == 3099
    assert case_seed("val", 0) == 10
    evaluation = set(range(10, 1010)) | set(range(2100, 3100))
    assert case_seed("train", 0) > max(evaluation)  # no training case is an evaluation case
    with pytest.raises(ValueError, match="out of range"):
        case_seed("test", 1000)
    with pytest.raises(ValueError, match="unknown phase"):
        case_seed("exam", 0)


@pytest.mark.parametrize("text,expected", [("5H", (5, 0)), ("5H2O", (5, 2)), ("8h2o", (8, 2)),
                                           (" 10H0O ", (10, 0))])
def test_scenario_parse(text, expected):
    sc = Scenario.parse(text)
    assert (sc.humans, sc.other_robots) == expected
    assert sc.num_agents == 1 + sum(expected)


@pytest.mark.parametrize("text", ["5X", "0H0O", "-1H2O", "5H-2O", "H2O", "", "5H2O3", "0H2O"])
def test_scenario_parse_rejects_bad_strings(text):
    with pytest.raises(ValueError, match="expected '<h>H' or '<h>H<o>O'"):
        Scenario.parse(text)


def test_impossible_placement_raises_instead_of_spinning():
    with pytest.raises(ValueError, match=r"scenario '5H40O' cannot be placed: other robot \d+"):
        generate_case("5H40O", 2100)


def test_bad_config_values_raise():
    with pytest.raises(ValueError, match="humans_after_goal"):
        EnvConfig(humans_after_goal="wander")
    with pytest.raises(ValueError, match="dt must be > 0"):
        EnvConfig(dt=0.0)
