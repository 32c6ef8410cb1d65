"""HeR/HoR-DRL as compiled code: one learning step (forward, loss, backward) or one forward
per call, bitwise the torch version.

The maths and the node-major block layout are those of `relational_kernel.py` (read that first;
its docstring gives the equations). Here every matrix product is one call of BLAS `sgemm_`, the
MKL routine inside libtorch that torch.mm itself calls for float32, and the elementwise work
(biases, ReLUs, node sums, the weight permutations) is numba loops. An update is then one Python
call instead of ~160 torch operations, whose dispatch was most of its time (benchmarks/
update_speed.py measures the three implementations side by side). The sums follow torch's
order (see `_col_sums`), so losses, gradients and values are the torch kernel's to the bit and
a training run gives the same log whichever implementation it uses.

Users: `herdrl.learn.updates.FusedUpdate` (training) and `RelationalValueNet.forward` without
gradients (acting, validation, TD targets, evaluation), through `inference_value`. Both ask
`fused_available()` first: once per process it trains the compiled step and the torch kernel
side by side and compares every bit (`fused_fence`); where this torch build exports no `sgemm_`
(only x86-64 Linux wheels, MKL, do) or any bit differs (another torch, CPU or BLAS), both fall
back to the torch kernel, and one logged line says why. tests/test_updates.py and
tests/test_fused_fence.py check the bits and the fallback.

Buffers are 1-D float32 arrays in row-major order; `_gemm(ta, tb, m, n, k, a, b, c, beta)`
computes c (m, n) = op(a) @ op(b) + beta * c, op(a) = a (m, k) or, if ta, a stored (k, m)
transposed; op(b) likewise with b stored (k, n) or (n, k).
"""
from __future__ import annotations

import functools
import logging
import threading
from typing import NamedTuple

import numpy as np
import torch
from numba import njit

from herdrl.models.blas import (  # noqa: F401 - HAVE_SGEMM, SGEMM_MISSING are read from here too
    HAVE_SGEMM,
    SGEMM_MISSING,
    _gemm,
    _scratch,
    sgemm_agrees_with_torch,
)
from herdrl.models.common import SELF_DIM, check_rows
from herdrl.models.compiled_ops import add_into as _add_into
from herdrl.models.compiled_ops import copy_into as _copy_into
from herdrl.models.compiled_ops import relu_ as _relu
from herdrl.models.compiled_ops import relu_grad_ as _relu_grad
from herdrl.util.cores import check_threads, run_parts


class Layout(NamedTuple):
    """Where one model's weights lie in the flat buffer, and the shapes that go with them
    (fixed for a model; built by FusedRelational)."""

    mlp_tab: np.ndarray  # int64 (nets, depth, 4): per Linear of w_r, w_h[, w_o], value_net:
    #                      weight offset, bias offset, out, in
    mlp_nl: np.ndarray  # int64 (nets,): the number of Linears of each
    conv_tab: np.ndarray  # int64 (2, 4): per conv, stacked weight offset, rel_bias offset, out, in
    num_e: int  # edge types
    vec: int  # torch's float vector length, for the sums in its order (VEC)


class Plan(NamedTuple):
    """The graph's block structure for one number of agents (`RelationalValueNet.plan`), as the
    flat arrays the compiled code reads."""

    sizes: np.ndarray  # int64 (G,): nodes per block
    context: np.ndarray  # float32 (G * G * 2E,)
    self_term: np.ndarray  # float32 (G * 2E,)
    bias: np.ndarray  # float32 (G * E,)
    multi_rows: np.ndarray  # int64: the blocks with more than one node


_log = logging.getLogger(__name__)
_VERDICT: list = []  # the fence's FenceResult, once computed
_VERDICT_LOCK = threading.Lock()


def fused_fence():
    """The fence's verdict for this process (`fused_fence.check_fused_step`, run on the first
    call, then cached): .ok, and .reason. When it is not ok, logs one warning saying why."""
    if _VERDICT:  # the cached verdict: no lock on the path every no-grad forward takes
        return _VERDICT[0]
    with _VERDICT_LOCK:
        if not _VERDICT:
            # (imported here: the fence builds models, whose modules import this one)
            from herdrl.models.fused_fence import check_fused_step

            verdict = check_fused_step()
            if not verdict.ok:
                _log.warning("herdrl: the compiled HeR/HoR-DRL step is off in this process, "
                             "the torch kernel runs instead: %s", verdict.reason)
            _VERDICT.append(verdict)
        return _VERDICT[0]


