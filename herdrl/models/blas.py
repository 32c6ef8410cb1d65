"""BLAS `sgemm_` from compiled (numba) code: the matrix products of every compiled model step.

torch's x86-64 Linux wheels link MKL statically into libtorch_cpu.so and export its Fortran
BLAS symbols; loading that library into numba's symbol space lets njit code call the same
`sgemm_` that torch.mm calls for float32. Where a torch build exports none, `HAVE_SGEMM` is
False and `SGEMM_MISSING` says why; the compiled paths then refuse and torch runs instead.

Buffers are 1-D float32 arrays holding row-major matrices.
- `_gemm(ta, tb, m, n, k, a, b, c, beta, s)`: c (m, n) = op(a) @ op(b) + beta * c, with op(a)
  = a stored (m, k) or, if ta, stored (k, m) and transposed; op(b) likewise, (k, n) or (n, k).
- `gemm_ld(ta, tb, m, n, k, a, lda, b, ldb, c, ldc, beta, s)`: the same with the row strides
  (leading dimensions) given, so that a column block of a wider matrix (e.g. the left half of
  a Linear's weight) is used in place.
`s` is the scratch of `_scratch()`: sgemm_ takes every argument by pointer.
"""
from __future__ import annotations

import math
import os
from typing import NamedTuple

import llvmlite.binding as llvm
import numpy as np
import torch
from numba import njit, types


def _load_sgemm() -> str:
    """Load libtorch_cpu.so into numba's symbol space; '' if it exports `sgemm_`, else why not."""
    lib = os.path.join(os.path.dirname(torch.__file__), "lib", "libtorch_cpu.so")
    if not os.path.exists(lib):
        return f"no {lib} (a torch build without libtorch_cpu.so)"
    try:
        llvm.load_library_permanently(lib)
    except RuntimeError as e:
        return f"{lib} could not be loaded ({e})"
    if not llvm.address_of_symbol("sgemm_"):
        return f"{lib} exports no BLAS sgemm_"
    return ""


SGEMM_MISSING = _load_sgemm()  # why the compiled code cannot call sgemm_, '' when it can
HAVE_SGEMM = not SGEMM_MISSING
# MKL's bfloat16 GEMM with float32 accumulation and output (AMX / AVX512-BF16 where the CPU
# has them): same by-pointer interface as sgemm_, with a and b as bfloat16 (uint16) arrays
HAVE_BF16_GEMM = HAVE_SGEMM and bool(llvm.address_of_symbol("gemm_bf16bf16f32_"))
# Fortran BLAS: every argument by pointer (transa, transb, m, n, k, alpha, a, lda, b, ldb,
# beta, c, ldc); LP64 (32-bit) integers, as torch's MKL uses
_sgemm = types.ExternalFunction("sgemm_", types.void(*([types.voidptr] * 13)))
_NO, _TRANS = 78, 84  # 'N', 'T'
_bgemm = types.ExternalFunction("gemm_bf16bf16f32_", types.void(*([types.voidptr] * 13)))
# MKL's vector erf and exp (Fortran interface: n, a, r by pointer; high-accuracy mode, ~1
# ulp): ~1 ns per element here, against ~10 ns for libm's scalar erff / expf from numba
HAVE_VML = HAVE_SGEMM and all(llvm.address_of_symbol(f) for f in ("VSERF_", "VSEXP_"))



class _Scratch(NamedTuple):
    """The by-pointer arguments of one sgemm_ call: dimensions, alpha / beta, 'N' / 'T'."""

    ints: np.ndarray  # int32 (8,)
    floats: np.ndarray  # float32 (2,)
    flags: np.ndarray  # uint8 (2,)


@njit(cache=True)
def _scratch():
    return _Scratch(np.empty(8, np.int32), np.empty(2, np.float32), np.empty(2, np.uint8))


@njit(cache=True)
def _gemm(ta, tb, m, n, k, a, b, c, beta, s):
    if m == 0 or n == 0:
        return
    ints, floats, flags = s.ints, s.floats, s.flags
    # row-major c = op(a) op(b) is column-major c^T = op(b)^T op(a)^T: swap the operands
    ints[0], ints[1], ints[2] = n, m, k
    ints[3] = k if tb else n  # leading dimension of b as stored
    ints[4] = m if ta else k  # of a
    ints[5] = n
    flags[0] = _TRANS if tb else _NO
    flags[1] = _TRANS if ta else _NO
    floats[0], floats[1] = 1.0, beta
    _sgemm(flags[0:].ctypes, flags[1:].ctypes, ints[0:].ctypes, ints[1:].ctypes,
           ints[2:].ctypes, floats[0:].ctypes, b.ctypes, ints[3:].ctypes, a.ctypes,
           ints[4:].ctypes, floats[1:].ctypes, c.ctypes, ints[5:].ctypes)



