"""herdrl.repro.learning_curves: the authors' data.txt, its committed numbers, our train logs, the
figure (the same from the release files and from the cached numbers)."""
from __future__ import annotations

import json

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest

from herdrl.repro.learning_curves import (
    QUANTITIES,
    authors_curves,
    curves_cache_dir,
    final_means,
    find_runs,
    load_authors_curves,
    plot_training_curves,
    read_authors_curve,
    read_cached_curves,
    save_training_curves,
)

plt.switch_backend("Agg")
LOG_COLUMNS = ["episode", "total_reward", "average_return", "discomfort_steps", "nav_time",
               "steps", "success_rate", "collision_rate", "timeout_rate", "epsilon", "loss",
               "wall_time_s"]


def write_run(runs_dir, scenario="5H2O", method="her-drl", seed=0, rows=30, val=True):
    """A synthetic run folder with train_log.csv (and val_log.csv) as the trainer writes."""
    folder = runs_dir / scenario / method / f"seed{seed}"
    folder.mkdir(parents=True)
    ep = np.arange(1, rows + 1) * 100
    ramp = np.linspace(0, 1, rows)
    pd.DataFrame({"episode": ep, "total_reward": -0.2 + 1.7 * ramp,
                  "average_return": -0.3 + 0.9 * ramp, "discomfort_steps": 4 - 2.5 * ramp,
                  "nav_time": 28 - 14 * ramp, "steps": 25 + 20 * ramp,
                  "success_rate": 0.2 + 0.7 * ramp, "collision_rate": 0.1 * (1 - ramp),
                  "timeout_rate": 0.7 * (1 - ramp), "epsilon": 0.5 - 0.4 * ramp, "loss": 0.01,
                  "wall_time_s": ep * 0.3})[LOG_COLUMNS].to_csv(folder / "train_log.csv",
                                                                index=False)
    if val:
        vep = np.arange(0, rows * 100 + 1, 500)
        vr = np.linspace(0, 1, len(vep))
        pd.DataFrame({"episode": vep, "success_rate": 0.3 + 0.6 * vr, "collision_rate": 0.05,
                      "timeout_rate": 0.65 * (1 - vr), "nav_time": 12.0,
                      "average_return": 0.1 + 0.5 * vr, "total_reward": 1.0,
                      "best": (np.arange(len(vep)) % 2 == 0).astype(int)}).to_csv(
            folder / "val_log.csv", index=False)
    return folder


def test_read_authors_curve_drops_the_zero_row(tmp_path):
    path = tmp_path / "train_curve.txt"
    path.write_text("0 0 0 0 0\n-0.04 -0.27 4.19 27.56 26.77\n0.1 -0.2 4.0 27.0 27.0\n")
    curve = read_authors_curve(path)
    assert list(curve["episode"]) == [100, 200]
    assert list(curve.columns) == ["episode"] + [q for q, _ in QUANTITIES]
    assert curve["nav_time"].iloc[0] == pytest.approx(27.56)
    (tmp_path / "bad.txt").write_text("1 2 3\n")
    with pytest.raises(ValueError, match="5 columns"):
        read_authors_curve(tmp_path / "bad.txt")


def test_authors_curves_of_the_release(shared_dir):
    curves = authors_curves(shared_dir / "authors_release", "multi")
    assert {"her-drl", "her-drl-nocate", "hor-drl", "lm-sarl", "lstm-rl", "st2"} <= set(curves)
    assert curves["her-drl"]["episode"].max() == 15000  # 150 rows after the zero row
    assert authors_curves(shared_dir / "authors_release", "single")["her-drl"][
        "episode"].max() == 10000
    final = curves["her-drl"].iloc[-1]  # reference §10: final multi HeR c1..c5
    assert final["total_reward"] == pytest.approx(1.5725, abs=1e-4)
    assert final["steps"] == pytest.approx(44.23, abs=1e-2)


def test_find_runs_reads_good_runs_and_skips_others(tmp_path):
    write_run(tmp_path, "5H2O", "her-drl", 0)
    write_run(tmp_path, "5H", "lm-sarl", 1, val=False)
    bad = tmp_path / "5H" / "st2" / "seed0"
    bad.mkdir(parents=True)
    (bad / "train_log.csv").write_text("episode,loss\n100,0.1\n")  # not the contract
    (tmp_path / "notascenario" / "x" / "seed0").mkdir(parents=True)
    (tmp_path / "notascenario" / "x" / "seed0" / "train_log.csv").write_text("episode\n")
    runs = find_runs(tmp_path)
    assert [(r.scenario, r.method, r.seed, r.variant) for r in runs] == [
        ("5H", "lm-sarl", 1, "single"), ("5H2O", "her-drl", 0, "multi")]
    assert runs[0].val is None and len(runs[1].val) == 7
    assert runs[1].label == "ours her-drl seed 0"


