"""ST2's forward and learning step as one compiled call each (the maths of st2.py: the paper's
attention, softmax(q k^T / 4) over the tokens of a sequence, 8 heads of 16, or the authors'
uniform one, every weight 1/L, where the q and k parts of qkv get no gradient).

Tokens are rows of (R, 128) buffers. The spatial block sees R = B*3*N tokens in the order
(b, t, n), sequences of the N agents of one frame; the temporal block the same tokens
reordered to (b, n, t), sequences of the 3 frames of one agent. Per block (pre-LN):
    a = LN1(x), [q k v] = a Wqkv^T + b, P = softmax(q k^T / 4) per head, z = drop(P) v,
    h = x + drop(z Wo^T + bo), u = LN2(h) W1^T + b1, y = h + drop(drop(GELU(u)) W2^T + b2),
    out = LN3(y).
Then V = head([mean of the 3N tokens; the newest frame's self part]), head = Linear(134,
256), GELU, Linear(256, 128), GELU, Linear(128, 1).

Dropout (training mode): the hashed masks of fast_dropout.py, drawn from 9 seeds taken from
torch's generator in the order the torch model's forward takes them (embedding; then per block
attention weights, attention output, MLP hidden, MLP output), and indexed by the same flat
element positions. So this step sees exactly the masks the torch model with
use_fast_dropout would (one hash function, fast_dropout.hashed_mask_), and
tests/test_st2_compiled.py checks its loss and gradients against autograd's on the same torch
seed. Backward: LayerNorm dx = rstd (dxh - mean(dxh) -
xh mean(dxh xh)); softmax dS = P (dP - sum_j P dP); GELU' = Phi(u) + u phi(u).

GELU's erf and the softmax's exp are MKL's vector functions (blas.erf_, blas.vexp_): libm's
scalar erff / expf, as numba calls them, would cost more than the matrix products. With `low`
(precision "bfloat16") the Linear layers' products round their operands to bfloat16 and
accumulate in float32 (blas.mm); attention's small per-head products, LayerNorm, softmax,
GELU, dropout and Adam stay float32.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from herdrl.models.blas import _scratch, erf_, vexp_
from herdrl.models.common import SELF_DIM
from herdrl.models.compiled_ops import (
    IN,
    OUT,
    B,
    W,
    add_into,
    linear,
    linear_grads,
    linear_input_grad,
    mse_grad,
    mul_into,
)
from herdrl.models.fast_dropout import hashed_mask_

PRECISIONS = ("float32", "bfloat16")
FRAMES = 3
HEADS = 8
SEEDS = 9  # dropout sites per forward: embedding, then 4 per block
LN_EPS = np.float32(1e-5)

# rows of the Linear table
EMB, S_QKV, S_OUT, S_FC1, S_FC2, T_QKV, T_OUT, T_FC1, T_FC2, H0, H1, H2 = range(12)
LINEARS = ["embedding", "spatial.attn.qkv", "spatial.attn.out", "spatial.mlp.fc1",
           "spatial.mlp.fc2", "temporal.attn.qkv", "temporal.attn.out", "temporal.mlp.fc1",
           "temporal.mlp.fc2", "head.0", "head.2", "head.4"]
# rows of the LayerNorm table (weight offset, bias offset)
NORMS = ["spatial.attn_norm", "spatial.mlp_norm", "spatial.final_norm",
         "temporal.attn_norm", "temporal.mlp_norm", "temporal.final_norm"]


def layout(model, spans: dict, precision: str = "float32") -> tuple:
    """(lin (12, 4), norms (6, 2), dropout threshold and scale, low, uniform) of an ST2 model;
    uniform: the authors' attention (every weight 1/L, reference §9.7) instead of softmax."""
    lin = np.zeros((len(LINEARS), 4), np.int64)
    for k, name in enumerate(LINEARS):
        m = model.get_submodule(name)
        lin[k] = (spans[f"{name}.weight"][0], spans[f"{name}.bias"][0], m.out_features,
                  m.in_features)
    norms = np.array([(spans[f"{n}.weight"][0], spans[f"{n}.bias"][0]) for n in NORMS],
                     np.int64)
    p = float(model.embedding_dropout.p)  # every Dropout of the model has the same p
    threshold, scale = np.uint64(round(p * 2**24)), np.float32(1.0 / (1.0 - p))  # fast_dropout's
    return lin, norms, threshold, scale, precision == "bfloat16", bool(model.authors_attention)


