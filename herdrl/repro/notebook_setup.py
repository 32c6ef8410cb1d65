"""What every notebook does before its work: one torch thread, and its paths resolved.

Notebook parameters name folders relative to the repository root (`out_dir = "paper_figures"`)
or absolutely; papermill may run a notebook from any working directory, so the paths are
resolved against the root here rather than against the current directory.
"""
from __future__ import annotations

from pathlib import Path

from herdrl.util.paths import ROOT


def under_root(path) -> Path:
    """`path` itself when absolute, else the same path under the repository root."""
    path = Path(path)
    return path if path.is_absolute() else ROOT / path


def output_dir(path) -> Path:
    """The folder `path` (see under_root), created with its parents when missing."""
    out = under_root(path)
    out.mkdir(parents=True, exist_ok=True)
    return out


def single_thread() -> None:
    """One torch thread: the fastest setting on the 2-core project machines. (OMP_NUM_THREADS
    must be set before torch is first imported, so the notebooks set it themselves.)"""
    import torch

    torch.set_num_threads(1)
