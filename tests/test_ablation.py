"""herdrl.repro.ablation on made-up results: paired differences, counts, reasons, files."""
from __future__ import annotations

import csv
from types import SimpleNamespace

import numpy as np
import pytest

from herdrl.evaluation import results_cache as rc
from herdrl.repro import ablation
from herdrl.repro import paper_values as pv
from herdrl.sim.metrics import EpisodeRecord

PAIR = ablation.Pair("multi", "5H2O", "her-drl", "hor-drl")


def _record(case, status):
    steps = 40 + case
    return EpisodeRecord(case=case, seed=2100 + case, status=status, steps=steps,
                         nav_time=steps * 0.25, total_reward=0.0, discounted_return=0.0,
                         average_return=0.0, discomfort_steps=case % 3, discomfort_count=0,
                         danger_dist_sum=0.1 * (case % 3), min_separation=0.5,
                         min_other_robot_dist=1.0, path_length=1.0, heading_change=0.0,
                         mean_abs_accel=0.0, mean_abs_jerk=0.0)


def _fake_cache(monkeypatch, outcomes, *, known=("authors", "ours"), not_computed=()):
    """rc as if `outcomes[method]` (statuses per case) were cached for every source in
    `known`; a method in `not_computed` has a checkpoint but no cached result."""
    def known_checkpoints(method, variant, source):
        return [SimpleNamespace(method=method, source=source, seed=0)] if source in known else []

    def lookup(k, evaluation, *, compute):
        if k.method in not_computed:
            raise rc.NotComputed(k.method)
        records = [_record(i, s) for i, s in enumerate(outcomes[k.method][:evaluation.cases])]
        return SimpleNamespace(records=records, label="cached", stored_label="cached")

    monkeypatch.setattr(rc, "known_checkpoints", known_checkpoints)
    monkeypatch.setattr(rc, "lookup", lookup)


def test_a_pair_gives_its_paired_differences_and_counts(monkeypatch):
    a = ["success"] * 8 + ["collision", "timeout"]
    b = ["success"] * 6 + ["collision"] * 3 + ["success"]
    _fake_cache(monkeypatch, {"her-drl": a, "hor-drl": b}, known=("authors",))
    table = ablation.build(ablation.Settings(cases=10, resamples=300), pairs=(PAIR,),
                           sources=("authors",))
    (row,) = table.csv_rows
    assert row["cases"] == 10 and row["status"] == "cached / cached"
    # A succeeds on cases 6 and 7 where B collides; B only on case 9 (A times out)
    assert (row["success_only_a"], row["success_only_b"]) == (2, 1)
    assert row["sr_a"] == pytest.approx(80.0) and row["sr_b"] == pytest.approx(70.0)
    assert row["d_success_rate"] == pytest.approx(10.0)
    assert row["d_collision_rate"] == pytest.approx(10.0 - 30.0)
    for metric in pv.METRICS:
        assert row[f"d_{metric}_ci_low"] <= row[f"d_{metric}"] <= row[f"d_{metric}_ci_high"]
    paper = pv.paper_value("I", "her-drl", "5H2O", "success_rate") - \
        pv.paper_value("I", "hor-drl", "5H2O", "success_rate")
    assert row["d_success_rate_paper"] == pytest.approx(paper)
    (cells,) = table.cells
    assert len(cells) == len(ablation.COLUMNS)
    assert cells[:5] == ["5H2O", "HeR-DRL vs HoR-DRL", "authors' release", "10", "80.0 / 70.0"]
    assert cells[10] == "2 / 1" and cells[-1] == ""
    assert [line.split(":")[0] for line in table.findings] == \
        ["5H2O HeR-DRL vs HoR-DRL (authors' release)"] * 2
    assert "dSR = +10.0 pp" in table.findings[0] and "dCR = -20.0 pp" in table.findings[1]


def test_identical_methods_differ_by_zero_and_the_interval_includes_it(monkeypatch):
    same = ["success", "collision", "success", "timeout", "success"] * 4
    _fake_cache(monkeypatch, {"her-drl": same, "hor-drl": same}, known=("ours",))
    table = ablation.build(ablation.Settings(cases=20, resamples=200), pairs=(PAIR,),
                           sources=("ours",))
    row = table.csv_rows[0]
    assert row["d_success_rate"] == 0 and row["d_success_rate_ci_low"] == 0
    assert all("includes 0" in line for line in table.findings)