# LayerNorm's sums run in strict order (j = 0, 1, ..., c - 1), the order of the scalar loop
# they replaced, so that its results are bitwise those of that loop. One row's sum is a chain
# of dependent adds, bound by the add's latency; _sums8 runs eight rows' chains side by side,
# each in its own order, which took the forward from 0.32 to 0.18 ms and the backward from
# 0.38 to 0.21 ms for 2100 x 128 rows (same bits).
GROUP = 8


@njit(cache=True, inline="always")
def _sums8(x, r0, c, mu, out):
    """out[t] = sum over j of x[r0 + t, j] (mu empty) or of (x[r0 + t, j] - mu[t])**2, for
    the eight rows t = 0..7 of the row-major (rows, c) buffer x, each sum in j order."""
    b = r0 * c
    x0, x1, x2, x3 = x[b:b + c], x[b + c:b + 2 * c], x[b + 2 * c:b + 3 * c], \
        x[b + 3 * c:b + 4 * c]
    x4, x5, x6, x7 = x[b + 4 * c:b + 5 * c], x[b + 5 * c:b + 6 * c], x[b + 6 * c:b + 7 * c], \
        x[b + 7 * c:b + 8 * c]
    a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = np.float32(0.0)
    if mu.size:
        m0, m1, m2, m3, m4, m5, m6, m7 = mu[0], mu[1], mu[2], mu[3], mu[4], mu[5], mu[6], mu[7]
        for j in range(c):
            d0, d1, d2, d3 = x0[j] - m0, x1[j] - m1, x2[j] - m2, x3[j] - m3
            d4, d5, d6, d7 = x4[j] - m4, x5[j] - m5, x6[j] - m6, x7[j] - m7
            a0 += d0 * d0
            a1 += d1 * d1
            a2 += d2 * d2
            a3 += d3 * d3
            a4 += d4 * d4
            a5 += d5 * d5
            a6 += d6 * d6
            a7 += d7 * d7
    else:
        for j in range(c):
            a0 += x0[j]
            a1 += x1[j]
            a2 += x2[j]
            a3 += x3[j]
            a4 += x4[j]
            a5 += x5[j]
            a6 += x6[j]
            a7 += x7[j]
    out[0], out[1], out[2], out[3] = a0, a1, a2, a3
    out[4], out[5], out[6], out[7] = a4, a5, a6, a7


@njit(cache=True)
def _row_sums(x, r0, n, c, mu, out):
    """_sums8 for the n <= 8 rows from r0: side by side if n is 8, else one row at a time."""
    if n == GROUP:
        _sums8(x, r0, c, mu, out)
        return
    for t in range(n):
        row = x[(r0 + t) * c:(r0 + t + 1) * c]
        acc = np.float32(0.0)
        if mu.size:
            m = mu[t]
            for j in range(c):
                d = row[j] - m
                acc += d * d
        else:
            for j in range(c):
                acc += row[j]
        out[t] = acc


@njit(cache=True)
def _layer_norm(P, norm, x, rows, c, y, xh, rstd):
    """y = LN(x) (rows, c) with weight/bias at norm; keeps x-hat and 1/std for the backward."""
    g, b = P[norm[0]:norm[0] + c], P[norm[1]:norm[1] + c]
    inv_c = np.float32(1.0 / c)
    none = np.empty(0, np.float32)
    mean = np.empty(GROUP, np.float32)
    var = np.empty(GROUP, np.float32)
    for r0 in range(0, rows, GROUP):
        n = min(GROUP, rows - r0)
        _row_sums(x, r0, n, c, none, mean)
        for t in range(n):
            mean[t] *= inv_c
        _row_sums(x, r0, n, c, mean, var)
        for t in range(n):
            r = r0 + t
            s = np.float32(1.0) / np.sqrt(var[t] * inv_c + LN_EPS)
            rstd[r] = s
            mu = mean[t]
            row, xr, yr = x[r * c:(r + 1) * c], xh[r * c:(r + 1) * c], y[r * c:(r + 1) * c]
            for j in range(c):
                v = (row[j] - mu) * s
                xr[j] = v
                yr[j] = v * g[j] + b[j]


