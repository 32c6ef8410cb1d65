"""herdrl.repro.explore on hand-made records and a hand-made cache: the disagreement table, the
failure list, the replay commands, the distributions, and loading without computing (with the
messages that name what is cached)."""
from __future__ import annotations

import csv
import json
from dataclasses import replace

import numpy as np
import pytest

from herdrl.repro import explore as ex
from herdrl.sim.metrics import EpisodeRecord

SHA = "0123456789abcdef"


def rec(case, status, nav_time=10.0, min_sep=0.3, discomfort=0, steps=None):
    steps = steps if steps is not None else int(nav_time / 0.25)
    return EpisodeRecord(case=case, seed=2100 + case, status=status, steps=steps,
                         nav_time=nav_time, total_reward=0.0, discounted_return=0.0,
                         average_return=0.0, discomfort_steps=discomfort,
                         discomfort_count=discomfort, danger_dist_sum=0.1 * discomfort,
                         min_separation=min_sep, min_other_robot_dist=1.0, path_length=8.0,
                         heading_change=1.0, mean_abs_accel=0.5, mean_abs_jerk=2.0)


def evaluation(method, statuses, *, make=True, source="authors", scenario="5H2O",
               humans_after_goal="new-goal", **kw):
    records = tuple(rec(c, s, nav_time=8.0 + c, discomfort=c % 3) for c, s in enumerate(statuses))
    return ex.Evaluation(method, source, None, scenario, humans_after_goal, "numba", "authors",
                         records, "cached", f"data/checkpoints/authors/multi/{method}.pt", make,
                         label=kw.get("label", ""))


A_STATUS = ["success", "success", "collision", "success", "timeout", "success", "collision"]
B_STATUS = ["success", "collision", "success", "success", "success", "timeout", "collision"]


def test_replay_command_formats():
    a, b = evaluation("her-drl", A_STATUS), evaluation("hor-drl", B_STATUS)
    assert ex.replay_command(a, 12) == "make replay POLICY=her-drl CASE=12 SCENARIO=5H2O"
    assert ex.replay_command([a, b], 7) == \
        "make replay POLICY=her-drl,hor-drl CASE=7 SCENARIO=5H2O"
    single = evaluation("lm-sarl", A_STATUS, scenario="5H")
    assert ex.replay_command(single, 0) == "make replay POLICY=lm-sarl CASE=0 SCENARIO=5H"
    # make replay would load another checkpoint: the file itself, for both sides
    other = replace(a, make_replay=False)
    assert ex.replay_command(other, 3) == (
        "python -m herdrl record --checkpoint data/checkpoints/authors/multi/her-drl.pt "
        "--scenario 5H2O --case 3 --out replays/her-drl-authors_5H2O_case3.rrd")
    both = ex.replay_command([other, b], 3)
    assert both.startswith("python -m herdrl record --checkpoint data/checkpoints/authors/"
                           "multi/her-drl.pt --checkpoint data/checkpoints/authors/multi/"
                           "hor-drl.pt --scenario 5H2O --case 3 ")
    assert both.endswith("replays/her-drl-authors+hor-drl_5H2O_case3.rrd")
    # the make target has no humans-after-goal setting: the record command carries it
    stop = [replace(e, humans_after_goal="stop") for e in (a, b)]
    cmd = ex.replay_command(stop, 5)
    assert cmd.startswith("python -m herdrl record ") and "--humans-after-goal stop" in cmd
    assert "--case 5" in cmd and "--scenario 5H2O" in cmd
    assert cmd.endswith("--out replays/her-drl+hor-drl_5H2O_stop_case5.rrd")
    with pytest.raises(ValueError, match="same scenario"):
        ex.replay_command([a, replace(b, scenario="5H3O")], 1)
    with pytest.raises(ValueError):
        ex.replay_command([], 1)


