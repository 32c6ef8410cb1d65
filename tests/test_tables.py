"""herdrl.repro.tables, herdrl.repro.stats and herdrl.repro.paper_values on known inputs."""
from __future__ import annotations

import csv
import math
import re

import numpy as np
import pytest

from herdrl.repro import paper_values as pv
from herdrl.repro import stats as st
from herdrl.repro import tables as tb
from herdrl.sim.metrics import EpisodeRecord, summarize
from herdrl.sim.settings import EvalSettings


def _record(case, status, steps, disc=0, dsum=0.0):
    return EpisodeRecord(case=case, seed=2100 + case, status=status, steps=steps,
                         nav_time=steps * 0.25, total_reward=0.0, discounted_return=0.0,
                         average_return=0.0, discomfort_steps=disc, discomfort_count=disc,
                         danger_dist_sum=dsum, min_separation=0.5, min_other_robot_dist=1.0,
                         path_length=1.0, heading_change=0.0, mean_abs_accel=0.0,
                         mean_abs_jerk=0.0)


RECORDS = [_record(0, "success", 40, 2, 0.3), _record(1, "success", 44, 0),
           _record(2, "collision", 10, 1, 0.05), _record(3, "timeout", 117, 5, 0.6),
           _record(4, "success", 48, 3, 0.45)]


def test_wilson_interval_matches_hand_computation():
    # 95/100, z = 1.96: centre (0.95 + z^2/200) / (1 + z^2/100) = 0.933353,
    # half z sqrt(0.95*0.05/100 + z^2/40000) / (1 + z^2/100) = 0.045103
    lo, hi = st.wilson_interval(95, 100)
    assert lo == pytest.approx(0.888250, abs=2e-6)
    assert hi == pytest.approx(0.978456, abs=2e-6)
    lo, hi = st.wilson_interval(0, 10)  # upper = (z^2/n) / (1 + z^2/n)
    assert lo == 0.0 and hi == pytest.approx(0.38415 / 1.38415, abs=1e-5)
    assert st.wilson_interval(10, 10)[1] == 1.0
    with pytest.raises(ValueError):
        st.wilson_interval(3, 2)
    with pytest.raises(ValueError):
        st.wilson_interval(0, 0)


def test_estimates_equal_summarize():
    c = st.CaseArrays.from_records(RECORDS)
    s = summarize(RECORDS)
    for metric in pv.METRICS:
        assert st.estimate(c, metric) == pytest.approx(s[metric], rel=1e-12), metric
    # the danger denominator counts a timeout as 120 steps
    assert st.estimate(c, "danger_frequency") == pytest.approx(11 / (40 + 44 + 10 + 120 + 48))


def test_bootstrap_is_repeatable_and_brackets_the_estimate():
    rng = np.random.default_rng(1)
    recs = [_record(i, "success" if rng.random() < 0.9 else "collision",
                    int(rng.integers(30, 60)), int(d), 0.15 * int(d))
            for i, d in enumerate(rng.integers(0, 4, 300))]
    c = st.CaseArrays.from_records(recs)
    a, b = st.intervals(c), st.intervals(c)
    assert a == b
    for metric, (lo, hi) in a.items():
        assert lo <= st.estimate(c, metric) <= hi, metric
    assert a["min_dist_in_danger"] == pytest.approx((0.15, 0.15))  # constant per step
    assert st.intervals(c, seed=5)["nav_time"] != a["nav_time"]


def test_paired_difference():
    c = st.CaseArrays.from_records(RECORDS)
    assert st.paired_difference(c, c, "success_rate") == (0.0, 0.0, 0.0)
    worse = st.CaseArrays.from_records([_record(r.case, "collision", r.steps)
                                        for r in RECORDS])
    d, lo, hi = st.paired_difference(c, worse, "collision_rate")
    assert d == pytest.approx(-0.8) and lo <= d <= hi <= 0
    with pytest.raises(ValueError):
        st.paired_difference(c, st.CaseArrays.from_records(RECORDS[:4]), "success_rate")


def test_timeout_rate_and_paired_mean():
    c = st.CaseArrays.from_records(RECORDS)
    assert st.estimate(c, "timeout_rate") == pytest.approx(0.2)
    mean, lo, hi = st.paired_mean(np.array([1.0, 2.0, 3.0, 4.0]))
    assert mean == 2.5 and 1.0 <= lo <= mean <= hi <= 4.0
    assert all(math.isnan(v) for v in st.paired_mean(np.array([])))