@njit(cache=True)
def _layer_norm_backward(P, G, norm, dy, xh, rstd, rows, c, dx, accumulate):
    """G[weight/bias] += the LN's gradients; dx = (or += if accumulate) d loss / d x."""
    g = P[norm[0]:norm[0] + c]
    dg, db = G[norm[0]:norm[0] + c], G[norm[1]:norm[1] + c]
    inv_c = np.float32(1.0 / c)
    none = np.empty(0, np.float32)
    v = np.empty(GROUP * c, np.float32)  # dy * g, for a group of rows
    w = np.empty(GROUP * c, np.float32)  # dy * g * x-hat
    m1 = np.empty(GROUP, np.float32)
    m2 = np.empty(GROUP, np.float32)
    for r0 in range(0, rows, GROUP):
        n = min(GROUP, rows - r0)
        for t in range(n):
            r = r0 + t
            d, xr = dy[r * c:(r + 1) * c], xh[r * c:(r + 1) * c]
            vt, wt = v[t * c:(t + 1) * c], w[t * c:(t + 1) * c]
            for j in range(c):
                dg[j] += d[j] * xr[j]
                db[j] += d[j]
                vj = d[j] * g[j]
                vt[j] = vj
                wt[j] = vj * xr[j]
        _row_sums(v, 0, n, c, none, m1)
        _row_sums(w, 0, n, c, none, m2)
        for t in range(n):
            r = r0 + t
            a1, a2, s = m1[t] * inv_c, m2[t] * inv_c, rstd[r]
            xr, vt, out = xh[r * c:(r + 1) * c], v[t * c:(t + 1) * c], dx[r * c:(r + 1) * c]
            if accumulate:
                for j in range(c):
                    out[j] += s * (vt[j] - a1 - xr[j] * a2)
            else:
                for j in range(c):
                    out[j] = s * (vt[j] - a1 - xr[j] * a2)


# exp's argument is floored here: MKL's vector exp takes a slow path (~200 ns per element
# against ~1 ns, measured on an AVX2 EPYC) for results that underflow (x < -87), which a trained
# ST2's GELU inputs (phi(u) for |u| > 13) and softmax logits reach often. exp(-80) = 1.8e-35 is
# a normal float32, so the floor changes a softmax weight or phi(u) by less than that.
EXP_FLOOR = np.float32(-80.0)
_SQRT_HALF = np.float32(0.7071067811865476)
_INV_SQRT_2PI = np.float32(0.3989422804014327)


# GELU runs in chunks of GELU_CHUNK elements, so that its passes (erf, exp and the products
# around them) read and write the cache rather than memory: for 2100 x 512 inputs the passes
# over whole arrays moved ~50 MB. Each element's arithmetic is what it was.
GELU_CHUNK = 2048


@njit(cache=True)
def _gelu(u, du, s):
    """u = GELU(u) = u Phi(u) in place, and du = GELU'(u) = Phi(u) + u phi(u) for the
    backward (du of size 0: not wanted, as in inference)."""
    n = u.size
    grads = du.size > 0
    half = np.float32(0.5)
    cdf = np.empty(min(n, GELU_CHUNK), np.float32)
    pdf = np.empty(min(n, GELU_CHUNK), np.float32)
    for i0 in range(0, n, GELU_CHUNK):
        m = min(GELU_CHUNK, n - i0)
        ui, ci, pd = u[i0:i0 + m], cdf[:m], pdf[:m]
        for i in range(m):
            pd[i] = ui[i] * _SQRT_HALF
        erf_(pd, ci, s)
        for i in range(m):
            ci[i] = half + half * ci[i]
        if grads:
            for i in range(m):
                pd[i] = max(-half * ui[i] * ui[i], EXP_FLOOR)
            vexp_(pd, s)
            di = du[i0:i0 + m]
            for i in range(m):
                di[i] = ci[i] + ui[i] * (pd[i] * _INV_SQRT_2PI)
        for i in range(m):
            ui[i] *= ci[i]


@njit(cache=True)
def _gelu_backward(d, du):
    """d *= GELU'(u), du from _gelu."""
    for i in range(d.size):
        d[i] *= du[i]


# Attention reads q, k, v as the 16-float slices of each head in the (tokens, 3C) qkv buffer,
# so that its inner loops run over zero-based contiguous rows; reassociation lets LLVM
# vectorise their dot products
_FAST = {"reassoc", "contract"}


@njit(cache=True, fastmath=_FAST)
def _attention(qkv, seqs, length, c, pw, scratch):
    """P = softmax(q k^T / sqrt(dh)) per sequence and head into pw ((s, h, i, j) flat, as
    torch's (S, H, L, L))."""
    dh = c // HEADS
    w3 = 3 * c
    inv = np.float32(1.0 / np.sqrt(dh))
    for si in range(seqs):
        for h in range(HEADS):
            base = (si * HEADS + h) * length * length
            for i in range(length):
                q0 = (si * length + i) * w3 + h * dh
                qi = qkv[q0:q0 + dh]
                row = pw[base + i * length:base + (i + 1) * length]
                for j in range(length):
                    k0 = (si * length + j) * w3 + c + h * dh
                    kj = qkv[k0:k0 + dh]
                    acc = np.float32(0.0)
                    for d in range(dh):
                        acc += qi[d] * kj[d]
                    row[j] = acc * inv
                top = row[0]
                for j in range(1, length):
                    top = max(top, row[j])
                for j in range(length):
                    row[j] = max(row[j] - top, EXP_FLOOR)
    vexp_(pw, scratch)  # all rows at once: MKL's vector exp
    for r in range(seqs * HEADS * length):
        row = pw[r * length:(r + 1) * length]
        total = np.float32(0.0)
        for j in range(length):
            total += row[j]
        inv_total = np.float32(1.0) / total
        for j in range(length):
            row[j] *= inv_total


