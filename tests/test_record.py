"""Rerun replays (herdrl.repro.replays): the .rrd is read back with rerun's own reader
(`rerun.chunk.RrdReader`) and compared with independent `run_episodes` calls. The 2D scene is
logged as (x, -y), so that env +y points up in rerun's y-down 2D views (`flip_y` here)."""
from __future__ import annotations

from collections import defaultdict
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from rerun.chunk import RrdReader

from herdrl.cli import main
from herdrl.policies import registry
from herdrl.policies.orca_robot import OrcaRobotPolicy
from herdrl.repro.replays import record_episodes
from herdrl.sim.config import EnvConfig, Scenario
from herdrl.sim.rollout import run_episodes
from herdrl.sim.scenarios import case_seed, generate_case

AUTHORS = registry.AUTHORS_DIR
HER_MULTI = AUTHORS / "multi" / "HeR_DRL.pt"
needs_her = pytest.mark.skipif(not HER_MULTI.is_file(),
                               reason=f"needs the authors' HeR-DRL at {HER_MULTI} (run python -m "
                                      "herdrl import-authors ../shared/authors_release)")


def read_rrd(path: Path) -> tuple[dict[str, list[dict]], set[str], int]:
    """(entity -> its temporal rows sorted by step, every timeline name, number of blueprints)."""
    reader = RrdReader(path)
    rows: dict[str, list[dict]] = defaultdict(list)
    timelines: set[str] = set()
    for chunk in reader.stream():
        timelines.update(chunk.timeline_names)
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        columns = {name: batch.column(name).to_pylist() for name in batch.schema.names
                   if name != "rerun.controls.RowId"}
        for i in range(batch.num_rows):
            rows[chunk.entity_path].append({k: v[i] for k, v in columns.items()})
    for entity_rows in rows.values():
        entity_rows.sort(key=lambda r: r["step"])
    return rows, timelines, len(reader.blueprints())


def flip_y(xy) -> np.ndarray:
    """Env x/y values as the 2D views hold them: float32, y negated."""
    return np.asarray(xy, dtype=np.float32) * np.float32([1, -1])


def steps_of(rows: dict[str, list[dict]], entity: str) -> list[int]:
    return [r["step"] for r in rows[entity]]


def last_positions(rows: dict[str, list[dict]], entity: str) -> np.ndarray:
    return np.array(rows[entity][-1]["Points2D:positions"])


def check_episode(rows, root: str, episode, reference, scenario: Scenario) -> None:
    """The logged episode `root` against the record of an independent run_episodes call."""
    record = episode.record
    assert (record.status, record.steps) == (reference.status, reference.steps)
    assert record.total_reward == pytest.approx(reference.total_reward, abs=1e-12)
    T, H = reference.steps, scenario.humans
    states = list(range(T + 1))
    for entity in ("robot", "humans", "heading", "goals/robot", "goals/humans"):
        assert steps_of(rows, f"{root}/{entity}") == states, entity
    if scenario.other_robots:
        assert steps_of(rows, f"{root}/other_robots") == states
        assert steps_of(rows, f"{root}/min_other_robot_dist") == states[1:]
    for entity in ("reward", "return", "min_human_dist"):
        assert steps_of(rows, f"{root}/{entity}") == states[1:], entity
    for entity in ("action", "action_index", "action_speed", "action_rotation"):
        assert steps_of(rows, f"{root}/{entity}") == states[:-1], entity
    assert steps_of(rows, f"{root}/trails") == states[1:]
    assert len(rows[f"{root}/trails"][-1]["LineStrips2D:strips"]) == scenario.num_agents
    status = rows[f"{root}/status"]
    assert [r["step"] for r in status] == [T]
    assert status[0]["TextLog:text"][0].startswith(f"{reference.status} after {T} steps")
    end = rows[f"{root}/robot"][-1]
    assert end["sim_time"].total_seconds() == T * EnvConfig().dt  # a duration timeline
    final = flip_y(episode.final_pos)
    np.testing.assert_array_equal(last_positions(rows, f"{root}/robot"), final[:1])
    np.testing.assert_array_equal(last_positions(rows, f"{root}/humans"), final[1:1 + H])
    if scenario.other_robots:
        np.testing.assert_array_equal(last_positions(rows, f"{root}/other_robots"),
                                      final[1 + H:])
    returns = [r["Scalars:scalars"][0] for r in rows[f"{root}/return"]]
    rewards = [r["Scalars:scalars"][0] for r in rows[f"{root}/reward"]]
    np.testing.assert_allclose(returns, np.cumsum(rewards), atol=1e-12)


