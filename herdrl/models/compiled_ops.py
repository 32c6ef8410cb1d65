"""Compiled (numba) building blocks of the baselines' learning steps: Linear layers and MLPs
forward and backward, column sums, and the tables that say where each layer's weights lie.

The models that compose them (lm_sarl_compiled.py, lstm_rl_compiled.py) keep all their
parameters in one flat float32 buffer P (the model's Parameters are views into it, see
flat_parameters.py) and write their gradients into a second one, G. A Linear is described by
one row of an int64 table: (weight offset, bias offset, out features, in features); an MLP by
a (depth, 4) table and its number of layers. Activations are 1-D float32 buffers holding
row-major (rows, features) matrices. Unlike relational_fused.py, nothing here reproduces
torch's summation order: these paths are checked against autograd within a tolerance
(tests/test_compiled_baselines.py), not bit for bit.
"""
from __future__ import annotations

import numpy as np
from numba import njit
from torch import nn

from herdrl.models.blas import mm

# One Linear: weight offset, bias offset, out features, in features
W, B, OUT, IN = 0, 1, 2, 3


def mlp_table(model: nn.Module, spans: dict, nets: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """(tab (len(nets), depth, 4) int64, nl (len(nets),) int64) for the nn.Sequential MLPs
    `nets` of `model` (attribute names), given the flat buffer's spans (name -> (offset, size))."""
    layers = []
    for net in nets:
        seq = getattr(model, net)
        layers.append([(f"{net}.{j}", m) for j, m in enumerate(seq) if isinstance(m, nn.Linear)])
    depth = max(len(ls) for ls in layers)
    tab = np.zeros((len(nets), depth, 4), np.int64)
    nl = np.zeros(len(nets), np.int64)
    for k, ls in enumerate(layers):
        nl[k] = len(ls)
        for j, (name, m) in enumerate(ls):
            tab[k, j] = (spans[f"{name}.weight"][0], spans[f"{name}.bias"][0],
                         m.out_features, m.in_features)
    return tab, nl


@njit(cache=True)
def relu_(x):
    zero = np.float32(0.0)
    for r in range(x.size):
        v = x[r]
        x[r] = max(v, zero)


@njit(cache=True)
def relu_grad_(d, out):
    """d = d where out > 0 else 0, in place (out: the ReLU's output)."""
    zero = np.float32(0.0)
    for r in range(d.size):
        d[r] = d[r] if out[r] > zero else zero


# Loops over zero-based views (a[c] for c in range(a.size)): LLVM vectorises those; with
# computed offsets (a[base + c]) it did not (relational_fused.py measured 4x).
@njit(cache=True)
def add_into(a, b):
    """a += b (same length)."""
    for c in range(a.size):
        a[c] += b[c]


@njit(cache=True)
def mul_into(a, b):
    """a *= b (same length)."""
    for c in range(a.size):
        a[c] *= b[c]


@njit(cache=True)
def copy_into(a, b):
    for c in range(a.size):
        a[c] = b[c]


@njit(cache=True)
def col_sums(d, rows, cols, out, beta):
    """out[:cols] = beta * out[:cols] + d.sum(0) for d (rows, cols) row-major."""
    acc = out[:cols]
    if beta == 0.0:
        acc[:] = 0.0
    for r in range(rows):
        add_into(acc, d[r * cols:(r + 1) * cols])


@njit(cache=True)
def add_bias(y, bias, rows, cols):
    """y (rows, cols) = bias in every row."""
    for r in range(rows):
        copy_into(y[r * cols:(r + 1) * cols], bias)


# `low`: matrix products in bfloat16 (float32 accumulation, blas.mm); everything else float32
@njit(cache=True)
def linear(P, layer, x, rows, low, s):
    """x (rows, in) @ W^T + b -> (rows, out), a new buffer."""
    out, inp = layer[OUT], layer[IN]
    y = np.empty(rows * out, np.float32)
    add_bias(y, P[layer[B]:layer[B] + out], rows, out)
    mm(False, True, rows, out, inp, x, inp, P[layer[W]:layer[W] + out * inp], inp, y, out,
       1.0, low, s)
    return y


@njit(cache=True)
def linear_grads(G, layer, x, dy, rows, beta, low, s):
    """G[weight] = beta G[weight] + dy^T x, G[bias] = beta G[bias] + column sums of dy."""
    out, inp = layer[OUT], layer[IN]
    mm(True, False, out, inp, rows, dy, out, x, inp, G[layer[W]:layer[W] + out * inp], inp,
       beta, low, s)
    col_sums(dy, rows, out, G[layer[B]:layer[B] + out], beta)


@njit(cache=True)
def linear_input_grad(P, layer, dy, rows, low, s):
    """dy (rows, out) @ W -> (rows, in), a new buffer."""
    out, inp = layer[OUT], layer[IN]
    dx = np.empty(rows * inp, np.float32)
    mm(False, False, rows, inp, out, dy, out, P[layer[W]:layer[W] + out * inp], inp, dx, inp,
       0.0, low, s)
    return dx


@njit(cache=True)
def mse_grad(v, y):
    """(mean squared error of v against y, its gradient 2 (v - y) / B as float32)."""
    b = v.size
    dv = np.empty(b, np.float32)
    loss = 0.0
    for i in range(b):
        diff = v[i] - y[i]
        loss += diff * diff
        dv[i] = np.float32(2.0 / b) * diff
    return loss / b, dv


@njit(cache=True)
def mlp_forward(P, tab, first, last, x, rows, relu_last, low, s):
    """Layers first..last-1 of an MLP table, ReLU after each but the MLP's last (and after
    that one too if relu_last). Returns [x, out_first, ..., out_last-1]."""
    acts = [x]
    nl = last
    for j in range(first, last):
        y = linear(P, tab[j], acts[-1], rows, low, s)
        if j < nl - 1 or relu_last:
            relu_(y)
        acts.append(y)
    return acts


@njit(cache=True)
def mlp_backward(P, G, tab, first, last, acts, dy, rows, relu_last, need_input_grad, low, s):
    """The gradients of an mlp_forward(P, tab, first, last, ...) whose list is `acts`, for dy =
    d loss / d acts[-1] (overwritten). Returns d loss / d acts[0] (dy itself when not needed)."""
    for j in range(last - 1, first - 1, -1):
        if j < last - 1 or relu_last:
            relu_grad_(dy, acts[j - first + 1])
        linear_grads(G, tab[j], acts[j - first], dy, rows, 0.0, low, s)
        if j == first and not need_input_grad:
            return dy
        dy = linear_input_grad(P, tab[j], dy, rows, low, s)
    return dy


# exp without libm: numba calls libm's scalar expf (no SVML in this llvmlite), ~20 ns each,
# which made the LSTM's gates slower than torch's. Cephes' expf instead, written so that LLVM
# vectorises it: e^x = 2^k e^r, k = round(x / ln 2), |r| <= ln 2 / 2, e^r a degree-7
# polynomial (relative error ~1e-7 over the clamped range), 2^k built in the exponent bits.
_LOG2E = np.float32(1.4426950408889634)
_LN2_HI, _LN2_LO = np.float32(0.693359375), np.float32(-2.12194440e-4)


@njit(cache=True)
def exp_(x, bits):
    """x = exp(x) in place (1-D float32; arguments clamped to [-87, 88]); bits: an int32
    scratch array at least as long."""
    n = x.size
    for j in range(n):
        v = min(max(x[j], np.float32(-87.0)), np.float32(88.0))
        k = np.floor(v * _LOG2E + np.float32(0.5))
        r = v - k * _LN2_HI - k * _LN2_LO
        p = np.float32(1.9875691500e-4)
        p = p * r + np.float32(1.3981999507e-3)
        p = p * r + np.float32(8.3334519073e-3)
        p = p * r + np.float32(4.1665795894e-2)
        p = p * r + np.float32(1.6666665459e-1)
        p = p * r + np.float32(5.0000001201e-1)
        x[j] = p * r * r + r + np.float32(1.0)
        bits[j] = (np.int32(k) + np.int32(127)) << np.int32(23)
    scale = bits[:n].view(np.float32)
    for j in range(n):
        x[j] *= scale[j]


@njit(cache=True)
def sigmoid_(x, bits):
    """x = 1 / (1 + exp(-x)) in place."""
    for j in range(x.size):
        x[j] = -x[j]
    exp_(x, bits)
    one = np.float32(1.0)
    for j in range(x.size):
        x[j] = one / (one + x[j])


@njit(cache=True)
def tanh_(x, bits):
    """x = tanh(x) = 1 - 2 / (exp(2x) + 1) in place (absolute error ~1e-7)."""
    two = np.float32(2.0)
    for j in range(x.size):
        x[j] = two * x[j]
    exp_(x, bits)
    one = np.float32(1.0)
    for j in range(x.size):
        x[j] = one - two / (x[j] + one)
