"""Action selection: Q = r + 0.9^0.25 V, first maximum, epsilon hook, ST2 frame history."""
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from herdrl.policies.observation import ObservationSpec, current_rows, lookahead_rows  # noqa: E402
from herdrl.policies.value_policy import FrameStackValuePolicy, ValuePolicy  # noqa: E402
from herdrl.sim.env import VecCrowdEnv  # noqa: E402


class Recorder(torch.nn.Module):
    """Stub value network: V = scale * first feature (distance to goal), inputs recorded."""

    def __init__(self, scale=0.0):
        super().__init__()
        self.scale, self.inputs = scale, []

    def forward(self, x):
        self.inputs.append(x.clone())
        rows = x[:, -1] if x.dim() == 4 else x  # newest frame for stacked input
        return self.scale * rows[:, 0, 0]


def test_greedy_q_and_first_max():
    env = VecCrowdEnv(3, "5H2O")
    env.reset([0, 1, 2], phase="test")
    spec = ObservationSpec("paper")
    policy = ValuePolicy(Recorder(-1.0), spec)  # prefers getting closer to the goal
    state, look = env.observe(), env.lookahead()
    actions = policy.act(state, look)
    rows = lookahead_rows(state, look, spec)
    q = torch.from_numpy(look.outcome.reward.astype(np.float32)) - rows[:, :, 0, 0] * 0.9 ** 0.25
    torch.testing.assert_close(policy.last_values, q)
    np.testing.assert_array_equal(actions, q.argmax(dim=1).numpy())
    zero = ValuePolicy(Recorder(0.0), spec)  # ties everywhere except the reward
    look.outcome.reward[:] = 0.0
    np.testing.assert_array_equal(zero.act(state, look), [0, 0, 0])  # first maximum wins


def test_epsilon_explores():
    env = VecCrowdEnv(64, "5H")
    env.reset(range(64), phase="test")
    policy = ValuePolicy(Recorder(-1.0), ObservationSpec("paper", multi=False), epsilon=1.0)
    actions = policy.act(env.observe(), env.lookahead())
    assert len(set(actions.tolist())) > 20


def test_frame_history_of_st2_policy():
    env = VecCrowdEnv(2, "5H2O")
    env.reset([0, 1], phase="test")
    spec = ObservationSpec("authors")
    model = Recorder(0.0)
    policy = FrameStackValuePolicy(model, spec)
    states = []
    for _ in range(3):
        states.append(env.observe())
        env.step(policy.act(states[-1], env.lookahead()))
    frames = [x.reshape(2, 81, 3, 7, 14) for x in model.inputs]
    first, second = frames[0], frames[1]
    now0 = current_rows(states[0], spec)
    torch.testing.assert_close(first[:, 0, 0], now0)  # o_{t-1} = o_t at the start
    torch.testing.assert_close(first[:, 0, 1], now0)
    # next decision: o_{t-1} = the agents of the previous step, with the current robot state
    prev = current_rows(type(states[1])(**{**states[1].__dict__,
                                           "agent_pos": states[0].agent_pos,
                                           "agent_vel": states[0].agent_vel}), spec)
    torch.testing.assert_close(second[:, 5, 0], prev)
    torch.testing.assert_close(second[:, 5, 1], current_rows(states[1], spec))
    # a reset env starts its history again
    env.reset([7], phase="test", env_ids=[1])
    policy.reset([1])
    state = env.observe()
    policy.act(state, env.lookahead())
    last = model.inputs[-1].reshape(2, 81, 3, 7, 14)
    torch.testing.assert_close(last[1, 0, 0], current_rows(state, spec)[1])


def test_an_st2_policy_runs_again_with_more_environments():
    """The frame history is per environment: a policy used for a 1-env run and then for a 3-env
    run starts the second with fresh histories (it used to fail with an IndexError)."""
    from herdrl.sim.rollout import run_episodes

    policy = FrameStackValuePolicy(Recorder(0.0), ObservationSpec("paper"))
    run_episodes(policy, "3H1O", range(1), num_envs=1, progress=False)
    model = policy.model
    model.inputs.clear()
    run_episodes(policy, "3H1O", range(3), num_envs=3, progress=False)
    first = model.inputs[0].reshape(3, 81, 3, 4, -1)
    torch.testing.assert_close(first[:, :, 0], first[:, :, 1])  # o_{t-1} = o_t at the start


class TwoForwards(torch.nn.Module):
    """Stub with a 'compiled' forward that differs from the 'torch' one by a rounding-sized
    offset on action 1 of every environment (rows of one environment are contiguous)."""

    def __init__(self, num_act, offset):
        super().__init__()
        self.compiled_inference, self.num_act, self.offset, self.torch_calls = True, num_act, \
            offset, []

    def forward(self, x):
        v = torch.zeros(x.shape[0])
        if self.compiled_inference:
            v[1::self.num_act] += self.offset
        else:
            self.torch_calls.append(x.shape[0])
        return v


