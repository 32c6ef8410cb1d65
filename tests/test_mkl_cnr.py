"""MKL's reproducibility mode as herdrl reports it (herdrl.util.mkl_cnr): off unless the user
sets MKL_CBWR, and named in the machine record."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from herdrl.util import mkl_cnr
from herdrl.util.provenance import machine

ROOT = Path(__file__).resolve().parent.parent
needs_mkl = pytest.mark.skipif(mkl_cnr.mode() is None, reason="torch's library has no MKL")


def test_describe_names_mkls_settings():
    assert mkl_cnr.describe(1) == "off" and mkl_cnr.describe(2) == "AUTO"
    assert mkl_cnr.describe(10 | mkl_cnr.STRICT_BIT) == "AVX2,STRICT"
    assert mkl_cnr.describe(2 | mkl_cnr.STRICT_BIT) == "AUTO,STRICT"
    assert mkl_cnr.describe(99) == "unknown (99)"


_REPORT = ("import json, os, herdrl, torch\nfrom herdrl.util import mkl_cnr\n"
           "from herdrl.util.provenance import machine\n"
           "print(json.dumps([mkl_cnr.mode(), machine()['mkl_cnr'], "
           "os.environ.get('MKL_CBWR')]))")


def _report(**env) -> list:
    child = {k: v for k, v in os.environ.items() if k != "MKL_CBWR"}
    child.update(PYTHONPATH=str(ROOT), **env)
    out = subprocess.run([sys.executable, "-c", _REPORT], env=child, capture_output=True,
                         text=True, timeout=120, check=True).stdout
    return json.loads(out.splitlines()[-1])


@needs_mkl
def test_the_machine_record_names_the_mode_mkl_runs_with():
    assert _report() == ["off", "off", None]  # herdrl leaves MKL's default alone
    assert _report(MKL_CBWR="AUTO") == ["AUTO", "AUTO", "AUTO"]
    assert _report(MKL_CBWR="AUTO,STRICT")[:2] == ["AUTO,STRICT", "AUTO,STRICT"]
    assert machine()["mkl_cnr"] == mkl_cnr.mode()
