"""The compiled learning steps of LM-SARL, LSTM-RL and GAT-DRL (herdrl/models/compiled_step.py) against
torch autograd on the same batch, and the trainer's use of them.

Tolerance: loss and value within 1e-5 relative; every gradient within 1e-4 of autograd's,
relative to that parameter's largest autograd gradient entry, or, for a parameter whose
gradient is zero in exact arithmetic (LM-SARL's last attention bias: softmax ignores a shift)
and so pure rounding in both, within 1e-4 of the model's largest gradient entry.
"""
from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from herdrl.learn.updates import AutogradUpdate, CompiledUpdate, make_update
from herdrl.models import build_model
from herdrl.models.blas import HAVE_SGEMM
from herdrl.models.compiled_step import (
    CompiledValueNet,
    packed_value,
    parameter_order,
    use_compiled_inference,
)
from herdrl.models.flat_parameters import flatten_parameters

pytestmark = pytest.mark.skipif(not HAVE_SGEMM, reason="this torch build exports no sgemm_")

METHODS = ("lm-sarl", "lstm-rl", "gat-drl")
# zero gradient in exact arithmetic (a softmax ignores a shift of its scores): LM-SARL's score
# bias and GAT-DRL's attention logit biases
ZERO_GRADIENT = {"attention.4.bias", "gat0.w_a.2.bias", "gat1.w_a.2.bias"}
# GAT-DRL's second attention layer: gradients whose float32 rounding error (autograd's too) is
# ~1e-4 of their size (see the first test)
ILL_CONDITIONED = {"gat1.w_a.0.weight", "gat1.w_a.0.bias", "gat1.w_a.2.weight"}
# (variant, humans, other robots): the paper's two settings, a 20-human scene, 0 and 1 other
# robots in the multi-robot variant, and a single agent
SCENES = [("single", 5, 0), ("multi", 5, 2), ("multi", 20, 1), ("multi", 5, 0),
          ("multi", 3, 1), ("single", 1, 0)]


def _pair(method, variant, humans, others, seed=0):
    torch.manual_seed(seed)
    model = build_model(method, variant, humans, others)
    if method == "gat-drl":  # its ReLU-terminated head can start dead (V = 0, no gradient)
        with torch.no_grad():
            model.value_net[-2].bias += 0.5
    reference = build_model(method, variant, humans, others)
    reference.load_state_dict(model.state_dict())
    flat, spans = flatten_parameters(model, parameter_order(model))
    return model, reference, flat, spans


def _batch(model, n, b=37, seed=1):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(b, n, model.input_dim, generator=g), torch.randn(b, generator=g)


def _step_errors(method, scene, batch_seed: int = 1):
    """One compiled learning step and autograd's, in float32 and float64, on batch
    `batch_seed`: (compiled loss, float32 autograd's loss, {parameter: (compiled error,
    float32 autograd's error)}, (model, reference, flat, states)). An error is the largest
    deviation from float64 autograd's gradient, relative to that gradient's largest entry (or,
    where it is zero in exact arithmetic, to the largest entry of all gradients)."""
    variant, humans, others = scene
    model, reference, flat, spans = _pair(method, variant, humans, others)
    exact = copy.deepcopy(reference).double()
    states, targets = _batch(model, humans + others, seed=batch_seed)
    loss = CompiledValueNet(model, flat).step(states, targets)
    ref_loss = torch.nn.functional.mse_loss(reference(states), targets)
    ref_loss.backward()
    torch.nn.functional.mse_loss(exact(states.double()), targets.double()).backward()
    grads = {n: p.grad for n, p in exact.named_parameters()}
    single = {n: p.grad.double() for n, p in reference.named_parameters()}
    overall = max(g.abs().max().item() for g in grads.values())
    errors = {}
    for name, ref in grads.items():
        offset, size = spans[name]
        ours = flat.grad[offset:offset + size].view_as(ref).double()
        scale = ref.abs().max().item()
        if scale < 1e-6 * overall:  # zero in exact arithmetic: both are rounding
            scale = overall
        errors[name] = ((ours - ref).abs().max().item() / scale,
                        (single[name] - ref).abs().max().item() / scale)
    return loss, ref_loss.item(), errors, (model, reference, flat, states)


