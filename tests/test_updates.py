"""The hand-written HeR/HoR-DRL backward (herdrl.models.relational_kernel, herdrl.updates)
against torch autograd on the layer-by-layer reference form of the same network."""
from __future__ import annotations

import copy

import pytest
import torch

from herdrl.models import build_model
from herdrl.models.relational_kernel import RelationalKernel
from herdrl.updates import AutogradUpdate, KernelUpdate, flatten_parameters, make_update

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
        assert torch.allclose(p, q, atol=1e-6), name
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
    assert isinstance(make_update(build_model("hor-drl", "multi", 5, 2), 1e-3), KernelUpdate)
    assert isinstance(make_update(sarl, 1e-3), AutogradUpdate)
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
