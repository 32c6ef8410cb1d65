"""MKL's AVX-512 kernels on AMD CPUs (herdrl.util.mkl_on_amd): when the library is loaded, that
MKL then picks its AVX-512 branch, and that its products stay correct."""
from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from herdrl.util import mkl_on_amd
from herdrl.util.mkl_on_amd import AVX512_FLAGS, ENV, build_library, decide

ROOT = Path(__file__).resolve().parent.parent
AMD = "vendor_id\t: AuthenticAMD\nflags\t\t: fpu avx2 " + " ".join(AVX512_FLAGS) + "\n"
INTEL = AMD.replace("AuthenticAMD", "GenuineIntel")


@pytest.mark.parametrize("cpuinfo, env, torch_loaded, system, want", [
    (AMD, {}, False, "Linux", ""),
    (AMD, {ENV: "0"}, False, "Linux", "off (HERDRL_MKL_ON_AMD=0)"),
    (AMD, {ENV: "1"}, False, "Linux", ""),
    (INTEL, {}, False, "Linux", "not needed on a GenuineIntel CPU"),
    (AMD.replace(" avx512bw", ""), {}, False, "Linux",
     "not useful: the CPU lacks avx512bw"),
    (AMD, {}, True, "Linux", "too late: torch was imported before herdrl"),
    (AMD, {}, False, "Darwin", "not needed on Darwin x86_64"),
    ("", {}, False, "Linux", "not needed on a unknown CPU"),
])
def test_the_library_is_loaded_only_on_amd_with_avx512_before_torch(cpuinfo, env, torch_loaded,
                                                                    system, want):
    assert decide(cpuinfo, env, torch_loaded, system) == want


def test_the_library_is_built_once_and_a_missing_compiler_is_named(tmp_path, monkeypatch):
    if not (shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")):
        pytest.skip("no C compiler here")
    lib = build_library(tmp_path)
    assert isinstance(lib, Path) and lib.is_file() and lib.parent == tmp_path
    stamp = lib.stat().st_mtime_ns
    assert build_library(tmp_path) == lib and lib.stat().st_mtime_ns == stamp
    assert sorted(p.name for p in tmp_path.iterdir()) == [lib.name]  # no leftovers
    monkeypatch.setattr(mkl_on_amd.shutil, "which", lambda name: None)
    assert build_library(tmp_path / "other") == "no C compiler (cc, gcc) to build it"


PROBE = """
import json, sys
if sys.argv[1] == "torch-first":
    import torch
import herdrl
import numpy as np, torch
from herdrl.models import blas
from herdrl.util import mkl_on_amd
rng = np.random.default_rng(0)
a = rng.standard_normal((300, 200)).astype(np.float32)
b = rng.standard_normal((200, 150)).astype(np.float32)
exact = a.astype(np.float64) @ b.astype(np.float64)
ours = np.zeros(300 * 150, np.float32)  # the sgemm_ call our compiled steps make
blas._gemm(False, False, 300, 150, 200, a.ravel(), b.ravel(), ours, 0.0, blas._scratch())
errors = {name: float(np.abs(np.asarray(c, np.float64).reshape(300, 150) - exact).max()
                      / np.abs(exact).max())
          for name, c in (("torch", (torch.from_numpy(a) @ torch.from_numpy(b)).numpy()),
                          ("sgemm_", ours))}
print(json.dumps({"status": mkl_on_amd.STATUS, "branch": mkl_on_amd.mkl_branch(),
                  "errors": errors}))
"""


def _probe(tmp_path: Path, order: str, **env) -> dict:
    run_env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path), "OMP_NUM_THREADS": "1", **env}
    out = subprocess.run([sys.executable, "-c", PROBE, order], cwd=ROOT, env=run_env,
                         capture_output=True, text=True, check=True, timeout=300).stdout
    return json.loads(out.strip().splitlines()[-1])


def test_on_this_amd_machine_mkl_takes_its_avx512_branch_and_stays_exact(tmp_path):
    cpuinfo = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").is_file() else ""
    why = decide(cpuinfo, {}, False, platform.system(), platform.machine())
    if why:
        pytest.skip(f"the library would not be loaded here: {why}")
    if not (shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")):
        pytest.skip("no C compiler here to build the library")
    on = _probe(tmp_path, "herdrl-first")
    assert on["status"] == mkl_on_amd.APPLIED
    assert on["branch"].startswith("AVX512")
    off = _probe(tmp_path, "herdrl-first", **{ENV: "0"})
    assert off["status"] == f"off ({ENV}=0)" and not off["branch"].startswith("AVX512")
    late = _probe(tmp_path, "torch-first")
    assert late["status"] == "too late: torch was imported before herdrl"
    assert late["branch"] == off["branch"]
    for result in (on, off):  # float32 products within float32 rounding of float64's
        assert set(result["errors"]) == {"torch", "sgemm_"}
        assert max(result["errors"].values()) < 1e-5