def test_outcome_table_and_disagreements():
    a, b = evaluation("her-drl", A_STATUS), evaluation("hor-drl", B_STATUS)
    table = ex.outcome_table(a, b)
    assert table.loc["success", "success"] == 2  # cases 0, 3
    assert table.loc["collision", "collision"] == 1  # case 6
    assert table.loc["success", "collision"] == 1  # case 1
    assert table.loc["collision", "success"] == 1  # case 2
    assert table.loc["timeout", "success"] == 1  # case 4
    assert table.loc["success", "timeout"] == 1  # case 5
    assert int(table.to_numpy().sum()) == len(A_STATUS)
    d = ex.disagreements(a, b)
    # success/collision first (by case), then the pairs with a timeout
    assert list(d["case"]) == [1, 2, 4, 5]
    assert list(d["outcome"]) == ["her-drl success, hor-drl collision",
                                  "her-drl collision, hor-drl success",
                                  "her-drl timeout, hor-drl success",
                                  "her-drl success, hor-drl timeout"]
    assert list(d.columns[:4]) == ["case", "outcome", "status (her-drl)", "status (hor-drl)"]
    assert {"nav_time (her-drl)", "min_separation (hor-drl)", "discomfort_steps (her-drl)",
            "replay"} <= set(d.columns)
    assert d.loc[1, "nav_time (her-drl)"] == 10.0 and d.loc[1, "discomfort_steps (hor-drl)"] == 2
    for case, cmd in zip(d["case"], d["replay"]):
        assert cmd == f"make replay POLICY=her-drl,hor-drl CASE={case} SCENARIO=5H2O"
    assert ex.disagreements(a, evaluation("hor-drl", A_STATUS)).empty
    # only the common cases count
    short = replace(b, records=b.records[:3])
    assert list(ex.disagreements(a, short)["case"]) == [1, 2]
    with pytest.raises(ValueError, match="different settings"):
        ex.disagreements(a, replace(b, humans_after_goal="stop"))
    with pytest.raises(ValueError, match="label"):
        ex.disagreements(a, evaluation("her-drl", B_STATUS))


def test_unique_labels_name_the_source():
    a = evaluation("her-drl", A_STATUS)
    b = replace(evaluation("her-drl", B_STATUS, source="ours"), seed=0)
    la, lb = ex.unique_labels([a, b])
    assert la.name == "her-drl (authors' release)" and lb.name == "her-drl (ours seed 0)"
    d = ex.disagreements(la, lb)
    assert "status (her-drl (ours seed 0))" in d.columns and len(d) == 4
    assert [e.name for e in ex.unique_labels([a, evaluation("hor-drl", B_STATUS)])] == \
        ["her-drl", "hor-drl"]


def test_failures_listed_with_commands():
    a = evaluation("her-drl", A_STATUS)
    f = ex.failures(a)
    assert list(zip(f["case"], f["status"])) == [(2, "collision"), (6, "collision"),
                                                 (4, "timeout")]
    assert list(f["replay"]) == [f"make replay POLICY=her-drl CASE={c} SCENARIO=5H2O"
                                 for c in (2, 6, 4)]
    assert list(ex.failures(a, ("timeout",))["case"]) == [4]
    assert ex.failures(evaluation("her-drl", ["success"] * 3)).empty
    assert ex.failures(replace(a, make_replay=False))["replay"].iloc[0] == (
        "python -m herdrl record --checkpoint data/checkpoints/authors/multi/her-drl.pt "
        "--scenario 5H2O --case 2 --out replays/her-drl-authors_5H2O_case2.rrd")


