"""LM-SARL's forward and learning step as one compiled call each (the maths of lm_sarl.py).

For B samples of N rows (rows r = b N + k):
    e = mlp1(x) (ReLU-terminated), f = mlp2(e), m_b = mean_k e_bk,
    a1 = ReLU(W_L e + W_R m + b1)   (the attention's first Linear on [e; m], split in two so
                                     that W_R m is computed once per sample, not per row),
    s = the attention's remaining layers (a1 -> 100 -> 1), w = softmax_k s,
    p_b = sum_k w_bk f_bk, V = mlp3([self_b; p_b]).
Backward, with g = d loss / d p: d f_bk = w_bk g_b, d w_bk = f_bk . g_b,
d s_bk = w_bk (d w_bk - sum_j w_bj d w_bj); through the attention's first layer
d W_L = d a1^T e, d W_R = (sum_k d a1)^T m, d e += d a1 W_L + (sum_k d a1) W_R / N.

With `low` (precision "bfloat16") every matrix product rounds its two operands to bfloat16
and accumulates in float32 (blas.mm, MKL's AMX kernel); weights, gradients, activations, the
softmax and Adam stay float32 (the master weights).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from herdrl.models.blas import _scratch, mm
from herdrl.models.common import SELF_DIM
from herdrl.models.compiled_ops import (
    OUT,
    B,
    W,
    col_sums,
    mlp_backward,
    mlp_forward,
    mlp_table,
    mse_grad,
    relu_,
    relu_grad_,
)

NETS = ["mlp1", "mlp2", "attention", "mlp3"]


PRECISIONS = ("float32", "bfloat16")


def layout(model, spans: dict, precision: str = "float32") -> tuple:
    """(tab, nl, low): the MLP tables, and whether the matrix products run in bfloat16."""
    return (*mlp_table(model, spans, NETS), precision == "bfloat16")


@njit(cache=True)
def _forward(X, P, tab, nl, low, s):
    b, n = X.shape[0], X.shape[1]
    rows = b * n
    x = X.ravel()
    enc = mlp_forward(P, tab[0], 0, nl[0], x, rows, True, low, s)
    e = enc[-1]
    de_ = tab[0, nl[0] - 1, OUT]  # 100
    feat = mlp_forward(P, tab[1], 0, nl[1], e, rows, False, low, s)
    f = feat[-1]
    df_ = tab[1, nl[1] - 1, OUT]  # 50
    m = np.zeros(b * de_, np.float32)
    for i in range(b):
        for k in range(n):
            base = (i * n + k) * de_
            for c in range(de_):
                m[i * de_ + c] += e[base + c]
    inv_n = np.float32(1.0 / n)
    for c in range(m.size):
        m[c] *= inv_n
    att0 = tab[2, 0]
    h = att0[OUT]
    w0 = att0[W]
    mr = np.empty(b * h, np.float32)  # W_R m + b1, once per sample
    mm(False, True, b, h, de_, m, de_, P[w0 + de_:], 2 * de_, mr, h, 0.0, low, s)
    for i in range(b):
        for c in range(h):
            mr[i * h + c] += P[att0[B] + c]
    a1 = np.empty(rows * h, np.float32)
    for i in range(b):
        for k in range(n):
            a1[(i * n + k) * h:(i * n + k + 1) * h] = mr[i * h:(i + 1) * h]
    mm(False, True, rows, h, de_, e, de_, P[w0:], 2 * de_, a1, h, 1.0, low, s)
    relu_(a1)
    att = mlp_forward(P, tab[2], 1, nl[2], a1, rows, False, low, s)
    score = att[-1]
    weight = np.empty(rows, np.float32)
    for i in range(b):
        top = score[i * n]
        for k in range(1, n):
            top = max(top, score[i * n + k])
        total = np.float32(0.0)
        for k in range(n):
            v = np.exp(score[i * n + k] - top)
            weight[i * n + k] = v
            total += v
        for k in range(n):
            weight[i * n + k] /= total
    z = np.zeros(b * (SELF_DIM + df_), np.float32)
    width = SELF_DIM + df_
    for i in range(b):
        for c in range(SELF_DIM):
            z[i * width + c] = X[i, 0, c]
        for k in range(n):
            wk = weight[i * n + k]
            base = (i * n + k) * df_
            for c in range(df_):
                z[i * width + SELF_DIM + c] += wk * f[base + c]
    head = mlp_forward(P, tab[3], 0, nl[3], z, b, False, low, s)
    return enc, feat, m, a1, att, weight, head


@njit(cache=True, nogil=True)
def value(X, P, tab, nl, low):
    s = _scratch()
    head = _forward(X, P, tab, nl, low, s)[-1]
    return head[-1].copy()


@njit(cache=True)
def step(X, y, P, G, tab, nl, low):
    """Writes every gradient of MSE(V(X), y) into G; returns the loss."""
    s = _scratch()
    b, n = X.shape[0], X.shape[1]
    rows = b * n
    enc, feat, m, a1, att, weight, head = _forward(X, P, tab, nl, low, s)
    loss, dv = mse_grad(head[-1], y)
    dz = mlp_backward(P, G, tab[3], 0, nl[3], head, dv, b, False, True, low, s)
    e, f = enc[-1], feat[-1]
    de_, df_ = tab[0, nl[0] - 1, OUT], tab[1, nl[1] - 1, OUT]
    width = SELF_DIM + df_
    dfeat = np.empty(rows * df_, np.float32)
    dscore = np.empty(rows, np.float32)
    for i in range(b):
        g = dz[i * width + SELF_DIM:(i + 1) * width]
        mean_dw = np.float32(0.0)
        for k in range(n):
            r = i * n + k
            wk = weight[r]
            dw = np.float32(0.0)
            for c in range(df_):
                dw += f[r * df_ + c] * g[c]
                dfeat[r * df_ + c] = wk * g[c]
            dscore[r] = dw
            mean_dw += wk * dw
        for k in range(n):
            r = i * n + k
            dscore[r] = weight[r] * (dscore[r] - mean_dw)
    da1 = mlp_backward(P, G, tab[2], 1, nl[2], att, dscore, rows, False, True, low, s)
    relu_grad_(da1, a1)
    att0 = tab[2, 0]
    h, w0 = att0[OUT], att0[W]
    da1_sum = np.zeros(b * h, np.float32)
    for i in range(b):
        for k in range(n):
            base = (i * n + k) * h
            for c in range(h):
                da1_sum[i * h + c] += da1[base + c]
    mm(True, False, h, de_, rows, da1, h, e, de_, G[w0:], 2 * de_, 0.0, low, s)
    mm(True, False, h, de_, b, da1_sum, h, m, de_, G[w0 + de_:], 2 * de_, 0.0, low, s)
    col_sums(da1_sum, b, h, G[att0[B]:att0[B] + h], 0.0)
    de = np.empty(rows * de_, np.float32)
    mm(False, False, rows, de_, h, da1, h, P[w0:], 2 * de_, de, de_, 0.0, low, s)
    dm = np.empty(b * de_, np.float32)
    mm(False, False, b, de_, h, da1_sum, h, P[w0 + de_:], 2 * de_, dm, de_, 0.0, low, s)
    inv_n = np.float32(1.0 / n)
    de_f = mlp_backward(P, G, tab[1], 0, nl[1], feat, dfeat, rows, False, True, low, s)
    for i in range(b):
        for k in range(n):
            base = (i * n + k) * de_
            for c in range(de_):
                de[base + c] += de_f[base + c] + dm[i * de_ + c] * inv_n
    mlp_backward(P, G, tab[0], 0, nl[0], enc, de, rows, True, False, low, s)
    return loss