@njit(cache=True)
def gemm_ld(ta, tb, m, n, k, a, lda, b, ldb, c, ldc, beta, s):
    if m == 0 or n == 0:
        return
    ints, floats, flags = s.ints, s.floats, s.flags
    ints[0], ints[1], ints[2] = n, m, k  # column-major c^T = op(b)^T op(a)^T, as in _gemm
    ints[3], ints[4], ints[5] = ldb, lda, ldc
    flags[0] = _TRANS if tb else _NO
    flags[1] = _TRANS if ta else _NO
    floats[0], floats[1] = 1.0, beta
    _sgemm(flags[0:].ctypes, flags[1:].ctypes, ints[0:].ctypes, ints[1:].ctypes,
           ints[2:].ctypes, floats[0:].ctypes, b.ctypes, ints[3:].ctypes, a.ctypes,
           ints[4:].ctypes, floats[1:].ctypes, c.ctypes, ints[5:].ctypes)


@njit(cache=True)
def _keep_alive(x, y):
    """A use of two local arrays after an external call that reads them through raw pointers
    (numba releases a local array after its last use, which would otherwise be the .ctypes)."""
    return x.size + y.size


@njit(cache=True)
def to_bf16(x, rows, cols, ld, out):
    """out (rows * cols uint16, contiguous) = the (rows, cols) block of x with row stride ld,
    rounded to bfloat16 (nearest, ties to even; torch's Tensor.bfloat16())."""
    u = x.view(np.uint32)
    one, half = np.uint32(1), np.uint32(0x7FFF)
    for r in range(rows):
        src, dst = u[r * ld:r * ld + cols], out[r * cols:(r + 1) * cols]
        for c in range(cols):
            v = src[c]
            dst[c] = np.uint16((v + half + ((v >> np.uint32(16)) & one)) >> np.uint32(16))


@njit(cache=True)
def mm(ta, tb, m, n, k, a, lda, b, ldb, c, ldc, beta, low, s):
    """gemm_ld, or with low=True the same product with a and b rounded to bfloat16 first
    (MKL's gemm_bf16bf16f32: float32 accumulation and output; c stays float32)."""
    if not low:
        gemm_ld(ta, tb, m, n, k, a, lda, b, ldb, c, ldc, beta, s)
        return
    if m == 0 or n == 0:
        return
    ar, ac = (k, m) if ta else (m, k)  # a and b as stored
    br, bc = (n, k) if tb else (k, n)
    a16 = np.empty(ar * ac, np.uint16)
    b16 = np.empty(br * bc, np.uint16)
    to_bf16(a, ar, ac, lda, a16)
    to_bf16(b, br, bc, ldb, b16)
    ints, floats, flags = s.ints, s.floats, s.flags
    ints[0], ints[1], ints[2] = n, m, k  # column-major c^T = op(b)^T op(a)^T, as in _gemm
    ints[3], ints[4], ints[5] = bc, ac, ldc
    flags[0] = _TRANS if tb else _NO
    flags[1] = _TRANS if ta else _NO
    floats[0], floats[1] = 1.0, beta
    _bgemm(flags[0:].ctypes, flags[1:].ctypes, ints[0:].ctypes, ints[1:].ctypes,
           ints[2:].ctypes, floats[0:].ctypes, b16.ctypes, ints[3:].ctypes, a16.ctypes,
           ints[4:].ctypes, floats[1:].ctypes, c.ctypes, ints[5:].ctypes)
    _keep_alive(a16, b16)  # numba frees a local array after its last use: not before the call


def sgemm_agrees_with_torch() -> bool:
    """A cheap first look: sgemm_ called as `_gemm` calls it gives torch.mm's product, with
    every transpose combination; an ILP64 or otherwise different BLAS fails here."""
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(5, 3, generator=g), torch.randn(3, 4, generator=g)
    s = _scratch()
    for ta in (False, True):
        for tb in (False, True):
            aa = (a.t() if ta else a).contiguous().numpy().ravel()
            bb = (b.t() if tb else b).contiguous().numpy().ravel()
            c = np.zeros(20, np.float32)
            _gemm(ta, tb, 5, 4, 3, aa, bb, c, 0.0, s)
            if not np.allclose(c, (a @ b).numpy().ravel(), rtol=1e-5, atol=1e-5):
                return False
    return True


if HAVE_VML:
    _vserf = types.ExternalFunction("VSERF_", types.void(*([types.voidptr] * 3)))
    _vsexp = types.ExternalFunction("VSEXP_", types.void(*([types.voidptr] * 3)))

    @njit(cache=True)
    def erf_(x, out, s):
        """out = erf(x) (1-D float32 arrays of one length, out may be x); s: a _scratch()."""
        s.ints[7] = x.size
        _vserf(s.ints[7:].ctypes, x.ctypes, out.ctypes)

    @njit(cache=True)
    def vexp_(x, s):
        """x = exp(x) in place (1-D float32)."""
        s.ints[7] = x.size
        _vsexp(s.ints[7:].ctypes, x.ctypes, x.ctypes)
else:
    @njit(cache=True)
    def erf_(x, out, s):
        """out = erf(x): libm's scalar erf (this torch has no MKL VML)."""
        for i in range(x.size):
            out[i] = math.erf(x[i])

    @njit(cache=True)
    def vexp_(x, s):
        for i in range(x.size):
            x[i] = math.exp(x[i])