def test_best_indices_ties_and_missing():
    assert tb.best_indices([95.0, 97.5, None, 97.5], "max", 1) == {1, 3}
    assert tb.best_indices([10.4151, 10.4149, 10.6], "min", 3) == {0, 1}  # equal as printed
    assert tb.best_indices([None, float("nan")], "min", 3) == set()
    assert tb.best_indices([0.16, 0.17, 0.171], "max", 2) == {1, 2}


def _values(sr, cr, time, danger, dist):
    return dict(zip(pv.METRICS, (sr, cr, time, danger, dist)))


def _measured(group, method, values, cases=1000, setting="new-goal", notes=()):
    return tb.Row(group, method, "authors' release", setting, "cached", values,
                  {m: (v - 1, v + 1) for m, v in values.items()}, cases,
                  paper={m: v for m, v in pv.paper_row("I", method, "5H").items()
                         if v is not None}, notes=list(notes))


def _table():
    rows = [tb.paper_table_row("5H", pv.paper_entry("I", "lstm-rl", "5H")),
            _measured("5H", "lstm-rl", _values(95.5, 4.5, 10.167, 0.06, 0.162)),
            tb.paper_table_row("5H", pv.paper_entry("I", "her-drl", "5H")),
            _measured("5H", "her-drl", _values(99.0, 1.0, 10.415, 0.025, 0.164),
                      notes=["a_b & 5%"]),
            _measured("5H", "st2", _values(99.5, 0.5, 10.0, 0.01, 0.2), cases=100),
            tb.missing_row("5H", "her-drl", "ours", "", "not yet trained",
                           "not yet trained: python -m herdrl train")]
    return tb.Table("Table I: test", rows, notes=["a table note"]).mark_best()


def test_mark_best_per_source_and_fewer_cases_not_ranked():
    paper_lstm, lstm, paper_her, her, st2, missing = _table().rows
    assert her.best["success_rate"] and not lstm.best["success_rate"]
    assert her.best["collision_rate"] and lstm.best["nav_time"]
    # ST2's row has better numbers but only 100 cases: not ranked, and it says so
    assert not any(st2.best.values())
    assert any("100 cases only" in n for n in st2.notes)
    assert not any(missing.best.values())
    # the paper's rows are ranked among themselves, as printed
    assert paper_her.best["success_rate"] and not paper_lstm.best["success_rate"]
    assert paper_lstm.best["nav_time"] and paper_her.best["danger_frequency"]


def test_paper_bold_marks_equal_the_papers():
    """Our best-per-column rule, applied to the paper's own rows, gives the paper's bold."""
    for table, key in (("I", lambda r: r.scenario), ("II", lambda r: r.scenario)):
        entries = [r for r in pv.PAPER_ROWS if r.table == table]
        rows = [tb.paper_table_row(key(e), e) for e in entries]
        tb.Table("t", rows).mark_best()
        for e, r in zip(entries, rows):
            marked = {m for m, b in r.best.items() if b}
            assert marked == set(e.bold), (table, e.scenario, e.method, marked, e.bold)


def test_paper_values_complete_and_as_printed():
    assert pv.missing_cells() == []
    assert len([r for r in pv.PAPER_ROWS if r.table == "I"]) == 12
    assert len([r for r in pv.PAPER_ROWS if r.table == "II"]) == 24
    assert pv.printed("I", "her-drl", "5H", "success_rate") == "99"
    assert pv.paper_value("I", "her-drl", "5H", "success_rate") == 99.0
    assert pv.paper_row("I", "her-drl", "5H2O") == _values(96.3, 3.5, 11.126, 0.02, 0.16)
    assert pv.paper_value("II", "lm-sarl", "8H2O", "danger_frequency") == 0.112
    assert pv.paper_value("I", "gat-drl", "5H2O", "success_rate") is None
    assert pv.paper_value("I", "her-drl-nocate", "5H", "success_rate") is None  # no such row
    assert pv.paper_value("II", "hor-drl", "5H3O", "success_rate") is None
    with pytest.raises(KeyError, match="unknown metric"):
        pv.paper_value("I", "her-drl", "5H", "speed")
    with pytest.raises(KeyError, match="unknown table"):
        pv.paper_value("III", "her-drl", "5H", "success_rate")