def test_orca_replay_matches_evaluation(tmp_path):
    cfg, scenario, case = EnvConfig(), Scenario(3, 1), 4
    out = tmp_path / "sub" / "orca.rrd"
    [episode] = record_episodes([("orca", OrcaRobotPolicy(cfg))], scenario, case, out,
                                config=cfg)
    [reference] = run_episodes(OrcaRobotPolicy(cfg), scenario, [case], config=cfg, num_envs=1,
                               progress=False)
    rows, timelines, blueprints = read_rrd(out)
    assert timelines == {"step", "sim_time"}  # no wall-clock log_time / log_tick
    assert blueprints == 1
    assert not any(e.startswith("/__properties") for e in rows)
    assert "/orca/action_values" not in rows  # ORCA has no action values
    check_episode(rows, "/orca", episode, reference, scenario)
    layout, _ = generate_case(scenario, case_seed("test", case), cfg)
    start = rows["/orca/humans"][0]["Points2D:positions"]
    np.testing.assert_allclose(start, flip_y(layout.start[1:1 + scenario.humans]), atol=1e-6)
    assert rows["/orca/humans"][0]["Points2D:radii"] == pytest.approx([cfg.human_radius] * 3)
    assert all(r["Scalars:scalars"] == [-1.0] for r in rows["/orca/action_index"])


def test_replay_is_drawn_y_up(tmp_path):
    """Rerun's 2D views draw y pointing down, so every 2D entity is logged with y negated: the
    robot, starting at env (0, -r) and heading (theta = pi/2) for its goal (0, r), is drawn at the
    bottom of the view, pointing and moving up, as in the paper's figures."""
    cfg, scenario, case = EnvConfig(), Scenario(2, 1), 7
    out = tmp_path / "y_up.rrd"
    [episode] = record_episodes([("orca", OrcaRobotPolicy(cfg))], scenario, case, out,
                                config=cfg)
    rows, _, _ = read_rrd(out)
    r, H = cfg.circle_radius, scenario.humans
    first = {e: rows[f"/orca/{e}"][0] for e in ("robot", "humans", "other_robots", "heading",
                                               "goals/robot", "goals/humans",
                                               "goals/other_robots")}
    for entity, column, expected in (("robot", "Points2D:positions", [0.0, r]),
                                     ("goals/robot", "Points2D:positions", [0.0, -r]),
                                     ("heading", "Arrows2D:origins", [0.0, r]),
                                     ("heading", "Arrows2D:vectors", [0.0, -cfg.robot_radius])):
        np.testing.assert_allclose(first[entity][column], [expected], atol=1e-6,
                                   err_msg=f"{entity} {column}")
    layout, _ = generate_case(scenario, case_seed("test", case), cfg)
    for entity, part in (("humans", slice(1, 1 + H)), ("other_robots", slice(1 + H, None))):
        np.testing.assert_allclose(first[entity]["Points2D:positions"],
                                   flip_y(layout.start[part]), atol=1e-6)
        np.testing.assert_allclose(first[f"goals/{entity}"]["Points2D:positions"],
                                   flip_y(layout.goal[part]), atol=1e-6)
    path = [row["Points2D:positions"][0][1] for row in rows["/orca/robot"]]
    assert path[-1] < path[0]  # towards the goal: up the screen
    strips = rows["/orca/trails"][-1]["LineStrips2D:strips"]
    np.testing.assert_allclose(strips[0][0], [0.0, r], atol=1e-6)
    np.testing.assert_array_equal([s[-1] for s in strips], flip_y(episode.final_pos))


@needs_her
def test_her_drl_and_orca_side_by_side(tmp_path):
    from herdrl.policies.loader import load_policy

    torch.set_num_threads(1)
    cfg = replace(EnvConfig(), humans_after_goal="new-goal")
    scenario, case = Scenario(5, 2), 3
    her = load_policy(HER_MULTI).policy
    out = tmp_path / "both.rrd"
    episodes = record_episodes([("her-drl", her), ("orca", OrcaRobotPolicy(cfg))], scenario,
                               case, out, config=cfg)
    rows, _, _ = read_rrd(out)
    for (root, policy), episode in zip((("/her-drl", her), ("/orca", OrcaRobotPolicy(cfg))),
                                       episodes):
        [reference] = run_episodes(policy, scenario, [case], config=cfg, num_envs=1,
                                   progress=False)
        check_episode(rows, root, episode, reference, scenario)
    values = rows["/her-drl/action_values"]
    assert [r["step"] for r in values] == list(range(episodes[0].record.steps))
    assert all(r["BarChart:values"][0]["shape"] == [81] for r in values)
    q = np.array([r["BarChart:values"][0]["buffer"] for r in values])
    assert q.shape == (episodes[0].record.steps, 81) and np.isfinite(q).all()
    chosen = [r["Scalars:scalars"][0] for r in rows["/her-drl/action_index"]]
    assert chosen == q.argmax(axis=1).tolist()  # the first maximum, as the policy picks
    assert "/orca/action_values" not in rows


