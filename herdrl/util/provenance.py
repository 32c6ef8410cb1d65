"""Provenance recorded in every result file: the code's git revision and package versions."""
from __future__ import annotations

import functools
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
