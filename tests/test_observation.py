"""Rotated joint states: the spec's t = 0 vectors, the authors' column shift, the paper profile."""
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from herdrl.policies.observation import ObservationSpec, current_rows, lookahead_rows  # noqa: E402
from herdrl.sim.env import VecCrowdEnv  # noqa: E402


def test_authors_multi_rows_at_t0_of_test_case_0():
    env = VecCrowdEnv(1, "5H2O")
    rows = current_rows(env.reset([0], phase="test"), ObservationSpec("authors", multi=True))
    assert rows.shape == (1, 7, 14) and rows.dtype == torch.float32
    # reference §14.2, checked against the authors' env (multi SARL run)
    head = [4.0, 4.0, -0.5707964, 0.3, 0.0, 0.0]
    np.testing.assert_allclose(rows[0, :, :6], np.tile(head, (7, 1)), atol=1e-7)
    np.testing.assert_allclose(rows[0, 0, 6:],
                               [0.3103775, -1.8176732, 0, 0, 0.3, 1.8439821, 0.6, 1.0], atol=1e-7)
    np.testing.assert_allclose(rows[0, 6, 6:],
                               [7.0838728, 2.7875311, 0, 0, 0.3, 7.6125937, 0.6, 0.0], atol=1e-7)


def test_paper_profile_is_the_correct_transform():
    env = VecCrowdEnv(1, "5H2O")
    env.reset([0], phase="test")
    for _ in range(6):
        env.step(np.array([75]))
    state = env.observe()
    rows = current_rows(state, ObservationSpec("paper", multi=True)).numpy()[0]
    p, g, th = state.robot_pos[0], state.robot_goal[0], state.robot_theta[0]
    rot = np.arctan2(g[1] - p[1], g[0] - p[0])
    c, s = np.cos(rot), np.sin(rot)
    rel = state.agent_pos[0] - p
    np.testing.assert_allclose(rows[:, 0], np.linalg.norm(g - p), rtol=1e-6)  # true distance
    np.testing.assert_allclose(rows[:, 1], 1.0)  # v_pref
    np.testing.assert_allclose(rows[:, 2], th - rot, atol=1e-6)  # heading relative to the goal
    np.testing.assert_allclose(rows[:, 6], rel[:, 0] * c + rel[:, 1] * s, atol=1e-5)
    np.testing.assert_allclose(rows[:, 7], rel[:, 1] * c - rel[:, 0] * s, atol=1e-5)
    np.testing.assert_array_equal(rows[:, 13], [1, 1, 1, 1, 1, 0, 0])  # category last
    authors = current_rows(state, ObservationSpec("authors", multi=True)).numpy()[0]
    np.testing.assert_allclose(authors[:, 1], 4.0)  # "v_pref" reads the goal's y
    np.testing.assert_allclose(authors[:, 0], np.linalg.norm(p), rtol=1e-6)  # distance to (0,0)


def test_single_layout_and_nocate_dims():
    env = VecCrowdEnv(2, "5H")
    state = env.reset([0, 1], phase="test")
    single = current_rows(state, ObservationSpec("authors", multi=False))
    assert single.shape == (2, 5, 13)
    # the single-robot transform is correct in both profiles
    torch.testing.assert_close(single, current_rows(state, ObservationSpec("paper", multi=False)))
    env2 = VecCrowdEnv(1, "5H2O")
    nocate = current_rows(env2.reset([0], phase="test"),
                          ObservationSpec("authors", multi=True, category=False))
    assert nocate.shape == (1, 7, 13)


def test_lookahead_rows_propagate_agents_except_in_authors_multi():
    env = VecCrowdEnv(2, "5H2O")
    env.reset([2, 3], phase="test")
    for _ in range(4):
        env.step(np.array([72, 73]))
    state, look = env.observe(), env.lookahead()
    paper = lookahead_rows(state, look, ObservationSpec("paper"))
    authors = lookahead_rows(state, look, ObservationSpec("authors"))
    assert paper.shape == authors.shape == (2, 81, 7, 14)
    # authors' multi lookahead sees the agents' current velocities, the paper's their next ones
    assert not torch.allclose(paper[..., 8:10], authors[..., 8:10])
    # the robot's own next state differs per action, and matches the lookahead's robot
    assert not torch.allclose(paper[:, 0, 0, :6], paper[:, 80, 0, :6])


def test_bad_profile():
    with pytest.raises(ValueError, match="unknown profile"):
        ObservationSpec("mine")
