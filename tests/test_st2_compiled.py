"""ST2's compiled learning step and forward (herdrl/models/st2_compiled.py) against torch
autograd on the same batch, with the same dropout masks.

In training mode both sides draw their dropout seeds from torch's generator in the same order
(the torch model with use_fast_dropout, the compiled step through CompiledValueNet), so they
drop the same elements. Tolerance as for the other baselines (test_compiled_baselines.py):
loss within 1e-5 relative, every gradient within 1e-4 of autograd's relative to that
parameter's largest autograd entry (float64 autograd in eval mode, float32 in training mode).
"""
from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch
from numba import njit

from herdrl.learn.updates import CompiledUpdate, make_update
from herdrl.models import build_model
from herdrl.models import st2_compiled as st2c
from herdrl.models.blas import HAVE_SGEMM, _scratch, erf_, vexp_
from herdrl.models.compiled_step import CompiledValueNet, parameter_order
from herdrl.models.fast_dropout import use_fast_dropout
from herdrl.models.flat_parameters import flatten_parameters

pytestmark = pytest.mark.skipif(not HAVE_SGEMM, reason="this torch build exports no sgemm_")

SCENES = [("single", 5, 0), ("multi", 5, 2), ("multi", 20, 1), ("multi", 5, 0),
          ("multi", 3, 1), ("single", 1, 0)]
IDS = [f"{v}-{h}H{o}O" for v, h, o in SCENES]


ATTENTIONS = [False, True]  # the paper's softmax attention, the authors' uniform one
ATTENTION_IDS = ["paper-attention", "authors-attention"]


def _pair(variant, humans, others, seed=0, authors=False):
    torch.manual_seed(seed)
    model = build_model("st2", variant, humans, others, authors_attention=authors)
    reference = build_model("st2", variant, humans, others, authors_attention=authors)
    reference.load_state_dict(model.state_dict())
    use_fast_dropout(reference)
    flat, spans = flatten_parameters(model, parameter_order(model))
    return model, reference, flat, spans


def _batch(model, n, b=23, seed=1):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(b, 3, n, model.input_dim, generator=g), torch.randn(b, generator=g)


def _worst(flat, spans, reference):
    worst = 0.0
    for name, p in reference.named_parameters():
        offset, size = spans[name]
        got = flat.grad[offset:offset + size].double()
        want = p.grad.reshape(-1).double()
        worst = max(worst, ((got - want).abs().max() / want.abs().max()).item())
    return worst


@pytest.mark.parametrize("authors", ATTENTIONS, ids=ATTENTION_IDS)
@pytest.mark.parametrize("scene", SCENES, ids=IDS)
def test_eval_mode_loss_and_every_gradient_equal_float64_autograds(scene, authors):
    variant, humans, others = scene
    model, reference, flat, spans = _pair(variant, humans, others, authors=authors)
    model.eval()
    exact = copy.deepcopy(reference).double().eval()
    states, targets = _batch(model, humans + others)
    loss = CompiledValueNet(model, flat).step(states, targets)
    want = torch.nn.functional.mse_loss(exact(states.double()), targets.double())
    want.backward()
    assert abs(loss - want.item()) <= 1e-5 * want.item()
    assert _worst(flat, spans, exact) <= 1e-4


@pytest.mark.parametrize("authors", ATTENTIONS, ids=ATTENTION_IDS)
@pytest.mark.parametrize("scene", SCENES, ids=IDS)
def test_training_mode_drops_what_torch_drops_and_gives_its_gradients(scene, authors):
    variant, humans, others = scene
    model, reference, flat, spans = _pair(variant, humans, others, authors=authors)
    model.train()
    reference.train()
    states, targets = _batch(model, humans + others)
    torch.manual_seed(7)
    loss = CompiledValueNet(model, flat).step(states, targets)
    after_compiled = torch.randint(0, 2**62, (1,)).item()
    torch.manual_seed(7)
    want = torch.nn.functional.mse_loss(reference(states), targets)
    after_torch = torch.randint(0, 2**62, (1,)).item()
    want.backward()
    assert after_compiled == after_torch  # the same draws from torch's generator
    assert abs(loss - want.item()) <= 1e-5 * want.item()
    assert _worst(flat, spans, reference) <= 1e-4
    torch.manual_seed(8)  # other masks: another loss (dropout really is on)
    assert CompiledValueNet(model, flat).step(states, targets) != pytest.approx(loss, rel=1e-6)


