"""MKL's conditional numerical reproducibility (CNR) mode: which one a process runs with.

Every float32 matrix product here is MKL's: torch's, and those of the compiled steps, which call
the same `sgemm_` (herdrl.models.blas), as are the erf and exp of ST2's GELU. In CNR mode
(MKL_CBWR set to a branch, e.g. AUTO, before MKL's first call) Intel documents bitwise
reproducible results for a fixed number of threads, with aligned or unaligned data alike, at
the price of fixed cache sizes and static scheduling; outside it MKL promises no bitwise
equality from one call to the next. `mode()` says which mode this process runs with, and
every machine record (herdrl.util.provenance) names it, so a result file shows it.

herdrl does not set MKL_CBWR itself. On our AMD EPYC (MKL's AVX-512 kernels,
herdrl.util.mkl_on_amd) AUTO changed no bit of float32 products (sgemm_ from numba and torch.mm,
every transpose, eleven shapes), of MKL's bfloat16 GEMM called by the compiled steps, or of
ST2's compiled step, values and history forward (42 arrays), and no time within noise (one
5H2O learning step of batch 100, on against off: HeR-DRL 0.41-0.46 against 0.44 ms, ST2 38-41
against 41-42 ms, LM-SARL 1.88-1.90 against 1.93-1.98 ms). torch's own bfloat16 matmul under
autocast did change (herdrl does not use it). Nor did any product's bits depend on its
operands' alignment without CNR (300 random shapes and transposes, 8 alignments each:
benchmarks/mkl_alignment.py). On another CPU its fixed cache sizes may pick other blockings
than MKL's default and so other last bits, which would break bitwise comparisons with results
made without it (the Intel-made weight digests of tests/data/legacy_resume). Set
MKL_CBWR=AUTO yourself for MKL's guarantee; the machine record then says "AUTO".

It was looked at when a resumed run's validation once differed in CI; the cause found was a
race in herdrl.learn.validation's snapshots, not MKL.
"""
from __future__ import annotations

import ctypes

STRICT_BIT = 0x10000  # mkl_cbwr.h: MKL_CBWR_STRICT, or-ed into a branch
# mkl_cbwr.h's numbers for the settings mkl_cbwr_get(MKL_CBWR_ALL) answers
SETTINGS = {1: "off", 2: "AUTO", 3: "COMPATIBLE", 4: "SSE2", 6: "SSSE3", 7: "SSE4_1",
            8: "SSE4_2", 9: "AVX", 10: "AVX2", 11: "AVX512_MIC", 12: "AVX512",
            13: "AVX512_MIC_E1", 14: "AVX512_E1"}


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