def test_distributions_and_summary():
    a = evaluation("her-drl", A_STATUS)
    # navigation time: successful episodes only; the others: every episode
    assert ex.values(a, "nav_time").tolist() == [8.0, 9.0, 11.0, 13.0]
    assert ex.values(a, "discomfort_steps").tolist() == [0, 1, 2, 0, 1, 2, 0]
    assert ex.values(a, "min_separation").shape == (7,)
    with pytest.raises(KeyError):
        ex.values(a, "speed")
    x, y = ex.ecdf(np.array([3.0, 1.0, 2.0, 2.0]))
    assert x.tolist() == [1, 2, 2, 3] and y.tolist() == [0.25, 0.5, 0.75, 1.0]
    s = ex.summary_frame([a]).iloc[0]
    assert (s["cases"], s["success"], s["collision"], s["timeout"]) == (7, 4, 2, 1)
    assert s["nav_time mean"] == pytest.approx(10.25)
    assert s["discomfort_steps median"] == 1.0
    ep = ex.episodes_frame([a, evaluation("hor-drl", B_STATUS)])
    assert len(ep) == 14 and set(ep["evaluation"]) == {"her-drl", "hor-drl"}
    fig = ex.plot_distributions([a, evaluation("hor-drl", B_STATUS)])
    assert len(fig.axes) == 6
    import matplotlib.pyplot as plt
    plt.close(fig)


# -- loading from a hand-made cache ----------------------------------------------------------