def test_missing_results_name_the_reason_untrained_before_pending(monkeypatch):
    outcomes = {"her-drl": ["success"] * 5, "hor-drl": ["success"] * 5}
    # ours: no checkpoints at all; authors: her-drl cached, hor-drl only "not evaluated yet"
    _fake_cache(monkeypatch, outcomes, known=("authors",), not_computed=("hor-drl",))
    table = ablation.build(ablation.Settings(cases=5), pairs=(PAIR,))
    authors, ours = table.csv_rows
    assert authors["status"] == ablation.PENDING and authors["note"] == ablation.PENDING_REASON
    assert table.cells[0][-1] == ablation.PENDING_REASON
    assert ours["status"] == "not available" and ours["note"].startswith("not yet trained: ")
    assert table.cells[1][-1].startswith("not available (not yet trained: ")
    assert table.findings == []
    # a pair where one side is untrained and the other pending reports the untrained one
    _fake_cache(monkeypatch, outcomes, known=("authors",), not_computed=("her-drl",))
    monkeypatch.setattr(rc, "known_checkpoints", lambda m, v, s: (
        [SimpleNamespace(method=m, source=s, seed=0)] if m == "her-drl" else []))
    (row,) = ablation.build(ablation.Settings(cases=5), pairs=(PAIR,),
                            sources=("ours",)).csv_rows
    assert row["status"] == "not available" and "hor-drl" in row["note"]


def test_write_gives_md_tex_and_the_numbers_csv(monkeypatch, tmp_path):
    _fake_cache(monkeypatch, {"her-drl": ["success"] * 6, "hor-drl": ["collision"] * 6})
    settings = ablation.Settings(cases=6, resamples=100, humans_after_goal="stop")
    table = ablation.build(settings, pairs=(PAIR,))
    paths = ablation.write(table, settings, tmp_path)
    assert set(paths) == {"md", "tex", "csv"}
    md = paths["md"].read_text()
    assert md.startswith(f"### {ablation.TITLE}") and "humans after goal 'stop'" in md
    with paths["csv"].open() as f:
        rows = list(csv.DictReader(f))
    assert [r["source"] for r in rows] == ["authors", "ours"]
    assert np.isclose(float(rows[0]["d_success_rate"]), 100.0)


@pytest.mark.parametrize("bad, message", [({"cases": 0}, "at least one test case"),
                                          ({"resamples": 0}, "resamples must be positive"),
                                          ({"backend": "c"}, "backend must be one of"),
                                          ({"humans_after_goal": "x"}, "humans_after_goal"),
                                          ({"cases": 1001}, "case range out of range")])
def test_settings_reject_bad_values(bad, message):
    with pytest.raises(ValueError, match=message):
        ablation.Settings(**bad)


def test_ours_is_pooled_over_training_seeds(monkeypatch):
    outcomes = {("her-drl", 0): ["success"] * 9 + ["collision"],
                ("her-drl", 1): ["success"] * 7 + ["collision"] * 3,
                ("hor-drl", 0): ["success"] * 6 + ["collision"] * 4}

    def known_checkpoints(method, variant, source):
        return [SimpleNamespace(method=method, seed=s, source=source)
                for m, s in sorted(outcomes) if m == method] if source == "ours" else []

    def lookup(k, evaluation, *, compute):
        return SimpleNamespace(records=[_record(i, s) for i, s in
                                        enumerate(outcomes[k.method, k.seed])], label="cached",
                               stored_label="cached")

    monkeypatch.setattr(rc, "known_checkpoints", known_checkpoints)
    monkeypatch.setattr(rc, "lookup", lookup)
    table = ablation.build(ablation.Settings(cases=10, resamples=300), pairs=(PAIR,),
                           sources=("ours",))
    (row,) = table.csv_rows
    assert (row["seeds_a"], row["seeds_b"]) == ("0, 1", "0")
    assert row["sr_a"] == pytest.approx(80.0) and row["sr_b"] == pytest.approx(60.0)
    assert row["d_success_rate"] == pytest.approx(20.0)
    assert row["d_success_rate_ci_low"] <= 20.0 <= row["d_success_rate_ci_high"]
    assert table.cells[0][2] == "ours, seeds 0, 1 / 0"
    assert any("ours, seeds 0, 1 / 0" in f and "dSR = +20.0 pp" in f for f in table.findings)
