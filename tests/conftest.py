"""Shared pytest fixtures.

`shared_dir` points at the read-only `../shared/` folder (RVO2 fixtures, the authors' release, the
spec) that sits beside the project's checkout on the project machines and in CI. A user's fresh
clone does not have it, so tests that need it skip with a reason instead of failing.
Set HERDRL_SHARED to use another location.
"""
from __future__ import annotations

import os
from pathlib import Path

import pytest

import herdrl  # noqa: F401  (before torch, as the CLI does: herdrl.util.mkl_on_amd)

REPO_ROOT = Path(__file__).resolve().parents[1]


def _shared_path() -> Path:
    env = os.environ.get("HERDRL_SHARED")
    return Path(env) if env else REPO_ROOT.parent / "shared"


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    path = _shared_path()
    if not path.is_dir():
        pytest.skip(f"needs the read-only shared/ folder at {path} (set HERDRL_SHARED); "
                    "a fresh clone does not have it")
    return path


@pytest.fixture(scope="session")
def orca_fixtures(shared_dir: Path) -> Path:
    path = shared_dir / "fixtures" / "orca"
    if not (path / "single_step.json").is_file():
        pytest.skip(f"RVO2 fixtures not found under {path}")
    return path


@pytest.fixture
def fresh_clone(monkeypatch, tmp_path):
    """No checkpoint files and no ../shared, as on a user's fresh clone: the registry looks
    into an empty folder (returned) and HERDRL_SHARED names a folder that does not exist."""
    empty = tmp_path / "empty"
    empty.mkdir()
    monkeypatch.setenv("HERDRL_AUTHORS_DIR", str(empty))
    monkeypatch.setenv("HERDRL_RUNS_DIR", str(empty))
    monkeypatch.setenv("HERDRL_SHARED", str(tmp_path / "no_shared"))
    return empty
