"""herdrl.repro.trajectories: a rollout is run_episodes' episode; the Figure 5 plot draws every agent;
the rollout cache gives back the very trajectory, so a fresh clone (no checkpoints: the registry
pointed at empty folders) draws Figure 5 exactly as a run with the checkpoints does."""
from __future__ import annotations

import json
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest

from herdrl.policies.orca_robot import OrcaRobotPolicy
from herdrl.repro import trajectories as tr
from herdrl.repro.trajectories import (
    Trajectory,
    method_policy,
    plot_trajectory,
    plot_unavailable,
    rollout_trajectory,
)
from herdrl.sim.config import EnvConfig, Scenario
from herdrl.sim.rollout import run_episodes

plt.switch_backend("Agg")


@pytest.mark.parametrize("scenario,case,humans_after_goal",
                         [("5H", 3, "new-goal"), ("5H2O", 12, "new-goal"), ("5H2O", 7, "stop")])
def test_rollout_equals_run_episodes(scenario, case, humans_after_goal):
    cfg = EnvConfig(humans_after_goal=humans_after_goal)
    policy = OrcaRobotPolicy(cfg)
    traj = rollout_trajectory(policy, scenario, case, config=cfg)
    ref = run_episodes(policy, scenario, [case], config=cfg, progress=False)[0]
    assert (traj.status, traj.steps) == (ref.status, ref.steps)
    assert traj.record == ref
    n = Scenario.parse(scenario).num_agents
    assert traj.positions.shape == (traj.steps + 1, n, 2)
    assert traj.goals.shape == traj.positions.shape
    assert traj.time == pytest.approx(traj.steps * cfg.dt)
    assert list(traj.categories[:2]) == ["robot", "human"]
    # the robot's path length in the record is the one of the kept positions
    steps = np.linalg.norm(np.diff(traj.positions[:, 0], axis=0), axis=-1)
    assert steps.sum() == pytest.approx(ref.path_length)
    assert np.allclose(traj.goals[0, 0], (0.0, cfg.circle_radius))


def test_rollout_equals_run_episodes_value_policy():
    """A lookahead policy (the authors' HeR-DRL, when imported) gives the same episode too."""
    try:
        policy, _ = method_policy("her-drl", "multi", "authors")
    except FileNotFoundError as err:
        pytest.skip(str(err))
    traj = rollout_trajectory(policy, "5H2O", 12)
    ref = run_episodes(policy, "5H2O", [12], progress=False)[0]
    assert traj.record == ref


def test_rollout_middle_of_a_batch_matches():
    """The same case run as one of several in run_episodes gives the same episode."""
    policy = OrcaRobotPolicy()
    traj = rollout_trajectory(policy, "5H2O", 5)
    refs = run_episodes(policy, "5H2O", [4, 5, 6], num_envs=2, progress=False)
    assert traj.record == refs[1]


def _toy_trajectory() -> Trajectory:
    return rollout_trajectory(OrcaRobotPolicy(), "5H2O", 0)


def test_plot_draws_every_agent():
    traj = _toy_trajectory()
    fig, ax = plt.subplots()
    artists = plot_trajectory(ax, traj, "orca", legend=True)
    assert len(artists) == traj.num_agents == 8
    assert all(len(a) >= 3 for a in artists)  # path, circles, start marker at least
    assert len(artists[0]) > len(artists[1])  # the robot also has its goal star
    assert ax.get_xlim() == (-5.0, 5.0) and ax.get_ylim() == (-5.0, 5.0)
    assert ax.get_aspect() == 1.0
    assert ax.get_title() == "orca"
    labels = [t.get_text() for t in ax.texts]
    assert f"{traj.time:g} s" in labels and "4" in labels  # the robot's times only
    assert len(labels) <= traj.steps * traj.dt / 4 + 1
    # the arrival time stands beside the goal star, not on it
    arrival = next(t for t in ax.texts if t.get_text() == f"{traj.time:g} s")
    assert np.linalg.norm(np.array(arrival.get_position()) - traj.goals[0, 0]) > 0.4
    # every other robot's goal is marked
    others = [i for i, c in enumerate(traj.categories) if c == "other_robot"]
    stars = [a for i in others for a in artists[i] if getattr(a, "get_marker", None)
             and a.get_marker() == "*"]
    assert len(stars) == len(others) == 2
    fig.canvas.draw()
    plt.close(fig)


def test_plot_unavailable_says_why():
    fig, ax = plt.subplots()
    plot_unavailable(ax, "st2", "python -m herdrl import-authors ../shared/authors_release")
    assert "not available" in ax.texts[0].get_text()
    fig.canvas.draw()
    plt.close(fig)


def test_method_policy_missing_checkpoint_names_command(monkeypatch, tmp_path):
    # the registry reads the variables at each call: nothing to rebind
    monkeypatch.setenv("HERDRL_RUNS_DIR", str(tmp_path / "runs"))
    monkeypatch.setenv("HERDRL_AUTHORS_DIR", str(tmp_path / "authors"))
    with pytest.raises(FileNotFoundError, match="python -m herdrl"):
        method_policy("her-drl", "multi", "auto")
    policy, label = method_policy("orca", "multi")
    assert policy.name == "orca" and label