@pytest.mark.parametrize("authors", ATTENTIONS, ids=ATTENTION_IDS)
def test_values_in_chunks_draw_the_masks_of_one_call(authors):
    model, reference, flat, _ = _pair("multi", 5, 2, authors=authors)
    model.train()
    reference.train()
    states, _ = _batch(model, 7, b=130)
    net = CompiledValueNet(model, flat)
    torch.manual_seed(3)
    chunked = net.value(states)  # st2_compiled.value's default chunk is < 130 samples
    torch.manual_seed(3)
    with torch.no_grad():
        want = reference(states)
    torch.testing.assert_close(chunked, want, rtol=1e-5, atol=1e-5)
    model.eval()
    reference.eval()
    with torch.no_grad():
        torch.testing.assert_close(net.value(states), reference(states), rtol=1e-5, atol=1e-5)


def test_the_trainer_takes_the_compiled_step_for_either_attention():
    paper = build_model("st2", "multi", 5, 2, authors_attention=False)
    assert isinstance(make_update(paper, 1e-3, "auto"), CompiledUpdate)
    authors = build_model("st2", "multi", 5, 2, authors_attention=True)
    assert isinstance(make_update(authors, 1e-3, "auto"), CompiledUpdate)
    assert make_update(copy.deepcopy(paper), 1e-3, "auto", "bfloat16").precision == "bfloat16"
    with pytest.raises(ValueError, match="expects frames of shape"):
        CompiledValueNet(paper).value(torch.zeros(4, 7, 14))


def test_bfloat16_products_stay_within_their_stated_bound():
    """bfloat16 operands in the Linear layers (float32 elsewhere): the gradient as a whole
    within 10 % of float32 autograd's in norm, cosine >= 0.99, and really rounded."""
    model, reference, flat, spans = _pair("multi", 5, 2)
    model.eval()
    reference.eval()
    states, targets = _batch(model, 7, b=100)
    CompiledValueNet(model, flat, "bfloat16").step(states, targets)
    torch.nn.functional.mse_loss(reference(states), targets).backward()
    got = flat.grad.double()
    want = torch.cat([p.grad.reshape(-1) for p in reference.parameters()]).double()
    rel = ((got - want).norm() / want.norm()).item()
    cosine = torch.nn.functional.cosine_similarity(got, want, dim=0).item()
    assert rel <= 0.10 and cosine >= 0.99, (rel, cosine)
    assert _worst(flat, spans, reference) > 1e-3  # not the float32 path


def test_vector_erf_and_exp_match_libm():
    x = np.linspace(-9.0, 9.0, 20001, dtype=np.float32)
    s = _scratch()
    out = np.empty_like(x)
    erf_(x, out, s)
    want = np.array([math.erf(v) for v in x.astype(np.float64)])
    assert np.abs(out - want).max() <= 2e-7
    y = np.linspace(-80.0, 10.0, 20001, dtype=np.float32)
    e = y.copy()
    vexp_(e, s)
    want = np.exp(y.astype(np.float64))
    assert (np.abs(e - want) / want).max() <= 1e-6


@pytest.mark.parametrize("authors", ATTENTIONS, ids=ATTENTION_IDS)
def test_values_shared_out_among_threads_draw_the_masks_of_one_call(authors):
    model, _, flat, _ = _pair("multi", 5, 2, authors=authors)
    states, _ = _batch(model, 7, b=150)  # 4 parts of 48 samples with 3 threads, 2 of 96 with 2
    for train in (True, False):
        model.train(train)
        torch.manual_seed(5)
        one = CompiledValueNet(model, flat).value(states)
        for threads in (2, 3):
            torch.manual_seed(5)
            got = CompiledValueNet(model, flat, threads=threads).value(states)
            assert torch.equal(got, one), (train, threads)
    model.train()  # the masks differ between samples: the parts did not reuse one offset
    torch.manual_seed(5)
    twice = CompiledValueNet(model, flat, threads=2).value(torch.cat([states[:96]] * 2))
    assert not torch.equal(twice[:96], twice[96:])


