"""GAT-DRL's forward and learning step as one compiled call each (the maths of gat_drl.py).

Nodes x_0 = w_r(self), x_k = w_h(agent_k) (F = 32). One attention layer, for queries q_i over
nodes x_j (per sample):
    l_i = W_L q_i,  r_j = W_R x_j + b1  (the first Linear of w_a on [q_i; x_j], split in two),
    h_ij = ReLU(l_i + r_j) (64),  a_ij = w2 . h_ij + b2,  e_ij = LeakyReLU_0.04(a_ij),
    p_ij = softmax_j e_ij over the j a query may see (node i >= 1 does not see the robot,
    j = 0: the authors' -9e15 mask, whose weight is exactly 0), out_i = sum_j p_ij x_j.
Layer 0 attends every node to every node; layer 1 only the robot's, over layer 0's output;
V = value_net(out_0) (ReLU-terminated). Backward, per layer: d p_ij = d out_i . x_j,
d x_j += p_ij d out_i, d e_ij = p_ij (d p_ij - sum_j' p_ij' d p_ij'), d a = d e (1 or 0.04),
d h_ij = d a_ij w2 [h_ij > 0], d l_i = sum_j d h_ij, d r_j = sum_i d h_ij, then the split
Linear's gradients and d q_i += W_L^T d l_i, d x_j += W_R^T d r_j.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from herdrl.models.blas import _scratch, mm
from herdrl.models.common import SELF_DIM
from herdrl.models.compiled_ops import (
    add_bias,
    col_sums,
    mlp_backward,
    mlp_forward,
    mlp_table,
    mse_grad,
)

PRECISIONS = ("float32",)
F, HID, SLOPE = 32, 64, np.float32(0.04)


def layout(model, spans: dict, precision: str = "float32") -> tuple:
    """(tab, nl for w_r, w_h, value_net; att (2, 4) int64: per attention layer the offsets of
    W1, b1, w2, b2)."""
    tab, nl = mlp_table(model, spans, ["w_r", "w_h", "value_net"])
    att = np.array([[spans[f"{g}.w_a.0.weight"][0], spans[f"{g}.w_a.0.bias"][0],
                     spans[f"{g}.w_a.2.weight"][0], spans[f"{g}.w_a.2.bias"][0]]
                    for g in ("gat0", "gat1")], np.int64)
    return tab, nl, att


@njit(cache=True)
def _attend(Q, r, X, n, b, P, at, s):
    """out (b r, F) for queries Q (b r, F) over nodes X (b n, F), and what backward needs."""
    w1, b1, w2, b2 = at[0], at[1], at[2], at[3]
    left = np.empty(b * r * HID, np.float32)
    mm(False, True, b * r, HID, F, Q, F, P[w1:], 2 * F, left, HID, 0.0, False, s)
    right = np.empty(b * n * HID, np.float32)
    add_bias(right, P[b1:b1 + HID], b * n, HID)
    mm(False, True, b * n, HID, F, X, F, P[w1 + F:], 2 * F, right, HID, 1.0, False, s)
    hidden = np.zeros(b * r * n * HID, np.float32)
    logit = np.zeros(b * r * n, np.float32)
    att = np.zeros(b * r * n, np.float32)
    out = np.zeros(b * r * F, np.float32)
    zero = np.float32(0.0)
    w2v = P[w2:w2 + HID]
    for bi in range(b):
        for i in range(r):
            q = bi * r + i
            lq = left[q * HID:(q + 1) * HID]
            j0 = 1 if i >= 1 else 0
            top = np.float32(-np.inf)
            for j in range(j0, n):
                rj = right[(bi * n + j) * HID:(bi * n + j + 1) * HID]
                hq = hidden[(q * n + j) * HID:(q * n + j + 1) * HID]
                acc = np.float64(P[b2])  # scalar sums in float64: softmax's gradient is
                for c in range(HID):    # a small difference of larger terms
                    v = lq[c] + rj[c]
                    v = max(v, zero)
                    hq[c] = v
                    acc += v * w2v[c]
                acc = np.float32(acc)
                logit[q * n + j] = acc
                e = acc if acc > zero else acc * SLOPE
                top = max(top, e)
            total = zero
            for j in range(j0, n):
                a = logit[q * n + j]
                e = a if a > zero else a * SLOPE
                p = np.exp(e - top)
                att[q * n + j] = p
                total += p
            oq = out[q * F:(q + 1) * F]
            for j in range(j0, n):
                p = att[q * n + j] / total
                att[q * n + j] = p
                xj = X[(bi * n + j) * F:(bi * n + j + 1) * F]
                for c in range(F):
                    oq[c] += p * xj[c]
    return out, hidden, logit, att


@njit(cache=True)
def _attend_backward(Q, r, X, n, b, P, G, at, hidden, logit, att, dout, dQ, dX, s):
    """Adds d loss / d Q and d X into dQ, dX (which may be the same buffer) and writes the
    layer's weight gradients into G."""
    w1, b1, w2, b2 = at[0], at[1], at[2], at[3]
    zero = np.float32(0.0)
    w2v = P[w2:w2 + HID]
    gw2 = np.zeros(HID, np.float64)  # scalar sums in float64, as in _attend
    gb2 = 0.0
    dleft = np.zeros(b * r * HID, np.float32)
    dright = np.zeros(b * n * HID, np.float32)
    dp = np.empty(n, np.float64)
    for bi in range(b):
        for i in range(r):
            q = bi * r + i
            dq = dout[q * F:(q + 1) * F]
            j0 = 1 if i >= 1 else 0
            mean = 0.0
            for j in range(j0, n):
                xj = X[(bi * n + j) * F:(bi * n + j + 1) * F]
                dxj = dX[(bi * n + j) * F:(bi * n + j + 1) * F]
                p = att[q * n + j]
                acc = 0.0
                for c in range(F):
                    acc += dq[c] * xj[c]
                    dxj[c] += p * dq[c]
                dp[j] = acc
                mean += p * acc
            dl = dleft[q * HID:(q + 1) * HID]
            for j in range(j0, n):
                a = logit[q * n + j]
                da = np.float32(att[q * n + j] * (dp[j] - mean)
                                * (1.0 if a > zero else SLOPE))
                gb2 += da
                hq = hidden[(q * n + j) * HID:(q * n + j + 1) * HID]
                dr = dright[(bi * n + j) * HID:(bi * n + j + 1) * HID]
                for c in range(HID):
                    h = hq[c]
                    gw2[c] += da * h
                    dh = da * w2v[c] if h > zero else zero
                    dl[c] += dh
                    dr[c] += dh
    G[w2:w2 + HID] = gw2
    G[b2] = gb2
    # the split first Linear: W_L from the queries, W_R and b1 from the nodes
    mm(True, False, HID, F, b * r, dleft, HID, Q, F, G[w1:], 2 * F, 0.0, False, s)
    mm(True, False, HID, F, b * n, dright, HID, X, F, G[w1 + F:], 2 * F, 0.0, False, s)
    col_sums(dright, b * n, HID, G[b1:b1 + HID], 0.0)
    mm(False, False, b * r, F, HID, dleft, HID, P[w1:], 2 * F, dQ, F, 1.0, False, s)
    mm(False, False, b * n, F, HID, dright, HID, P[w1 + F:], 2 * F, dX, F, 1.0, False, s)