# -- the rollout cache ------------------------------------------------------------------------

ROOT = Path(__file__).resolve().parents[1]


def _same_trajectory(a: Trajectory, b: Trajectory) -> None:
    for name in ("positions", "velocities", "goals", "theta", "radii"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert list(a.categories) == list(b.categories)
    assert (a.status, a.steps, a.time, a.dt, a.record) == (b.status, b.steps, b.time, b.dt,
                                                           b.record)


def test_cache_round_trip_is_exact(tmp_path):
    traj = _toy_trajectory()
    key = tr.RolloutKey("5H2O", "test", 0, "orca", "authors", None, "new-goal", "numba")
    path, written = tr.write_cached(traj, key, {"label": "x"}, tmp_path)
    assert written and path.name == "5H2O_test0_orca_authors_new-goal_numba.csv"
    back, meta = tr.read_cached(path)
    _same_trajectory(traj, back)
    assert meta["label"] == "x"
    assert tr.write_cached(traj, key, {"label": "x"}, tmp_path) == (path, False)  # unchanged
    assert tr.cached_entries(tmp_path) == [(key, path)]


def _ours_here() -> bool:
    return (ROOT / "data" / "runs" / "5H" / "her-drl" / "seed0" / "best.pt").is_file()


@pytest.mark.skipif(not _ours_here(), reason="needs the committed data/runs/5H/her-drl/seed0")
def test_panel_runs_a_checkpoint_and_caches_it(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    ran = tr.panel("her-drl", "single", "ours", 12, directory=cache)
    assert ran.origin == "computed" and ran.cache_written and ran.seed == 0
    meta = json.loads(ran.cache_path.with_suffix(".json").read_text())
    assert len(meta["checkpoint_sha256_16"]) == 16 and not meta["checkpoint"].startswith("/")
    again = tr.panel("her-drl", "single", "ours", 12, directory=cache)
    assert again.origin == "computed" and not again.cache_written
    # an entry of other weights (another hash) is replaced by the rollout of these
    meta["checkpoint_sha256_16"] = "0" * 16
    ran.cache_path.with_suffix(".json").write_text(json.dumps(meta))
    assert tr.panel("her-drl", "single", "ours", 12, directory=cache).cache_written
    # without the checkpoint: the cached rollout, the same episode and label
    empty = tmp_path / "empty"
    empty.mkdir()
    monkeypatch.setenv("HERDRL_RUNS_DIR", str(empty))
    cached = tr.panel("her-drl", "single", "ours", 12, directory=cache)
    assert cached.origin == "cache" and cached.label == ran.label and cached.seed == 0
    _same_trajectory(ran.trajectory, cached.trajectory)
    # another case or setting is not served by this entry
    assert tr.panel("her-drl", "single", "ours", 13, directory=cache).origin == "missing"
    stop = EnvConfig(humans_after_goal="stop")
    assert tr.panel("her-drl", "single", "ours", 12, config=stop,
                    directory=cache).origin == "missing"


def test_missing_panel_names_the_command(fresh_clone, tmp_path):
    p = tr.panel("her-drl", "multi", "authors", 12, directory=tmp_path / "no_cache")
    assert p.origin == "missing" and not p.drawn
    assert "python -m herdrl import-authors" in p.note and "/tmp" not in p.note


def _render(variant, out, cache, methods, dpi=100, **options):
    panels = tr.figure5_panels(variant, methods=methods, directory=cache, **options)
    fig = tr.plot_figure5(panels, variant)
    table = tr.figure5_table(panels, variant, 12)
    written, message = tr.save_figure5(fig, table, out, variant, dpi=dpi)
    plt.close(fig)
    return panels, written, message


def _pixels(path):
    import matplotlib.image as mpimg

    return mpimg.imread(path)


def _authors_imported() -> bool:
    return (ROOT / "data" / "checkpoints" / "authors" / "multi" / "HeR_DRL.pt").is_file()


@pytest.mark.skipif(not _ours_here(), reason="needs the committed data/runs checkpoints")
def test_fresh_clone_draws_what_the_checkpoints_draw(tmp_path, monkeypatch):
    """Render with the checkpoints (their rollouts go into an empty cache), then as a fresh
    clone from that cache: the same CSV, PDF and PNG bytes."""
    methods = tr.PAPER_METHODS if _authors_imported() else ()
    cache = tmp_path / "cache"
    drawn = {}
    for variant in ("single", "multi"):
        with_ckpt, _, _ = _render(variant, tmp_path / "a", cache, methods)
        assert all(p.origin == "computed" for p in with_ckpt)
        drawn[variant] = [(p.method, p.source, p.label) for p in with_ckpt]
    empty = tmp_path / "empty"
    empty.mkdir()
    monkeypatch.setenv("HERDRL_AUTHORS_DIR", str(empty))
    monkeypatch.setenv("HERDRL_RUNS_DIR", str(empty))
    for variant in ("single", "multi"):
        clone, _, _ = _render(variant, tmp_path / "b", cache, methods)
        assert all(p.origin == "cache" for p in clone)
        assert [(p.method, p.source, p.label) for p in clone] == drawn[variant]
        for ext in ("csv", "pdf", "png"):
            name = f"figure5_{variant}.{ext}"
            assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def test_committed_cache_redraws_the_committed_figures(fresh_clone, tmp_path):
    """A fresh clone (no checkpoint files) draws paper_figures/figure5_* from the committed
    cache: every panel, the same CSV, the same pixels."""
    committed = ROOT / "paper_figures"
    for variant in ("single", "multi"):
        panels, written, _ = _render(variant, tmp_path, None, tr.PAPER_METHODS, dpi=300)
        assert written and all(p.origin == "cache" for p in panels), \
            [(p.method, p.origin) for p in panels]
        name = f"figure5_{variant}"
        assert (tmp_path / f"{name}.csv").read_text() == (committed / f"{name}.csv").read_text()
        assert np.array_equal(_pixels(tmp_path / f"{name}.png"),
                              _pixels(committed / f"{name}.png"))


def test_figure5_table_columns_and_types(fresh_clone, tmp_path):
    panels = tr.figure5_panels("single", methods=["orca", "st2"], directory=tmp_path / "none",
                               ours_methods=())
    table = tr.figure5_table(panels, "single", 12)
    assert tuple(table.columns) == tr.TABLE_COLUMNS
    assert list(table.status)[1] == "not available"
    text = table.to_csv(index=False)
    assert "rollout_s" not in text
    orca_row = text.splitlines()[1].split(",")
    row = dict(zip(tr.TABLE_COLUMNS, orca_row))
    assert row["steps"].isdigit() and row["discomfort_steps"].isdigit()  # integers, not 41.0
    assert row["min_other_robot_dist"] == ""  # no other robots in 5H


def test_layout_at_paper_width(fresh_clone, tmp_path):
    """The double-column figure is 7.2 in wide with no text under 6 pt, y labels on the first
    panel of each row, x labels on the bottom row; a lone panel is one column wide and has
    both."""
    traj = _toy_trajectory()
    full = [tr.Panel(m, "authors", "authors' release", traj, "cache") for m in
            ("lstm-rl", "lm-sarl", "st2", "hor-drl", "hor-drl-nocate", "her-drl",
             "her-drl-nocate", "orca")]
    fig = tr.plot_figure5(full, "multi")
    assert fig.get_size_inches()[0] == pytest.approx(tr.DOUBLE_COLUMN_IN)
    assert tr.smallest_font(fig) >= tr.MIN_FONT
    axes = [ax for ax in fig.axes if ax.get_visible() and ax.axison]
    assert len(axes) == 8
    assert [bool(ax.get_ylabel()) for ax in axes] == [True, False, False, False] * 2
    assert [bool(ax.get_xlabel()) for ax in axes] == [False] * 4 + [True] * 4
    plt.close(fig)
    missing = tr.Panel("st2", "authors", "authors' release", None, "missing",
                       note="produce it with: python -m herdrl import-authors "
                            "../shared/authors_release")
    fig = tr.plot_figure5([missing, full[0], missing], "multi")
    assert fig.get_size_inches()[0] == pytest.approx(tr.SINGLE_COLUMN_IN)
    (ax,) = [ax for ax in fig.axes if ax.axison]
    assert ax.get_ylabel() and ax.get_xlabel()
    assert tr.smallest_font(fig) >= tr.MIN_FONT
    texts = [t.get_text() for t in fig.findobj(plt.Text)]
    assert sum("Not drawn" in t for t in texts) == 1  # said once, for the figure
    assert not any("/tmp" in t or str(ROOT) in t for t in texts)
    plt.close(fig)


def test_save_keeps_a_better_output(fresh_clone, tmp_path):
    traj = _toy_trajectory()
    good = [tr.Panel("her-drl", "authors", "authors' release", traj, "cache")]
    bad = [tr.Panel("her-drl", "authors", "authors' release", None, "missing", note="n")]
    out = tmp_path / "paper_figures"
    for panels, expect in ((good, True), (bad, False)):
        fig = tr.plot_figure5(panels, "multi")
        written, message = tr.save_figure5(fig, tr.figure5_table(panels, "multi", 12), out,
                                           "multi", dpi=50)
        plt.close(fig)
        assert written == expect, message
    assert "kept paper_figures/figure5_multi" in message and "HeR-DRL (authors)" in message
    assert str(tmp_path) not in message
    assert "success" in (out / "figure5_multi.csv").read_text()
    fig = tr.plot_figure5(bad, "multi")
    written, _ = tr.save_figure5(fig, tr.figure5_table(bad, "multi", 12), out, "multi", dpi=50,
                                 force=True)
    plt.close(fig)
    assert written and "not available" in (out / "figure5_multi.csv").read_text()
