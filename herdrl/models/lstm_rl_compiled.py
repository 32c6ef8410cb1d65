"""LSTM-RL's forward and learning step as one compiled call each (the maths of lstm_rl.py).

For B samples of N rows (rows r = b N + t, t the LSTM's time step): u = mlp1(x) (single
robot) or x itself (multi robot), then torch's LSTM cell with h_-1 = c_-1 = 0,
    z_t = W_ih u_t + b_ih + b_hh + W_hh h_t-1,  (i, f, g, o) = (σ, σ, tanh, σ)(z_t),
    c_t = f c_t-1 + i g,  h_t = o tanh(c_t),
and V = mlp([self; h_N-1]). The input products W_ih u_t of all steps are one matrix product;
the recurrent ones read and write time step t of the (rows, .) buffers in place, as a (B, .)
matrix with row stride N (gemm_ld). Backward through time accumulates d W_hh over the steps
and takes d W_ih, d b from the stacked gate gradients at the end.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from herdrl.models.blas import _gemm, _scratch, gemm_ld
from herdrl.models.common import SELF_DIM
from herdrl.models.compiled_ops import (
    add_bias,
    add_into,
    col_sums,
    copy_into,
    mlp_backward,
    mlp_forward,
    mlp_table,
    mse_grad,
    sigmoid_,
    tanh_,
)

PRECISIONS = ("float32",)  # overhead-bound: bfloat16 products would gain nothing


def layout(model, spans: dict, precision: str = "float32") -> tuple:
    """(tab, nl, lstm (4,) int64 offsets of W_ih, W_hh, b_ih, b_hh, hidden, input width)."""
    if model.mlp1 is not None:
        tab, nl = mlp_table(model, spans, ["mlp1", "mlp"])
    else:
        head, head_nl = mlp_table(model, spans, ["mlp"])
        tab = np.zeros((2,) + head.shape[1:], np.int64)
        tab[1], nl = head[0], np.array([0, head_nl[0]], np.int64)
    lstm = model.lstm
    offsets = np.array([spans[f"lstm.{n}_l0"][0] for n in
                        ("weight_ih", "weight_hh", "bias_ih", "bias_hh")], np.int64)
    return tab, nl, offsets, lstm.hidden_size, lstm.input_size


@njit(cache=True)
def _forward(X, P, tab, nl, lo, hidden, width, s):
    """Buffers are time-major, (N, B, .): block t holds every sample's step t."""
    b, n = X.shape[0], X.shape[1]
    rows, g4 = b * n, 4 * hidden
    bh, bg = b * hidden, b * g4
    enc = mlp_forward(P, tab[0], 0, nl[0], X.ravel(), rows, False, False, s)
    u = enc[-1]  # sample-major (B, N, width): step t of sample i is row i n + t
    w_ih, w_hh = P[lo[0]:lo[0] + g4 * width], P[lo[1]:lo[1] + g4 * hidden]
    gates = np.empty(n * bg, np.float32)  # pre-activations, then activations (i, f, g, o)
    add_bias(gates, P[lo[2]:lo[2] + g4], rows, g4)
    for r in range(rows):
        add_into(gates[r * g4:(r + 1) * g4], P[lo[3]:lo[3] + g4])
    cell = np.empty(n * bh, np.float32)
    tanh_c = np.empty(n * bh, np.float32)
    h = np.empty(n * bh, np.float32)
    bits = np.empty(max(bg, bh), np.int32)
    one, two, zero = np.float32(1.0), np.float32(2.0), np.float32(0.0)
    for t in range(n):
        z = gates[t * bg:(t + 1) * bg]
        gemm_ld(False, True, b, g4, width, u[t * width:], n * width, w_ih, width, z, g4,
                1.0, s)
        if t > 0:
            _gemm(False, True, b, g4, hidden, h[(t - 1) * bh:t * bh], w_hh, z, 1.0, s)
        # tanh(x) = 2 sigmoid(2x) - 1: one sigmoid over the whole block, then fix g
        for i in range(b):
            for k in range(2 * hidden, 3 * hidden):
                z[i * g4 + k] *= two
        sigmoid_(z, bits)
        cb, hb = t * bh, t * bh
        for i in range(b):
            zb = i * g4
            for k in range(hidden):
                gg = two * z[zb + 2 * hidden + k] - one
                z[zb + 2 * hidden + k] = gg
                prev = cell[cb - bh + i * hidden + k] if t > 0 else zero
                cell[cb + i * hidden + k] = z[zb + hidden + k] * prev + z[zb + k] * gg
        tc = tanh_c[t * bh:(t + 1) * bh]
        copy_into(tc, cell[t * bh:(t + 1) * bh])
        tanh_(tc, bits)
        for i in range(b):
            zb = i * g4 + 3 * hidden
            for k in range(hidden):
                h[hb + i * hidden + k] = z[zb + k] * tc[i * hidden + k]
    zw = SELF_DIM + hidden
    zin = np.empty(b * zw, np.float32)
    last = h[(n - 1) * bh:]
    for i in range(b):
        copy_into(zin[i * zw:i * zw + SELF_DIM], X[i, 0, :SELF_DIM])
        copy_into(zin[i * zw + SELF_DIM:(i + 1) * zw], last[i * hidden:(i + 1) * hidden])
    head = mlp_forward(P, tab[1], 0, nl[1], zin, b, False, False, s)
    return enc, gates, cell, tanh_c, h, head