@njit(cache=True, fastmath=_FAST)
def _attend(qkv, seqs, length, c, pk, z):
    """z (seqs*length, c) = pk v per sequence and head."""
    dh = c // HEADS
    w3 = 3 * c
    z[:] = 0.0
    for si in range(seqs):
        for h in range(HEADS):
            base = (si * HEADS + h) * length * length
            for i in range(length):
                z0 = (si * length + i) * c + h * dh
                zi = z[z0:z0 + dh]
                for j in range(length):
                    w = pk[base + i * length + j]
                    v0 = (si * length + j) * w3 + 2 * c + h * dh
                    vj = qkv[v0:v0 + dh]
                    for d in range(dh):
                        zi[d] += w * vj[d]


@njit(cache=True, fastmath=_FAST)
def _attention_backward(qkv, seqs, length, c, pw, amask, dz, dqkv, uniform):
    """dqkv (seqs*length, 3c) of z = drop(P) v, P = softmax(q k^T / sqrt(dh)), given dz;
    amask: the weights' dropout mask (size 0: none). uniform: P = 1/L, independent of q and
    k (the authors' attention), whose gradients are then 0."""
    dh = c // HEADS
    w3 = 3 * c
    inv = np.float32(1.0 / np.sqrt(dh))
    dqkv[:] = 0.0
    dp = np.empty(length, np.float32)
    drop = amask.size > 0
    for si in range(seqs):
        for h in range(HEADS):
            base = (si * HEADS + h) * length * length
            for i in range(length):
                z0 = (si * length + i) * c + h * dh
                dzi = dz[z0:z0 + dh]
                mean = np.float32(0.0)
                for j in range(length):
                    m = amask[base + i * length + j] if drop else np.float32(1.0)
                    p = pw[base + i * length + j]
                    w = p * m
                    v0 = (si * length + j) * w3 + 2 * c + h * dh
                    vj, dvj = qkv[v0:v0 + dh], dqkv[v0:v0 + dh]
                    acc = np.float32(0.0)
                    for d in range(dh):
                        acc += dzi[d] * vj[d]
                        dvj[d] += w * dzi[d]  # d v_j += drop(P)_ij dz_i
                    dp[j] = acc * m
                    mean += p * dp[j]
                if uniform:
                    continue
                q0 = (si * length + i) * w3 + h * dh
                qi, dqi = qkv[q0:q0 + dh], dqkv[q0:q0 + dh]
                for j in range(length):
                    ds = pw[base + i * length + j] * (dp[j] - mean) * inv
                    k0 = (si * length + j) * w3 + c + h * dh
                    kj, dkj = qkv[k0:k0 + dh], dqkv[k0:k0 + dh]
                    for d in range(dh):
                        dqi[d] += ds * kj[d]
                        dkj[d] += ds * qi[d]


@njit(cache=True)
def _block_qkv(P, lin, norms, blk, x, rows, low, uniform, s):
    """A block's first step over `rows` tokens x: a = LN1(x) (with what its backward needs)
    and [q k v] = a Wqkv^T + b; with the authors' attention only v (q and k stay 0: nothing
    reads them). Each token's q, k and v are its own: computed once, they serve every
    sequence the token is in."""
    c = lin[EMB, OUT]
    qkv_l = lin[S_QKV + 4 * blk]
    a = np.empty(rows * c, np.float32)
    a_xh = np.empty(rows * c, np.float32)
    a_rs = np.empty(rows, np.float32)
    _layer_norm(P, norms[3 * blk], x, rows, c, a, a_xh, a_rs)
    if uniform:
        v_l = qkv_l.copy()
        v_l[W] += 2 * c * v_l[IN]
        v_l[B] += 2 * c
        v_l[OUT] = c
        v = linear(P, v_l, a, rows, low, s)
        qkv = np.zeros(rows * 3 * c, np.float32)
        for r in range(rows):
            qkv[r * 3 * c + 2 * c:(r + 1) * 3 * c] = v[r * c:(r + 1) * c]
    else:
        qkv = linear(P, qkv_l, a, rows, low, s)
    return a, a_xh, a_rs, qkv