def test_paper_values_equal_the_shared_transcription(shared_dir):
    found = 0
    for name, table in (("table1.csv", "I"), ("table2.csv", "II")):
        path = shared_dir / "paper" / name
        if not path.is_file():
            pytest.skip(f"no {path}")
        for row in csv.DictReader(path.open()):
            method = pv.PAPER_METHODS[row["method"]]
            entry = pv.paper_entry(table, method, row["scenario"])
            assert entry is not None, row
            for column, metric in pv.PAPER_COLUMNS.items():
                assert entry.printed[metric] == row[column], (row, metric)
            assert entry.bold == {pv.PAPER_COLUMNS[c] for c in row["bold"].split()}
            found += 1
    assert found == len(pv.PAPER_ROWS) == 36


def test_markdown_groups_rows_and_footnotes():
    text = tb.to_markdown(_table())
    lines = [ln for ln in text.splitlines() if ln.startswith("|")]
    widths = {len(re.findall(r"(?<!\\)\|", ln)) for ln in lines}
    assert len(widths) == 1  # same number of columns everywhere
    assert "#### 5H" in text
    assert "| LSTM-RL | paper |  | 95.5 | 4.5 | **10.167** | 0.06 | **0.16** |" in text
    assert "| **99** | **1** |" in text  # the paper's digits, bold as in the paper
    assert "**99.0**" in text  # ours, bold among the release's rows
    assert "not yet trained" in text and "1. a_b & 5%" in text
    assert "- a table note" in text
    assert "[CI" not in text  # intervals live in the CSV


def test_latex_structure():
    tex = tb.to_latex(_table(), label="tab:one")
    lines = tex.splitlines()
    assert lines[1] == "\\begin{table*}[t]" and lines[-1] == "\\end{table*}"
    for cmd in ("\\toprule", "\\midrule", "\\bottomrule", "\\end{tabular}", "\\label{tab:one}"):
        assert cmd in lines
    start = lines.index("\\begin{tabular}{ll r rrrrr}")
    body = lines[start + 2:lines.index("\\bottomrule")]
    rows = [ln for ln in body if ln.endswith("\\\\") and not ln.startswith("\\multicolumn")]
    for ln in rows:
        cols = 7 if "\\multicolumn{5}" not in ln else 3
        assert len(re.findall(r"(?<!\\)&", ln)) == cols, ln
    assert "\\textbf{99.0}" in tex and "\\textbf{99}" in tex
    assert "a\\_b \\& 5\\%" in tex  # notes escaped
    assert "\\emph{5H}" in tex


def test_csv_keeps_every_number(tmp_path):
    paths = tb.write_table(_table(), tmp_path / "t1")
    rows = list(csv.DictReader(paths["csv"].open()))
    assert [r["source"] for r in rows[:2]] == ["paper", "authors' release"]
    her = rows[3]
    assert float(her["success_rate_paper"]) == 99.0
    assert float(her["success_rate_diff"]) == 0.0
    assert float(her["success_rate_ci_low"]) == 98.0
    assert her["success_rate_best"] == "True" and rows[5]["status"] == "not yet trained"
    assert rows[2]["success_rate"] == "99" and rows[2]["success_rate_diff"] == ""


def test_plain_writer(tmp_path):
    p = tb.write_plain("Ablation", ["Setting", "A vs B", "dSR"], [["5H2O", "x vs y", "+1.0"]],
                       tmp_path / "abl", csv_rows=[{"setting": "5H2O", "d_sr": 1.0}])
    assert "| 5H2O | x vs y | +1.0 |" in p["md"].read_text()
    assert "\\toprule" in p["tex"].read_text()
    assert math.isclose(float(next(csv.DictReader(p["csv"].open()))["d_sr"]), 1.0)
    ragged = tb.write_csv_rows([{"a": 1}, {"a": 2, "b": 3}], tmp_path / "ragged.csv")
    assert list(csv.DictReader(ragged.open())) == [{"a": "1", "b": ""}, {"a": "2", "b": "3"}]


def test_printed_digits():
    assert [tb.printed_digits(v) for v in (0.16, 99.0, 10.415, "99", "0.06")] == [2, 1, 3, 0, 2]


