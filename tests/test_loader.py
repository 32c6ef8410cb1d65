"""herdrl.policies.loader.load_policy: the one rule for which agent counts a checkpoint runs
(checkpoints saved here from freshly initialised models, so no authors' release is needed)."""
from __future__ import annotations

import pytest
import torch

from herdrl.models import build_model
from herdrl.policies.checkpoints import save_checkpoint
from herdrl.policies.loader import CannotRun, load_policy
from herdrl.policies.value_policy import FrameStackValuePolicy
from herdrl.sim.config import Scenario


def _save(tmp_path, method, variant, humans, other, profile="paper", **options):
    torch.manual_seed(1)
    model = build_model(method, variant, humans, other, **options)
    path = tmp_path / f"{method}-{variant}-{humans}-{other}.pt"
    return save_checkpoint(path, model, {"profile": profile, "source": "test"}), model


def test_no_scenario_runs_the_training_counts(tmp_path):
    path, model = _save(tmp_path, "her-drl", "multi", 5, 2)
    loaded = load_policy(path)
    assert loaded.scenario == loaded.trained_on == Scenario(5, 2)
    assert not loaded.rebuilt and loaded.rebuilt_for is None
    assert loaded.policy.name == "her-drl" and loaded.policy.spec.profile == "paper"
    assert not loaded.policy.model.training
    rows = torch.randn(3, 7, 14)
    assert torch.equal(loaded.policy.model(rows), model.eval()(rows))


@pytest.mark.parametrize("method", ["her-drl", "hor-drl", "hor-drl-nocate"])
def test_positional_models_are_rebuilt_with_the_same_weights(tmp_path, method):
    path, _ = _save(tmp_path, method, "multi", 5, 2)
    loaded = load_policy(path, "7H3O")
    assert loaded.rebuilt_for == "7H3O" and loaded.trained_on == Scenario(5, 2)
    model = loaded.policy.model
    assert (model.humans, model.other_robots) == (7, 3)
    saved = torch.load(path, weights_only=True)["state_dict"]
    state = model.state_dict()
    assert state.keys() == saved.keys() and all(torch.equal(state[k], saved[k]) for k in saved)
    dim = 13 if method.endswith("-nocate") else 14
    assert model(torch.zeros(2, 10, dim)).shape == (2,)


@pytest.mark.parametrize("method", ["lm-sarl", "lstm-rl", "gat-drl"])
def test_count_free_models_run_other_counts_as_they_are(tmp_path, method):
    path, _ = _save(tmp_path, method, "multi", 5, 2)
    loaded = load_policy(path, "8H2O")
    assert not loaded.rebuilt and loaded.scenario == Scenario(8, 2)
    assert loaded.policy.model(torch.zeros(2, 10, 14)).shape == (2,)


@pytest.mark.parametrize("scenario,message", [
    ("5H1O", "weights trained on 5H2O do not fit 5H1O, so it cannot run scenario '5H1O'"),
    ("1H2O", "cannot run scenario '1H2O' (size mismatch for "),
    ("5H", "is a multi-robot model; scenario '5H' has no other robots"),
])
def test_what_cannot_run_is_a_specific_error(tmp_path, scenario, message):
    path, _ = _save(tmp_path, "her-drl", "multi", 5, 2)
    with pytest.raises(CannotRun, match=message.replace("(", r"\(")):
        load_policy(path, scenario, what="my model")
    with pytest.raises(ValueError, match="^my model"):
        load_policy(path, scenario, what="my model")


def test_single_robot_model_refuses_other_robots(tmp_path):
    path, _ = _save(tmp_path, "lm-sarl", "single", 5, 0)
    with pytest.raises(CannotRun, match="single-robot model; scenario '5H2O' has other robots"):
        load_policy(path, "5H2O")
    assert load_policy(path, "9H").scenario == Scenario(9, 0)


def test_st2_keeps_dropout_only_under_the_authors_profile(tmp_path):
    path, _ = _save(tmp_path, "st2", "single", 5, 0, profile="authors")
    loaded = load_policy(path)
    assert isinstance(loaded.policy, FrameStackValuePolicy) and loaded.policy.model.training
    assert not load_policy(path, profile="paper").policy.model.training


def test_st2_evaluates_through_the_compiled_forward_only_without_dropout(tmp_path):
    """Paper ST2 (softmax attention, eval mode): the compiled forward, near-ties settled by
    torch."""
    from herdrl.models.compiled_step import compiled_available

    path, model = _save(tmp_path, "st2", "multi", 5, 2, authors_attention=False)
    if not compiled_available(model):
        pytest.skip("this torch build's sgemm_ cannot serve the compiled forward")
    loaded = load_policy(path)
    fast = loaded.policy
    assert fast.model.compiled_inference and fast.tie_margin is not None
    assert loaded.dropout_masks is None
    slow = load_policy(path, compiled=False).policy.model
    frames = torch.randn(200, 3, 7, 14)
    with torch.no_grad():
        torch.testing.assert_close(fast.model(frames), slow(frames), rtol=1e-4, atol=1e-5)