def test_near_ties_of_a_compiled_forward_are_settled_by_torchs_layers():
    env = VecCrowdEnv(3, "5H2O")
    env.reset([0, 1, 2], phase="test")
    state, look = env.observe(), env.lookahead()
    num_act = look.outcome.reward.shape[1]
    look.outcome.reward[:] = 0.0
    look.outcome.reward[2, 5] = 1.0  # environment 2 has a clear winner
    spec = ObservationSpec("paper")
    plain = ValuePolicy(TwoForwards(num_act, 1e-6), spec)
    np.testing.assert_array_equal(plain.act(state, look), [1, 1, 5])  # the compiled choice
    assert plain.torch_rechecks == 0 and plain.model.torch_calls == []
    settled = ValuePolicy(TwoForwards(num_act, 1e-6), spec)
    settled.tie_margin = 2e-5
    np.testing.assert_array_equal(settled.act(state, look), [0, 0, 5])  # torch's: first max
    assert settled.torch_rechecks == 2 and settled.model.torch_calls == [2 * num_act]
    assert settled.model.compiled_inference  # switched back on
    far = ValuePolicy(TwoForwards(num_act, 1e-3), spec)  # a gap beyond the margin stands
    far.tie_margin = 2e-5
    np.testing.assert_array_equal(far.act(state, look), [1, 1, 5])
    assert far.torch_rechecks == 0


def test_finished_environments_are_not_computed():
    """`active` leaves the finished environments out of the forward pass; the active ones'
    values are the full batch's, the others' are their rewards alone."""
    from herdrl.models import build_model
    from herdrl.policies.value_policy import value_policy_for

    torch.manual_seed(0)
    model = build_model("hor-drl", "multi", 5, 2)
    env = VecCrowdEnv(5, "5H2O")
    env.reset(range(5), phase="test")
    policy = value_policy_for(model, "hor-drl", "multi", "paper")
    state, look = env.observe(), env.lookahead()
    full = policy.values(state, look)
    active = np.array([True, False, True, True, False])
    seen = []
    policy.model = lambda x: (seen.append(x.shape[0]), model(x))[1]
    part = policy.values(state, look, active)
    assert seen == [3 * 81]  # three environments x 81 actions, not five
    torch.testing.assert_close(part[active], full[active], rtol=1e-6, atol=1e-6)
    rewards = torch.from_numpy(look.outcome.reward.astype(np.float32))
    assert torch.equal(part[~active], rewards[~active])


def test_skipping_finished_environments_changes_no_episode():
    """run_episodes(skip_finished=True) passes `active`: the same records as a policy that
    computes every environment at every step, with fewer rows computed."""
    from herdrl.models import build_model
    from herdrl.policies.value_policy import value_policy_for
    from herdrl.sim.rollout import run_episodes

    torch.manual_seed(1)
    model = build_model("her-drl", "multi", 3, 1)
    rows = {"skip": 0, "all": 0}

    class Counting(torch.nn.Module):
        def __init__(self, key):
            super().__init__()
            self.key = key

        def forward(self, x):
            rows[self.key] += x.shape[0]
            return model(x)

    skip = value_policy_for(Counting("skip"), "her-drl", "multi", "paper")
    every = value_policy_for(Counting("all"), "her-drl", "multi", "paper")
    every_act = every.act
    every.act = lambda state, look, active=None: every_act(state, look)  # ignores `active`
    a = run_episodes(skip, "3H1O", range(7), num_envs=4, progress=False, skip_finished=True)
    b = run_episodes(every, "3H1O", range(7), num_envs=4, progress=False, skip_finished=True)
    assert [r.__dict__ for r in a] == [r.__dict__ for r in b]
    assert rows["skip"] < rows["all"]


def test_st2_without_dropout_encodes_history_once_and_acts_as_torchs_layers(monkeypatch):
    """A paper-profile ST2 in eval mode with the compiled forward: its frame-stack policy
    computes each environment's history frames once (value_with_history), and the episodes are
    those of torch's layers (near-ties settled by torch, as load_policy sets it)."""
    from herdrl.models import build_model, compiled_step
    from herdrl.models.blas import HAVE_SGEMM
    from herdrl.policies.loader import TIE_MARGIN
    from herdrl.policies.value_policy import value_policy_for
    from herdrl.sim.rollout import run_episodes

    if not HAVE_SGEMM:
        pytest.skip("this torch build exports no sgemm_")
    torch.manual_seed(2)
    model = build_model("st2", "multi", 3, 1, authors_attention=False).eval()
    reference = value_policy_for(model, "st2", "multi", "paper")
    want = run_episodes(reference, "3H1O", range(4), num_envs=4, progress=False)
    calls = []
    shared = compiled_step.packed_value_with_history
    monkeypatch.setattr(compiled_step, "packed_value_with_history",
                        lambda *a: calls.append(a[2].shape) or shared(*a))
    assert compiled_step.use_compiled_inference(model)
    fast = value_policy_for(model, "st2", "multi", "paper")
    fast.tie_margin = TIE_MARGIN
    got = run_episodes(fast, "3H1O", range(4), num_envs=4, progress=False)
    assert [r.__dict__ for r in got] == [r.__dict__ for r in want]
    assert calls and all(shape[1] == 81 for shape in calls)
    # the last step's action values (the same states): within the compiled forward's rounding
    torch.testing.assert_close(fast.last_values, reference.last_values, rtol=0, atol=1e-5)
