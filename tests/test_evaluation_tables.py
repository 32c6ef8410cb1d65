"""herdrl.repro.evaluation_tables: the settings, notes and views of Tables I and II."""
from __future__ import annotations

import pytest

from herdrl.evaluation import results_cache as rc
from herdrl.policies import registry
from herdrl.repro import evaluation_tables as et
from herdrl.repro import paper_values as pv
from herdrl.repro import tables as tb
from herdrl.sim.config import Scenario
from herdrl.sim.settings import EvalSettings

SINGLE = et.TABLE_I_GROUPS["single"]


def test_settings_check_their_values_and_pass_them_on():
    s = et.TableSettings(cases=20, st2_cases=3, humans_after_goal=["stop"], backend="rvo2",
                         compute=False, resamples=50)
    assert s.row_options() == {"st2_cases": 3, "humans_after_goal": ("stop",),
                               "compute": False, "resamples": 50}
    assert s.evaluation("5h2o") == EvalSettings(Scenario(5, 2), backend="rvo2", cases=20)
    with pytest.raises(ValueError, match="backend must be one of numba, rvo2"):
        et.TableSettings(backend="c++")
    assert et.TableSettings(humans_after_goal="stop").humans_after_goal == ("stop",)
    with pytest.raises(ValueError, match="humans_after_goal: expected settings among"):
        et.TableSettings(humans_after_goal=["new-goal", "walk"])
    with pytest.raises(ValueError, match="humans_after_goal"):
        et.TableSettings(humans_after_goal=[])
    with pytest.raises(ValueError, match="st2_cases must be positive"):
        et.TableSettings(st2_cases=0)


def test_common_notes_name_the_settings():
    notes = et.common_notes(et.TableSettings(cases=321, st2_cases=7, backend="rvo2"))
    assert len(notes) == 6
    assert "Ours: 321 test cases (seeds 2100 + c; ST2 7), ORCA backend rvo2" in notes[2]
    assert "ST2 keeps its dropout on at test time" in notes[5]


def test_tables_without_checkpoints_hold_the_papers_rows_and_what_is_missing(monkeypatch):
    monkeypatch.setattr(rc, "known_checkpoints", lambda method, variant, source: [])
    monkeypatch.setattr(registry, "authors_path", lambda method, variant: None)
    settings = et.TableSettings(humans_after_goal=["new-goal"])
    table1 = et.table1(settings)
    assert table1.title == et.TABLE_I_TITLE and table1.notes == et.common_notes(settings)
    assert table1.groups() == list(et.TABLE_I_GROUPS.values())
    methods = [m for v in ("single", "multi") for m in pv.TABLE_I_METHODS[v]]
    assert [r.method for r in table1.rows if not r.is_paper] == methods  # one "ours" row each
    assert all(r.status == "not yet trained" for r in table1.rows if not r.is_paper)
    assert sum(r.is_paper for r in table1.rows) == sum(
        e.table == "I" for e in pv.PAPER_ROWS)
    table2 = et.table2(settings, scenarios=["6H2O"], ours_expected=["st2"])
    assert table2.groups() == ["6H2O"]
    assert [r.method for r in table2.rows if not r.is_paper] == ["st2"]  # others left out


def _row(method, group, sr, setting="new-goal", source="authors' release", ci_sr=None):
    scenario = "5H" if group == SINGLE else "5H2O"
    values = {m: 1.0 for m in pv.METRICS} | {"success_rate": sr}
    ci = {m: (0.0, 0.0) for m in pv.METRICS} | {"success_rate": ci_sr or (sr - 1, sr + 1)}
    return tb.Row(group, method, source, setting, "cached", values=values, ci=ci, cases=1000,
                  paper=pv.paper_row("I", method, scenario))


def test_paper_inside_ci_lists_the_metrics_whose_paper_value_is_inside():
    paper_sr = pv.paper_value("I", "her-drl", "5H", "success_rate")
    tolerance = et.printed_tolerance(pv.paper_entry("I", "her-drl", "5H").printed["success_rate"])
    inside = _row("her-drl", SINGLE, paper_sr, ci_sr=(paper_sr - 0.5, paper_sr + 0.5))
    # just outside even with the printed tolerance
    outside = _row("her-drl", SINGLE, paper_sr, source="ours seed 0",
                   ci_sr=(paper_sr + 2 * tolerance, paper_sr + 3))
    paper = tb.paper_table_row(SINGLE, pv.paper_entry("I", "her-drl", "5H"))
    lines = et.paper_inside_ci(tb.Table("t", [paper, inside, outside]))
    assert len(lines) == 2  # the paper's own row is not compared
    assert lines[0].endswith("paper inside our 95% CI: SR")
    assert lines[1].endswith("paper inside our 95% CI: none") and "ours seed 0" in lines[1]
    assert et.printed_tolerance("96.3") == pytest.approx(0.05)
    assert et.printed_tolerance("10.779") == pytest.approx(0.0005)


def test_authors_log_comparison_only_for_the_releases_new_goal_single_rows():
    rows = [_row("her-drl", SINGLE, 98.5), _row("her-drl", SINGLE, 97.0, setting="stop"),
            _row("her-drl", SINGLE, 96.0, source="ours seed 0"),
            _row("her-drl", et.TABLE_I_GROUPS["multi"], 95.0)]
    lines = et.authors_log_comparison(tb.Table("t", rows))
    # the authors' log line for HeR-DRL: SR 99.0, CR 1.0, time 10.415, DR 0.025, MD 0.16
    assert lines == [("HeR-DRL    log vs ours: SR 99 vs 98.5, CR 1 vs 1.0, Time 10.415 vs "
                      "1.000, Danger freq. 0.025 vs 1.000, Min dist. 0.16 vs 1.000")]


def test_success_ranking_orders_by_success_rate_per_group_and_setting():
    rows = [_row("lstm-rl", "5H3O", 80.0), _row("her-drl", "5H3O", 90.0),
            _row("st2", "5H3O", 85.0, setting="stop")]
    lines = et.success_ranking(tb.Table("t", rows), ["new-goal", "stop", "other"])
    assert lines[0] == ("5H3O new-goal: HeR-DRL (authors' release) 90.0 % [89.0, 91.0]; "
                        "LSTM-RL (authors' release) 80.0 % [79.0, 81.0]")
    assert lines[1].startswith("5H3O stop: ST2 ")
    assert lines[2] == "5H3O other: no results"