def fused_available() -> bool:
    """True if the compiled step may be used here: it trains bit for bit like the torch kernel
    (checked once per process, see `fused_fence`)."""
    return fused_fence().ok


# A forward without gradients (acting, validation, evaluation) computes a large batch in
# chunks of this many samples: the activations of a chunk stay in cache (the released
# multi-robot HeR-DRL on the AMD machine, 5184 samples: one call 36 ms, chunks 16 ms on one
# thread, 8.4 ms shared out among two).
EVAL_CHUNK = 256
# a last chunk shorter than this joins the one before it: MKL computes products of 1-3 rows
# another way (they gave other bits in the last place), from 4 rows on the same way
MIN_LAST_CHUNK = 16


def chunk_bounds(b: int) -> list[int]:
    """[0, EVAL_CHUNK, 2 EVAL_CHUNK, ..., b], a last part under MIN_LAST_CHUNK joined to the
    one before."""
    bounds = list(range(0, b, EVAL_CHUNK)) + [b]
    if len(bounds) > 2 and bounds[-1] - bounds[-2] < MIN_LAST_CHUNK:
        del bounds[-2]
    return bounds


@functools.cache
def chunks_exact() -> bool:
    """Once per process: do chunks of EVAL_CHUNK samples give the bits of one call? They do
    where BLAS computes a row of a product the same way whatever the number of rows (MKL
    here); a probe on random HeR-DRL models and batches of several sizes decides, and where
    any bit differs every forward makes one call. It leaves torch's global random state as it
    found it (it runs at the first forward of a process, perhaps mid-training)."""
    if not fused_available():
        return False
    from herdrl.models import build_model

    g = torch.Generator().manual_seed(0)
    for variant, humans, others in (("multi", 5, 2), ("single", 5, 0), ("multi", 20, 1)):
        with torch.random.fork_rng(devices=[]):  # the caller's random stream stays untouched
            torch.manual_seed(0)
            model = build_model("her-drl", variant, humans, others)
        net = FusedRelational(model, parameter_spans(model))
        P = packed_weights(model)
        for b in (3 * EVAL_CHUNK + 37, 2 * EVAL_CHUNK + 3, 2 * EVAL_CHUNK + MIN_LAST_CHUNK,
                  20 * EVAL_CHUNK + 64):
            states = torch.randn(b, humans + others, model.input_dim, generator=g)
            x, plan = net._args(states)
            if not np.array_equal(net._chunked(x, P, plan, 1), fused_value(x, P, net.layout,
                                                                           plan)):
                logging.getLogger(__name__).info(
                    "herdrl: chunked HeR/HoR-DRL evaluation is off here: chunks of %d samples "
                    "do not give one call's bits", EVAL_CHUNK)
                return False
    return True


# Bias gradients are column sums; they follow the order of torch's float sum over a matrix's
# rows (aten/src/ATen/native/cpu/SumKernel.cpp, cascade_sum), so that they are bitwise the
# torch kernel's: sums of 16-row chunks, chunk sums added up in levels (multi_row_sum), and for
# the last column groups the rows taken 4-way interleaved first (row_sum). VEC is the length of
# torch's float vector on this CPU.
VEC = 8  # floats per vector in those kernels (AVX2 width; also on AVX-512 machines, measured)


# The elementwise loops (_relu, _add_into, ...) are compiled_ops' (loops over zero-based
# views, which numba's LLVM vectorises).


@njit(cache=True)
def _ceil_log2(x):
    if x <= 2:
        return 1
    n, v = 0, x - 1
    while v > 0:
        v >>= 1
        n += 1
    return n


