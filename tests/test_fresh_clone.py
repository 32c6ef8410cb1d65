"""The committed tables are what a fresh clone builds: `herdrl.repro.reproduce --as-fresh-clone`
(no authors' checkpoints, only the git-tracked runs, the committed cache) with the default
parameters, into a temporary folder, gives the committed paper_figures/ files byte for byte,
and the executed notebooks the committed ones but for the injected parameters."""
from __future__ import annotations

import json
import shutil

import pytest

from herdrl.repro import reproduce

NOTEBOOKS = ("table1", "table2", "ablation", "claims")
FILES = [f"{n}.{ext}" for n in ("table1", "table2", "ablation") for ext in ("md", "csv", "tex")]
FILES += ["claims.md", "claims.csv", "paper_settings.md", "paper_settings.csv"]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    if shutil.which("git") is None or not (reproduce.ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    tmp = tmp_path_factory.mktemp("fresh_clone")
    with pytest.MonkeyPatch.context() as mp:
        for var in ("HERDRL_CACHE_DIR", "HERDRL_CACHE_READ"):
            mp.delenv(var, raising=False)
        status = reproduce.main([*NOTEBOOKS, "--as-fresh-clone", "--no-html", "--param",
                                 "compute=false", "--param", f"out_dir={tmp}"])
    assert status == 0
    return tmp


@pytest.mark.parametrize("name", FILES)
def test_committed_tables_are_what_a_fresh_clone_builds(built, name):
    committed = reproduce.PAPER_FIGURES / name
    assert committed.is_file(), f"{name} is not committed (make tables)"
    assert (built / name).read_bytes() == committed.read_bytes(), (
        f"paper_figures/{name} differs from a fresh clone's build: regenerate with "
        "python -m herdrl.repro.reproduce table1 table2 ablation claims --as-fresh-clone "
        "--param compute_st2=false")


def _comparable(path, out):
    nb = json.loads(path.read_text().replace(str(out), "paper_figures"))
    nb["cells"] = [c for c in nb["cells"] if c["id"] != "injected-parameters"]
    for cell in nb["cells"]:  # counts shift by one where papermill injected a cell
        cell.pop("execution_count", None)
        for output in cell.get("outputs", []):
            output.pop("execution_count", None)
    for key in ("parameters", "output_path"):
        nb["metadata"].get("papermill", {}).pop(key, None)
    return nb


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_committed_notebooks_are_what_a_fresh_clone_runs(built, name):
    committed = reproduce.OUT_DIR / f"{name}.ipynb"
    assert committed.is_file(), f"paper_figures/notebooks/{name}.ipynb is not committed"
    assert _comparable(built / f"{name}.ipynb", built) == _comparable(committed, built)
