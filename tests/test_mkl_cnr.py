"""MKL's reproducibility mode (herdrl.util.mkl_cnr): on from herdrl's import, a user's own
MKL_CBWR left alone, and matrix products whose bits do not depend on where their operands sit."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from herdrl.models import blas
from herdrl.util import mkl_cnr
from herdrl.util.provenance import machine

ROOT = Path(__file__).resolve().parent.parent
needs_mkl = pytest.mark.skipif(mkl_cnr.mode() is None, reason="torch's library has no MKL")


def test_apply_asks_for_auto_and_leaves_a_users_setting():
    env: dict = {}
    assert mkl_cnr.apply(env) == "asked for (MKL_CBWR=AUTO)" and env == {"MKL_CBWR": "AUTO"}
    env = {"MKL_CBWR": "AVX2,STRICT"}
    assert mkl_cnr.apply(env) == "left as set (MKL_CBWR=AVX2,STRICT)"
    assert env == {"MKL_CBWR": "AVX2,STRICT"}
    mkl_cnr.apply(dict(os.environ))  # STATUS back to this process's own case


def test_describe_names_mkls_settings():
    assert mkl_cnr.describe(1) == "off" and mkl_cnr.describe(2) == "AUTO"
    assert mkl_cnr.describe(10 | mkl_cnr.STRICT_BIT) == "AVX2,STRICT"
    assert mkl_cnr.describe(99) == "unknown (99)"


def _mode_in_a_fresh_process(code: str, **env) -> dict:
    child = {k: v for k, v in os.environ.items() if k != "MKL_CBWR"}
    child.update(PYTHONPATH=str(ROOT), **env)
    out = subprocess.run([sys.executable, "-c", code], env=child, capture_output=True,
                         text=True, timeout=120, check=True).stdout
    return json.loads(out.splitlines()[-1])


_REPORT = ("import json, os, herdrl, torch\nfrom herdrl.util import mkl_cnr\n"
           "from herdrl.util.provenance import machine\n"
           "print(json.dumps([mkl_cnr.mode(), machine()['mkl_cnr'], mkl_cnr.STATUS, "
           "os.environ['MKL_CBWR']]))")


@needs_mkl
def test_a_process_that_imports_herdrl_runs_mkl_in_cnr_mode():
    assert _mode_in_a_fresh_process(_REPORT) == [
        "AUTO", "AUTO", "asked for (MKL_CBWR=AUTO)", "AUTO"]
    # a user's own setting stays (which branches MKL accepts depends on the CPU)
    assert _mode_in_a_fresh_process(_REPORT, MKL_CBWR="AVX2")[2:] == [
        "left as set (MKL_CBWR=AVX2)", "AVX2"]
    # MKL already called before herdrl came: too late, and the machine record says so
    late = "import torch\ntorch.ones(4, 4) @ torch.ones(4, 4)\n" + _REPORT
    assert _mode_in_a_fresh_process(late)[:2] == ["off", "off"]
    assert machine()["mkl_cnr"] == mkl_cnr.mode()


def _at(values: np.ndarray, offset: int) -> np.ndarray:
    """A copy of the 1-D float32 `values` whose first element sits `offset` bytes past a
    64-byte boundary."""
    buf = np.empty(values.size + 32, np.float32)
    start = (-buf.ctypes.data % 64) // 4 + offset // 4
    out = buf[start:start + values.size]
    out[:] = values
    assert out.ctypes.data % 64 == offset
    return out


# (rows, inner, columns) of the models' products: 3 environments x 81 actions, agents x
# batch, hidden widths 32-150, and single rows and columns
SHAPES = ((243, 13, 64), (700, 150, 100), (100, 64, 150), (1, 64, 64), (17, 32, 1),
          (3, 7, 5), (2100, 128, 96))
OFFSETS = ((0, 0, 0), (4, 0, 0), (0, 4, 0), (0, 0, 4), (16, 32, 48), (32, 32, 32),
           (60, 12, 20))


@pytest.mark.skipif(not blas.HAVE_SGEMM, reason=blas.SGEMM_MISSING or "no sgemm_")
def test_products_do_not_depend_on_where_their_operands_sit():
    # numpy's and numba's arrays are 16- or 32-byte aligned, wherever the allocator put them:
    # a product must give the same bits at every alignment (see herdrl/util/mkl_cnr.py)
    rng = np.random.default_rng(0)
    s = blas._scratch()
    for m, k, n in SHAPES:
        a = rng.standard_normal(m * k).astype(np.float32)
        b = rng.standard_normal(k * n).astype(np.float32)
        c0 = rng.standard_normal(m * n).astype(np.float32)
        for ta in (False, True):
            for tb in (False, True):
                seen = {}
                for oa, ob, oc in OFFSETS:
                    c = _at(c0, oc)
                    blas._gemm(ta, tb, m, n, k, _at(a, oa), _at(b, ob), c, 1.0, s)
                    seen[(oa, ob, oc)] = c.tobytes()
                assert len(set(seen.values())) == 1, (
                    f"({m}x{k}) @ ({k}x{n}), transposes {ta} {tb}: the bits depend on the "
                    f"operands' alignment; MKL CNR {mkl_cnr.mode()}, {machine()}")
        # torch.mm on views of the same unaligned buffers
        outs = {torch.mm(torch.from_numpy(_at(a, oa)).view(m, k),
                         torch.from_numpy(_at(b, ob)).view(k, n)).numpy().tobytes()
                for oa, ob, _ in OFFSETS}
        assert len(outs) == 1, f"torch.mm ({m}x{k}) @ ({k}x{n}) depends on alignment"
