"""herdrl.repro.figure5: the trajectories notebook's settings, checkpoint folders and calls."""
from __future__ import annotations

from pathlib import Path

import pytest

from herdrl.policies import registry
from herdrl.repro import figure5
from herdrl.repro import trajectories as tr
from herdrl.util.paths import ROOT


def test_settings_resolve_paths_and_cap_the_smoke_dpi(tmp_path, monkeypatch):
    monkeypatch.setenv("HERDRL_TRAJECTORIES_DIR", str(tmp_path / "rollouts"))
    s = figure5.Figure5Settings(methods=["orca"], out_dir="figs", smoke=True, dpi=300,
                                humans_after_goal="stop")
    assert s.out_dir == ROOT / "figs" and s.methods == ("orca",)
    assert s.cache_dir == tr.cache_dir() == tmp_path / "rollouts"
    assert s.dpi == figure5.SMOKE_DPI and s.config.humans_after_goal == "stop"
    s = figure5.Figure5Settings(out_dir=tmp_path, cache_dir="elsewhere", dpi=72)
    assert s.out_dir == tmp_path and s.cache_dir == ROOT / "elsewhere" and s.dpi == 72


@pytest.mark.parametrize("bad, message", [
    ({"case": -1}, "case must be a non-negative integer"), ({"case": 1.5}, "case must be"),
    ({"phase": "exam"}, "phase must be one of .*, got 'exam'"),
    ({"source": "mine"}, "source must be one of"),
    ({"humans_after_goal": "wander"}, "humans_after_goal must be one of"),
    ({"every": 0}, "every must be positive"), ({"dpi": -3}, "dpi must be positive")])
def test_settings_reject_bad_parameters(bad, message):
    with pytest.raises(ValueError, match=message):
        figure5.Figure5Settings(**bad)


def test_checkpoint_dirs_from_arguments_else_the_environment(tmp_path, monkeypatch):
    monkeypatch.setattr(registry, "RUNS_DIR", Path("/unchanged/runs"))
    monkeypatch.setattr(registry, "AUTHORS_DIR", Path("/unchanged/authors"))
    monkeypatch.delenv("HERDRL_RUNS_DIR", raising=False)
    monkeypatch.delenv("HERDRL_AUTHORS_DIR", raising=False)
    figure5.use_checkpoint_dirs()
    assert registry.RUNS_DIR == Path("/unchanged/runs")
    monkeypatch.setenv("HERDRL_AUTHORS_DIR", str(tmp_path / "env_authors"))
    figure5.use_checkpoint_dirs(runs_dir="some/runs")
    assert registry.RUNS_DIR == ROOT / "some/runs"
    assert registry.AUTHORS_DIR == tmp_path / "env_authors"
    text = figure5.Figure5Settings(case=7, cache_dir=tmp_path).describe()
    assert text.splitlines()[0] == "test case 7, humans after goal: new-goal, ORCA backend numba"
    assert text.splitlines()[1].startswith("checkpoints: some/runs (ours), ")


def test_panel_lines_say_where_each_panel_came_from():
    traj = object()
    computed = tr.Panel("her-drl", "authors", "authors' release", traj, "computed",
                        cache_written=True)
    cached = tr.Panel("st2", "authors", "authors' release", traj, "cache")
    missing = tr.Panel("hor-drl", "ours", "ours", None, "missing", note="produce it with: x")
    assert figure5.panel_line(computed) == \
        "  HeR-DRL (authors' release): run now, cache entry written"
    assert figure5.panel_line(cached) == \
        "  ST2 (authors' release): the cached rollout (no checkpoint here)"
    assert figure5.panel_line(missing) == "  HoR-DRL (ours): not available: produce it with: x"


def test_draw_passes_the_settings_through(tmp_path, monkeypatch):
    calls = {}
    panel = tr.Panel("orca", "none", "ORCA", object(), "computed")

    def panels(variant, **kw):
        calls["panels"] = (variant, kw)
        return [panel]

    monkeypatch.setattr(tr, "figure5_panels", panels)
    monkeypatch.setattr(tr, "plot_figure5", lambda p, v, **kw: calls.setdefault("plot", kw))
    monkeypatch.setattr(tr, "figure5_table", lambda p, v, case: f"table {v} {case}")
    monkeypatch.setattr(tr, "save_figure5", lambda fig, table, out, v, dpi, force: (
        calls.setdefault("save", (out, v, dpi, force)), (True, "wrote it"))[1])
    s = figure5.Figure5Settings(case=5, methods=["orca"], out_dir=tmp_path, cache_dir=tmp_path,
                                every=2, label_every=1.0, dpi=90, force=True, torch_seed=3)
    logged = []
    fig, table = figure5.draw(s, "multi", log=logged.append)
    variant, kw = calls["panels"]
    assert variant == "multi" and kw["case"] == 5 and kw["methods"] == ("orca",)
    assert kw["directory"] == tmp_path and kw["torch_seed"] == 3
    assert calls["plot"]["every"] == 2 and calls["plot"]["label_every"] == 1.0
    assert fig is calls["plot"] and table == "table multi 5" and calls["save"] == (tmp_path, "multi", 90, True)
    assert logged == ["  ORCA (ORCA): run now", "wrote it"]