def test_the_authors_st2_draws_hashed_dropout_masks_through_the_compiled_forward(tmp_path):
    """The authors' ST2 (uniform attention, dropout on at test time): by default the compiled
    forward with fast_dropout's masks, seeded from torch's generator (the values torch's
    layers give with those masks; no near-tie settling, the draw decides); compiled=False
    keeps torch's layers and torch's own masks."""
    from herdrl.models.compiled_step import compiled_available
    from herdrl.models.fast_dropout import use_fast_dropout

    path, model = _save(tmp_path, "st2", "multi", 5, 2, profile="authors")
    if not compiled_available(model):
        pytest.skip("this torch build's sgemm_ cannot serve the compiled forward")
    loaded = load_policy(path)
    fast = loaded.policy
    assert loaded.dropout_masks == "hashed" and fast.tie_margin is None
    assert fast.model.training and fast.model.compiled_inference
    torch_masks = load_policy(path, compiled=False)
    assert torch_masks.dropout_masks == "torch"
    assert torch_masks.policy.model.training and not torch_masks.policy.model.compiled_inference
    slow = torch_masks.policy.model
    use_fast_dropout(slow)  # torch's layers with the hashed masks
    frames = torch.randn(200, 3, 7, 14)
    with torch.no_grad():
        torch.manual_seed(5)
        got = fast.model(frames)
        torch.manual_seed(5)
        want = slow(frames)
        torch.manual_seed(6)
        other = fast.model(frames)
    torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-5)
    assert (got - other).abs().max() > 1e-3  # the masks follow torch's generator


def test_unreadable_files_are_not_cannot_run(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"")
    with pytest.raises(ValueError, match="is not a herdrl checkpoint") as err:
        load_policy(bad, "5H")
    assert not isinstance(err.value, CannotRun)
    with pytest.raises(FileNotFoundError):
        load_policy(tmp_path / "missing.pt")


@pytest.mark.parametrize("variant,humans,other", [("multi", 5, 2), ("single", 5, 0),
                                                   ("multi", 20, 1)])
@pytest.mark.parametrize("method", ["lm-sarl", "lstm-rl", "gat-drl"])
def test_compiled_forward_is_the_default_and_agrees_with_torch(tmp_path, method, variant,
                                                                humans, other):
    from herdrl.models.compiled_step import (
        CHUNK_ROWS,
        EVALUATION_COMPILED,
        compiled_available,
    )

    path, model = _save(tmp_path, method, variant, humans, other)
    if not compiled_available(model):
        pytest.skip("this torch build's sgemm_ cannot serve the compiled forward")
    loaded = load_policy(path).policy
    fast = loaded.model
    slow = load_policy(path, compiled=False).policy.model
    assert not slow.compiled_inference
    assert method in EVALUATION_COMPILED  # all three evaluate through the compiled forward
    assert fast.compiled_inference and loaded.tie_margin is not None
    n = humans + other
    rows = torch.randn(3 * CHUNK_ROWS // n + 5, n, model.input_dim)  # several chunks
    with torch.no_grad():
        got, want = fast(rows), slow(rows)
    assert torch.allclose(got, want, rtol=1e-4, atol=1e-5), (got - want).abs().max()
    with torch.no_grad():  # a batch of one sample is not chunked
        assert torch.allclose(fast(rows[:1]), slow(rows[:1]), rtol=1e-4, atol=1e-5)
    assert fast(rows[:4]).requires_grad  # with gradients: torch's layers


@pytest.mark.parametrize("method,variant,humans,other", [
    ("her-drl", "multi", 5, 2), ("hor-drl", "single", 5, 0), ("her-drl-nocate", "multi", 20, 1)])
def test_relational_evaluation_in_chunks_gives_one_calls_bits(tmp_path, method, variant,
                                                               humans, other):
    from herdrl.models.relational_fused import (
        EVAL_CHUNK,
        FusedRelational,
        chunk_bounds,
        chunks_exact,
        fused_available,
        packed_weights,
        parameter_spans,
    )

    assert chunk_bounds(2 * EVAL_CHUNK + 3) == [0, EVAL_CHUNK, 2 * EVAL_CHUNK + 3]
    assert chunk_bounds(EVAL_CHUNK + 40) == [0, EVAL_CHUNK, EVAL_CHUNK + 40]
    assert chunk_bounds(7) == [0, 7]

    if not fused_available():
        pytest.skip("the compiled HeR/HoR-DRL forward is off in this process")
    path, model = _save(tmp_path, method, variant, humans, other)
    if not chunks_exact():
        pytest.skip("chunked HeR/HoR-DRL evaluation is off here (its probe saw other bits)")
    one = load_policy(path, threads=1).policy.model
    two = load_policy(path, threads=2).policy.model
    assert two.__dict__["_fused_threads"] == 2
    flat = packed_weights(model)
    single_call = FusedRelational(model, parameter_spans(model))
    for b in (5 * EVAL_CHUNK + 17, 3 * EVAL_CHUNK + 2, 20 * EVAL_CHUNK + 64):
        rows = torch.randn(b, humans + other, model.input_dim)
        whole = single_call.value(rows, flat)  # threads=None: one compiled call
        with torch.no_grad():
            assert torch.equal(one(rows), whole), b
            assert torch.equal(two(rows), whole), b
            assert torch.equal(model(rows), whole), b  # acting's default: chunks, one thread
    assert "_fused_threads" not in model.__dict__