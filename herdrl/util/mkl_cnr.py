"""MKL's conditional numerical reproducibility (CNR) mode, turned on when herdrl is imported.

Every float32 matrix product here is MKL's: torch's, and those of the compiled steps, which call
the same `sgemm_` (herdrl.models.blas), as are the erf and exp of ST2's GELU. Outside CNR mode
MKL promises no bitwise equality from one call to the next: it may choose its code path by
where the arrays sit in memory. numpy's and numba's arrays are only 16- or 32-byte aligned, and
where they land depends on what the process allocated before, so the same product of the same
numbers could round differently in a fresh process than in one that has run for a while. In
CNR mode (any branch but OFF) Intel documents bitwise-reproducible results for a fixed number
of threads, with aligned or unaligned data alike.

`apply()` sets MKL_CBWR=AUTO (CNR on, on the code branch MKL picks for this CPU anyway) unless
MKL_CBWR is set already (the user's choice wins). MKL reads it at its first call, so it must
come before any torch computation: herdrl/__init__.py runs it. `mode()` says what MKL runs with
("off" where something called MKL before herdrl was imported); every machine record names it.

Why: herdrl promises the same run from the same seed, and a resumed run equal to the
uninterrupted one; MKL promises bitwise equality only in this mode. It was turned on while
looking for why a resumed run's validation once differed in CI. The likelier cause was found
elsewhere (a race in herdrl.learn.validation's snapshots, reproduced here), and on our AMD EPYC
no product's bits depended on its operands' alignment with CNR off either (300 random shapes
and transposes, 8 alignments each; tests/test_mkl_cnr.py checks it with CNR on).

What it changes, measured on that AMD EPYC (MKL's AVX-512 kernels, herdrl.util.mkl_on_amd): no
bit of float32 products (sgemm_ from numba and torch.mm, every transpose, eleven shapes), of
MKL's bfloat16 GEMM called by the compiled steps, or of ST2's compiled learning step, values
and history forward (42 arrays). Nor the time, within noise: one learning step of batch 100 on
5H2O, CNR on against off, HeR-DRL 0.41-0.46 against 0.44 ms, ST2 38-41 against 41-42 ms,
LM-SARL 1.88-1.90 against 1.93-1.98 ms (one thread, nothing else running). torch's own
bfloat16 matmul under autocast does give other bits in CNR mode; herdrl does not use it.
"""
from __future__ import annotations

import ctypes
import os

ENV = "MKL_CBWR"
DEFAULT = "AUTO"
STRICT_BIT = 0x10000  # mkl_cbwr.h: MKL_CBWR_STRICT, or-ed into a branch
# mkl_cbwr.h's numbers for the settings mkl_cbwr_get(MKL_CBWR_ALL) answers
SETTINGS = {1: "off", 2: "AUTO", 3: "COMPATIBLE", 4: "SSE2", 6: "SSSE3", 7: "SSE4_1",
            8: "SSE4_2", 9: "AVX", 10: "AVX2", 11: "AVX512_MIC", 12: "AVX512",
            13: "AVX512_MIC_E1", 14: "AVX512_E1"}

STATUS = "not tried"  # what apply() did, one line


def apply(environ: dict | None = None) -> str:
    """Ask for CNR mode (see the module docstring) in `environ` (default os.environ)."""
    global STATUS
    env = os.environ if environ is None else environ
    if env.get(ENV, "").strip():
        STATUS = f"left as set ({ENV}={env[ENV]})"
    else:
        env[ENV] = DEFAULT
        STATUS = f"asked for ({ENV}={DEFAULT})"
    return STATUS


def describe(setting: int) -> str:
    """A name for a value of mkl_cbwr_get(MKL_CBWR_ALL): "off", "AUTO", "AVX2,STRICT", ..."""
    name = SETTINGS.get(setting & ~STRICT_BIT, f"unknown ({setting & ~STRICT_BIT})")
    return name + (",STRICT" if setting & STRICT_BIT else "")


def mode() -> str | None:
    """The CNR setting MKL runs with in this process (imports torch), or None where torch's
    library has no MKL. It asks `mkl_serv_cbwr_get`, the function behind MKL's public
    mkl_cbwr_get, which libtorch_cpu.so exports (the public name it does not)."""
    from herdrl.util.mkl_on_amd import mkl_function

    get = mkl_function("mkl_serv_cbwr_get", ctypes.c_int)
    return None if get is None else describe(get(-1))  # MKL_CBWR_ALL: branch and STRICT