@njit(cache=True)
def _block_after_qkv(P, lin, norms, blk, x, qkv, seqs, length, drop, seeds, sample0,
                     per_sample_seqs, threshold, scale, low, uniform, grads, s):
    """The rest of a block over `seqs` sequences of `length` tokens x, given their [q k v]
    (_block_qkv): attention, output projection, residual, MLP, residual, LN3; returns the
    output and what the backward needs (GELU's derivative only if grads)."""
    c = lin[EMB, OUT]
    rows = seqs * length
    out_l, fc1_l, fc2_l = lin[S_OUT + 4 * blk], lin[S_FC1 + 4 * blk], lin[S_FC2 + 4 * blk]
    hidden = fc1_l[OUT]
    tok0 = sample0 * per_sample_seqs * length  # first token of this call in the whole batch
    none = np.empty(0, np.float32)
    pw = np.empty(seqs * HEADS * length * length, np.float32)
    if uniform:  # the authors' attention: every weight 1/L
        pw[:] = np.float32(1.0 / length)
    else:
        _attention(qkv, seqs, length, c, pw, s)
    amask = none
    pk = pw
    if drop:
        pk = pw.copy()
        amask = np.empty(pw.size, np.float32)
        hashed_mask_(pk, amask, seeds[1 + 4 * blk],
                     sample0 * per_sample_seqs * HEADS * length * length, threshold, scale)
    z = np.empty(rows * c, np.float32)
    _attend(qkv, seqs, length, c, pk, z)
    o = linear(P, out_l, z, rows, low, s)
    omask = none
    if drop:
        omask = np.empty(o.size, np.float32)
        hashed_mask_(o, omask, seeds[2 + 4 * blk], tok0 * c, threshold, scale)
    add_into(o, x)  # h = x + drop(attention)
    h = o
    m = np.empty(rows * c, np.float32)
    m_xh = np.empty(rows * c, np.float32)
    m_rs = np.empty(rows, np.float32)
    _layer_norm(P, norms[3 * blk + 1], h, rows, c, m, m_xh, m_rs)
    u = linear(P, fc1_l, m, rows, low, s)
    du = np.empty(u.size if grads else 0, np.float32)
    _gelu(u, du, s)
    gmask = none
    if drop:
        gmask = np.empty(u.size, np.float32)
        hashed_mask_(u, gmask, seeds[3 + 4 * blk], tok0 * hidden, threshold, scale)
    w = linear(P, fc2_l, u, rows, low, s)
    wmask = none
    if drop:
        wmask = np.empty(w.size, np.float32)
        hashed_mask_(w, wmask, seeds[4 + 4 * blk], tok0 * c, threshold, scale)
    add_into(w, h)  # y = h + drop(mlp)
    out = np.empty(rows * c, np.float32)
    y_xh = np.empty(rows * c, np.float32)
    y_rs = np.empty(rows, np.float32)
    _layer_norm(P, norms[3 * blk + 2], w, rows, c, out, y_xh, y_rs)
    return out, pw, amask, z, omask, m, m_xh, m_rs, u, du, gmask, wmask, y_xh, y_rs


@njit(cache=True)
def _block(P, lin, norms, blk, x, seqs, length, drop, seeds, sample0, per_sample_seqs,
           threshold, scale, low, uniform, grads, s):
    """One transformer block over `seqs` sequences of `length` tokens; returns its output and
    what the backward needs. sample0: the first sample's index in the whole batch (dropout
    masks are indexed from there, so that chunks draw what one call would)."""
    a, a_xh, a_rs, qkv = _block_qkv(P, lin, norms, blk, x, seqs * length, low, uniform, s)
    (out, pw, amask, z, omask, m, m_xh, m_rs, u, du, gmask, wmask, y_xh,
     y_rs) = _block_after_qkv(P, lin, norms, blk, x, qkv, seqs, length, drop, seeds, sample0,
                              per_sample_seqs, threshold, scale, low, uniform, grads, s)
    return (out, a, a_xh, a_rs, qkv, pw, amask, z, omask, m, m_xh, m_rs, u, du, gmask, wmask,
            y_xh, y_rs)