@njit(cache=True, nogil=True)
def value(X, P, tab, nl, lo, hidden, width):
    s = _scratch()
    head = _forward(X, P, tab, nl, lo, hidden, width, s)[-1]
    return head[-1].copy()


@njit(cache=True)
def step(X, y, P, G, tab, nl, lo, hidden, width):
    """Writes every gradient of MSE(V(X), y) into G; returns the loss."""
    s = _scratch()
    b, n = X.shape[0], X.shape[1]
    rows, g4 = b * n, 4 * hidden
    bh, bg = b * hidden, b * g4
    enc, gates, cell, tanh_c, h, head = _forward(X, P, tab, nl, lo, hidden, width, s)
    loss, dv = mse_grad(head[-1], y)
    dz = mlp_backward(P, G, tab[1], 0, nl[1], head, dv, b, False, True, False, s)
    zw = SELF_DIM + hidden
    dh = np.empty(bh, np.float32)
    for i in range(b):
        copy_into(dh[i * hidden:(i + 1) * hidden], dz[i * zw + SELF_DIM:(i + 1) * zw])
    dc = np.zeros(bh, np.float32)
    dgates = np.empty(n * bg, np.float32)
    u = enc[-1]
    w_ih, w_hh = P[lo[0]:lo[0] + g4 * width], P[lo[1]:lo[1] + g4 * hidden]
    gw_ih, gw_hh = G[lo[0]:lo[0] + g4 * width], G[lo[1]:lo[1] + g4 * hidden]
    gw_hh[:] = 0.0
    du = np.empty(rows * width, np.float32)
    one = np.float32(1.0)
    for t in range(n - 1, -1, -1):
        a, dg = gates[t * bg:(t + 1) * bg], dgates[t * bg:(t + 1) * bg]
        for i in range(b):
            ai, dgi = a[i * g4:(i + 1) * g4], dg[i * g4:(i + 1) * g4]
            tci = tanh_c[t * bh + i * hidden:t * bh + (i + 1) * hidden]
            dhi, dci = dh[i * hidden:(i + 1) * hidden], dc[i * hidden:(i + 1) * hidden]
            for k in range(hidden):
                gi, gf = ai[k], ai[hidden + k]
                gg, go = ai[2 * hidden + k], ai[3 * hidden + k]
                tc = tci[k]
                dcv = dci[k] + dhi[k] * go * (one - tc * tc)
                prev = cell[(t - 1) * bh + i * hidden + k] if t > 0 else np.float32(0.0)
                dgi[k] = dcv * gg * gi * (one - gi)
                dgi[hidden + k] = dcv * prev * gf * (one - gf)
                dgi[2 * hidden + k] = dcv * gi * (one - gg * gg)
                dgi[3 * hidden + k] = dhi[k] * tc * go * (one - go)
                dci[k] = dcv * gf
        # d W_ih += dz_t^T u_t (u_t: rows t of every sample, row stride n); d u_t = dz_t W_ih
        gemm_ld(True, False, g4, width, b, dg, g4, u[t * width:], n * width, gw_ih, width,
                0.0 if t == n - 1 else 1.0, s)
        gemm_ld(False, False, b, width, g4, dg, g4, w_ih, width, du[t * width:], n * width,
                0.0, s)
        if t > 0:  # d W_hh += dz_t^T h_t-1; d h_t-1 = dz_t W_hh
            _gemm(True, False, g4, hidden, b, dg, h[(t - 1) * bh:t * bh], gw_hh, 1.0, s)
            _gemm(False, False, b, hidden, g4, dg, w_hh, dh, 0.0, s)
    col_sums(dgates, rows, g4, G[lo[2]:lo[2] + g4], 0.0)
    copy_into(G[lo[3]:lo[3] + g4], G[lo[2]:lo[2] + g4])
    if nl[0] > 0:
        mlp_backward(P, G, tab[0], 0, nl[0], enc, du, rows, False, False, False, s)
    return loss
