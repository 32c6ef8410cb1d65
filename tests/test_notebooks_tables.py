"""Smoke test: notebooks table1, table2 and ablation through herdrl.repro.reproduce, as on a fresh
clone: no checkpoint files (the registry points at empty folders), no ../shared, only the
committed cached results (served as their first 20 cases), nothing computed. A second run
into another folder writes the same bytes; herdrl.repro.reproduce's parameter checks and where an
exploratory run writes."""
from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import pytest

from herdrl.evaluation import results_cache as rc
from herdrl.repro import claims as cl
from herdrl.repro import paper_values as pv
from herdrl.repro import reproduce
from herdrl.repro import tables as tb
from herdrl.sim.settings import EvalSettings


def _smoke_run(tmp):
    empty = tmp / "empty"
    empty.mkdir()
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("HERDRL_AUTHORS_DIR", str(empty))
        mp.setenv("HERDRL_RUNS_DIR", str(empty))
        mp.setenv("HERDRL_SHARED", str(tmp / "no-shared"))
        mp.delenv("HERDRL_CACHE_DIR", raising=False)
        mp.delenv("HERDRL_CACHE_READ", raising=False)
        status = reproduce.main(["table1", "table2", "ablation", "claims", "--param", "cases=20",
                                 "--param", "st2_cases=5", "--param", "compute=false",
                                 "--param", f"out_dir={tmp}", "--out", str(tmp / "nb")])
    assert status == 0
    return tmp


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    return _smoke_run(tmp_path_factory.mktemp("tables"))


def _csv(path):
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def _cached(method, variant, scenario, cases, setting, monkeypatch, empty):
    """Whether the committed cache holds this authors' evaluation (the oracle for a row)."""
    monkeypatch.setenv("HERDRL_AUTHORS_DIR", str(empty))
    monkeypatch.setenv("HERDRL_RUNS_DIR", str(empty))
    monkeypatch.delenv("HERDRL_CACHE_DIR", raising=False)
    known = rc.known_checkpoints(method, variant, "authors")
    if not known:
        return False
    try:
        rc.lookup(known[0], EvalSettings.of(scenario, cases=cases, humans_after_goal=setting),
                  compute=False)
    except rc.NotAvailable:
        return False
    return True


def test_table1_has_every_row(smoke, monkeypatch):
    rows = _csv(smoke / "table1.csv")
    md, tex = (smoke / "table1.md").read_text(), (smoke / "table1.tex").read_text()
    for variant, methods in pv.TABLE_I_METHODS.items():
        group = [r for r in rows if f"({pv.TABLE_I_SCENARIOS[variant]})" in r["group"]]
        assert {r["method"] for r in group} == set(methods)
        for method in methods:
            mine = [r for r in group if r["method"] == method]
            sources = {"ours" if r["source"] == tb.SEED_MEAN else r["source"].split(" seed")[0]
                       for r in mine}
            expected = {"authors' release", "ours"} | (
                set() if method in pv.NOT_IN_PAPER else {"paper"})
            assert sources == expected, (method, sources)
            for mean in (r for r in mine if r["source"] == tb.SEED_MEAN):  # >= 2 seed rows
                seeds = [r for r in mine if r["source"].startswith("ours seed")
                         and r["humans_after_goal"] == mean["humans_after_goal"]]
                assert len(seeds) == len(mean["seeds"].split()) >= 2, (method, mean["seeds"])
            paper = [r for r in mine if r["source"] == "paper"]
            if paper:  # the paper's digits as printed
                assert paper[0]["success_rate"] == pv.printed(
                    "I", method, pv.TABLE_I_SCENARIOS[variant], "success_rate")
            for setting in ("new-goal", "stop"):
                authors = next(r for r in mine if r["source"] == "authors' release"
                               and r["humans_after_goal"] == setting)
                n = 5 if method == "st2" else 20
                if _cached(method, variant, pv.TABLE_I_SCENARIOS[variant], n, setting,
                           monkeypatch, smoke / "empty"):  # committed: served from the cache
                    assert "cached" in authors["status"], authors
                    assert int(authors["cases"]) == n
                    if paper:
                        assert authors["success_rate_diff"] != ""
                else:
                    assert authors["status"] == "not available"
            assert pv.DISPLAY_NAMES[method] in md and pv.DISPLAY_NAMES[method] in tex
    her = next(r for r in rows if r["method"] == "her-drl" and r["group"].startswith("Multi")
               and r["source"] != "paper")
    assert float(her["success_rate_paper"]) == 96.3
    assert tex.count("\\emph{") == 2 and "\\bottomrule" in tex
    assert (smoke / "nb" / "table1.ipynb").is_file() and (smoke / "nb" / "table1.html").is_file()