def _median_errors(method, scene, name, draws: int = 8):
    """The medians over `draws` batches of _step_errors' pair for `name`. Where a gradient is a
    small difference of larger terms, one batch's rounding error is luck: on GAT-DRL's second
    attention layer (20 humans) the compiled step's error ranged from 0.2x to 7x float32
    autograd's over 8 batches (both up to 1.6e-3), so a single draw cannot rank them."""
    errors = np.array([_step_errors(method, scene, s)[2][name] for s in range(1, draws + 1)])
    return tuple(float(v) for v in np.median(errors, axis=0))


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("scene", SCENES, ids=lambda s: f"{s[0]}-{s[1]}H{s[2]}O")
def test_loss_value_and_every_gradient_equal_autograds(method, scene):
    """Against autograd on the same batch, in float64 (the exact answer, up to 1e-16) and in
    float32: each gradient within 1e-4 of the float64 one, or, where the gradient is
    ill-conditioned (GAT-DRL's second attention layer, whose softmax gradient is a small
    difference of larger terms), no further from it than twice float32 autograd's own error:
    on this batch, or else in the median over 8 batches (_median_errors)."""
    loss, ref_loss, errors, (model, reference, flat, states) = _step_errors(method, scene)
    assert abs(loss - ref_loss) <= 1e-5 * ref_loss
    for name, (err, torch_err) in errors.items():
        if err > max(1e-4, 2 * torch_err):  # one draw of an ill-conditioned sum: judge several
            err, torch_err = _median_errors(method, scene, name)
        assert err <= max(1e-4, 2 * torch_err), f"{name}: relative error {err:.2e} " \
                                                 f"(float32 autograd's: {torch_err:.2e})"
    with torch.no_grad():
        want = reference(states)
    got = CompiledValueNet(model, flat).value(states)
    assert torch.allclose(got, want, rtol=1e-5, atol=1e-6 * want.abs().max().item())


@pytest.mark.parametrize("method", METHODS)
def test_a_wrong_gradient_would_be_caught(method):
    """The check above can fail: perturbing one weight of the compiled copy moves its loss and
    gradients away from autograd's."""
    model, reference, flat, spans = _pair(method, "multi", 5, 2)
    with torch.no_grad():
        flat[0] += 0.5
    states, targets = _batch(model, 7)
    CompiledValueNet(model, flat).step(states, targets)
    torch.nn.functional.mse_loss(reference(states), targets).backward()
    name = parameter_order(model)[0]
    offset, size = spans[name]
    ref = dict(reference.named_parameters())[name].grad
    assert (flat.grad[offset:offset + size].view_as(ref) - ref).abs().max() > 1e-4 * ref.abs().max()


@pytest.mark.parametrize("method", METHODS)
def test_adam_steps_follow_autograd(method):
    """Ten Adam steps through CompiledUpdate and through AutogradUpdate from the same weights
    end at the same weights (within float32 rounding, see the bound below)."""
    torch.manual_seed(3)
    a = build_model(method, "multi", 5, 2)
    b = build_model(method, "multi", 5, 2)
    b.load_state_dict(a.state_dict())
    compiled, autograd = CompiledUpdate(a, 1e-3), AutogradUpdate(b, 1e-3)
    for k in range(10):
        states, targets = _batch(a, 7, b=100, seed=10 + k)
        la, lb = compiled.step(states, targets), autograd.step(states, targets)
        assert abs(la.item() - lb.item()) <= 1e-4 * lb.item()
    for (name, p), (_, q) in zip(a.named_parameters(), b.named_parameters()):
        if name in ZERO_GRADIENT:  # Adam turns rounding noise into +-lr steps both ways
            assert (p - q).abs().max() <= 10 * 1e-3
            continue
        if name in ILL_CONDITIONED:
            # float32 autograd itself is ~1e-4 off here, and the few entries whose gradient is
            # rounding-sized take noise-driven Adam steps (on AVX2 48 of gat1.w_a.0's 4096 moved
            # up to 1.7e-3 apart): 98 % within 10 % of the travel, every one within the travel
            diff = (p - q).abs().detach().flatten()
            assert diff.quantile(0.98) <= 0.1 * 10 * 1e-3, name
            assert diff.max() <= 10 * 1e-3, name
            continue
        # within 1e-4 of the weights' size, or 1 % of the distance ten Adam steps of lr 1e-3
        # can move a weight (Adam normalises a near-zero, rounding-sized gradient to ~lr)
        assert (p - q).abs().max() <= max(1e-4 * q.abs().max(), 0.01 * 10 * 1e-3), name


