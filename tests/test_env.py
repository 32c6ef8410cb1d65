"""VecCrowdEnv against a plain scalar re-statement of the authors' step, plus behaviour tests."""
import copy
from dataclasses import replace

import numpy as np
import pytest

from herdrl.sim.config import EnvConfig
from herdrl.sim.env import VecCrowdEnv
from herdrl.sim.reward import Status, segment_clearance
from herdrl.sim.scenarios import case_seed

pyrvo = pytest.importorskip("pyrvo", reason="pyrvo (real RVO2) is the reference for these tests")
from tests.reference_env import ReferenceCrowdSim  # noqa: E402


def heading_policy(env: VecCrowdEnv, speed_index: np.ndarray) -> np.ndarray:
    """Turn towards the goal as far as the action set allows, at a per-env speed."""
    to_goal = env.goal[:, 0] - env.pos[:, 0]
    want = np.arctan2(to_goal[:, 1], to_goal[:, 0]) - env.theta
    want = (want + np.pi) % (2 * np.pi) - np.pi
    rotations = env.action_set.rotation[1:17]
    i = np.abs(want[:, None] - rotations[None]).argmin(axis=1)
    return (1 + 16 * speed_index + i).astype(np.int64)


def greedy_policy(env: VecCrowdEnv, max_speed_index: np.ndarray) -> np.ndarray:
    """Best one-step reward among the actions no faster than a per-env speed cap (slow robots
    time out, which gives the humans time to reach their goals and get new ones)."""
    reward = env.lookahead().outcome.reward.copy()
    speed_index = np.r_[-1, np.repeat(np.arange(5), 16)]
    reward[speed_index[None, :] > max_speed_index[:, None]] = -np.inf
    return reward.argmax(axis=1)


@pytest.mark.parametrize("scenario", ["5H2O", "5H", "7H3O"])
def test_matches_scalar_reference_step_by_step(scenario):
    cases = list(range(8))
    env = VecCrowdEnv(len(cases), scenario, orca_backend="rvo2")
    env.reset(cases, phase="test")
    refs = [ReferenceCrowdSim(scenario, case_seed("test", c)) for c in cases]
    speed_cap = np.array([0, 4, 2, 0, 4, 1, 0, 3])
    goals_at_start = env.goal.copy()
    steps = 0
    while not env.done.all():
        actions = greedy_policy(env, speed_cap)
        res = env.step(actions)
        steps += 1
        for e, ref in enumerate(refs):
            if not res.active[e]:
                continue
            a = actions[e]
            reward, info, dmin, num = ref.step(env.action_set.speed[a], env.action_set.rotation[a])
            name = {Status.RUNNING: ("nothing", "discomfort"), Status.REACH_GOAL: ("success",),
                    Status.COLLISION: ("collision",), Status.TIMEOUT: ("timeout",)}
            assert info in name[Status(res.status[e])], (e, steps, info, res.status[e])
            assert res.discomfort[e] == (info == "discomfort")
            assert res.reward[e] == pytest.approx(reward, abs=1e-12)
            assert res.min_human_dist[e] == pytest.approx(dmin, abs=1e-12)
            assert res.discomfort_count[e] == num
            np.testing.assert_allclose(env.pos[e], ref.positions(), atol=1e-12, rtol=0)
            np.testing.assert_allclose(env.goal[e], ref.goals(), atol=1e-12, rtol=0)
    assert steps <= env.config.max_steps
    renewed = (env.goal != goals_at_start).any(axis=-1)[:, 1:]
    assert renewed.any(), "some human should have reached its goal twice and got a new one"


def test_timeout_is_step_117_at_29_25_seconds():
    env = VecCrowdEnv(8, "5H")
    env.reset(range(8), phase="test")
    final = np.full(8, -1)
    while not env.done.all():
        res = env.step(np.zeros(8, dtype=np.int64))  # stop action: the robot never arrives
        ended = res.active & (res.status != Status.RUNNING)
        final[ended] = res.status[ended]
    timed_out = final == Status.TIMEOUT
    assert timed_out.any()
    np.testing.assert_array_equal(env.steps[timed_out], 117)
    np.testing.assert_array_equal(env.time[timed_out], 29.25)
    assert (final[~timed_out] == Status.COLLISION).all()  # a stopped robot cannot succeed
    assert (env.steps[~timed_out] < 117).all()


def test_lookahead_equals_stepping_each_action():
    env = VecCrowdEnv(3, "5H2O")
    env.reset([3, 4, 5], phase="test")
    for _ in range(12):
        env.step(heading_policy(env, np.array([4, 3, 2])))
    look = env.lookahead()
    for a in range(len(env.action_set)):
        trial = copy.deepcopy(env)
        res = trial.step(np.full(3, a, dtype=np.int64))
        active = res.active
        np.testing.assert_array_equal(res.reward[active], look.outcome.reward[active, a])
        np.testing.assert_array_equal(res.status[active], look.outcome.status[active, a])
        np.testing.assert_array_equal(trial.pos[active, 0], look.robot_pos[active, a])
        np.testing.assert_array_equal(trial.pos[active, 1:], look.agent_pos[active])
        np.testing.assert_allclose(np.mod(look.robot_theta[active, a], 2 * np.pi),
                                   trial.theta[active], atol=1e-12)