@njit(cache=True)
def _block_backward(P, G, lin, norms, blk, cache, dout, seqs, length, low, uniform, s):
    """d loss / d (the block's input) for d loss / d out = dout; adds the block's gradients
    into G."""
    (_out, a, a_xh, a_rs, qkv, pw, amask, z, omask, m, m_xh, m_rs, g, du, gmask, wmask, y_xh,
     y_rs) = cache
    c = lin[EMB, OUT]
    rows = seqs * length
    qkv_l, out_l, fc1_l, fc2_l = lin[S_QKV + 4 * blk], lin[S_OUT + 4 * blk], \
        lin[S_FC1 + 4 * blk], lin[S_FC2 + 4 * blk]
    dy = np.empty(rows * c, np.float32)
    _layer_norm_backward(P, G, norms[3 * blk + 2], dout, y_xh, y_rs, rows, c, dy, False)
    dh = dy.copy()  # the residual y = h + ...
    if wmask.size:
        mul_into(dy, wmask)
    linear_grads(G, fc2_l, g, dy, rows, 1.0, low, s)
    dg = linear_input_grad(P, fc2_l, dy, rows, low, s)
    if gmask.size:
        mul_into(dg, gmask)
    _gelu_backward(dg, du)
    linear_grads(G, fc1_l, m, dg, rows, 1.0, low, s)
    dm = linear_input_grad(P, fc1_l, dg, rows, low, s)
    _layer_norm_backward(P, G, norms[3 * blk + 1], dm, m_xh, m_rs, rows, c, dh, True)
    dx = dh.copy()  # the residual h = x + ...
    if omask.size:
        mul_into(dh, omask)
    linear_grads(G, out_l, z, dh, rows, 1.0, low, s)
    dz = linear_input_grad(P, out_l, dh, rows, low, s)
    dqkv = np.empty(rows * 3 * c, np.float32)
    _attention_backward(qkv, seqs, length, c, pw, amask, dz, dqkv, uniform)
    linear_grads(G, qkv_l, a, dqkv, rows, 1.0, low, s)
    da = linear_input_grad(P, qkv_l, dqkv, rows, low, s)
    _layer_norm_backward(P, G, norms[3 * blk], da, a_xh, a_rs, rows, c, dx, True)
    return dx


@njit(cache=True)
def _spatial_to_temporal(x, b, n, c):
    """(b, t, n) token order -> (b, n, t)."""
    y = np.empty(x.size, np.float32)
    for i in range(b):
        for t in range(FRAMES):
            for k in range(n):
                src = ((i * FRAMES + t) * n + k) * c
                dst = ((i * n + k) * FRAMES + t) * c
                y[dst:dst + c] = x[src:src + c]
    return y


@njit(cache=True)
def _temporal_to_spatial(x, b, n, c):
    y = np.empty(x.size, np.float32)
    for i in range(b):
        for t in range(FRAMES):
            for k in range(n):
                dst = ((i * FRAMES + t) * n + k) * c
                src = ((i * n + k) * FRAMES + t) * c
                y[dst:dst + c] = x[src:src + c]
    return y


@njit(cache=True)
def _pool_head(P, lin, out_t, robot, n, low, grads, s):
    """V of b samples from the temporal block's output (b, n, 3) tokens and the newest frame's
    self parts robot (b, SELF_DIM); returns what the backward needs, V last."""
    b = robot.shape[0]
    c = lin[EMB, OUT]
    width = c + SELF_DIM
    zin = np.zeros(b * width, np.float32)
    inv = np.float32(1.0 / (FRAMES * n))
    for i in range(b):
        acc = zin[i * width:i * width + c]
        for r in range(FRAMES * n):
            add_into(acc, out_t[(i * FRAMES * n + r) * c:(i * FRAMES * n + r + 1) * c])
        for j in range(c):
            acc[j] *= inv
        for j in range(SELF_DIM):
            zin[i * width + c + j] = robot[i, j]
    h0 = linear(P, lin[H0], zin, b, low, s)
    dh0 = np.empty(h0.size if grads else 0, np.float32)
    _gelu(h0, dh0, s)
    h1 = linear(P, lin[H1], h0, b, low, s)
    dh1 = np.empty(h1.size if grads else 0, np.float32)
    _gelu(h1, dh1, s)
    v = linear(P, lin[H2], h1, b, low, s)
    return zin, h0, dh0, h1, dh1, v


@njit(cache=True)
def _forward(X, P, lin, norms, threshold, scale, low, uniform, drop, seeds, sample0, grads, s):
    b, n = X.shape[0], X.shape[2]
    c = lin[EMB, OUT]
    rows = b * FRAMES * n
    x0 = X.ravel()
    e = linear(P, lin[EMB], x0, rows, low, s)
    emask = np.empty(0, np.float32)
    if drop:
        emask = np.empty(e.size, np.float32)
        hashed_mask_(e, emask, seeds[0], sample0 * FRAMES * n * c, threshold, scale)
    sp = _block(P, lin, norms, 0, e, b * FRAMES, n, drop, seeds, sample0, FRAMES, threshold,
                scale, low, uniform, grads, s)
    xt = _spatial_to_temporal(sp[0], b, n, c)
    tp = _block(P, lin, norms, 1, xt, b * n, FRAMES, drop, seeds, sample0, n, threshold,
                scale, low, uniform, grads, s)
    robot = np.ascontiguousarray(X[:, FRAMES - 1, 0, :SELF_DIM])
    zin, h0, dh0, h1, dh1, v = _pool_head(P, lin, tp[0], robot, n, low, grads, s)
    return x0, emask, sp, tp, zin, h0, dh0, h1, dh1, v