def test_find_runs_tolerates_a_partial_last_line(tmp_path):
    folder = write_run(tmp_path, rows=5)
    with (folder / "train_log.csv").open("a") as fh:
        fh.write("600,1.2,0.3")  # being written
    (run,) = find_runs(tmp_path)
    assert run.train["episode"].max() >= 500


@pytest.mark.parametrize("with_run", [True, False])
def test_plot_with_and_without_runs(tmp_path, with_run):
    if with_run:
        write_run(tmp_path)
    authors_dir = tmp_path / "authors" / "multi" / "HeR_DRL"
    authors_dir.mkdir(parents=True)
    rows = np.vstack([np.zeros(5), np.random.default_rng(0).normal(size=(40, 5))])
    np.savetxt(authors_dir / "train_curve.txt", rows)
    runs = find_runs(tmp_path)
    fig = plot_training_curves("multi", runs, authors_curves(tmp_path / "authors", "multi"))
    axes = fig.axes
    assert len(axes) == 6
    # the total-reward panel: the authors' curve, plus ours when there is a run
    assert len(axes[0].lines) == 1 + int(with_run)
    assert "no run of ours" in fig._suptitle.get_text() or with_run
    fig.canvas.draw()
    plt.close(fig)


def test_plot_without_authors_says_so_once(tmp_path):
    note = "the authors' curves are not available: no train_curve.txt under authors_dir"
    fig = plot_training_curves("single", [], {}, authors_note=note)
    notices = [t for t in fig.texts if note in t.get_text()]
    assert len(notices) == 1  # once, for the figure
    assert not any(note in t.get_text() for ax in fig.axes for t in ax.texts)
    fig.canvas.draw()
    # under the title, above every panel
    box = notices[0].get_window_extent()
    assert box.y1 < fig._suptitle.get_window_extent().y0 + 1
    assert all(box.y0 > ax.get_window_extent().y1 for ax in fig.axes)
    plt.close(fig)


# -- the cache of the authors' curves ---------------------------------------------------------

def _fake_release(base, variant="multi", folders=("HeR_DRL", "SARL"), rows=30, seed=0):
    rng = np.random.default_rng(seed)
    for folder in folders:
        path = base / variant / folder
        path.mkdir(parents=True)
        np.savetxt(path / "train_curve.txt",
                   np.vstack([np.zeros(5), rng.normal(size=(rows, 5))]), fmt="%.6f")
    return base


def _same_curves(a: dict, b: dict) -> None:
    assert list(a) == list(b)
    for method, curve in a.items():
        pd.testing.assert_frame_equal(curve, b[method], check_exact=True, check_dtype=False)


def test_curves_cache_round_trip_is_exact(tmp_path):
    release = _fake_release(tmp_path / "release")
    cache = tmp_path / "cache"
    first = load_authors_curves(release, "multi", directory=cache)
    assert first.origin == "release" and first.cache_written
    assert list(first.curves) == ["her-drl", "lm-sarl"]
    meta = json.loads((cache / "multi.json").read_text())
    assert set(meta["sources"]) == {"her-drl", "lm-sarl"}
    assert meta["sources"]["her-drl"]["file"] == "multi/HeR_DRL/train_curve.txt"
    assert not load_authors_curves(release, "multi", directory=cache).cache_written
    clone = load_authors_curves(None, "multi", directory=cache)
    assert clone.origin == "cache" and clone.note is None
    _same_curves(first.curves, clone.curves)
    _same_curves(first.curves, read_cached_curves("multi", cache))
    nothing = load_authors_curves(tmp_path / "absent", "single", directory=cache)
    assert nothing.origin == "none" and not nothing.curves
    assert "not available" in nothing.note and str(tmp_path) not in nothing.note


