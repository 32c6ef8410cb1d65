"""MKL's AVX-512 kernels on AMD CPUs that have AVX-512.

torch's x86-64 Linux wheels link Intel's MKL into libtorch_cpu.so, and every float32 and
bfloat16 matrix product here runs MKL's kernels: torch's own and those of our compiled steps,
which call the same `sgemm_` (herdrl.models.blas). MKL picks its kernels by CPU vendor first:
on a CPU that is not Intel's it runs its generic AVX2 code, even on an AMD EPYC with AVX-512.
It asks one function, `mkl_serv_intel_cpu_true`, which libtorch_cpu.so exports. A one-line
library defining that function to answer 1, loaded with RTLD_GLOBAL before torch, is where
libtorch_cpu.so's calls to it are bound; MKL then picks its kernels by what the CPU can do.

Measured on an AMD EPYC with AVX-512 and no AMX, 2 cores (docs/speed.md): a float32 GEMM of
(700 x 150) @ (150 x 100) went from 72 to 164 GFLOP/s, ST2's 5H2O learning step from 70.6 to
36.5 ms, LM-SARL's from 2.91 to 1.45 ms.

What it changes: which of MKL's kernels run, so results differ from MKL's AVX2 kernels in
float rounding, as they do between machines. It does nothing (and `STATUS` says why) off
x86-64 Linux, on Intel CPUs (MKL already picks by features there), on CPUs without AVX-512,
where torch was imported before herdrl (libtorch_cpu.so is bound by then), where no C compiler
is found to build the library once, or with HERDRL_MKL_ON_AMD=0.

`apply()` runs when herdrl is imported (herdrl/__init__.py). The library is built once with the
system's C compiler into herdrl's cache folder ($XDG_CACHE_HOME/herdrl, else ~/.cache/herdrl).
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import sys
from pathlib import Path

ENV = "HERDRL_MKL_ON_AMD"
SOURCE = "int mkl_serv_intel_cpu_true(void) { return 1; }\n"
# the AVX-512 subsets MKL's AVX-512 kernels use (what Intel's Skylake-SP and later have)
AVX512_FLAGS = ("avx512f", "avx512cd", "avx512bw", "avx512dq", "avx512vl")
APPLIED = "applied: MKL picks its kernels by the CPU's features (AVX-512)"

STATUS = "not tried"  # what apply() did, one line (recorded with each training run's machine)
# The code branches of MKL's conditional numerical reproducibility (mkl_cbwr.h's numbers):
# what mkl_serv_cbwr_get_auto_branch() answers, i.e. the kernels MKL picked on this machine.
BRANCHES = {1: "BRANCH_OFF", 2: "AUTO (generic code: not an Intel CPU)", 3: "COMPATIBLE",
            4: "SSE2", 6: "SSSE3", 7: "SSE4_1", 8: "SSE4_2", 9: "AVX", 10: "AVX2",
            11: "AVX512_MIC", 12: "AVX512", 13: "AVX512_MIC_E1", 14: "AVX512_E1"}


def cpuinfo_fields(text: str) -> dict[str, str]:
    """The fields of the first processor in a Linux /proc/cpuinfo `text`, runs of whitespace
    in each value squeezed to one space."""
    fields: dict[str, str] = {}
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip() not in fields:
            fields[key.strip()] = " ".join(value.split())
    return fields


def decide(cpuinfo: str, env: dict, torch_loaded: bool, system: str = "Linux",
           machine: str = "x86_64") -> str:
    """'' where the library should be loaded, else why not (one line)."""
    if env.get(ENV, "1").strip().lower() in ("0", "off", "false", "no"):
        return f"off ({ENV}={env[ENV]})"
    if (system, machine) != ("Linux", "x86_64"):
        return f"not needed on {system} {machine}"
    fields = cpuinfo_fields(cpuinfo)
    vendor = fields.get("vendor_id", "unknown")
    if vendor != "AuthenticAMD":
        return f"not needed on a {vendor} CPU"
    missing = [f for f in AVX512_FLAGS if f not in fields.get("flags", "").split()]
    if missing:
        return f"not useful: the CPU lacks {' '.join(missing)}"
    if torch_loaded:
        return "too late: torch was imported before herdrl"
    return ""


def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "herdrl"


def build_library(folder: Path) -> Path | str:
    """The compiled library in `folder` (built now if missing), or why it could not be built."""
    digest = hashlib.sha256(SOURCE.encode()).hexdigest()[:12]
    lib = folder / f"mkl_intel_cpu_true-{digest}.so"
    if lib.is_file():
        return lib
    compiler = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if not compiler:
        return "no C compiler (cc, gcc) to build it"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        src = folder / f".mkl_intel_cpu_true-{digest}-{os.getpid()}.c"
        tmp = src.with_suffix(".so")
        src.write_text(SOURCE)
        done = subprocess.run([compiler, "-shared", "-fPIC", "-O2", "-o", str(tmp), str(src)],
                              capture_output=True, text=True, timeout=120)
        src.unlink(missing_ok=True)
        if done.returncode != 0:
            return f"{compiler} failed: {done.stderr.strip().splitlines()[-1:]}"
        os.replace(tmp, lib)  # atomic: a concurrent process sees the whole file or none
    except (OSError, subprocess.SubprocessError) as err:
        return f"could not build it in {folder} ({err})"
    return lib


def apply() -> str:
    """Load the library where it helps (see the module docstring); returns and keeps STATUS."""
    global STATUS
    if STATUS != "not tried":
        return STATUS
    try:
        cpuinfo = Path("/proc/cpuinfo").read_text()
    except OSError:
        cpuinfo = ""
    why_not = decide(cpuinfo, dict(os.environ), "torch" in sys.modules, platform.system(),
                     platform.machine())
    if why_not:
        STATUS = why_not
        return STATUS
    lib = build_library(cache_dir())
    if isinstance(lib, str):
        STATUS = f"not applied: {lib}"
        return STATUS
    try:
        ctypes.CDLL(str(lib), mode=os.RTLD_GLOBAL)
    except OSError as err:
        STATUS = f"not applied: {lib} did not load ({err})"
        return STATUS
    STATUS = APPLIED
    return STATUS


def mkl_function(name: str, *argtypes):
    """The int-returning function `name` of the MKL inside torch's libtorch_cpu.so (imports
    torch), or None where that library does not export it (a torch without MKL)."""
    import torch

    path = os.path.join(os.path.dirname(torch.__file__), "lib", "libtorch_cpu.so")
    try:
        function = getattr(ctypes.CDLL(path), name)
    except (OSError, AttributeError):
        return None
    function.restype = ctypes.c_int
    function.argtypes = list(argtypes)
    return function


def mkl_branch() -> str | None:
    """The code branch MKL picked in this process (see BRANCHES; imports torch), or None where
    torch's library has no MKL."""
    get = mkl_function("mkl_serv_cbwr_get_auto_branch")
    if get is None:
        return None
    number = get()
    return BRANCHES.get(number, f"unknown ({number})")
