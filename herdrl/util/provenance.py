"""Provenance recorded in every result file: the code's git revision and package versions,
and, for training runs (whose wall times depend on it), the machine."""
from __future__ import annotations

import functools
import os
import platform
import subprocess
from pathlib import Path

import numpy as np

from herdrl import __version__


@functools.lru_cache(maxsize=1)
def git_revision() -> str:
    """Commit hash of the herdrl checkout (+ '-dirty' with uncommitted changes), or 'unknown'.

    Read once per process (call it early: result files then name the code that was loaded,
    even if the checkout changes while a long evaluation runs)."""
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True,
                             text=True, check=True).stdout.strip()
        # result files under data/ do not make the code dirty (they are what runs write)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--",
                                ":/", ":(exclude,top)data"],
                               cwd=here, capture_output=True, text=True, check=True).stdout
        return rev + ("-dirty" if dirty.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def package_versions() -> dict:
    import numba

    versions = {"herdrl": __version__, "numpy": np.__version__, "numba": numba.__version__}
    try:
        from importlib.metadata import version

        import pyrvo  # noqa: F401

        versions["pyrvo"] = version("pyrvo")
    except ImportError:
        pass
    return versions


# The widest matrix-product instruction set a CPU flag list names, widest first: what sets
# this code's float32 and bfloat16 GEMM rates (docs/speed.md).
_ISA_FLAGS = (("AMX", ("amx_tile", "amx_bf16")), ("AVX-512", ("avx512f",)), ("AVX2", ("avx2",)))


def machine_from_cpuinfo(text: str, cores: int | None) -> dict:
    """The machine record of a Linux /proc/cpuinfo `text`: CPU model and vendor, the widest
    vector ISA its flags name (AMX, AVX-512, AVX2, or "other"), and the core count."""
    from herdrl.util.mkl_on_amd import cpuinfo_fields

    fields = cpuinfo_fields(text)
    flags = set(fields.get("flags", "").split())
    isa = next((name for name, names in _ISA_FLAGS if flags & set(names)), "other")
    return {"cpu": fields.get("model name") or platform.processor() or "unknown",
            "vendor": fields.get("vendor_id", "unknown"), "isa": isa, "cores": cores}


@functools.lru_cache(maxsize=1)
def machine() -> dict:
    """This machine's record (see machine_from_cpuinfo; the CPU is "unknown" off Linux) and
    what herdrl.util.mkl_on_amd did ("mkl") and the kernels MKL picked ("mkl_branch"): they set
    how fast the matrix products ran; and MKL's reproducibility mode ("mkl_cnr",
    herdrl.util.mkl_cnr)."""
    from herdrl.util import mkl_cnr, mkl_on_amd

    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        text = ""
    return {**machine_from_cpuinfo(text, os.cpu_count()), "mkl": mkl_on_amd.STATUS,
            "mkl_branch": mkl_on_amd.mkl_branch(), "mkl_cnr": mkl_cnr.mode()}


def machine_label(record: dict | None) -> str:
    """One line for a machine record, e.g. "AMD EPYC, AVX-512, 2 cores" (+ ", MKL's AVX-512
    kernels" where herdrl.util.mkl_on_amd applied); "not recorded" for None (run folders
    written before machines were recorded)."""
    if not record:
        return "not recorded"
    from herdrl.util.mkl_on_amd import APPLIED

    cores = record.get("cores")
    return (f"{record.get('cpu', 'unknown')}, {record.get('isa', 'other')}"
            + (f", {cores} cores" if cores else "")
            + (", MKL's AVX-512 kernels" if record.get("mkl") == APPLIED else ""))