def test_table2_has_every_row(smoke, monkeypatch):
    rows = _csv(smoke / "table2.csv")
    for scenario in pv.TABLE_II_SCENARIOS:
        group = [r for r in rows if r["group"] == scenario]
        assert {r["method"] for r in group} == set(pv.TABLE_II_METHODS), scenario
        papers = {r["method"] for r in group if r["source"] == "paper"}
        assert papers == {"lstm-rl", "lm-sarl", "st2", "her-drl"}
        for r in group:
            if not r["source"].startswith("authors"):
                continue
            n = 5 if r["method"] == "st2" else 20
            expected = _cached(r["method"], "multi", scenario, n, r["humans_after_goal"],
                               monkeypatch, smoke / "empty")
            assert ("cached" in r["status"]) == expected, r
            if expected and r["method"] in rc.POSITIONAL_MULTI:
                assert "weights trained on 5H2O, network rebuilt for " + scenario in r["note"]
    md = (smoke / "table2.md").read_text()
    assert all(f"#### {s}" in md for s in pv.TABLE_II_SCENARIOS)


def test_claims_and_settings(smoke):
    rows = _csv(smoke / "claims.csv")
    assert [r["claim"] for r in rows] == [c.key for c in cl.CLAIMS]
    verdicts = {r["paper's table: verdict"] for r in rows}
    assert verdicts <= {cl.SUPPORTED, cl.CONTRADICTED, cl.NOT_EVALUATED}
    settings = _csv(smoke / "paper_settings.csv")
    assert len(settings) == len(pv.PAPER_ROWS)
    assert "Which humans-after-goal setting" in (smoke / "paper_settings.md").read_text()


def test_ablation_has_every_pair(smoke):
    rows = _csv(smoke / "ablation.csv")
    pairs = {(r["scenario"], r["a"], r["b"], r["source"]) for r in rows}
    assert pairs == {(s, a, b, src) for s, a, b in (("5H2O", "her-drl", "hor-drl"),
                                                    ("5H2O", "her-drl", "her-drl-nocate"),
                                                    ("5H2O", "hor-drl", "hor-drl-nocate"),
                                                    ("5H", "her-drl", "hor-drl"))
                     for src in ("authors", "ours")}
    done = [r for r in rows if r.get("d_success_rate")]
    for r in done:
        lo, hi = float(r["d_success_rate_ci_low"]), float(r["d_success_rate_ci_high"])
        assert lo <= float(r["d_success_rate"]) <= hi
    assert "\\toprule" in (smoke / "ablation.tex").read_text()
    executed = json.loads((smoke / "nb" / "ablation.ipynb").read_text())
    assert executed["metadata"]["papermill"]["parameters"]["cases"] == 20


def test_reproduce_rejects_unknown_names(capsys):
    assert reproduce.main(["table1", "no-such-notebook"]) == 2
    err = capsys.readouterr().err
    assert "no-such-notebook" in err and "table1" in err and "ablation" in err
    assert reproduce.parse_param("cases=20") == ("cases", 20)
    assert reproduce.parse_param("out_dir=/tmp/x") == ("out_dir", "/tmp/x")
    assert reproduce.parse_param("compute=false") == ("compute", False)
    with pytest.raises(ValueError):
        reproduce.parse_param("no-equals")


def _outputs(folder: Path) -> dict[str, bytes]:
    """Every output file under `folder`, its own path written as <out>."""
    return {str(p.relative_to(folder)): p.read_bytes().replace(str(folder).encode(), b"<out>")
            for p in sorted(folder.rglob("*")) if p.is_file() and p.suffix in
            (".md", ".csv", ".tex", ".ipynb", ".html")}