@njit(cache=True, nogil=True)
def _value(X, P, lin, norms, threshold, scale, low, uniform, drop, seeds, chunk, sample0):
    s = _scratch()
    b = X.shape[0]
    out = np.empty(b, np.float32)
    for i in range(0, b, chunk):
        j = min(b, i + chunk)
        v = _forward(np.ascontiguousarray(X[i:j]), P, lin, norms, threshold, scale, low,
                     uniform, drop, seeds, sample0 + i, False, s)[-1]
        out[i:j] = v
    return out


def value(X, P, lin, norms, threshold, scale, low, uniform=False, drop=False, seeds=None,
          chunk=48, sample0=0):
    """V (B,) of frames X (B, 3, N, D), `chunk` samples per pass (activations stay in cache);
    drop: training-mode dropout from `seeds` (9 uint64), the masks of sample k being those of
    position sample0 + k in the whole batch (so a batch computed in parts, each part starting
    at a multiple of `chunk`, gives the values of one call)."""
    if seeds is None:
        seeds = np.zeros(SEEDS, np.uint64)
    return _value(X, P, lin, norms, threshold, scale, low, uniform, drop, seeds, chunk,
                  sample0)


@njit(cache=True)
def _spatial(F, P, lin, norms, threshold, scale, low, uniform, s):
    """The embedding and spatial block without dropout of frames F (f, N, D): (f, N) tokens."""
    f, n = F.shape[0], F.shape[1]
    e = linear(P, lin[EMB], F.ravel(), f * n, low, s)
    return _block(P, lin, norms, 0, e, f, n, False, np.zeros(SEEDS, np.uint64), 0, 1,
                  threshold, scale, low, uniform, False, s)[0]


@njit(cache=True, nogil=True)
def _value_shared(Hs, Hqkv, L, env_of, P, lin, norms, threshold, scale, low, uniform, chunk,
                  start, stop):
    """V of samples start..stop-1 of L (S, N, D), the lookahead frames, sample q's history
    being environment env_of[q]'s spatial tokens Hs (E, 2, N, c) and their temporal [q k v]
    Hqkv (E, 2, N, 3c; not read with the authors' uniform attention)."""
    s = _scratch()
    n = L.shape[1]
    c = lin[EMB, OUT]
    out = np.empty(stop - start, np.float32)
    for i in range(start, stop, chunk):
        j = min(stop, i + chunk)
        b = j - i
        spl = _spatial(np.ascontiguousarray(L[i:j]), P, lin, norms, threshold, scale, low,
                       uniform, s)
        xt = np.empty(b * n * FRAMES * c, np.float32)  # (b, n, t) tokens
        for q in range(b):
            e = env_of[i + q]
            for k in range(n):
                dst = (q * n + k) * FRAMES * c
                xt[dst:dst + c] = Hs[e, 0, k]
                xt[dst + c:dst + 2 * c] = Hs[e, 1, k]
                xt[dst + 2 * c:dst + 3 * c] = spl[(q * n + k) * c:(q * n + k + 1) * c]
        no_drop = np.zeros(SEEDS, np.uint64)
        if uniform:  # only v, a third of qkv: copying the history's costs what it saves
            out_t = _block(P, lin, norms, 1, xt, b * n, FRAMES, False, no_drop, 0, n,
                           threshold, scale, low, uniform, False, s)[0]
        else:
            lqkv = _block_qkv(P, lin, norms, 1, spl, b * n, low, uniform, s)[3]
            qkv = np.empty(b * n * FRAMES * 3 * c, np.float32)  # xt's [q k v]
            w = 3 * c
            for q in range(b):
                e = env_of[i + q]
                for k in range(n):
                    r = q * n + k
                    dst = r * FRAMES * w
                    qkv[dst:dst + w] = Hqkv[e, 0, k]
                    qkv[dst + w:dst + 2 * w] = Hqkv[e, 1, k]
                    qkv[dst + 2 * w:dst + 3 * w] = lqkv[r * w:(r + 1) * w]
            out_t = _block_after_qkv(P, lin, norms, 1, xt, qkv, b * n, FRAMES, False, no_drop,
                                     0, n, threshold, scale, low, uniform, False, s)[0]
        robot = np.ascontiguousarray(L[i:j, 0, :SELF_DIM])
        out[i - start:j - start] = _pool_head(P, lin, out_t, robot, n, low, False, s)[-1]
    return out


