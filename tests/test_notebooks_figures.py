"""The Figure 5 and learning-curve notebooks run under papermill (output in tmp_path) and write
non-trivial PNGs, also on a clean clone: no checkpoints (the registry is pointed at empty
folders) and no ../shared. With the committed caches (data/results/trajectories/, the authors'
curves in data/results/authors_curves/) a fresh clone redraws the committed figures exactly;
without them a method is left out and named once, the ORCA robot being the one panel that
always runs, and the learning curves say once that the authors' curves are missing."""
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


try:  # the project's runner (python -m herdrl.repro.reproduce), when this checkout has it
    from herdrl.repro.reproduce import interpreter_kernel
    from herdrl.repro.reproduce import run_notebook as reproduce_run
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


def run_notebook(name, nb_dir: Path, kernel: str, /, **parameters) -> Path:
    """Execute notebooks/<name>.ipynb into nb_dir with these parameters (one may be the
    notebooks' own out_dir)."""
    if reproduce_run is not None:
        return Path(reproduce_run(name, parameters, nb_dir, kernel, html=False)["notebook"])
    out = nb_dir / f"{name}.ipynb"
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


COMMITTED = ROOT / "paper_figures"


def outputs_text(executed: Path) -> str:
    """What the executed notebook's cells printed and displayed (papermill's injected
    parameters, which hold the test's own paths, left out)."""
    nb = json.loads(executed.read_text())
    return json.dumps([c.get("outputs", []) for c in nb["cells"]])


def assert_same_pixels(a: Path, b: Path) -> None:
    import matplotlib.image as mpimg

    assert np.array_equal(mpimg.imread(a), mpimg.imread(b)), (a, b)


def test_trajectories_notebook_fresh_clone_redraws_the_committed_figure(
        tmp_path, kernel_name, fresh_clone):
    """The defaults on a fresh clone: every panel from the committed rollouts, the committed
    CSV and pixels."""
    out = tmp_path / "figs"
    executed = run_notebook("trajectories", tmp_path, kernel_name, out_dir=str(out),
                            write_cache=False)
    text = outputs_text(executed)
    assert "not available" not in text and "the cached rollout" in text
    assert str(tmp_path) not in text and str(ROOT) not in text  # no absolute paths
    for variant in ("single", "multi"):
        name = f"figure5_{variant}"
        assert (out / f"{name}.csv").read_text() == (COMMITTED / f"{name}.csv").read_text()
        assert_same_pixels(out / f"{name}.png", COMMITTED / f"{name}.png")


def test_trajectories_notebook_clean_clone(tmp_path, kernel_name, fresh_clone):
    """A case nothing is cached for: ORCA is drawn, the others are named once."""
    out = tmp_path / "figs"
    executed = run_notebook("trajectories", tmp_path, kernel_name, case=3, smoke=True,
                            methods=["orca", "her-drl", "st2", "her-drl-nocate"],
                            out_dir=str(out), runs_dir=str(tmp_path / "no_runs"),
                            authors_checkpoints_dir=str(tmp_path / "no_checkpoints"),
                            cache_dir=str(tmp_path / "no_cache"))
    assert str(tmp_path) not in outputs_text(executed)
    for variant in ("single", "multi"):
        assert_real_png(out / f"figure5_{variant}.png")
        assert (out / f"figure5_{variant}.pdf").stat().st_size > 1000
        table = pd.read_csv(out / f"figure5_{variant}.csv")
        assert "rollout_s" not in table.columns
        raw = pd.read_csv(out / f"figure5_{variant}.csv", dtype=str)
        assert raw[raw.method == "orca"].steps.iloc[0].isdigit()  # 41, not 41.0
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
    authors = _shared_path() / "authors_release"  # absent on a clean clone: the cache
    out = tmp_path / "figs"
    executed = run_notebook("training_curves", tmp_path, kernel_name, runs_dir=str(runs),
                            authors_dir=str(authors), out_dir=str(out), smoke=True,
                            curves_cache_dir=str(tmp_path / "cache"))
    assert "2 run(s) of ours under" in executed.read_text()
    for variant in ("single", "multi"):
        assert_real_png(out / f"training_curves_{variant}.png")
        assert (out / f"training_curves_{variant}.pdf").stat().st_size > 1000


def committed_runs(tmp_path: Path) -> Path:
    """A copy of the training logs git tracks under data/runs (a fresh clone's; runs still
    being trained here are left out), or data/runs itself outside a git checkout."""
    import shutil
    import subprocess

    try:
        listed = subprocess.run(["git", "ls-files", "-z", "data/runs"], cwd=ROOT, check=True,
                                capture_output=True, text=True).stdout.split("\0")
    except (OSError, subprocess.CalledProcessError):
        return ROOT / "data" / "runs"
    base = tmp_path / "clone"
    for name in filter(None, listed):
        if name.endswith((".csv", ".json")):
            (base / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(ROOT / name, base / name)
    return base / "data" / "runs"


def test_training_curves_notebook_fresh_clone_redraws_the_committed_figure(
        tmp_path, kernel_name, fresh_clone, monkeypatch):
    """No authors' release: their curves come from the committed numbers; with our committed
    runs (found through HERDRL_RUNS_DIR, as the notebook's default) the figures are the
    committed ones."""
    monkeypatch.setenv("HERDRL_RUNS_DIR", str(committed_runs(tmp_path)))
    out = tmp_path / "figs"
    executed = run_notebook("training_curves", tmp_path, kernel_name, out_dir=str(out),
                            authors_dir=str(tmp_path / "no_shared" / "authors_release"),
                            write_cache=False)
    text = outputs_text(executed)
    assert "not available" not in text and "(cache)" in text
    assert str(tmp_path) not in text and str(ROOT) not in text
    for variant in ("single", "multi"):
        name = f"training_curves_{variant}"
        assert (out / f"{name}.csv").read_text() == (COMMITTED / f"{name}.csv").read_text()
        assert_same_pixels(out / f"{name}.png", COMMITTED / f"{name}.png")


def test_training_curves_notebook_without_anything(tmp_path, kernel_name):
    """No runs, no authors' folder, no cache: the figures still appear, with one note."""
    out = tmp_path / "figs"
    executed = run_notebook("training_curves", tmp_path, kernel_name,
                            runs_dir=str(tmp_path / "none"),
                            authors_dir=str(tmp_path / "no_authors"), out_dir=str(out),
                            curves_cache_dir=str(tmp_path / "no_cache"), smoke=True)
    for variant in ("single", "multi"):
        assert (out / f"training_curves_{variant}.png").is_file()
    text = outputs_text(executed)
    assert "the authors' curves are not available" in text
    assert str(tmp_path) not in text
