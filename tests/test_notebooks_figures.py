"""The Figure 5 and learning-curve notebooks run under papermill (smoke mode, output in
tmp_path) and write non-trivial PNGs, also on a clean clone: no checkpoints (the registry is
pointed at empty folders, so every learned method's panel says 'not available' and the ORCA
robot is the one panel that always runs) and no ../shared (the authors' curves give a note)."""
from __future__ import annotations

import contextlib
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tests.conftest import _shared_path
from tests.test_learning_curves import write_run

papermill = pytest.importorskip("papermill")
pytest.importorskip("ipykernel")

ROOT = Path(__file__).resolve().parents[1]
KERNEL = "herdrl-tests"


try:  # the project's runner (python -m herdrl.reproduce), when this checkout has it
    from herdrl.reproduce import interpreter_kernel
    from herdrl.reproduce import run_notebook as reproduce_run
except ImportError:
    interpreter_kernel = reproduce_run = None


@contextlib.contextmanager
def _own_kernel(base: Path):
    """A kernelspec that runs this interpreter, found through a private JUPYTER_PATH."""
    spec = base / "kernels" / KERNEL
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "herdrl tests", "language": "python"}))
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("JUPYTER_PATH", str(base))
        mp.setenv("PYTHONPATH", str(ROOT))
        yield KERNEL


@pytest.fixture(scope="module")
def kernel_name(tmp_path_factory):
    """No user or venv kernelspec is needed or touched."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("OMP_NUM_THREADS", "1")
        ctx = interpreter_kernel() if interpreter_kernel else \
            _own_kernel(tmp_path_factory.mktemp("jupyter"))
        with ctx as name:
            yield name


def run_notebook(name, out_dir: Path, kernel: str, **parameters) -> Path:
    if reproduce_run is not None:
        return Path(reproduce_run(name, parameters, out_dir, kernel, html=False)["notebook"])
    out = out_dir / f"{name}.ipynb"
    papermill.execute_notebook(str(ROOT / "notebooks" / f"{name}.ipynb"), str(out),
                               parameters=parameters, kernel_name=kernel, progress_bar=False,
                               cwd=str(ROOT))
    return out


def assert_real_png(path: Path, min_side: int = 200) -> None:
    import matplotlib.image as mpimg

    assert path.is_file(), path
    img = mpimg.imread(path)
    assert img.ndim == 3 and min(img.shape[:2]) >= min_side, img.shape
    rgb = img[..., :3].reshape(-1, 3)
    assert rgb.std() > 0.05  # not a blank canvas
    assert len(np.unique((rgb * 255).astype(np.uint8), axis=0)) > 50  # drawn, not flat


def test_trajectories_notebook_clean_clone(tmp_path, kernel_name):
    out = tmp_path / "figs"
    run_notebook("trajectories", tmp_path, kernel_name, case=3, smoke=True,
                 methods=["orca", "her-drl", "st2", "her-drl-nocate"],
                 out_dir=str(out), runs_dir=str(tmp_path / "no_runs"),
                 authors_checkpoints_dir=str(tmp_path / "no_checkpoints"))
    for variant in ("single", "multi"):
        assert_real_png(out / f"figure5_{variant}.png")
        assert (out / f"figure5_{variant}.pdf").stat().st_size > 1000
        table = pd.read_csv(out / f"figure5_{variant}.csv")
        orca = table[table.method == "orca"].iloc[0]
        assert orca.status in ("success", "collision", "timeout")
        missing = table[table.method != "orca"]
        assert (missing.status == "not available").all()
        assert missing.note.str.contains("python -m herdrl").all()
        # the no-category ablations are multi-robot only
        assert ("her-drl-nocate" in set(table.method)) == (variant == "multi")


def test_training_curves_notebook(tmp_path, kernel_name):
    runs = tmp_path / "runs"
    write_run(runs, "5H2O", "her-drl", 0, rows=40)
    write_run(runs, "5H", "lm-sarl", 0, rows=20, val=False)
    authors = _shared_path() / "authors_release"  # absent on a clean clone: a note instead
    out = tmp_path / "figs"
    executed = run_notebook("training_curves", tmp_path, kernel_name, runs_dir=str(runs),
                            authors_dir=str(authors), out_dir=str(out), smoke=True)
    assert "2 run(s) of ours under" in executed.read_text()
    for variant in ("single", "multi"):
        assert_real_png(out / f"training_curves_{variant}.png")
        assert (out / f"training_curves_{variant}.pdf").stat().st_size > 1000


def test_training_curves_notebook_without_anything(tmp_path, kernel_name):
    """A fresh clone: no runs, no authors' folder; the figures still appear, with a note."""
    out = tmp_path / "figs"
    executed = run_notebook("training_curves", tmp_path, kernel_name,
                            runs_dir=str(tmp_path / "none"),
                            authors_dir=str(tmp_path / "no_authors"), out_dir=str(out),
                            smoke=True)
    for variant in ("single", "multi"):
        assert (out / f"training_curves_{variant}.png").is_file()
    text = executed.read_text()
    assert "the authors' curves are not here" in text