def _run_main(capsys, argv) -> str:
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(main(argv))
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("herdrl: error: ")
    return err


@pytest.mark.parametrize("args,message", [
    ([], "record needs at least one --checkpoint or --policy"),
    (["--policy", "orca"], "--policy needs --scenario"),
    (["--policy", "sarl", "--scenario", "5H"], "unknown policy 'sarl': expected 'orca' or one of"),
    (["--policy", "her-drl-nocate", "--scenario", "5H"], "multi-robot model only"),
    (["--policy", "orca", "--scenario", "5H", "--case", "1000"], "out of range"),
    (["--checkpoint", "no/such.pt"], "no checkpoint at no/such.pt"),
])
def test_bad_input_gives_specific_error(capsys, tmp_path, args, message):
    out = tmp_path / "bad.rrd"
    assert message in _run_main(capsys, ["record", *args, "--out", str(out)])
    assert not out.exists()


@pytest.mark.parametrize("checkpoint,scenario,message", [
    ("multi/HeR_DRL.pt", "5H", "is a multi-robot model; scenario '5H' has no other robots"),
    ("single/HeR_DRL.pt", "5H2O", "is a single-robot model; scenario '5H2O' has other robots"),
    # one other robot / one human: no ORORI / HHI edge type, so HeR-DRL's weights do not fit
    ("multi/HeR_DRL.pt", "5H1O", ("trained on 5H2O do not fit 5H1O, so it cannot run "
                                  "scenario '5H1O' (size mismatch for ")),
    ("multi/HeR_DRL_nocate.pt", "1H2O", "cannot run scenario '1H2O'"),
])
def test_checkpoint_scenario_mismatch(capsys, tmp_path, checkpoint, scenario, message):
    path = AUTHORS / checkpoint
    if not path.is_file():
        pytest.skip(f"needs the authors' checkpoint {path} (python -m herdrl import-authors)")
    out = tmp_path / "bad.rrd"
    err = _run_main(capsys, ["record", "--checkpoint", str(path), "--scenario", scenario,
                             "--out", str(out)])
    assert message in err and not out.exists()
    # the same model through the registry (--policy) is refused the same way
    if checkpoint == "multi/HeR_DRL.pt" and scenario == "5H1O":
        err = _run_main(capsys, ["record", "--policy", "her-drl", "--scenario", scenario,
                                 "--out", str(out)])
        assert message in err


@needs_her
def test_a_positional_model_is_rebuilt_for_other_counts(capsys, tmp_path):
    """HeR-DRL trained on 5H2O replays 6H2O as Table II evaluates it: the same weights in a
    model rebuilt for 6 humans (herdrl.policies.loader), the episode run_episodes gives."""
    from herdrl.policies.loader import load_policy

    torch.set_num_threads(1)
    out = tmp_path / "six.rrd"
    assert main(["record", "--checkpoint", str(HER_MULTI), "--scenario", "6H2O", "--case", "2",
                 "--out", str(out)]) == 0
    assert "/her-drl (" in capsys.readouterr().out
    loaded = load_policy(HER_MULTI, "6H2O")
    assert loaded.rebuilt_for == "6H2O" and loaded.policy.model.humans == 6
    [reference] = run_episodes(loaded.policy, "6H2O", [2], config=EnvConfig(), num_envs=1,
                               progress=False)  # the CLI's default settings
    rows, _, _ = read_rrd(out)
    status = rows["/her-drl/status"][0]["TextLog:text"][0]
    assert status.startswith(f"{reference.status} after {reference.steps} steps")
    assert steps_of(rows, "/her-drl/humans") == list(range(reference.steps + 1))


def test_missing_registry_checkpoint_is_one_line(capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(registry, "RUNS_DIR", tmp_path / "runs")
    monkeypatch.setattr(registry, "AUTHORS_DIR", tmp_path / "authors")
    err = _run_main(capsys, ["record", "--policy", "her-drl", "--scenario", "5H2O",
                             "--out", str(tmp_path / "x.rrd")])
    assert "no multi-robot her-drl checkpoint" in err and "import-authors" in err