def test_a_rerun_writes_the_same_bytes(smoke, tmp_path_factory):
    again = _smoke_run(tmp_path_factory.mktemp("tables_again"))
    first, second = _outputs(smoke), _outputs(again)
    assert {"nb/table1.ipynb", "nb/table2.html", "ablation.tex", "claims.md"} <= set(first)
    assert sorted(first) == sorted(second)
    assert [n for n in first if first[n] != second[n]] == []
    executed = json.loads(first["nb/table1.ipynb"])
    assert executed["metadata"]["papermill"]["input_path"] == "notebooks/table1.ipynb"
    assert "start_time" not in executed["metadata"]["papermill"]
    assert str(reproduce.ROOT).encode() not in first["nb/table2.ipynb"]


def _fails(argv, capsys) -> str:
    assert reproduce.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("herdrl.repro.reproduce: error: "), err
    return err


def test_reproduce_rejects_bad_parameters(capsys, tmp_path):
    before = {p: p.stat().st_mtime_ns for p in reproduce.OUT_DIR.glob("*")}
    err = _fails(["table1", "--param", "out_dirr=/tmp/t"], capsys)
    assert "unknown parameter out_dirr" in err and "out_dir" in err
    assert "unknown parameter output_dir" in _fails(
        ["trajectories", "--param", f"output_dir={tmp_path}"], capsys)
    assert "cases expects an integer like its default 1000, got 'abc'" in _fails(
        ["table1", "--param", "cases=abc"], capsys)
    assert "compute expects true or false" in _fails(["ablation", "--param", "compute=1"],
                                                     capsys)
    assert "humans_after_goal expects a JSON list of strings" in _fails(
        ["table1", "--param", "humans_after_goal=3"], capsys)
    assert "cases expects an integer" in _fails(["table1", "--param", "cases=null"], capsys)
    # a parameter one of the named notebooks declares goes to that one only
    (t1, t2) = reproduce.plan(["table1", "table2"], ["compute_st2=false"], None)
    assert t1["params"] == {} and t2["params"] == {"compute_st2": False}
    assert {p: p.stat().st_mtime_ns for p in reproduce.OUT_DIR.glob("*")} == before


def test_exploratory_runs_write_outside_the_committed_folders(monkeypatch):
    monkeypatch.delenv("HERDRL_CACHE_DIR", raising=False)
    monkeypatch.delenv("HERDRL_CACHE_READ", raising=False)
    (canonical,) = reproduce.plan(["table2"], ["compute_st2=false", "compute=false"], None)
    assert canonical["explore"] == [] and canonical["out"] == reproduce.OUT_DIR
    assert canonical["env"] == {}
    (run,) = reproduce.plan(["table1"], ["cases=50", "humans_after_goal=stop"], None)
    assert run["explore"] and run["params"]["humans_after_goal"] == ["stop"]
    assert run["params"]["out_dir"] == "results/explore/table1"
    assert run["out"] == reproduce.ROOT / "results" / "explore" / "table1"
    assert run["env"] == {"HERDRL_CACHE_DIR": str(rc.LOCAL_CACHE_DIR),
                          "HERDRL_CACHE_READ": str(rc.DEFAULT_CACHE_DIR)}
    (fig,) = reproduce.plan(["trajectories"], ["out_dir=/tmp/t1", "case=3"], None)
    assert fig["out"] == Path("/tmp/t1") and fig["params"]["write_cache"] is False
    (mine,) = reproduce.plan(["table1"], ["cases=20", "out_dir=/tmp/t1"], "/tmp/nb")
    assert mine["out"] == Path("/tmp/nb") and mine["params"]["out_dir"] == "/tmp/t1"
    monkeypatch.setenv("HERDRL_CACHE_DIR", "/tmp/mine")  # asked for: kept
    (asked,) = reproduce.plan(["table1"], ["cases=20"], None)
    assert asked["env"] == {}
    # the local cache is written, the committed one still read
    monkeypatch.setenv("HERDRL_CACHE_DIR", str(rc.LOCAL_CACHE_DIR))
    monkeypatch.setenv("HERDRL_CACHE_READ", str(rc.DEFAULT_CACHE_DIR))
    assert rc.cache_dir() == rc.LOCAL_CACHE_DIR
    assert rc.read_dirs() == [rc.LOCAL_CACHE_DIR, rc.DEFAULT_CACHE_DIR]
    assert set(rc.read_index()["checkpoints"]) >= set(
        rc.read_index(rc.DEFAULT_CACHE_DIR)["checkpoints"])
    assert os.pathsep not in str(rc.LOCAL_CACHE_DIR)