def _compile(tex_files, tmp_path):
    import shutil
    import subprocess

    if shutil.which("pdflatex") is None:
        pytest.skip("pdflatex is not installed (Debian: texlive-latex-base "
                    "texlive-latex-recommended; .ci/run installs them)")
    body = "\n".join(f"\\input{{{p.name}}}\n\\clearpage" for p in tex_files)
    doc = tmp_path / "doc.tex"
    doc.write_text("\\documentclass{article}\n\\usepackage[T1]{fontenc}\n"
                   "\\usepackage[utf8]{inputenc}\n\\usepackage{booktabs}\n"
                   "\\usepackage[margin=1cm,landscape]{geometry}\n\\begin{document}\n"
                   f"{body}\n\\end{{document}}\n")
    run = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", doc.name],
                         cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout[-3000:]
    assert (tmp_path / "doc.pdf").stat().st_size > 1000


def test_latex_compiles_with_pdflatex(tmp_path):
    paths = tb.write_table(_table(), tmp_path / "t1", label="tab:t1")
    plain = tb.write_plain("Ablation & more", ["Setting", "A vs B", "dSR"],
                           [["5H2O", "x vs y", "+1.0 [−0.5, +2.0]"]], tmp_path / "abl",
                           notes=["d = A − B; 95 % CI"])
    _compile([paths["tex"], plain["tex"]], tmp_path)


def test_committed_latex_tables_compile(tmp_path):
    import shutil

    from herdrl.policies.registry import ROOT

    files = [ROOT / "paper_figures" / f"{n}.tex" for n in ("table1", "table2", "ablation")]
    if not all(f.is_file() for f in files):
        pytest.skip("paper_figures/*.tex not generated")
    for f in files:
        shutil.copy(f, tmp_path / f.name)
    _compile([tmp_path / f.name for f in files], tmp_path)


# -- seed-level intervals -------------------------------------------------------------------

def _seed_arrays(p_success, n=400, seed=0):
    rng = np.random.default_rng(seed)
    success = rng.random(n) < p_success
    steps = rng.integers(30, 80, n).astype(float)
    disc = rng.integers(0, 4, n).astype(float)
    return st.CaseArrays(np.arange(n), success, ~success & (rng.random(n) < 0.5),
                         np.where(success, steps * 0.25, 0.0), steps, disc,
                         disc * rng.uniform(0.05, 0.2, n))


def test_seed_level_interval_mean_and_width():
    alike = [_seed_arrays(0.9, seed=s) for s in range(3)]
    spread = [_seed_arrays(p, seed=s) for s, p in enumerate((0.75, 0.9, 0.99))]
    for per_seed in (alike, spread):
        for metric in ("success_rate", "nav_time", "danger_frequency", "min_dist_in_danger"):
            mean, lo, hi = st.seed_level_interval(per_seed, metric)
            assert mean == pytest.approx(np.mean([st.estimate(c, metric) for c in per_seed]))
            assert lo <= mean <= hi
    width = {name: np.subtract(*st.seed_level_interval(s, "success_rate")[2:0:-1])
             for name, s in (("alike", alike), ("spread", spread))}
    # seeds that disagree widen the interval beyond what the test cases alone give
    assert width["spread"] > 1.5 * width["alike"]
    assert st.seed_level_interval(spread, "success_rate") == \
        st.seed_level_interval(spread, "success_rate")  # fixed resampling seed


def test_seed_level_interval_refuses_unpaired_or_single_seeds():
    a = _seed_arrays(0.9)
    with pytest.raises(ValueError, match="at least 2 seeds"):
        st.seed_level_interval([a], "success_rate")
    shifted = st.CaseArrays(a.case + 1, a.success, a.collision, a.nav_time, a.counted_steps,
                            a.discomfort_steps, a.danger_dist_sum)
    with pytest.raises(ValueError, match="same cases"):
        st.seed_level_interval([a, shifted], "success_rate")