def history_tokens(H, P, lin, norms, threshold, scale, low, uniform=False):
    """What value_shared reuses for every candidate of an environment, from its history
    frames H (E, 2, N, D), without dropout: the spatial block's tokens (E, 2, N, c) and the
    temporal block's [q k v] of those tokens (E, 2, N, 3c; none, (E, 2, N, 0), with the
    authors' uniform attention)."""
    e, t, n = H.shape[:3]
    c = lin[EMB, OUT]
    s = _scratch()
    tokens = _spatial(np.ascontiguousarray(H).reshape(e * t, n, H.shape[3]), P, lin, norms,
                      threshold, scale, low, uniform, s)
    if uniform:  # value_shared reads no history q, k, v there
        return tokens.reshape(e, t, n, c), np.zeros((e, t, n, 0), np.float32)
    qkv = _block_qkv(P, lin, norms, 1, tokens, e * t * n, low, uniform, s)[3]
    return tokens.reshape(e, t, n, c), qkv.reshape(e, t, n, 3 * c)


def value_shared(history, L, env_of, P, lin, norms, threshold, scale, low, uniform=False,
                 chunk=48, start=0, stop=None):
    """V without dropout (eval mode) of samples start..stop-1 of the lookahead frames L
    (S, N, D), sample q's two history frames being environment env_of[q]'s, whose spatial
    tokens and temporal [q k v] (`history`, from history_tokens) are computed once for all its
    candidates. The spatial block sees each frame alone and q, k, v are per token, so this is
    the value of the stacked frames (value), with a third of the spatial work and (paper
    attention) of the temporal block's first LayerNorm and qkv product; `chunk` samples per
    pass."""
    tokens, qkv = history
    stop = L.shape[0] if stop is None else stop
    return _value_shared(np.ascontiguousarray(tokens), np.ascontiguousarray(qkv), L, env_of, P,
                         lin, norms, threshold, scale, low, uniform, chunk, start, stop)


@njit(cache=True)
def _step(X, y, P, G, lin, norms, threshold, scale, low, uniform, drop, seeds):
    s = _scratch()
    b, n = X.shape[0], X.shape[2]
    c = lin[EMB, OUT]
    x0, emask, sp, tp, zin, h0, dh0, h1, dh1, v = _forward(
        X, P, lin, norms, threshold, scale, low, uniform, drop, seeds, 0, True, s)
    G[:] = 0.0
    loss, dv = mse_grad(v, y)
    linear_grads(G, lin[H2], h1, dv, b, 0.0, low, s)
    d1 = linear_input_grad(P, lin[H2], dv, b, low, s)
    _gelu_backward(d1, dh1)
    linear_grads(G, lin[H1], h0, d1, b, 0.0, low, s)
    d0 = linear_input_grad(P, lin[H1], d1, b, low, s)
    _gelu_backward(d0, dh0)
    linear_grads(G, lin[H0], zin, d0, b, 0.0, low, s)
    dz = linear_input_grad(P, lin[H0], d0, b, low, s)
    width = c + SELF_DIM
    tokens = FRAMES * n
    dt = np.empty(b * tokens * c, np.float32)
    inv = np.float32(1.0 / tokens)
    for i in range(b):
        g = dz[i * width:i * width + c]
        for r in range(tokens):
            row = dt[(i * tokens + r) * c:(i * tokens + r + 1) * c]
            for j in range(c):
                row[j] = g[j] * inv
    dxt = _block_backward(P, G, lin, norms, 1, tp, dt, b * n, FRAMES, low, uniform, s)
    dsp = _temporal_to_spatial(dxt, b, n, c)
    de = _block_backward(P, G, lin, norms, 0, sp, dsp, b * FRAMES, n, low, uniform, s)
    if emask.size:
        mul_into(de, emask)
    linear_grads(G, lin[EMB], x0, de, b * tokens, 0.0, low, s)
    return loss


def step(X, y, P, G, lin, norms, threshold, scale, low, uniform=False, drop=False, seeds=None):
    """Writes every gradient of MSE(V(X), y) into G (overwritten); returns the loss."""
    if seeds is None:
        seeds = np.zeros(SEEDS, np.uint64)
    return _step(X, y, P, G, lin, norms, threshold, scale, low, uniform, drop, seeds)