@njit(cache=True)
def _cascade(d, cols, c0, c1, row0, row_step, size, out):
    """out[c - c0] = multi_row_sum of column c over rows row0 + t * row_step, t < size."""
    w = c1 - c0
    power = max(4, _ceil_log2(size) // 4)
    step = 1 << power
    mask = step - 1
    acc = np.zeros((4, w), np.float32)
    first = acc[0]
    i = 0
    while i + step <= size:
        for _ in range(step):
            base = (row0 + i * row_step) * cols + c0
            _add_into(first, d[base:base + w])
            i += 1
        for j in range(1, 4):
            _add_into(acc[j], acc[j - 1])
            acc[j - 1][:] = 0.0
            if (i & (mask << (j * power))) != 0:
                break
    while i < size:
        base = (row0 + i * row_step) * cols + c0
        _add_into(first, d[base:base + w])
        i += 1
    for j in range(1, 4):
        _add_into(first, acc[j])
    _copy_into(out, first)


@njit(cache=True)
def _row_sum(d, cols, c0, c1, rows, out):
    """torch's row_sum per column: the rows 4-way interleaved, then the leftover rows."""
    w = c1 - c0
    n4 = rows // 4
    part = np.empty((4, w), np.float32)
    for k in range(4):
        _cascade(d, cols, c0, c1, k, 4, n4, part[k])
    first = part[0]
    for r in range(4 * n4, rows):
        _add_into(first, d[r * cols + c0:r * cols + c0 + w])
    for k in range(1, 4):
        _add_into(first, part[k])
    _copy_into(out, first)


@njit(cache=True)
def _col_sums(d, rows, cols, out, vec):
    """out = d.sum(0) for d (rows, cols) row-major, bitwise as torch computes it."""
    if cols == 1:  # a contiguous reduction: vector lanes first, then the leftover elements
        if rows < vec:
            _row_sum(d, 1, 0, 1, rows, out)
            return
        nv = rows // vec
        lanes = np.empty(vec, np.float32)
        _row_sum(d, vec, 0, vec, nv, lanes)
        total = np.float32(0.0)
        for k in range(nv * vec, rows):
            total += d[k]
        for k in range(vec):
            total += lanes[k]
        out[0] = total
        return
    j = 0
    group = 4 * vec if cols >= vec else 4  # vectorised or scalar outer sum
    while j + group <= cols:
        _cascade(d, cols, j, j + group, 0, 1, rows, out[j:j + group])
        j += group
    if cols >= vec:
        while j + vec <= cols:
            _row_sum(d, cols, j, j + vec, rows, out[j:j + vec])
            j += vec
    if j < cols:
        _row_sum(d, cols, j, cols, rows, out[j:cols])


@njit(cache=True)
def _mlp_forward(P, tab, nl, x, rows, relu_last, acts, s):
    """Append the output of each layer (after its ReLU) to acts; x (rows, in) is acts[-1]."""
    for layer in range(nl):
        w, b, out, inp = tab[layer, 0], tab[layer, 1], tab[layer, 2], tab[layer, 3]
        y = np.empty(rows * out, np.float32)
        bias = P[b:b + out]
        for r in range(rows):  # bias first, then y += x W^T (torch's addmm)
            _copy_into(y[r * out:(r + 1) * out], bias)
        _gemm(False, True, rows, out, inp, x, P[w:w + out * inp], y, 1.0, s)
        if relu_last or layer < nl - 1:
            _relu(y)
        acts.append(y)
        x = y


@njit(cache=True)
def _mlp_backward(P, Gr, tab, nl, acts, base, dy, rows, relu_last, need_input_grad, s, vec):
    """Weight / bias gradients of an _mlp_forward whose input is acts[base]; returns d input
    (or dy unchanged when not needed)."""
    for layer in range(nl - 1, -1, -1):
        w, b, out, inp = tab[layer, 0], tab[layer, 1], tab[layer, 2], tab[layer, 3]
        if relu_last or layer < nl - 1:
            _relu_grad(dy, acts[base + layer + 1])
        _gemm(True, False, out, inp, rows, dy, acts[base + layer], Gr[w:w + out * inp], 0.0, s)
        _col_sums(dy, rows, out, Gr[b:b + out], vec)
        if layer == 0 and not need_input_grad:
            return dy
        dx = np.empty(rows * inp, np.float32)
        _gemm(False, False, rows, inp, out, dy, P[w:w + out * inp], dx, 0.0, s)
        dy = dx
    return dy


@njit(cache=True)
def _forward(X, P, layout, plan, s):
    """V for rows X (B, N, D) and everything the backward pass needs."""
    mlp_tab, mlp_nl, conv_tab, num_e = layout.mlp_tab, layout.mlp_nl, layout.conv_tab, layout.num_e
    sizes, context, self_term, bias = plan.sizes, plan.context, plan.self_term, plan.bias
    b, d_in = X.shape[0], X.shape[2]
    num_g = sizes.size
    e2 = 2 * num_e
    acts = []  # per block g: input, then each layer's output; then the head's
    bases = np.zeros(num_g + 2, np.int64)
    start = 0
    for g in range(num_g):
        bases[g] = len(acts)
        n_g = sizes[g]
        if g == 0:
            inp = np.empty(b * SELF_DIM, np.float32)
            for j in range(b):
                _copy_into(inp[j * SELF_DIM:(j + 1) * SELF_DIM], X[j, 0, :SELF_DIM])
        else:
            width = d_in - SELF_DIM
            inp = np.empty(n_g * b * width, np.float32)
            for k in range(n_g):  # node-major: row k * B + j is node k of sample j
                for j in range(b):
                    r = (k * b + j) * width
                    _copy_into(inp[r:r + width], X[j, start + k, SELF_DIM:])
            start += n_g
        acts.append(inp)
        _mlp_forward(P, mlp_tab[g], mlp_nl[g], inp, n_g * b, True, acts, s)

    # layer 1: context term of every block from the block sums, self term for multi-node blocks
    w1, bias1_off, o, i = conv_tab[0, 0], conv_tab[0, 1], conv_tab[0, 2], conv_tab[0, 3]
    oi = o * i
    r_all = np.empty(num_g * num_g * oi, np.float32)
    _gemm(False, False, num_g * num_g, oi, e2, context, P[w1:w1 + e2 * oi], r_all, 0.0, s)
    r1t = np.empty(num_g * i * num_g * o, np.float32)  # (G i, G o)
    for h in range(num_g):  # (written in order: the strided side is the read)
        for ii in range(i):
            for g in range(num_g):
                for oo in range(o):
                    r1t[(h * i + ii) * num_g * o + g * o + oo] = r_all[(g * num_g + h) * oi
                                                                       + oo * i + ii]
    d1 = np.empty(num_g * oi, np.float32)
    _gemm(False, False, num_g, oi, e2, self_term, P[w1:w1 + e2 * oi], d1, 0.0, s)
    bias1 = np.empty(num_g * o, np.float32)
    _gemm(False, False, num_g, o, num_e, bias, P[bias1_off:bias1_off + num_e * o], bias1, 0.0, s)
    sums1 = _block_sums(acts, bases, mlp_nl, sizes, b, i)
    ctx = np.empty(b * num_g * o, np.float32)
    for j in range(b):
        _copy_into(ctx[j * num_g * o:(j + 1) * num_g * o], bias1)
    _gemm(False, False, b, num_g * o, num_g * i, sums1, r1t, ctx, 1.0, s)
    hidden = []
    for g in range(num_g):
        n_g = sizes[g]
        h = np.empty(n_g * b * o, np.float32)
        if n_g > 1:
            emb = acts[bases[g] + mlp_nl[g]]
            _gemm(False, True, n_g * b, o, i, emb, d1[g * oi:(g + 1) * oi], h, 0.0, s)
        else:
            h[:] = 0.0
        _add_share(h, n_g, b, o, ctx, num_g * o, g * o)
        _relu(h)
        hidden.append(h)

    # layer 2: the robot node only
    w2, bias2_off, o2, i2 = conv_tab[1, 0], conv_tab[1, 1], conv_tab[1, 2], conv_tab[1, 3]
    oi2 = o2 * i2
    r_rob = np.empty(num_g * oi2, np.float32)
    _gemm(False, False, num_g, oi2, e2, context, P[w2:w2 + e2 * oi2], r_rob, 0.0,
          s)  # the first G rows of context are the robot's
    r2t = np.empty(num_g * i2 * o2, np.float32)  # (G i2, o2)
    for h in range(num_g):
        for ii in range(i2):
            for oo in range(o2):
                r2t[(h * i2 + ii) * o2 + oo] = r_rob[h * oi2 + oo * i2 + ii]
    bias2 = np.empty(o2, np.float32)
    _gemm(False, False, 1, o2, num_e, bias, P[bias2_off:bias2_off + num_e * o2], bias2, 0.0, s)
    sums2 = np.empty(b * num_g * i2, np.float32)
    for g in range(num_g):
        _node_sum(hidden[g], sizes[g], b, i2, sums2, num_g * i2, g * i2)
    robot = np.empty(b * o2, np.float32)
    for j in range(b):
        _copy_into(robot[j * o2:(j + 1) * o2], bias2)
    _gemm(False, False, b, o2, num_g * i2, sums2, r2t, robot, 1.0, s)
    _relu(robot)
    bases[num_g] = len(acts)
    acts.append(robot)
    _mlp_forward(P, mlp_tab[num_g], mlp_nl[num_g], robot, b, False, acts, s)
    return acts, bases, r1t, d1, sums1, hidden, r2t, sums2


@njit(cache=True)
def _node_sum(x, n_g, b, width, out, out_cols, col):
    """out[j, col:col + width] = sum over the block's nodes k of x[k * B + j] (node-major x):
    torch's x.view(n_g, B * width).sum(0), which adds up to 16 rows in order."""
    if n_g > 16:
        sums = np.empty(b * width, np.float32)
        _col_sums(x, n_g, b * width, sums, VEC)
        for j in range(b):
            _copy_into(out[j * out_cols + col:j * out_cols + col + width],
                       sums[j * width:(j + 1) * width])
        return
    for j in range(b):
        _copy_into(out[j * out_cols + col:j * out_cols + col + width],
                   x[j * width:(j + 1) * width])
    for k in range(1, n_g):
        for j in range(b):
            _add_into(out[j * out_cols + col:j * out_cols + col + width],
                      x[(k * b + j) * width:(k * b + j + 1) * width])


@njit(cache=True)
def _add_share(x, n_g, b, width, src, src_cols, col):
    """x[k * B + j] += src[j, col:col + width] for every node k of the block (node-major x):
    the block's column slice of a per-sample matrix, given to each of its nodes (the
    transpose of _node_sum)."""
    for k in range(n_g):
        for j in range(b):
            _add_into(x[(k * b + j) * width:(k * b + j + 1) * width],
                      src[j * src_cols + col:j * src_cols + col + width])


@njit(cache=True)
def _block_sums(acts, bases, mlp_nl, sizes, b, width):
    num_g = sizes.size
    out = np.empty(b * num_g * width, np.float32)
    for g in range(num_g):
        _node_sum(acts[bases[g] + mlp_nl[g]], sizes[g], b, width, out, num_g * width, g * width)
    return out


@njit(cache=True, nogil=True)
def fused_value(X, P, layout, plan):
    """V(X) (B,) with the weights in the flat buffer P (a Layout), for the graph of a Plan."""
    return _forward(X, P, layout, plan, _scratch())[0][-1].copy()


@njit(cache=True, nogil=True)
def fused_step(X, y, P, Gr, layout, plan):
    """MSE(V(X), y): writes dL/dp for every parameter into Gr (same layout as P); returns the
    loss."""
    s = _scratch()
    acts, bases, r1t, d1, sums1, hidden, r2t, sums2 = _forward(X, P, layout, plan, s)
    mlp_tab, mlp_nl, conv_tab, num_e = layout.mlp_tab, layout.mlp_nl, layout.conv_tab, layout.num_e
    sizes, self_term, bias, multi_rows = plan.sizes, plan.self_term, plan.bias, plan.multi_rows
    context, vec = plan.context, layout.vec
    b = X.shape[0]
    num_g = sizes.size
    e2 = 2 * num_e
    value = acts[-1]
    dv = np.empty(b, np.float32)
    square = np.empty(b, np.float32)
    for j in range(b):
        diff = value[j] - y[j]
        square[j] = diff * diff
        dv[j] = diff * np.float32(2.0 / b)
    loss = np.empty(1, np.float32)  # torch's mean: its float32 sum, then / B
    _col_sums(square, b, 1, loss, vec)
    loss[0] /= np.float32(b)

    # head, then layer 2 (robot node)
    head = num_g
    d_robot = _mlp_backward(P, Gr, mlp_tab[head], mlp_nl[head], acts, bases[head], dv, b, False,
                            True, s, vec)
    _relu_grad(d_robot, acts[bases[head]])
    w2, bias2_off, o2, i2 = conv_tab[1, 0], conv_tab[1, 1], conv_tab[1, 2], conv_tab[1, 3]
    oi2 = o2 * i2
    g_r2t = np.empty(num_g * i2 * o2, np.float32)
    _gemm(True, False, num_g * i2, o2, b, sums2, d_robot, g_r2t, 0.0, s)
    g_rob = np.empty(num_g * oi2, np.float32)
    for h in range(num_g):
        for oo in range(o2):
            for ii in range(i2):
                g_rob[h * oi2 + oo * i2 + ii] = g_r2t[(h * i2 + ii) * o2 + oo]
    _gemm(True, False, e2, oi2, num_g, context, g_rob, Gr[w2:w2 + e2 * oi2], 0.0, s)
    d_rsum = np.empty(o2, np.float32)
    _col_sums(d_robot, b, o2, d_rsum, vec)
    for e in range(num_e):
        for oo in range(o2):
            Gr[bias2_off + e * o2 + oo] = bias[e] * d_rsum[oo]
    d_sums2 = np.empty(b * num_g * i2, np.float32)
    _gemm(False, True, b, num_g * i2, o2, d_robot, r2t, d_sums2, 0.0, s)

    # layer 1: every node gets its block's share of d_sums2, through the ReLU
    w1, bias1_off, o, i = conv_tab[0, 0], conv_tab[0, 1], conv_tab[0, 2], conv_tab[0, 3]
    oi = o * i
    d_out = []
    d_ctx = np.empty(b * num_g * o, np.float32)
    for g in range(num_g):
        n_g = sizes[g]
        d = np.empty(n_g * b * o, np.float32)
        for k in range(n_g):
            for j in range(b):
                _copy_into(d[(k * b + j) * o:(k * b + j + 1) * o],
                           d_sums2[j * num_g * i2 + g * i2:j * num_g * i2 + (g + 1) * i2])
        _relu_grad(d, hidden[g])
        _node_sum(d, n_g, b, o, d_ctx, num_g * o, g * o)
        d_out.append(d)
    g_r1t = np.empty(num_g * i * num_g * o, np.float32)
    _gemm(True, False, num_g * i, num_g * o, b, sums1, d_ctx, g_r1t, 0.0, s)
    g_all = np.empty(num_g * num_g * oi, np.float32)
    for g in range(num_g):
        for h in range(num_g):
            for oo in range(o):
                for ii in range(i):
                    g_all[(g * num_g + h) * oi + oo * i + ii] = g_r1t[(h * i + ii) * num_g * o
                                                                      + g * o + oo]
    g_w1 = Gr[w1:w1 + e2 * oi]
    _gemm(True, False, e2, oi, num_g * num_g, context, g_all, g_w1, 0.0, s)
    m = multi_rows.size
    if m > 0:
        g_d1 = np.empty(m * oi, np.float32)
        st = np.empty(m * e2, np.float32)
        for r in range(m):
            g = multi_rows[r]
            _gemm(True, False, o, i, sizes[g] * b, d_out[g], acts[bases[g] + mlp_nl[g]],
                  g_d1[r * oi:(r + 1) * oi], 0.0, s)
            st[r * e2:(r + 1) * e2] = self_term[g * e2:(g + 1) * e2]
        _gemm(True, False, e2, oi, m, st, g_d1, g_w1, 1.0, s)
    d_csum = np.empty(num_g * o, np.float32)
    _col_sums(d_ctx, b, num_g * o, d_csum, vec)
    _gemm(True, False, num_e, o, num_g, bias, d_csum, Gr[bias1_off:bias1_off + num_e * o], 0.0, s)
    d_sums1 = np.empty(b * num_g * i, np.float32)
    _gemm(False, True, b, num_g * i, num_g * o, d_ctx, r1t, d_sums1, 0.0, s)

    # embeddings: the block's share of d_sums1, plus the self term's for multi-node blocks
    for g in range(num_g):
        n_g = sizes[g]
        d = np.empty(n_g * b * i, np.float32)
        if n_g > 1:
            _gemm(False, False, n_g * b, i, o, d_out[g], d1[g * oi:(g + 1) * oi], d, 0.0, s)
        else:
            d[:] = 0.0
        _add_share(d, n_g, b, i, d_sums1, num_g * i, g * i)
        _mlp_backward(P, Gr, mlp_tab[g], mlp_nl[g], acts, bases[g], d, n_g * b, True, False, s,
                      vec)
    return loss[0]


def parameter_order(model) -> list[str]:
    """The flat-buffer layout the compiled code reads: the parameters in module order, except
    that each conv's rel_weight, root_weight (adjacent: together one (2E, out * in) matrix) and
    rel_bias come last."""
    names = [n for n, _ in model.named_parameters()]
    convs = ("conv1", "conv2")
    order = [n for n in names if not n.startswith(convs)]
    for c in convs:
        order += [f"{c}.rel_weight", f"{c}.root_weight", f"{c}.rel_bias"]
    return order


def parameter_spans(model) -> dict:
    """name -> (offset, size) in the layout of `parameter_order`."""
    params = dict(model.named_parameters())
    spans, offset = {}, 0
    for name in parameter_order(model):
        spans[name] = (offset, params[name].numel())
        offset += params[name].numel()
    return spans


@njit(cache=True, nogil=True)
def fused_step_rows(S, T, idx, P, Gr, layout, plan):
    """fused_step on the minibatch S[idx, 0], T[idx] of replay storage S (C, 1, N, D), T (C,)."""
    b, n, d = idx.size, S.shape[2], S.shape[3]
    X = np.empty((b, n, d), np.float32)
    y = np.empty(b, np.float32)
    for j in range(b):
        row = idx[j]
        y[j] = T[row]
        for k in range(n):
            _copy_into(X[j, k], S[row, 0, k])
    return fused_step(X, y, P, Gr, layout, plan)


class FusedRelational:
    """The compiled forward / step of one RelationalValueNet, for weights laid out as
    `parameter_spans` says (name -> (offset, size) in one flat float32 buffer).

    flat: a buffer the model's parameters are views into (herdrl.learn.updates.FusedUpdate), whose
    .grad receives the step's gradients; without it, `value(states, P)` takes the weights as
    an argument (`inference_value` packs them per call). require_fence=False skips asking
    `fused_available()` (for the fence itself, which builds one before its verdict exists)."""

    def __init__(self, model, spans: dict, flat: torch.Tensor | None = None, *,
                 require_fence: bool = True):
        if require_fence and not fused_available():
            raise ValueError(f"the compiled step is off in this process "
                             f"({fused_fence().reason}); use backward='kernel'")
        if not HAVE_SGEMM:
            raise ValueError(f"the compiled step cannot run: {SGEMM_MISSING}")
        self.model = model
        self.multi = model.variant == "multi"
        self.P = flat.detach().numpy() if flat is not None else None
        self.G = flat.grad.numpy() if flat is not None and flat.grad is not None else None
        nets = ["w_r", "w_h"] + (["w_o"] if self.multi else []) + ["value_net"]
        depth = max(sum(isinstance(m, torch.nn.Linear) for m in getattr(model, n)) for n in nets)
        mlp_tab = np.zeros((len(nets), depth, 4), np.int64)
        mlp_nl = np.zeros(len(nets), np.int64)
        for k, net in enumerate(nets):
            layers = [(j, m) for j, m in enumerate(getattr(model, net))
                      if isinstance(m, torch.nn.Linear)]
            mlp_nl[k] = len(layers)
            for layer, (j, m) in enumerate(layers):
                mlp_tab[k, layer] = (spans[f"{net}.{j}.weight"][0],
                                          spans[f"{net}.{j}.bias"][0], m.out_features,
                                          m.in_features)
        conv_tab = np.zeros((2, 4), np.int64)
        for k, name in enumerate(("conv1", "conv2")):
            conv = getattr(model, name)
            e, o, i = conv.rel_weight.shape
            w, r = spans[f"{name}.rel_weight"][0], spans[f"{name}.root_weight"][0]
            if r != w + e * o * i:
                raise ValueError(f"{name}.root_weight must follow rel_weight in the flat buffer")
            conv_tab[k] = (w, spans[f"{name}.rel_bias"][0], o, i)
        self.layout = Layout(mlp_tab, mlp_nl, conv_tab, int(model.conv1.rel_weight.shape[0]), VEC)
        self._plans: dict[int, Plan] = {}

    def _plan(self, humans: int) -> Plan:
        if humans not in self._plans:
            p = self.model.plan(humans, "cpu")
            self._plans[humans] = Plan(
                np.array(p.sizes, np.int64), p.context.numpy().ravel().copy(),
                p.self_term.numpy().ravel().copy(), p.bias.numpy().ravel().copy(),
                np.array([g for g, n in enumerate(p.sizes) if n > 1], np.int64))
        return self._plans[humans]

    def _args(self, states: torch.Tensor) -> tuple[np.ndarray, Plan]:
        """The rows as a float32 array (checked against the model) and their graph's Plan."""
        model = self.model
        _, n = check_rows(states, model.input_dim, model.name,
                          model.humans + model.other_robots if self.multi else None)
        if states.dtype != torch.float32:  # the compiled code reads float32 buffers
            raise ValueError(f"{model.name} (fused) expects float32 rows, got {states.dtype}")
        plan = self._plan(model.humans if self.multi else n)
        return states.detach().contiguous().numpy(), plan

    def step(self, states: torch.Tensor, targets: torch.Tensor) -> float:
        if self.G is None:
            raise ValueError("FusedRelational.step needs a flat buffer with a .grad")
        x, plan = self._args(states)
        if targets.shape != (x.shape[0],) or targets.dtype != torch.float32:
            raise ValueError(f"targets must be float32 of shape ({x.shape[0]},), got "
                             f"{targets.dtype} {tuple(targets.shape)}")
        if x.shape[0] == 0:
            raise ValueError("a learning step needs at least one sample")
        y = targets.detach().contiguous().numpy()
        return fused_step(x, y, self.P, self.G, self.layout, plan)

    def step_rows(self, states: torch.Tensor, targets: torch.Tensor, idx: np.ndarray) -> float:
        """step() on states[idx, 0], targets[idx] (replay storage (C, 1, N, D) and (C,)),
        gathered inside the compiled call."""
        if self.G is None:
            raise ValueError("FusedRelational.step_rows needs a flat buffer with a .grad")
        if states.dim() != 4 or states.shape[1] != 1 or targets.shape != states.shape[:1]:
            raise ValueError(f"replay storage must be (C, 1, N, D) states with (C,) targets, "
                             f"got {tuple(states.shape)} and {tuple(targets.shape)}")
        if targets.dtype != torch.float32:
            raise ValueError(f"targets must be float32, got {targets.dtype}")
        idx = np.ascontiguousarray(idx, dtype=np.int64)
        if idx.ndim != 1 or idx.size == 0 or idx.min() < 0 or idx.max() >= len(states):
            raise ValueError(f"minibatch indices must be a non-empty 1-D array in "
                             f"[0, {len(states)})")
        plan = self._args(states[:1, 0])[1]
        return fused_step_rows(states.numpy(), targets.numpy(), idx, self.P, self.G,
                               self.layout, plan)

    def value(self, states: torch.Tensor, P: np.ndarray | None = None,
              threads: int | None = None) -> torch.Tensor:
        """V(states) (B,) with the weights P (default: the bound flat buffer). threads=None:
        one call; an int: in chunks of EVAL_CHUNK samples shared out among that many threads
        (the same bits where `chunks_exact()`; callers ask it first)."""
        P = self.P if P is None else P
        x, plan = self._args(states)
        if x.shape[0] == 0:
            return torch.zeros(0)
        if threads is None or x.shape[0] <= EVAL_CHUNK:
            return torch.from_numpy(fused_value(x, P, self.layout, plan))
        return torch.from_numpy(self._chunked(x, P, plan, check_threads(threads)))

    def _chunked(self, x: np.ndarray, P: np.ndarray, plan: Plan, threads: int) -> np.ndarray:
        out = np.empty(x.shape[0], np.float32)
        bounds = chunk_bounds(x.shape[0])

        def part(k):
            i, j = bounds[k], bounds[k + 1]
            out[i:j] = fused_value(x[i:j], P, self.layout, plan)

        run_parts(part, range(len(bounds) - 1), threads)
        return out


def use_chunked_inference(model, threads: int = 1) -> bool:
    """Let `model`'s forward without gradients share its chunks of EVAL_CHUNK samples out
    among `threads` threads (evaluation: load_policy; the default is one thread) if chunks
    give one call's bits here (`chunks_exact`); returns whether they do."""
    threads = check_threads(threads)
    if not chunks_exact():
        return False
    model.__dict__["_fused_threads"] = threads
    return True


def inference_value(model, states: torch.Tensor) -> torch.Tensor:
    """V(states) of any RelationalValueNet through the compiled forward: its weights are packed
    into the flat layout on every call (a copy of ~70k floats, so no cache can go stale). In
    chunks of EVAL_CHUNK samples where that gives one call's bits (`chunks_exact`), on the
    threads `use_chunked_inference` set (default one)."""
    layout = model.__dict__.get("_fused_layout")
    if layout is None:
        layout = model.__dict__["_fused_layout"] = FusedRelational(model, parameter_spans(model))
    threads = model.__dict__.get("_fused_threads", 1) if chunks_exact() else None
    return layout.value(states, packed_weights(model), threads)


def packed_weights(model) -> np.ndarray:
    """The model's current weights in the flat layout of `parameter_spans` (a copy)."""
    params = dict(model.named_parameters())
    return torch.cat([params[n].detach().reshape(-1) for n in parameter_order(model)]).numpy()