def _stacks(model, n, envs, actions, seed=3):
    g = torch.Generator().manual_seed(seed)
    history = torch.randn(envs, 2, n, model.input_dim, generator=g)
    lookahead = torch.randn(envs, actions, n, model.input_dim, generator=g)
    stacks = torch.cat([history[:, None].expand(-1, actions, -1, -1, -1), lookahead[:, :, None]],
                       dim=2)
    return history, lookahead, stacks


@pytest.mark.parametrize("authors", ATTENTIONS, ids=ATTENTION_IDS)
@pytest.mark.parametrize("scene", SCENES, ids=IDS)
def test_history_encoded_once_gives_the_values_of_the_whole_stacks(scene, authors):
    variant, humans, others = scene
    model, _, flat, _ = _pair(variant, humans, others, authors=authors)
    model.eval()
    n = humans + others  # one row per other agent
    history, lookahead, stacks = _stacks(model, n, envs=5, actions=81)  # 405: 9 chunks of 48
    net = CompiledValueNet(model, flat)
    whole = net.value(stacks.reshape(-1, 3, n, model.input_dim)).reshape(5, 81)
    shared = net.value_with_history(history, lookahead)
    assert shared.shape == (5, 81)
    assert (shared - whole).abs().max().item() <= 1e-6
    with torch.no_grad():
        want = model.double()(stacks.double().reshape(-1, 3, n, model.input_dim)).reshape(5, 81)
    assert ((shared.double() - want).abs().max() / want.abs().max()).item() <= 1e-5
    # another history for one environment changes that environment's values only
    history2 = history.clone()
    history2[2] += 1.0
    moved = CompiledValueNet(model.float(), flat).value_with_history(history2, lookahead)
    changed = (moved != shared).any(dim=1)
    assert changed.tolist() == [False, False, True, False, False]


def test_history_values_are_the_same_bits_for_every_thread_count():
    model, _, flat, _ = _pair("multi", 5, 2)
    model.eval()
    history, lookahead, _ = _stacks(model, 7, envs=3, actions=81)
    one = CompiledValueNet(model, flat).value_with_history(history, lookahead)
    for threads in (2, 3):
        got = CompiledValueNet(model, flat, threads=threads).value_with_history(history, lookahead)
        assert torch.equal(got, one), threads


def test_history_values_refuse_dropout_and_bad_shapes():
    model, _, flat, _ = _pair("multi", 5, 2)
    history, lookahead, _ = _stacks(model, 7, envs=2, actions=4)
    net = CompiledValueNet(model, flat)
    with pytest.raises(ValueError, match="without dropout"):
        net.value_with_history(history, lookahead)  # training mode: dropout on
    model.eval()
    with pytest.raises(ValueError, match="expects history"):
        net.value_with_history(history[:, :1], lookahead)
    with pytest.raises(ValueError, match="expects history"):
        net.value_with_history(history, lookahead[:1])
    with pytest.raises(ValueError, match="expects history"):
        net.value_with_history(history[:, :, :6], lookahead)
    # through the model: only where the compiled forward runs without dropout
    assert model.value_with_history(history, lookahead) is None  # compiled forward off
    from herdrl.models.compiled_step import use_compiled_inference
    assert use_compiled_inference(model)
    with torch.no_grad():
        got = model.value_with_history(history, lookahead)
        model.train()
        assert model.value_with_history(history, lookahead) is None
    model.eval()
    assert torch.equal(got, net.value_with_history(history, lookahead))


# The loops st2_compiled's LayerNorm and GELU replaced: one row at a time, each sum in strict
# j order, GELU over the whole array. The faster versions must give their bits exactly.
@njit(cache=True)
def _strict_layer_norm(g, b, x, rows, c):
    y, xh, rstd = np.empty_like(x), np.empty_like(x), np.empty(rows, np.float32)
    inv_c = np.float32(1.0 / c)
    for r in range(rows):
        row = x[r * c:(r + 1) * c]
        mean = np.float32(0.0)
        for j in range(c):
            mean += row[j]
        mean *= inv_c
        var = np.float32(0.0)
        for j in range(c):
            d = row[j] - mean
            var += d * d
        s = np.float32(1.0) / np.sqrt(var * inv_c + st2c.LN_EPS)
        rstd[r] = s
        for j in range(c):
            v = (row[j] - mean) * s
            xh[r * c + j] = v
            y[r * c + j] = v * g[j] + b[j]
    return y, xh, rstd


