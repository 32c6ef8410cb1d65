"""Portable snapshots (herdrl/learn/snapshot.py): last.pt without the replay buffer, packed,
moved to an empty folder, resumed (buffer refilled before any update), and found by a
campaign."""
from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest
import torch

from herdrl import campaign, cli
from herdrl.campaign import Run
from herdrl.learn import snapshot
from herdrl.learn.run_folder import load_training_state
from herdrl.learn.snapshot import PORTABLE, pack, unpack
from herdrl.learn.train import TrainConfig, Trainer
from herdrl.policies import registry
from tests.training_helpers import copy_run_at

# 12 episodes, a checkpoint every 4; batch 20 x 4 minibatches: a snapshot's resume stores 80
# transitions (2-4 episodes of 3H1O) before its first update
TINY = {"method": "her-drl", "scenario": "3H1O", "episodes": 12, "num_envs": 3,
        "batch_size": 20, "batches_per_episode": 4, "val_every": 4, "val_cases": 2,
        "log_every": 4, "checkpoint_every": 4, "target_update_episodes": 6,
        "epsilon_decay_episodes": 10, "val_workers": 0}


def rows(path: Path, name: str = "train_log.csv") -> list[dict]:
    with open(path / name) as fh:
        return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in csv.DictReader(fh)]


@pytest.fixture(scope="module")
def midway(tmp_path_factory) -> Path:
    """A run folder as it was at episode 4 of 12 (last.pt, best.pt, logs, config.json)."""
    out, mid = tmp_path_factory.mktemp("straight"), tmp_path_factory.mktemp("mid") / "run"
    trainer = Trainer(TrainConfig(**TINY), out, progress=False)
    copy_run_at(trainer, out, mid, 4)
    trainer.run()
    return mid


def test_a_snapshot_is_last_pt_without_its_transitions(midway, tmp_path):
    dest, state = pack(midway, tmp_path / "snap")
    full = load_training_state(midway / "last.pt")
    back = load_training_state(dest / PORTABLE)
    assert full.buffer["size"] > 0 and back.buffer["size"] == 0
    assert back.buffer["dropped"] == full.buffer["size"] and back.buffer["refill_until"] == 80
    assert back.buffer["states"].shape[1:] == full.buffer["states"].shape[1:]
    for name in ("model", "target", "optimizer"):  # the rest is last.pt's, unchanged
        assert str(getattr(back, name)) == str(getattr(full, name))
    assert (back.finished, back.started, back.log_rows, back.val_rows) == \
        (full.finished, full.started, full.log_rows, full.val_rows) == \
        (state.finished, state.started, state.log_rows, state.val_rows)
    assert torch.equal(back.torch_rng, full.torch_rng) and back.numpy_rng == full.numpy_rng
    stored = sum(full.buffer[k].numel() * 4 for k in ("states", "next_states"))
    assert (dest / PORTABLE).stat().st_size < (midway / "last.pt").stat().st_size - stored
    for name in snapshot.RUN_FILES:
        assert (dest / name).read_bytes() == (midway / name).read_bytes()


def test_a_resumed_snapshot_refills_before_updating_and_is_deterministic(midway, tmp_path):
    src, _ = pack(midway, tmp_path / "snap")
    logs = []
    for k in range(2):
        run = tmp_path / f"run{k}"
        unpack(src, run)
        trainer = Trainer.resume(run, progress=False, state=load_training_state(run / PORTABLE))
        assert trainer.buffer.size == 0 and trainer.buffer.refill_until == 80
        sizes, update = [], trainer.update

        def counted(update=update, trainer=trainer, sizes=sizes):
            sizes.append(trainer.buffer.size)
            return update()

        trainer.update = counted
        trainer.run()
        assert trainer.finished == 12 and min(sizes) >= 80 and len(sizes) >= 4
        assert not (run / PORTABLE).exists()  # superseded by the first last.pt written
        entry = json.loads((run / "config.json").read_text())["resumed"][-1]
        assert entry["episode"] == 4 and entry["replay"].startswith(
            f"dropped {load_training_state(src / PORTABLE).buffer['dropped']} transitions")
        logs.append((rows(run), rows(run, "val_log.csv")))
    assert logs[0] == logs[1]  # the same snapshot resumes to the same run
    assert [int(r["episode"]) for r in logs[0][0]] == [4, 8, 12]


def test_train_resume_takes_portable_pt_where_there_is_no_last_pt(midway, tmp_path, capsys):
    run = tmp_path / "run"
    unpack(pack(midway, tmp_path / "snap")[0], run)
    code = cli.main(["train", "--policy", "her-drl", "--scenario", "3H1O", "--no-progress",
                     "--out", str(run), "--resume"])
    out = capsys.readouterr().out
    assert code == 0 and "at episode 4/12 from portable.pt" in out and "until 80" in out
    assert [int(r["episode"]) for r in rows(run)] == [4, 8, 12]


def test_packing_refuses_what_it_cannot_snapshot(midway, tmp_path, capsys):
    assert cli.main(["pack-run", str(tmp_path)]) == 2
    assert "has no last.pt to pack" in capsys.readouterr().err
    done = tmp_path / "done"
    shutil.copytree(midway, done)
    Trainer.resume(done, progress=False).run()
    assert cli.main(["pack-run", str(done), "--to", str(tmp_path / "x")]) == 2
    assert "is finished (12 episodes)" in capsys.readouterr().err
    assert cli.main(["pack-run", str(midway)]) == 2  # not under data/runs: --to is needed
    assert "name the snapshot's folder with --to" in capsys.readouterr().err
    with pytest.raises(ValueError, match="already holds a run"):
        unpack(pack(midway, tmp_path / "snap")[0], done)


def test_a_campaign_continues_a_committed_snapshot(midway, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(registry, "RUNS_DIR", tmp_path / "data" / "runs")
    monkeypatch.setattr(snapshot, "IN_PROGRESS_DIR", tmp_path / "data" / "in_progress")
    folder = registry.RUNS_DIR / "3H1O" / "her-drl" / "seed0"
    assert cli.main(["pack-run", str(_copy(midway, folder))]) == 0
    assert "episode 4 of 12" in capsys.readouterr().out
    shutil.rmtree(folder)  # another machine: the snapshot only
    settings = tuple((k, TINY[k]) for k in ("episodes", "num_envs", "val_every", "val_cases",
                                           "log_every"))
    run = Run("her-drl", "3H1O", 0, "paper", folder, settings, (("val_workers", 0),))
    assert campaign.run_status(run).state == "not started"
    seen = []
    result = campaign.execute(run, campaign.Evaluation(enabled=False), log=seen.append)
    assert result["outcome"] == "trained" and campaign.run_status(run).state == "finished"
    assert any("continuing from the snapshot" in line and "episode 4" in line for line in seen)
    assert json.loads((folder / "config.json").read_text())["resumed"][0]["episode"] == 4


def _copy(src: Path, dest: Path) -> Path:
    shutil.copytree(src, dest)
    return dest
