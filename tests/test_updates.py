"""The hand-written HeR/HoR-DRL backward (herdrl.models.relational_kernel, herdrl.learn.updates)
against torch autograd on the layer-by-layer reference form of the same network, and the fused
compiled step (herdrl.models.relational_fused) against the torch kernel, bit for bit."""
from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from herdrl.learn.updates import (
    AutogradUpdate,
    FusedUpdate,
    KernelUpdate,
    flatten_parameters,
    make_update,
)
from herdrl.models import build_model, relational_fused
from herdrl.models.relational_kernel import RelationalKernel

needs_sgemm = pytest.mark.skipif(not relational_fused.fused_available(),
                                 reason="the fused step is off here: no BLAS sgemm_, or its "
                                        "fence found a bit that differs (the fused "
                                        "step is for x86-64 Linux wheels)")

# (method, variant, humans, other robots): both graphs, both layouts, the nocate rows, a
# one-node "other robots" block, a single human, and more agents than the paper's scenarios
CASES = [("her-drl", "multi", 5, 2), ("her-drl", "multi", 5, 1), ("her-drl", "single", 5, 0),
         ("her-drl", "single", 1, 0), ("hor-drl", "multi", 5, 2), ("hor-drl", "single", 5, 0),
         ("her-drl-nocate", "multi", 5, 2), ("hor-drl-nocate", "multi", 6, 3),
         ("her-drl", "multi", 8, 3)]


def reference_value(model, x):
    """V through the module's layer form (DenseRelationalConv modules, checked against PyG in
    test_models.py), not through the kernel."""
    return model.value_net(model.robot_feature(x)).squeeze(-1)


def batch(model, b=37, seed=1):
    g = torch.Generator().manual_seed(seed)
    n = model.humans + model.other_robots
    x = torch.randn(b, n, model.input_dim, generator=g)
    return x, torch.randn(b, generator=g)