@njit(cache=True)
def _strict_layer_norm_backward(g, dy, xh, rstd, rows, c, dg, db, dx):
    inv_c = np.float32(1.0 / c)
    dxh = np.empty(c, np.float32)
    for r in range(rows):
        m1 = np.float32(0.0)
        m2 = np.float32(0.0)
        for j in range(c):
            d, x = dy[r * c + j], xh[r * c + j]
            dg[j] += d * x
            db[j] += d
            v = d * g[j]
            dxh[j] = v
            m1 += v
            m2 += v * x
        m1 *= inv_c
        m2 *= inv_c
        for j in range(c):
            dx[r * c + j] += rstd[r] * (dxh[j] - m1 - xh[r * c + j] * m2)


def _bits(a):
    return np.ascontiguousarray(a).view(np.uint32)


@pytest.mark.parametrize("rows", [1, 7, 8, 9, 23, 2100, 2101])
def test_layer_norm_gives_the_bits_of_the_row_by_row_loop(rows):
    rng = np.random.default_rng(rows)
    c = 128
    P = rng.standard_normal(2 * c).astype(np.float32)
    norm = np.array([0, c], np.int64)
    # rows of different offsets and spreads, where the order of a sum shows in its last bits
    x = (rng.standard_normal((rows, c)) * rng.uniform(0.01, 50, (rows, 1))
         + rng.uniform(-20, 20, (rows, 1))).astype(np.float32).ravel()
    y, xh, rstd = np.empty_like(x), np.empty_like(x), np.empty(rows, np.float32)
    st2c._layer_norm(P, norm, x, rows, c, y, xh, rstd)
    want = _strict_layer_norm(P[:c], P[c:], x, rows, c)
    for got, ref in zip((y, xh, rstd), want):
        assert np.array_equal(_bits(got), _bits(ref))

    dy = rng.standard_normal(rows * c).astype(np.float32)
    G0 = rng.standard_normal(2 * c).astype(np.float32)
    dx0 = rng.standard_normal(rows * c).astype(np.float32)
    G, dx = G0.copy(), dx0.copy()
    st2c._layer_norm_backward(P, G, norm, dy, xh, rstd, rows, c, dx, True)
    dg, db, dx_ref = G0[:c].copy(), G0[c:].copy(), dx0.copy()
    _strict_layer_norm_backward(P[:c], dy, xh, rstd, rows, c, dg, db, dx_ref)
    assert np.array_equal(_bits(G), _bits(np.concatenate([dg, db])))
    assert np.array_equal(_bits(dx), _bits(dx_ref))
    fresh = np.full_like(dx, np.nan)  # accumulate=False overwrites every entry
    st2c._layer_norm_backward(P, G0.copy(), norm, dy, xh, rstd, rows, c, fresh, False)
    dx_zero = np.zeros_like(dx0)
    _strict_layer_norm_backward(P[:c], dy, xh, rstd, rows, c, dg.copy(), db.copy(), dx_zero)
    assert np.array_equal(_bits(fresh), _bits(dx_zero))


@pytest.mark.parametrize("n", [0, 1, 2047, 2048, 2049, 3 * 2048 + 5])
def test_gelu_in_chunks_gives_the_bits_of_whole_array_passes(n):
    rng = np.random.default_rng(n)
    # with |u| > 13, phi(u)'s exponent is floored (EXP_FLOOR)
    u = (rng.standard_normal(n) * rng.choice([0.1, 3.0, 20.0], n)).astype(np.float32)
    s = _scratch()
    half = np.float32(0.5)
    cdf = np.empty_like(u)
    erf_(u * st2c._SQRT_HALF, cdf, s)
    cdf = half + half * cdf
    pdf = np.maximum(-half * u * u, st2c.EXP_FLOOR)
    vexp_(pdf, s)
    pdf = pdf * st2c._INV_SQRT_2PI
    got, du = u.copy(), np.empty_like(u)
    st2c._gelu(got, du, s)
    assert np.array_equal(_bits(got), _bits(u * cdf))
    assert np.array_equal(_bits(du), _bits(cdf + u * pdf))
    inference = u.copy()  # no derivative wanted: the same outputs
    st2c._gelu(inference, np.empty(0, np.float32), s)
    assert np.array_equal(_bits(inference), _bits(got))
