"""Do MKL's float32 products depend on where their operands sit in memory? (not a test)

numpy's and numba's arrays are 16- or 32-byte aligned, wherever the allocator put them, and
the compiled steps pass views at any 4-byte offset. For random shapes and transposes this
computes c += op(a) op(b) through herdrl.models.blas._gemm (MKL's sgemm_, as the compiled
steps call it) with a, b and c at 8 byte offsets from a 64-byte boundary, and counts the
products whose bits differ between offsets. It runs with whatever MKL_CBWR the environment
sets (herdrl.util.mkl_cnr):

    python benchmarks/mkl_alignment.py            # MKL's default
    MKL_CBWR=AUTO python benchmarks/mkl_alignment.py
"""
from __future__ import annotations

import argparse

import herdrl  # noqa: F401  (before torch: herdrl.util.mkl_on_amd)
import numpy as np
import torch

from herdrl.models import blas
from herdrl.util import mkl_cnr, mkl_on_amd

OFFSETS = ((0, 0, 0), (4, 0, 0), (0, 4, 0), (0, 0, 4), (16, 32, 48), (32, 32, 32),
           (60, 12, 20), (8, 8, 8))


def at(values: np.ndarray, offset: int) -> np.ndarray:
    """A copy of the 1-D float32 `values` starting `offset` bytes past a 64-byte boundary."""
    buf = np.empty(values.size + 32, np.float32)
    start = (-buf.ctypes.data % 64) // 4 + offset // 4
    out = buf[start:start + values.size]
    out[:] = values
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=300)
    parser.add_argument("--max-dim", type=int, default=300)
    args = parser.parse_args()
    if not blas.HAVE_SGEMM:
        raise SystemExit(f"no sgemm_: {blas.SGEMM_MISSING}")
    torch.set_num_threads(1)
    rng = np.random.default_rng(1)
    s = blas._scratch()
    dependent = []
    for _ in range(args.trials):
        m, k, n = (int(v) for v in rng.integers(1, args.max_dim, 3))
        ta, tb = bool(rng.integers(2)), bool(rng.integers(2))
        a = rng.standard_normal(m * k).astype(np.float32)
        b = rng.standard_normal(k * n).astype(np.float32)
        c0 = rng.standard_normal(m * n).astype(np.float32)
        results = set()
        for oa, ob, oc in OFFSETS:
            c = at(c0, oc)
            blas._gemm(ta, tb, m, n, k, at(a, oa), at(b, ob), c, 1.0, s)
            results.add(c.tobytes())
        if len(results) > 1:
            dependent.append((m, k, n, ta, tb))
    print(f"MKL branch {mkl_on_amd.mkl_branch()}, CNR mode {mkl_cnr.mode()}: "
          f"{len(dependent)} of {args.trials} products (shapes up to {args.max_dim}, "
          f"{len(OFFSETS)} alignments each) gave other bits at another alignment")
    for shape in dependent[:10]:
        print("  (m, k, n, transpose a, transpose b) =", shape)


if __name__ == "__main__":
    main()