def test_visibility_humans_ignore_robots_other_robots_avoid_everyone():
    env = VecCrowdEnv(1, "5H2O")
    env.reset([0], phase="test")
    before = env.agent_actions().copy()
    env.pos[0, 0] = env.pos[0, 6] + np.array([0.0, 0.5])  # robot right next to other robot 0
    env.vel[0, 0] = (0.0, -1.0)
    env._agent_action_cache = None
    after = env.agent_actions()
    np.testing.assert_array_equal(after[0, :5], before[0, :5])  # humans: unchanged
    assert not np.allclose(after[0, 5], before[0, 5])  # the other robot reacts


def test_same_seed_same_episode_and_stop_mode_keeps_goals():
    def run(cfg):
        env = VecCrowdEnv(4, "5H2O", cfg)
        env.reset(range(4), phase="val")
        goals = env.goal.copy()
        trace = []
        while not env.done.all():
            res = env.step(heading_policy(env, np.array([0, 1, 0, 1])))
            trace.append((env.pos.copy(), res.reward.copy()))
        return trace, goals, env.goal.copy()

    a, _, _ = run(EnvConfig())
    b, _, _ = run(EnvConfig())
    assert len(a) == len(b)
    for (pa, ra), (pb, rb) in zip(a, b):
        np.testing.assert_array_equal(pa, pb)
        np.testing.assert_array_equal(ra, rb)
    _, start_goals, end_goals = run(replace(EnvConfig(), humans_after_goal="stop"))
    np.testing.assert_array_equal(start_goals, end_goals)


def test_autoreset_uses_training_cases():
    env = VecCrowdEnv(4, "5H", autoreset=True)
    env.reset(seeds=[case_seed("train", k) for k in range(4)])
    env._next_train_case = 4
    seen = set()
    for _ in range(200):
        res = env.step(np.zeros(4, dtype=np.int64) + 72)
        seen.update(env.seeds[res.reset_envs].tolist())
    assert seen and min(seen) >= case_seed("train", 4)
    assert not env.done.any()


def test_segment_clearance_matches_dense_sampling():
    rng = np.random.default_rng(0)
    rel_pos = rng.uniform(-2, 2, (500, 2))
    rel_vel = rng.uniform(-2, 2, (500, 2))
    got = segment_clearance(rel_pos, rel_vel, np.float64(0.6), 0.25)
    s = np.linspace(0, 1, 20001)[:, None, None]
    brute = np.linalg.norm(rel_pos + s * rel_vel * 0.25, axis=-1).min(axis=0) - 0.6
    np.testing.assert_allclose(got, brute, atol=1e-6)
    still = segment_clearance(np.array([[1.0, 0.0]]), np.zeros((1, 2)), np.float64(0.6), 0.25)
    assert still[0] == pytest.approx(0.4)


def test_bad_actions_raise():
    env = VecCrowdEnv(2, "5H")
    env.reset([0, 1], phase="test")
    with pytest.raises(ValueError, match=r"action ids must lie in \[0, 81\)"):
        env.step(np.array([0, 81]))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.array([0, 1, 2]))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([[0.0, np.nan], [0.0, 0.0]]))
    with pytest.raises(ValueError, match="num_envs"):
        VecCrowdEnv(0, "5H")


def test_numba_and_rvo2_backends_give_the_same_episodes():
    from herdrl.policies.orca_robot import OrcaRobotPolicy
    from herdrl.sim.rollout import run_episodes

    runs = {b: run_episodes(OrcaRobotPolicy(backend=b), "5H2O", range(60), orca_backend=b,
                            num_envs=20, progress=False) for b in ("numba", "rvo2")}
    for a, b in zip(runs["numba"], runs["rvo2"]):
        assert (a.case, a.status, a.steps) == (b.case, b.status, b.steps)
        assert a.total_reward == pytest.approx(b.total_reward, abs=1e-9)
    statuses = {r.status for r in runs["numba"]}
    assert "success" in statuses and "collision" in statuses  # both outcomes exercised


def test_paper_action_set_is_holonomic_and_lookahead_matches_step():
    from herdrl.sim.actions import paper_action_set

    acts = paper_action_set()
    assert len(acts) == 80 and acts.holonomic
    np.testing.assert_allclose(sorted(set(np.round(acts.speed, 4))),
                               [0.1289, 0.2862, 0.4785, 0.7132, 1.0], atol=1e-4)
    env = VecCrowdEnv(2, "5H2O", action_set=acts)
    env.reset([0, 1], phase="test")
    look = env.lookahead()
    for a in (0, 17, 79):
        trial = copy.deepcopy(env)
        res = trial.step(np.array([a, a]))
        np.testing.assert_array_equal(res.reward, look.outcome.reward[:, a])
        np.testing.assert_array_equal(trial.pos[:, 0], look.robot_pos[:, a])
        heading = acts.rotation[a]
        np.testing.assert_allclose(trial.vel[:, 0], acts.speed[a] * np.array(
            [[np.cos(heading), np.sin(heading)]] * 2))
