"""Metrics on hand-made episodes, with the authors' definitions (reference §11)."""
import numpy as np
import pytest

from herdrl.sim.config import EnvConfig
from herdrl.sim.metrics import (
    EpisodeRecord,
    EpisodeRecorder,
    discounted_returns,
    summarize,
)
from herdrl.sim.reward import Status


def record(status, steps, disc=0, danger=0.0, **kw):
    base = dict(case=0, seed=0, status=status, steps=steps, nav_time=steps * 0.25,
                total_reward=1.0, discounted_return=0.5, average_return=0.4,
                discomfort_steps=disc, discomfort_count=disc, danger_dist_sum=danger,
                min_separation=0.1, min_other_robot_dist=np.inf, path_length=8.0,
                heading_change=1.0, mean_abs_accel=0.1, mean_abs_jerk=0.2)
    base.update(kw)
    return EpisodeRecord(**base)


def test_summary_uses_the_authors_denominators():
    records = [record("success", 40, disc=4, danger=0.4), record("success", 44),
               record("collision", 10, disc=2, danger=0.1), record("timeout", 117, disc=6,
                                                                     danger=0.6)]
    s = summarize(records, EnvConfig())
    assert s["success_rate"] == 0.5 and s["collision_rate"] == 0.25 and s["timeout_rate"] == 0.25
    assert s["nav_time"] == pytest.approx((10.0 + 11.0) / 2)  # successes only
    # total time: success and collision times + 30 s per timeout, in steps (120, not 117)
    assert s["danger_frequency"] == pytest.approx(12 / ((10.0 + 11.0 + 2.5 + 30.0) / 0.25))
    assert s["min_dist_in_danger"] == pytest.approx(1.1 / 12)
    assert s["min_other_robot_dist"] != s["min_other_robot_dist"]  # nan without other robots


def test_nav_time_without_successes_is_time_limit():
    s = summarize([record("collision", 5)], EnvConfig())
    assert s["nav_time"] == 30.0
    with pytest.raises(ValueError):
        summarize([], EnvConfig())


def test_discounted_returns():
    g = discounted_returns(np.array([1.0, 0.0, 2.0]), 0.5)
    np.testing.assert_allclose(g, [1.0 + 0.25 * 2.0, 1.0, 2.0])


class FakeResult:
    def __init__(self, n, **fields):
        self.active = np.ones(n, dtype=bool)
        self.discomfort = np.zeros(n, dtype=bool)
        self.discomfort_count = np.zeros(n, dtype=np.int64)
        self.min_human_dist = np.full(n, 1.0)
        self.min_other_dist = np.full(n, np.inf)
        self.status = np.zeros(n, dtype=np.int8)
        for k, v in fields.items():
            setattr(self, k, np.asarray(v))


def test_recorder_on_a_hand_made_episode():
    cfg = EnvConfig()
    rec = EpisodeRecorder(1, cfg)
    rec.start([0], [3], [2103], np.array([[0.0, 0.0]]), np.array([0.0]))
    # three steps straight along x at 1 m/s, then a timeout with a 90 degree turn
    steps = [((0.25, 0.0), 0.0, 0.1, False, 0.5), ((0.5, 0.0), 0.0, 0.1, True, 0.15),
             ((0.75, 0.0), 0.0, 0.1, False, 0.3), ((0.75, 0.25), np.pi / 2, 0.2, False, 0.4)]
    out = []
    for k, (pos, theta, reward, disc, dmin) in enumerate(steps):
        vel = (1.0, 0.0) if k < 3 else (0.0, 1.0)
        status = Status.TIMEOUT if k == 3 else Status.RUNNING
        out += rec.add_step(FakeResult(1, robot_pos=[pos], robot_vel=[vel], robot_theta=[theta],
                                     reward=[reward], status=[status], discomfort=[disc],
                                     discomfort_count=[int(disc)], min_human_dist=[dmin]))
    (env_id, r), = out
    assert env_id == 0 and r.case == 3 and r.seed == 2103 and r.status == "timeout"
    assert r.steps == 4 and r.nav_time == 1.0
    rewards = np.array([0.1, 0.1, 0.1, 0.2 - 0.25])  # test-phase timeout penalty
    factor = 0.9 ** 0.25
    assert r.total_reward == pytest.approx(rewards.sum())
    assert r.discounted_return == pytest.approx(sum(factor ** t * x for t, x in enumerate(rewards)))
    assert r.discomfort_steps == 1 and r.danger_dist_sum == pytest.approx(0.15)
    assert r.min_separation == pytest.approx(0.15)
    assert r.path_length == pytest.approx(1.0)
    assert r.heading_change == pytest.approx(np.pi / 2)
    # |a|: 4 (0 -> 1 m/s), 0, 0, |(-1, 1)| / 0.25
    assert r.mean_abs_accel == pytest.approx((4.0 + 0 + 0 + np.sqrt(2) * 4) / 4)
    # jerk from the second step: |(0-4)|/dt, 0, |a4 - 0|/dt
    assert r.mean_abs_jerk == pytest.approx((16.0 + 0 + np.sqrt(2) * 16) / 3)