def test_step_rows_gathers_the_minibatch():
    torch.manual_seed(0)
    model = build_model("lm-sarl", "multi", 5, 2)
    twin = build_model("lm-sarl", "multi", 5, 2)
    twin.load_state_dict(model.state_dict())
    storage = torch.randn(50, 1, 7, model.input_dim)
    targets = torch.randn(50)
    idx = np.array([3, 3, 49, 0, 17])
    first, second = CompiledUpdate(model, 1e-3), CompiledUpdate(twin, 1e-3)
    loss = first.step_rows(storage, targets, idx)
    assert torch.tensor(loss) == second.step(storage[idx, 0], targets[idx])
    for p, q in zip(model.parameters(), twin.parameters()):
        assert torch.equal(p, q)
    with pytest.raises(ValueError, match="minibatch indices"):
        first.step_rows(storage, targets, np.array([50]))
    with pytest.raises(ValueError, match=r"replay storage must be \(C, 1, N, D\)"):
        first.step_rows(storage[:, 0], targets, idx)


def test_bad_inputs_are_refused_with_the_reason():
    model = build_model("lstm-rl", "multi", 5, 2)
    flat, _ = flatten_parameters(model, parameter_order(model))
    net = CompiledValueNet(model, flat)
    with pytest.raises(ValueError, match=r"expects rows of shape \(B, N, 14\)"):
        net.step(torch.zeros(4, 7, 13), torch.zeros(4))
    with pytest.raises(ValueError, match="targets must be float32 of shape"):
        net.step(torch.zeros(4, 7, 14), torch.zeros(5))
    with pytest.raises(ValueError, match="float32 rows"):
        net.value(torch.zeros(4, 7, 14, dtype=torch.float64))
    with pytest.raises(ValueError, match="no compiled step for her-drl"):
        CompiledValueNet(build_model("her-drl", "multi", 5, 2))


def test_auto_picks_the_compiled_step_for_the_baselines_and_both_st2_attentions():
    for method in METHODS:
        assert isinstance(make_update(build_model(method, "multi", 5, 2), 1e-3, "auto"),
                          CompiledUpdate)
    paper_st2 = build_model("st2", "multi", 5, 2, authors_attention=False)
    assert isinstance(make_update(paper_st2, 1e-3, "auto"), CompiledUpdate)
    assert isinstance(make_update(build_model("st2", "multi", 5, 2), 1e-3, "auto"),
                      CompiledUpdate)  # the authors' uniform attention
    assert isinstance(make_update(build_model("lm-sarl", "multi", 5, 2), 1e-3, "autograd"),
                      AutogradUpdate)


def test_compiled_inference_is_opt_in_and_follows_the_weights():
    """A model computes V through torch unless the trainer opted it in; then V without
    gradients is the compiled forward with the current weights (packed per call), within
    float32 rounding of torch's, and a weight change is seen at once."""
    torch.manual_seed(0)
    model = build_model("lm-sarl", "multi", 5, 2)
    states = torch.randn(20, 7, 14)
    with torch.no_grad():
        torch_v = model(states)
    assert not model.compiled_inference
    assert use_compiled_inference(model)
    assert not use_compiled_inference(build_model("lstm-rl", "multi", 5, 2))  # torch is faster
    with torch.no_grad():
        compiled_v = model(states)
        assert torch.allclose(compiled_v, torch_v, rtol=1e-5, atol=1e-6)
        model.mlp3[-1].bias += 1.0
        assert torch.allclose(model(states), compiled_v + 1.0, rtol=1e-5, atol=1e-5)
        assert torch.equal(model(states), packed_value(model, states))
    model(states).sum().backward()  # with gradients: torch's forward, as before
    assert model.mlp1[0].weight.grad is not None


@pytest.mark.parametrize("method", [*METHODS, "st2"])
def test_a_training_run_with_the_compiled_step_is_the_same_twice(tmp_path, method):
    """`auto` takes the compiled step (and, but for LSTM-RL, the compiled forward for acting
    and TD targets; ST2 in the paper profile, with dropout); the same seed gives the same logs
    and best.pt; another seed does not."""
    from herdrl.learn.train import TrainConfig, Trainer
    from tests.test_train import TINY, log_rows

    cfg = {**TINY, "method": method, "episodes": 8, "val_workers": 0}
    runs = []
    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        trainer = Trainer(TrainConfig(**{**cfg, "seed": seed}), tmp_path / name, progress=False)
        assert isinstance(trainer.learner, CompiledUpdate)
        assert getattr(trainer.model, "compiled_inference", False) == (method != "lstm-rl")
        trainer.run()
        runs.append(tmp_path / name)
    a, b, c = runs
    assert log_rows(a) == log_rows(b) != log_rows(c)
    assert log_rows(a, "val_log.csv") == log_rows(b, "val_log.csv")
    pa = torch.load(a / "best.pt", weights_only=True)["state_dict"]
    pb = torch.load(b / "best.pt", weights_only=True)["state_dict"]
    assert all(torch.equal(pa[k], pb[k]) for k in pa)