def test_seed_mean_row_replaces_seed_rows_in_markdown_not_in_csv(tmp_path):
    per_seed = [_seed_arrays(p, seed=s) for s, p in enumerate((0.8, 0.9, 0.95))]
    rows = [tb.result_row("5H", "her-drl", f"ours seed {s}", "new-goal", "cached", c)
            for s, c in enumerate(per_seed)]
    mean = tb.seed_mean_row(rows, [0, 1, 2])
    assert mean.values["success_rate"] == pytest.approx(
        100 * np.mean([c.success.mean() for c in per_seed]))
    lo, hi = mean.ci["success_rate"]
    assert lo < mean.values["success_rate"] < hi
    table = tb.Table("T", rows + [mean]).mark_best()
    md = tb.to_markdown(table)
    assert "ours seed 1" not in md and tb.SEED_MEAN in md
    assert f"[{tb.fmt(lo, 1)}, {tb.fmt(hi, 1)}]" in md
    assert "mean of 3 training seeds (0, 1, 2)" in md
    tex = tb.to_latex(table)
    assert "ours seed 1" not in tex and tb.tex_escape(tb.SEED_MEAN) in tex
    paths = tb.write_table(table, tmp_path / "t")
    with paths["csv"].open() as fh:
        csv_rows = list(csv.DictReader(fh))
    assert [r["source"] for r in csv_rows] == ["ours seed 0", "ours seed 1", "ours seed 2",
                                               tb.SEED_MEAN]
    assert csv_rows[-1]["seeds"] == "0 1 2"
    assert [r["summarised_by_seed_mean"] for r in csv_rows] == ["True"] * 3 + [""]
    for i, row in enumerate(rows):  # a note all seed rows share carries over, others do not
        row.notes = ["shared note", f"only seed {i}"]
    notes = tb.seed_mean_row(rows, [0, 1, 2]).notes
    assert notes[1:] == ["shared note"] and notes[0].startswith("mean of 3 training seeds")
    with pytest.raises(ValueError, match="one method"):
        tb.seed_mean_row([rows[0], tb.result_row("5H", "hor-drl", "ours seed 1", "new-goal",
                                                 "cached", per_seed[1])], [0, 1])


def _seeded_rows(monkeypatch, outcomes):
    """evaluation_rows of HeR-DRL 5H with ours' seeds giving `outcomes` (seed -> statuses)."""
    from types import SimpleNamespace

    from herdrl.evaluation import results_cache as rc

    known = [SimpleNamespace(seed=s, label=f"ours seed {s}") for s in outcomes]

    def lookup(k, evaluation, *, compute):
        assert evaluation.cases == 4 and str(evaluation.scenario) == "5H"
        records = [_record(i, status, 40 + i) for i, status in enumerate(outcomes[k.seed])]
        return SimpleNamespace(records=records, meta={}, label="cached", stored_label="cached")

    monkeypatch.setattr(rc, "known_checkpoints",
                        lambda method, variant, source: known if source == "ours" else [])
    monkeypatch.setattr(rc, "lookup", lookup)
    return tb.evaluation_rows("5H", "her-drl", "single", EvalSettings.of("5H", cases=4),
                              table="I", sources=("ours",), resamples=200,
                              log=lambda *_: None)


def test_evaluation_rows_add_a_seed_mean_per_setting(monkeypatch):
    rows = _seeded_rows(monkeypatch, {0: ["success", "success", "collision", "success"],
                                      1: ["success", "timeout", "success", "success"],
                                      2: ["success", "success", "success", "success"]})
    shown = [(r.source, r.setting) for r in rows if not r.detail]
    assert shown == [("paper", ""), (tb.SEED_MEAN, "new-goal"), (tb.SEED_MEAN, "stop")]
    mean = rows[4]
    assert [r.source for r in rows[1:4]] == ["ours seed 0", "ours seed 1", "ours seed 2"]
    assert mean.values["success_rate"] == pytest.approx(100 * (3 / 4 + 3 / 4 + 1) / 3)
    assert mean.extra["seeds"] == "0 1 2"


def test_evaluation_rows_show_a_lone_seed_as_itself(monkeypatch):
    """One training seed (ST2 while its other seeds train): no seed mean, whose interval
    would need two; the seed's own row is shown, with intervals over the test cases."""
    rows = _seeded_rows(monkeypatch, {0: ["success", "success", "collision", "success"]})
    assert [(r.source, r.setting, r.detail) for r in rows] == [
        ("paper", "", False), ("ours seed 0", "new-goal", False),
        ("ours seed 0", "stop", False)]
    lone = rows[1]
    assert lone.values["success_rate"] == pytest.approx(75.0)
    low, high = lone.ci["success_rate"]
    assert low < 75.0 < high
