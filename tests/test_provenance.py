"""The machine record of training runs, read from Linux's /proc/cpuinfo."""
from __future__ import annotations

import pytest

from herdrl.util.provenance import machine, machine_from_cpuinfo, machine_label


def _cpuinfo(model: str, vendor: str, flags: str, processors: int = 2) -> str:
    block = (f"vendor_id\t: {vendor}\nmodel name\t: {model}\nflags\t\t: fpu sse2 {flags}\n")
    return "\n".join(f"processor\t: {i}\n{block}" for i in range(processors))


@pytest.mark.parametrize("flags, isa", [
    ("avx2 avx512f avx512bw amx_bf16 amx_tile", "AMX"),
    ("avx2 avx512f avx512bw avx512_bf16", "AVX-512"),
    ("avx avx2 fma", "AVX2"),
    ("sse4_2", "other"),
])
def test_the_widest_isa_the_flags_name_is_recorded(flags, isa):
    record = machine_from_cpuinfo(_cpuinfo("AMD  EPYC   9B14", "AuthenticAMD", flags), 2)
    assert record == {"cpu": "AMD EPYC 9B14", "vendor": "AuthenticAMD", "isa": isa, "cores": 2}
    assert machine_label(record) == f"AMD EPYC 9B14, {isa}, 2 cores"


def test_a_cpuinfo_without_fields_and_an_unrecorded_machine_say_so():
    record = machine_from_cpuinfo("", None)
    assert record["vendor"] == "unknown" and record["isa"] == "other" and record["cores"] is None
    assert machine_label(record) == f"{record['cpu']}, other"
    assert machine_label(None) == "not recorded"


def test_this_machine_has_a_record_with_its_core_count_and_mkl_status():
    import os

    from herdrl.util import mkl_on_amd

    record = machine()
    assert record["cores"] == os.cpu_count() and record["isa"] in ("AMX", "AVX-512", "AVX2",
                                                                     "other")
    assert record["mkl"] == mkl_on_amd.STATUS != "not tried"


def test_the_label_says_where_mkl_ran_its_avx512_kernels_on_amd():
    from herdrl.util.mkl_on_amd import APPLIED

    record = {"cpu": "AMD EPYC", "isa": "AVX-512", "cores": 2, "mkl": APPLIED}
    assert machine_label(record) == "AMD EPYC, AVX-512, 2 cores, MKL's AVX-512 kernels"
    record["mkl"] = "off (HERDRL_MKL_ON_AMD=0)"
    assert machine_label(record) == "AMD EPYC, AVX-512, 2 cores"