def test_committed_cache_is_the_release(shared_dir, tmp_path):
    """The committed numbers are the release's, parsed exactly."""
    for variant in ("single", "multi"):
        release = authors_curves(shared_dir / "authors_release", variant)
        _same_curves(release, read_cached_curves(variant))
        run = load_authors_curves(shared_dir / "authors_release", variant,
                                  directory=curves_cache_dir())
        assert not run.cache_written  # the committed cache is up to date


def test_fresh_clone_draws_the_release_curves(tmp_path):
    """The figure drawn from the cached numbers is the one drawn from the release files."""
    release = _fake_release(tmp_path / "release")
    write_run(tmp_path / "runs")
    runs = find_runs(tmp_path / "runs")
    cache = tmp_path / "cache"
    outputs = {}
    for name, source in (("release", release), ("clone", None)):
        loaded = load_authors_curves(source, "multi", directory=cache)
        fig = plot_training_curves("multi", runs, loaded.curves, authors_note=loaded.note)
        table = final_means("multi", runs, loaded.curves)
        assert save_training_curves(fig, table, tmp_path / name, "multi", dpi=60)[0]
        plt.close(fig)
        outputs[name] = tmp_path / name
    for ext in ("png", "pdf", "csv"):
        name = f"training_curves_multi.{ext}"
        assert (outputs["release"] / name).read_bytes() == (outputs["clone"] / name).read_bytes()


def test_save_keeps_outputs_with_the_authors_curves(tmp_path):
    release = _fake_release(tmp_path / "release")
    curves = load_authors_curves(release, "multi", directory=tmp_path / "cache").curves
    out = tmp_path / "paper_figures"
    for drawn, expect in ((curves, True), ({}, False)):
        fig = plot_training_curves("multi", [], drawn)
        table = final_means("multi", [], drawn)
        assert list(table.columns)[-1] == "success_rate"
        written, message = save_training_curves(fig, table, out, "multi", dpi=40)
        plt.close(fig)
        assert written == expect, message
    assert "kept paper_figures/training_curves_multi" in message
    assert "authors her-drl" in message and str(tmp_path) not in message


def test_several_seeds_of_a_method_become_a_band(tmp_path):
    from matplotlib.collections import PolyCollection

    from herdrl.repro.learning_curves import seed_bands

    for seed, rows in ((0, 30), (1, 30), (2, 25)):  # seed 2 is still training
        folder = write_run(tmp_path, seed=seed)
        log = pd.read_csv(folder / "train_log.csv").head(rows)
        log["total_reward"] += 0.1 * seed  # seeds that differ
        log.to_csv(folder / "train_log.csv", index=False)
    write_run(tmp_path, method="hor-drl", seed=0)
    runs = find_runs(tmp_path)
    bands, singles = seed_bands(runs, ["total_reward", "success_rate"])
    assert [b.method for b in bands] == ["her-drl"] and [r.method for r in singles] == ["hor-drl"]
    band = bands[0]
    assert band.seeds == [0, 1, 2] and list(band.episode) == list(range(100, 2501, 100))
    base = -0.2 + 1.7 * np.linspace(0, 1, 30)[:25]
    np.testing.assert_allclose(band.low["total_reward"], base)
    np.testing.assert_allclose(band.high["total_reward"], base + 0.2)
    np.testing.assert_allclose(band.mean["total_reward"], base + 0.1)
    fig = plot_training_curves("multi", runs, {})
    reward = fig.axes[0]
    assert sum(isinstance(c, PolyCollection) for c in reward.collections) == 1
    assert len(reward.lines) == 2  # the band's mean and the single hor-drl run
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "ours her-drl, mean of seeds 0, 1, 2 (band: min-max)" in labels
    assert not any(label.startswith("ours her-drl seed") for label in labels)
    plt.close(fig)


def test_the_legend_fits_the_figure_with_a_band_for_every_method(tmp_path):
    methods = ["her-drl", "hor-drl", "her-drl-nocate", "hor-drl-nocate", "lm-sarl", "lstm-rl",
               "gat-drl"]
    for method in methods:
        for seed in (0, 1, 2):
            write_run(tmp_path, method=method, seed=seed)
    fig = plot_training_curves("multi", find_runs(tmp_path), {})
    (legend,) = fig.legends
    assert len(legend.get_texts()) >= len(methods)
    box = legend.get_window_extent(fig.canvas.get_renderer())
    assert box.x0 >= 0 and box.x1 <= fig.get_figwidth() * fig.dpi  # no label cut off
    plt.close(fig)
