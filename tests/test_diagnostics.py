"""The dead-value-head check: it sees a V >= 0 head that is 0 everywhere, warns once in a
training run, and changes nothing."""
from __future__ import annotations

import csv

import pytest
import torch

from herdrl.learn.diagnostics import PROBE_STATES, dead_value_head, recent_states
from herdrl.learn.train import TrainConfig, Trainer
from herdrl.models.gat_drl import GATDRL

TINY = {"method": "gat-drl", "scenario": "3H", "episodes": 8, "num_envs": 2,
        "batches_per_episode": 2, "val_every": 8, "val_cases": 2, "log_every": 4,
        "checkpoint_every": 4, "target_update_episodes": 4, "epsilon_decay_episodes": 4}


def _set_head_bias(model: GATDRL, bias: float) -> None:
    last = [m for m in model.value_net if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.fill_(bias)


def test_a_head_that_is_zero_everywhere_is_dead_and_one_that_is_not_is_alive():
    torch.manual_seed(0)
    model = GATDRL("single", 5, 0)
    states = torch.randn(64, 1, 5, model.input_dim)
    _set_head_bias(model, -1.0)  # pre-activation -1 on every state: ReLU gives 0
    assert dead_value_head(model, states)
    _set_head_bias(model, 0.5)
    assert not dead_value_head(model, states)
    with pytest.raises(ValueError, match="at least one state"):
        dead_value_head(model, states[:0])


def test_recent_states_are_the_last_rows_written_to_the_ring():
    ring = torch.arange(10.0)[:, None]
    assert recent_states(ring, position=3, size=10, count=5)[:, 0].tolist() == [8, 9, 0, 1, 2]
    assert recent_states(ring, position=4, size=4)[:, 0].tolist() == [0, 1, 2, 3]
    assert PROBE_STATES == 1000


def _train(tmp_path, bias, capsys):
    trainer = Trainer(TrainConfig(**TINY), tmp_path, progress=False)
    for net in (trainer.model, trainer.target):
        _set_head_bias(net, bias)
    trainer.run()
    with open(tmp_path / "train_log.csv") as fh:
        rows = [{k: v for k, v in r.items() if k != "wall_time_s"} for r in csv.DictReader(fh)]
    return trainer, rows, capsys.readouterr().err


def test_training_warns_once_when_gat_drls_head_is_dead_and_not_when_it_lives(tmp_path, capsys):
    trainer, _, err = _train(tmp_path / "dead", -1.0, capsys)
    assert trainer.dead_head_warned
    assert err.count("value is exactly 0 on the last ") == 1
    assert "stored states at episode 4: the ReLU" in err
    trainer, _, err = _train(tmp_path / "alive", 0.5, capsys)
    assert not trainer.dead_head_warned and "value is exactly 0" not in err


def test_the_check_changes_no_result(tmp_path, capsys, monkeypatch):
    _, with_check, _ = _train(tmp_path / "a", -1.0, capsys)
    monkeypatch.setattr(GATDRL, "nonnegative_value", False)  # the check is skipped
    trainer, without, err = _train(tmp_path / "b", -1.0, capsys)
    assert not trainer.dead_head_warned and "value is exactly 0" not in err
    assert with_check == without