def _write_entry(cache, sha, scenario, humans_after_goal, statuses, profile="authors"):
    cases = len(statuses)
    key = {"checkpoint": sha, "scenario": scenario, "profile": profile, "backend": "numba",
           "humans_after_goal": humans_after_goal, "phase": "test", "first": 0,
           "cases": cases, "torch_seed": None, "num_envs": None}
    stem = f"{sha}_{scenario}_{profile}_numba_{humans_after_goal}_test0-{cases - 1}"
    with (cache / f"{stem}.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=EpisodeRecord.columns())
        w.writeheader()
        for c, s in enumerate(statuses):
            w.writerow(rec(c, s, nav_time=9.0 + c).as_row())
    (cache / f"{stem}.json").write_text(json.dumps({"cache_key": key, "cases": cases,
                                                    "summary": {"success_rate": 0.5}}))


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A fresh clone's situation: no checkpoint files, a cache with her-drl and hor-drl
    (authors' release) on 5H2O, new-goal, 4 cases."""
    cache, empty = tmp_path / "cache", tmp_path / "empty"
    cache.mkdir()
    empty.mkdir()
    monkeypatch.setenv("HERDRL_CACHE_DIR", str(cache))
    monkeypatch.setenv("HERDRL_AUTHORS_DIR", str(empty))
    monkeypatch.setenv("HERDRL_RUNS_DIR", str(empty))
    index = {"checkpoints": {}, "entries": {}}
    for method, folder, sha, statuses in (
            ("her-drl", "HeR_DRL", SHA, ["success", "collision", "success", "timeout"]),
            ("hor-drl", "HoR_DRL", "fedcba9876543210", ["success", "success", "collision",
                                                        "timeout"])):
        index["checkpoints"][f"{method}/multi/authors"] = {
            "sha256_16": sha, "path": f"data/checkpoints/authors/multi/{folder}.pt",
            "meta": {"method": method, "variant": "multi", "humans": 5, "other_robots": 2,
                     "profile": "authors", "source": "test"}}
        _write_entry(cache, sha, "5H2O", "new-goal", statuses)
    (cache / "index.json").write_text(json.dumps(index))
    return tmp_path


def test_load_from_the_cache_without_checkpoints(cache):
    ev = ex.load_evaluation("her-drl", "5h2o")
    assert (ev.method, ev.source, ev.scenario, ev.profile) == ("her-drl", "authors", "5H2O",
                                                               "authors")
    assert [r.status for r in ev.records] == ["success", "collision", "success", "timeout"]
    assert ev.cache_label == "cached" and ev.make_replay
    assert ev.checkpoint == "data/checkpoints/authors/multi/HeR_DRL.pt"
    assert ev.replay_needs == "python -m herdrl import-authors ../shared/authors_release"
    notes = ex.replay_notes([ev])
    assert len(notes) == 1 and "import-authors" in notes[0]
    sub = ex.load_evaluation("her-drl", "5H2O", cases=2)
    assert len(sub.records) == 2 and sub.cache_label == "cached, first 2 of 4 cases"
    evs, problems = ex.load_all(["her-drl", "hor-drl"], "5H2O")
    assert problems == [] and [e.name for e in evs] == ["her-drl", "hor-drl"]
    assert list(ex.disagreements(*evs)["case"]) == [1, 2]
    assert ex.failures(evs[0])["replay"].tolist() == [
        "make replay POLICY=her-drl CASE=1 SCENARIO=5H2O",
        "make replay POLICY=her-drl CASE=3 SCENARIO=5H2O"]
    entries = ex.cached_entries()
    assert [(e.method, e.scenario, e.cases) for e in entries] == [("her-drl", "5H2O", 4),
                                                                  ("hor-drl", "5H2O", 4)]
    assert ex.describe_cached(entries, "her-drl") == \
        "her-drl (authors' release): new-goal: 5H2O (test cases 0-3)"
    frame = ex.cached_frame(entries)
    assert list(frame["scenarios"]) == ["5H2O", "5H2O"]


def test_not_cached_names_what_is(cache):
    with pytest.raises(ex.NotCached) as err:
        ex.load_evaluation("her-drl", "5H2O", humans_after_goal="stop")
    text = str(err.value)
    assert "humans after goal 'stop'" in text and "not in the cache" in text
    assert "Cached for her-drl:\nher-drl (authors' release): new-goal: 5H2O" in text
    with pytest.raises(ex.NotCached, match="not in the cache"):
        ex.load_evaluation("her-drl", "5H3O")
    with pytest.raises(ex.NotCached, match="for 10 cases"):
        ex.load_evaluation("her-drl", "5H2O", cases=10)
    with pytest.raises(ex.NotCached, match="nothing cached for lm-sarl"):
        ex.load_evaluation("lm-sarl", "5H2O")
    with pytest.raises(ex.NotCached, match="ours seed 3"):
        ex.load_evaluation("her-drl", "5H2O", source="ours", seed=3)
    with pytest.raises(ValueError, match="source"):
        ex.load_evaluation("her-drl", "5H2O", source="theirs")
    # load_all reports instead of raising, and keeps what it found
    evs, problems = ex.load_all(["her-drl", "lm-sarl"], "5H2O")
    assert [e.name for e in evs] == ["her-drl"] and len(problems) == 1
    assert problems[0].startswith("lm-sarl (authors' release) on 5H2O")
    with pytest.raises(ValueError, match="one per method"):
        ex.load_all(["her-drl", "hor-drl"], "5H2O", source=["authors"])


def test_make_replay_would_load_ours(cache, monkeypatch):
    """With one of our checkpoints here, `make replay POLICY=her-drl` loads ours: an authors'
    evaluation is replayed through its checkpoint file instead."""
    import torch

    from herdrl.models import build_model
    from herdrl.policies.checkpoints import save_checkpoint

    runs = cache / "runs"
    monkeypatch.setenv("HERDRL_RUNS_DIR", str(runs))
    torch.manual_seed(0)
    save_checkpoint(runs / "5H2O" / "her-drl" / "seed0" / "best.pt",
                    build_model("her-drl", "multi", 5, 2), {"profile": "paper", "source": "t"})
    her, hor = ex.load_evaluation("her-drl", "5H2O"), ex.load_evaluation("hor-drl", "5H2O")
    assert not her.make_replay and hor.make_replay
    assert ex.replay_command(her, 1) == (
        "python -m herdrl record --checkpoint data/checkpoints/authors/multi/HeR_DRL.pt "
        "--scenario 5H2O --case 1 --out replays/her-drl-authors_5H2O_case1.rrd")
    assert ex.replay_command(hor, 2) == "make replay POLICY=hor-drl CASE=2 SCENARIO=5H2O"
    assert any("would load another checkpoint (ours)" in n for n in ex.replay_notes([her]))
    # ours is here but has no cached result: the message says so
    with pytest.raises(ex.NotCached, match="not in the cache"):
        ex.load_evaluation("her-drl", "5H2O", source="ours")