@pytest.mark.parametrize("method,variant,humans,others", CASES)
def test_kernel_forward_equals_the_layer_form(method, variant, humans, others):
    torch.manual_seed(0)
    model = build_model(method, variant, humans, others)
    x, _ = batch(model)
    with torch.no_grad():
        assert torch.allclose(model(x), reference_value(model, x), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("method,variant,humans,others", CASES)
def test_kernel_gradients_equal_autograd(method, variant, humans, others):
    torch.manual_seed(0)
    model = build_model(method, variant, humans, others)
    x, y = batch(model)
    loss = torch.nn.functional.mse_loss(reference_value(model, x), y)
    loss.backward()
    grads = {n: torch.full_like(p, float("nan")) for n, p in model.named_parameters()}
    stacked = {}
    for c in ("conv1", "conv2"):
        conv = getattr(model, c)
        e, o, i = conv.rel_weight.shape
        stacked[c] = (None, torch.full((2 * e, o * i), float("nan")))
    kernel = RelationalKernel(model, grads, stacked)
    with torch.no_grad():
        value, saved = kernel.forward(x, keep=True)
        kernel.backward(saved, (value - y) * (2.0 / len(y)))
    for c in ("conv1", "conv2"):  # the stacked gradient holds rel_weight's then root_weight's
        e = getattr(model, c).rel_weight.shape[0]
        g = stacked[c][1].view(2, e, *getattr(model, c).rel_weight.shape[1:])
        grads[f"{c}.rel_weight"], grads[f"{c}.root_weight"] = g[0], g[1]
    for name, p in model.named_parameters():
        scale = float(p.grad.abs().max()) + 1e-12
        err = float((grads[name] - p.grad).abs().max()) / scale
        assert err < 1e-4, f"{name}: relative error {err:.2e}"


def test_kernel_handles_an_empty_batch():
    model = build_model("her-drl", "multi", 5, 2)
    with torch.no_grad():
        assert model(torch.zeros(0, 7, 14)).shape == (0,)


@pytest.mark.parametrize("method,variant,humans,others", CASES[:3] + CASES[4:5])
def test_kernel_update_takes_autograd_adams_steps(method, variant, humans, others):
    torch.manual_seed(0)
    model = build_model(method, variant, humans, others)
    twin = copy.deepcopy(model)
    ref, fast = AutogradUpdate(model, 1e-3), KernelUpdate(twin, 1e-3)
    for k in range(5):
        x, y = batch(model, seed=10 + k)
        loss_ref, loss_fast = ref.step(x, y), fast.step(x, y)
        assert loss_fast.item() == pytest.approx(loss_ref.item(), rel=1e-5)
    for (name, p), q in zip(model.named_parameters(), twin.parameters()):
        # Adam normalises a rounding-sized gradient entry to a +-lr step: the odd entry (on
        # AVX2 1 of value_net.2's 15000, by 3.4e-6) may part by up to the 5 steps' travel
        diff = (p - q).abs().detach().flatten()
        assert (diff > 1e-6).float().mean() <= 1e-3 and diff.max() <= 5 * 1e-3, name
    assert int(fast.optimizer.state[fast.flat]["step"]) == 5
    moved = (torch.cat([p.reshape(-1) for p in twin.parameters()])
             - torch.cat([p.reshape(-1) for p in build_model(method, variant, humans,
                                                             others).parameters()]))
    assert moved.abs().max() > 1e-4  # the steps did change the weights


def test_flattened_parameters_are_the_models_own():
    torch.manual_seed(0)
    model = build_model("her-drl", "multi", 5, 2)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    names = [n for n, _ in model.named_parameters()]
    flat, spans = flatten_parameters(model, names[::-1])
    assert flat.numel() == sum(v.numel() for v in before.values())
    assert all(torch.equal(model.state_dict()[k], v) for k, v in before.items())
    with torch.no_grad():
        flat.add_(1.0)  # writing the flat buffer changes the module's parameters
    assert all(torch.equal(model.state_dict()[k], v + 1) for k, v in before.items())
    model.load_state_dict(before)  # and loading a state dict writes into the buffer
    assert torch.equal(flat[:spans[names[-1]][1]], before[names[-1]].reshape(-1))
    with pytest.raises(ValueError, match="every parameter once"):
        flatten_parameters(build_model("her-drl", "multi", 5, 2), names[:-1])


def test_make_update_picks_and_refuses():
    sarl = build_model("lm-sarl", "multi", 5, 2)
    fastest = FusedUpdate if relational_fused.fused_available() else KernelUpdate
    assert type(make_update(build_model("hor-drl", "multi", 5, 2), 1e-3)) is fastest
    assert type(make_update(build_model("her-drl", "multi", 5, 2), 1e-3, "kernel")) is KernelUpdate
    assert isinstance(make_update(sarl, 1e-3, "autograd"), AutogradUpdate)
    assert isinstance(make_update(build_model("st2", "multi", 5, 2), 1e-3, "autograd"),
                      AutogradUpdate)
    assert isinstance(make_update(build_model("her-drl", "multi", 5, 2), 1e-3, "autograd"),
                      AutogradUpdate)
    with pytest.raises(ValueError, match="HeR-DRL / HoR-DRL only"):
        make_update(sarl, 1e-3, "kernel")
    with pytest.raises(ValueError, match="unknown backward"):
        make_update(sarl, 1e-3, "fast")


def test_backward_without_gradient_buffers_is_refused():
    model = build_model("her-drl", "multi", 5, 2)
    x, y = batch(model)
    kernel = RelationalKernel(model)  # the inference form: no gradient views
    with torch.no_grad():
        value, saved = kernel.forward(x, keep=True)
        with pytest.raises(ValueError, match="needs `grads` and `stacked`"):
            kernel.backward(saved, value - y)


# ---------------------------------------------------------------- the fused step
@needs_sgemm
@pytest.mark.parametrize("method,variant,humans,others", CASES + [("hor-drl", "single", 20, 0)])
@pytest.mark.parametrize("b", [100, 37, 1])
def test_fused_step_is_bitwise_the_torch_kernel(method, variant, humans, others, b):
    """Same loss, same gradient bits, same V: the fused call is the kernel's maths and order
    (the same sgemm_ calls; biases summed in torch's order), so training does not change.
    A one-row batch (not a training shape) is held to float32 rounding instead, 1e-6 of each
    gradient: for it torch's kernels take other paths than sgemm_ on some CPUs (seen on AVX2;
    bitwise on the AVX-512 machines)."""
    torch.manual_seed(0)
    model = build_model(method, variant, humans, others)
    kernel, fused = KernelUpdate(model, 1e-3), FusedUpdate(copy.deepcopy(model), 1e-3)
    x, y = batch(model, b=b)
    with torch.no_grad():
        value, saved = kernel.kernel.forward(x, keep=True)
        diff = value - y
        kernel.kernel.backward(saved, diff * (2.0 / diff.numel()))
    fused.flat.grad.fill_(float("nan"))  # every gradient must be written
    loss = fused.fused.step(x, y)
    if b == 1:
        assert loss == pytest.approx(diff.square().mean().item(), rel=1e-5)
        for name, (offset, size) in kernel.spans.items():
            got = fused.flat.grad[offset:offset + size]
            want = kernel.flat.grad[offset:offset + size]
            assert (got - want).abs().max() <= 1e-6 * want.abs().max() + 1e-12, name
        torch.testing.assert_close(fused.fused.value(x), value, rtol=1e-5, atol=1e-6)
        return
    assert loss == diff.square().mean().item()
    for name, (offset, size) in kernel.spans.items():
        assert torch.equal(fused.flat.grad[offset:offset + size],
                           kernel.flat.grad[offset:offset + size]), name
    assert torch.equal(fused.fused.value(x), value)
    with torch.no_grad():  # what acting and validation call: the compiled forward
        assert torch.equal(model(x), value)


@needs_sgemm
@pytest.mark.parametrize("method,variant,humans,others", [("her-drl", "multi", 5, 2),
                                                          ("her-drl", "single", 20, 0)])
def test_inference_goes_through_the_compiled_forward_and_tracks_the_weights(
        method, variant, humans, others, monkeypatch):
    torch.manual_seed(0)
    model = build_model(method, variant, humans, others)
    x, _ = batch(model, b=1296)
    calls = []
    real = relational_fused.inference_value
    monkeypatch.setattr(relational_fused, "inference_value",
                        lambda m, s: calls.append(len(s)) or real(m, s))
    with torch.no_grad():
        before = model(x)
        assert torch.equal(before, RelationalKernel(model).forward(x))
        model.value_net[0].bias.add_(0.5)  # the packed weights are the current ones
        after = model(x)
        assert torch.equal(after, RelationalKernel(model).forward(x))
        assert not torch.equal(before, after)
    assert calls == [1296, 1296]
    out = model(x)  # gradients on: the torch kernel, differentiable
    assert out.requires_grad and calls == [1296, 1296]


@pytest.mark.parametrize("backward", ["autograd", "kernel", "fused"])
def test_a_step_on_replay_rows_is_the_step_on_the_gathered_batch(backward):
    if backward == "fused" and not relational_fused.fused_available():
        pytest.skip("the fused step is off here (relational_fused.fused_fence)")
    torch.manual_seed(0)
    model = build_model("her-drl", "multi", 5, 2)
    rows, plain = make_update(model, 1e-3, backward), make_update(copy.deepcopy(model), 1e-3,
                                                                  backward)
    storage, targets = torch.randn(50, 1, 7, 14), torch.randn(50)
    idx = np.random.default_rng(0).integers(0, 50, 20)
    loss = rows.step_rows(storage, targets, idx)
    expected = plain.step(storage[torch.from_numpy(idx), 0], targets[torch.from_numpy(idx)])
    assert isinstance(loss, float) and loss == expected.item()
    assert all(torch.equal(p, q) for p, q in zip(model.parameters(), plain.model.parameters()))
    if backward == "fused":
        for bad in (np.array([0, 50]), np.array([-1]), np.zeros(0, np.int64)):
            with pytest.raises(ValueError, match="minibatch indices"):
                rows.step_rows(storage, targets, bad)
        with pytest.raises(ValueError, match=r"replay storage must be \(C, 1, N, D\)"):
            rows.step_rows(storage[:, 0], targets, idx)


@needs_sgemm
def test_fused_adam_steps_equal_the_kernels():
    torch.manual_seed(0)
    model = build_model("her-drl", "multi", 5, 2)
    kernel, fused = KernelUpdate(model, 1e-3), FusedUpdate(copy.deepcopy(model), 1e-3)
    for k in range(5):
        x, y = batch(model, seed=20 + k)
        assert torch.equal(kernel.step(x, y), fused.step(x, y))
    assert torch.equal(kernel.flat, fused.flat)
    assert not torch.equal(kernel.flat, KernelUpdate(build_model("her-drl", "multi", 5, 2),
                                                     1e-3).flat)


@pytest.mark.parametrize("rows", [1, 5, 15, 16, 17, 99, 100, 255, 256, 257, 700, 4100])
@pytest.mark.parametrize("cols", [1, 3, 4, 7, 8, 32, 33, 64, 96, 150])
def test_column_sums_follow_torchs_order(rows, cols):
    g = torch.Generator().manual_seed(rows * 1000 + cols)
    d = torch.randn(rows, cols, generator=g) * torch.rand(rows, 1, generator=g) * 10
    out = np.full(cols, np.nan, np.float32)
    relational_fused._col_sums(d.numpy().ravel(), rows, cols, out, relational_fused.VEC)
    assert np.array_equal(out, d.sum(0).numpy())
    naive = d.numpy().sum(0, dtype=np.float64).astype(np.float32)  # and they are sums
    assert np.allclose(out, naive, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("missing", ["symbol", "disagrees"])
def test_without_sgemm_the_fused_step_is_refused_and_auto_keeps_the_kernel(monkeypatch,
                                                                          missing):
    monkeypatch.setattr(relational_fused, "_VERDICT", [])  # the fence runs again, for this test
    if missing == "symbol":
        monkeypatch.setattr(relational_fused, "HAVE_SGEMM", False)
        monkeypatch.setattr(relational_fused, "SGEMM_MISSING", "libtorch_cpu.so exports no "
                                                               "BLAS sgemm_")
        why = "exports no BLAS sgemm_"
    else:  # the symbol exists but computes something else (e.g. an ILP64 BLAS)
        monkeypatch.setattr(relational_fused, "sgemm_agrees_with_torch", lambda: False)
        why = "sgemm_ and torch.mm disagree"
    model = build_model("her-drl", "multi", 5, 2)
    assert type(make_update(model, 1e-3)) is KernelUpdate
    with pytest.raises(ValueError, match=f"off in this process .*{why}"):
        make_update(build_model("her-drl", "multi", 5, 2), 1e-3, "fused")
    with torch.no_grad():  # inference falls back to the torch kernel too
        x, _ = batch(model)
        assert torch.equal(model(x), RelationalKernel(model).forward(x))


@needs_sgemm
def test_fused_step_checks_its_input():
    fused = FusedUpdate(build_model("her-drl", "multi", 5, 2), 1e-3)
    with pytest.raises(ValueError, match="exactly 7 agents"):
        fused.step(torch.zeros(4, 6, 14), torch.zeros(4))
    with pytest.raises(ValueError, match=r"rows of shape \(B, N, 14\)"):
        fused.step(torch.zeros(4, 7, 13), torch.zeros(4))
    with pytest.raises(ValueError, match="expects float32 rows"):
        fused.step(torch.zeros(4, 7, 14, dtype=torch.float64), torch.zeros(4))
    with pytest.raises(ValueError, match=r"targets must be float32 of shape \(4,\)"):
        fused.step(torch.zeros(4, 7, 14), torch.zeros(5))
    with pytest.raises(ValueError, match="at least one sample"):
        fused.step(torch.zeros(0, 7, 14), torch.zeros(0))
    assert fused.fused.value(torch.zeros(0, 7, 14)).shape == (0,)