@njit(cache=True)
def _forward(X, P, tab, nl, att, s):
    b, m, d = X.shape
    n = m + 1
    selfs = np.empty(b * SELF_DIM, np.float32)
    agents = np.empty(b * m * (d - SELF_DIM), np.float32)
    for i in range(b):
        for c in range(SELF_DIM):
            selfs[i * SELF_DIM + c] = X[i, 0, c]
        for k in range(m):
            base = (i * m + k) * (d - SELF_DIM)
            for c in range(d - SELF_DIM):
                agents[base + c] = X[i, k, SELF_DIM + c]
    robot = mlp_forward(P, tab[0], 0, nl[0], selfs, b, True, False, s)
    others = mlp_forward(P, tab[1], 0, nl[1], agents, b * m, True, False, s)
    nodes = np.empty(b * n * F, np.float32)  # (b, 1 + m, F): the robot's node first
    xr, xo = robot[-1], others[-1]
    for i in range(b):
        nodes[(i * n) * F:(i * n + 1) * F] = xr[i * F:(i + 1) * F]
        nodes[(i * n + 1) * F:(i * n + n) * F] = xo[i * m * F:(i + 1) * m * F]
    h1, hid0, logit0, att0 = _attend(nodes, n, nodes, n, b, P, att[0], s)
    q1 = np.empty(b * F, np.float32)
    for i in range(b):
        q1[i * F:(i + 1) * F] = h1[(i * n) * F:(i * n + 1) * F]
    h2, hid1, logit1, att1 = _attend(q1, 1, h1, n, b, P, att[1], s)
    head = mlp_forward(P, tab[2], 0, nl[2], h2, b, True, False, s)
    return (robot, others, nodes, h1, hid0, logit0, att0, q1, hid1, logit1, att1, head)


@njit(cache=True, nogil=True)
def value(X, P, tab, nl, att):
    s = _scratch()
    head = _forward(X, P, tab, nl, att, s)[-1]
    return head[-1].copy()


@njit(cache=True)
def step(X, y, P, G, tab, nl, att):
    """Writes every gradient of MSE(V(X), y) into G; returns the loss."""
    s = _scratch()
    b, m = X.shape[0], X.shape[1]
    n = m + 1
    (robot, others, nodes, h1, hid0, logit0, att0, q1, hid1, logit1, att1,
     head) = _forward(X, P, tab, nl, att, s)
    loss, dv = mse_grad(head[-1], y)
    dh2 = mlp_backward(P, G, tab[2], 0, nl[2], head, dv, b, True, True, False, s)
    dq1 = np.zeros(b * F, np.float32)
    dh1 = np.zeros(b * n * F, np.float32)
    _attend_backward(q1, 1, h1, n, b, P, G, att[1], hid1, logit1, att1, dh2, dq1, dh1, s)
    for i in range(b):
        row = dh1[(i * n) * F:(i * n + 1) * F]
        for c in range(F):
            row[c] += dq1[i * F + c]
    dnodes = np.zeros(b * n * F, np.float32)
    _attend_backward(nodes, n, nodes, n, b, P, G, att[0], hid0, logit0, att0, dh1, dnodes,
                     dnodes, s)
    dr = np.empty(b * F, np.float32)
    do = np.empty(b * m * F, np.float32)
    for i in range(b):
        dr[i * F:(i + 1) * F] = dnodes[(i * n) * F:(i * n + 1) * F]
        do[i * m * F:(i + 1) * m * F] = dnodes[(i * n + 1) * F:(i * n + n) * F]
    mlp_backward(P, G, tab[0], 0, nl[0], robot, dr, b, True, False, False, s)
    mlp_backward(P, G, tab[1], 0, nl[1], others, do, b * m, True, False, False, s)
    return loss