def test_bfloat16_products_stay_within_their_stated_bound():
    """LM-SARL with bfloat16 matrix products (float32 accumulation, master weights, softmax):
    the loss within 1e-2 of autograd's float32 one; each parameter's gradient within 0.25 of
    autograd's in norm (relative) and at cosine >= 0.98 with it (measured here: 0.05-0.16 and
    >= 0.989; sums over 700 rows with cancellation magnify the 2^-9 input rounding). The
    score bias (zero gradient in exact arithmetic) is left out. Whether training tolerates
    this is an experiment, not this test: docs/speed.md."""
    model, reference, flat, spans = _pair("lm-sarl", "multi", 5, 2)
    states, targets = _batch(model, 7, b=100)
    loss = CompiledValueNet(model, flat, "bfloat16").step(states, targets)
    ref_loss = torch.nn.functional.mse_loss(reference(states), targets)
    ref_loss.backward()
    assert abs(loss - ref_loss.item()) <= 1e-2 * ref_loss.item()
    worst = 0.0
    for name, p in reference.named_parameters():
        if name in ZERO_GRADIENT:
            continue
        offset, size = spans[name]
        ours, ref = flat.grad[offset:offset + size], p.grad.reshape(-1)
        rel = ((ours - ref).norm() / ref.norm()).item()
        assert rel <= 0.25, f"{name}: norm-relative error {rel:.3f}"
        assert torch.nn.functional.cosine_similarity(ours, ref, dim=0) >= 0.98, name
        worst = max(worst, rel)
    assert worst > 1e-3  # the products really were rounded (not the float32 path)


def test_precision_is_checked_where_it_is_set():
    from herdrl.learn.train import TrainConfig

    with pytest.raises(ValueError, match="exists for LM-SARL's and ST2's compiled steps only"):
        TrainConfig(method="her-drl", precision="bfloat16")
    with pytest.raises(ValueError, match="exists for LM-SARL's and ST2's compiled steps only"):
        TrainConfig(method="lm-sarl", precision="bfloat16", backward="autograd")
    with pytest.raises(ValueError, match="precision must be one of"):
        TrainConfig(method="lm-sarl", precision="float16")
    with pytest.raises(ValueError, match="lstm-rl's compiled step runs in float32"):
        make_update(build_model("lstm-rl", "multi", 5, 2), 1e-3, "auto", "bfloat16")
    update = make_update(build_model("lm-sarl", "multi", 5, 2), 1e-3, "auto", "bfloat16")
    assert update.precision == "bfloat16"


def test_a_blas_that_disagrees_with_torch_turns_the_compiled_steps_off(monkeypatch):
    """Where sgemm_ does not give torch.mm's products, auto falls back to autograd and an
    explicit compiled step is refused with the reason."""
    from herdrl.models import compiled_step

    monkeypatch.setattr(compiled_step, "sgemm_agrees_with_torch", lambda: False)
    compiled_step._blas_agrees.cache_clear()
    try:
        model = build_model("lm-sarl", "multi", 5, 2)
        assert isinstance(make_update(model, 1e-3, "auto"), AutogradUpdate)
        assert not use_compiled_inference(model)
        with pytest.raises(ValueError, match="does not give torch.mm's products"):
            CompiledValueNet(model)
    finally:
        compiled_step._blas_agrees.cache_clear()


@pytest.mark.parametrize("method", METHODS)
def test_values_shared_out_among_threads_are_the_same_bits(method):
    model, _, flat, _ = _pair(method, "multi", 5, 2)
    states, _ = _batch(model, 7, b=700)  # ~5 chunks of CHUNK_ROWS rows
    one = CompiledValueNet(model, flat).value(states)
    for threads in (2, 3):
        got = CompiledValueNet(model, flat, threads=threads).value(states)
        assert torch.equal(got, one), (method, threads)
    model.__dict__.pop("_compiled_net", None)
    assert use_compiled_inference(model, threads=2) == (method != "lstm-rl")
    if method != "lstm-rl":
        assert torch.equal(packed_value(model, states), one)
    with pytest.raises(ValueError, match="threads must be an integer >= 1"):
        CompiledValueNet(model, flat, threads=0)
    with pytest.raises(ValueError, match="threads must be an integer >= 1"):
        use_compiled_inference(model, threads=1.5)
