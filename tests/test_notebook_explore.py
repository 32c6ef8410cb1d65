"""Smoke test: notebooks/explore.ipynb through herdrl.repro.reproduce, as on a fresh clone (no
checkpoint files: the registry points at empty folders; only the committed cache), with its
default methods, scenario and setting on the first 200 cached cases, into a temporary out_dir:
its tables match the cached records, every listed case carries its replay command, and a
request the cache cannot serve is reported, not raised."""
from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from herdrl.evaluation import results_cache as rc
from herdrl.repro import explore as ex
from herdrl.repro import reproduce
from herdrl.sim.settings import EvalSettings

pytest.importorskip("papermill")
pytest.importorskip("ipykernel")

ROOT = Path(__file__).resolve().parents[1]
CASES = 200


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("explore")
    empty = tmp / "empty"
    empty.mkdir()
    out = tmp / "out"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("HERDRL_AUTHORS_DIR", str(empty))
        mp.setenv("HERDRL_RUNS_DIR", str(empty))
        mp.setenv("HERDRL_SHARED", str(tmp / "no-shared"))
        mp.delenv("HERDRL_CACHE_DIR", raising=False)
        # the default pair, plus ST2 (cached on fewer cases, if at all): reported, not raised
        status = reproduce.main(["explore", "--no-html", "--param", f"cases={CASES}",
                                 "--param", 'methods=["her-drl", "hor-drl", "st2"]',
                                 "--param", f"out_dir={out}"])
        # the oracle: the same cached records, read directly
        records = {}
        for method in ("her-drl", "hor-drl", "st2"):
            (known,) = rc.known_checkpoints(method, "multi", "authors")
            try:
                records[method] = rc.lookup(known, EvalSettings.of("5H2O", cases=CASES),
                                            compute=False).records
            except rc.NotAvailable:
                records[method] = None
    assert status == 0
    return out, records


def _outputs(nb_path: Path) -> str:
    nb = json.loads(nb_path.read_text())
    text = []
    for cell in nb["cells"]:
        for o in cell.get("outputs", []):
            assert o.get("output_type") != "error", o
            text.append("".join(o.get("text", "")))
            text.append("".join(o.get("data", {}).get("text/plain", "")))
    return "\n".join(text)


def test_explore_notebook_defaults_work_on_a_fresh_clone(smoke):
    out, records = smoke
    her, hor = records["her-drl"], records["hor-drl"]
    assert her is not None and hor is not None, "the committed cache lacks the default pair"
    # the executed copy goes to out_dir, not paper_figures/
    assert (out / "explore.ipynb").is_file()
    executed = json.loads((out / "explore.ipynb").read_text())
    assert executed["metadata"]["papermill"]["parameters"]["cases"] == CASES

    d = pd.read_csv(out / "disagreements.csv")
    assert list(d.columns) == ["case", "outcome",
                               *(f"{c} ({m})" for c in ex.CASE_COLUMNS
                                 for m in ("her-drl", "hor-drl")), "replay"]
    status = {m: {r.case: r.status for r in recs} for m, recs in (("her", her), ("hor", hor))}
    expected = sorted(c for c in status["her"] if status["her"][c] != status["hor"][c])
    assert sorted(d["case"]) == expected and len(expected) > 0
    for _, row in d.iterrows():
        assert row["status (her-drl)"] == status["her"][row["case"]]
        assert row["status (hor-drl)"] == status["hor"][row["case"]]
        # fresh clone: no checkpoint of ours, so the make target loads the authors' ones
        assert row["replay"] == \
            f"make replay POLICY=her-drl,hor-drl CASE={row['case']} SCENARIO=5H2O"

    f = pd.read_csv(out / "failures.csv")
    for name, recs in (("her-drl", her), ("hor-drl", hor)):
        mine = f[f["evaluation"] == name]
        assert sorted(mine["case"]) == sorted(r.case for r in recs if r.status != "success")
        for _, row in mine.iterrows():
            assert row["replay"] == f"make replay POLICY={name} CASE={row['case']} SCENARIO=5H2O"

    summary = pd.read_csv(out / "summary.csv").set_index("evaluation")
    assert summary.loc["her-drl", "collision"] == sum(r.status == "collision" for r in her)
    assert summary.loc["hor-drl", "cases"] == CASES
    assert len(pd.read_csv(out / "episodes.csv")) == sum(
        len(r) for r in records.values() if r is not None)
    assert (out / "distributions.png").stat().st_size > 20_000

    text = _outputs(out / "explore.ipynb")
    if records["st2"] is None:  # cached on fewer cases: a message that names what is cached
        assert "NOT CACHED: st2 (authors' release) on 5H2O" in text
        assert "Cached for st2:" in text
    assert "make replay POLICY=her-drl,hor-drl CASE=" in text


def test_explore_outputs_stay_out_of_paper_figures():
    assert reproduce.default_out("explore") == ROOT / ex.DEFAULT_OUT
    assert reproduce.default_out("explore", {"out_dir": "/tmp/x"}) == Path("/tmp/x")
    assert reproduce.default_out("table1", {"out_dir": "/tmp/x"}) == Path("/tmp/x")
    assert reproduce.default_out("table1") == reproduce.OUT_DIR
    nb = json.loads((ROOT / "notebooks" / "explore.ipynb").read_text())
    (params,) = [c for c in nb["cells"] if "parameters" in c["metadata"].get("tags", [])]
    assert f'out_dir = "{ex.DEFAULT_OUT}"' in "".join(params["source"])
    assert reproduce.SCRATCH["explore"] == ex.DEFAULT_OUT
    assert f"/{ex.DEFAULT_OUT}/" in (ROOT / ".gitignore").read_text().splitlines()
