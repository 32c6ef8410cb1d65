"""The validation process's snapshots (herdrl.learn.validation): what last.pt saves of a
validation still running is exactly the weights it was asked for."""
from __future__ import annotations

import torch
from torch import nn

from herdrl.learn import validation
from herdrl.learn.config import TrainConfig
from herdrl.learn.validation import Validations


def _sum_of_weights(cfg, state_dict: dict) -> dict:
    """A stand-in for the validation episodes (the worker is forked after it is patched in)."""
    return {"average_return": float(sum(v.double().sum() for v in state_dict.values()))}


def test_a_checkpoint_right_after_a_submit_saves_the_snapshot_exactly(tmp_path, monkeypatch):
    # Trainer.save writes last.pt, pending snapshots included, just after validate() hands
    # the weights to the worker. Handed over as tensors, the pool's feeder thread would move
    # them into shared memory meanwhile and free the old memory, which torch.save could still
    # be reading: 15 of 100 such saves of 8 x 8 MB came back wrong here. Large weights make
    # the window wide; the trainer's are smaller, so it hit rarely (once, in CI).
    monkeypatch.setattr(validation, "validation_summary", _sum_of_weights)
    model = nn.Sequential(*[nn.Linear(1000, 1000) for _ in range(4)])
    validations = Validations(TrainConfig(), workers=1)
    validations.open()
    try:
        for episode in range(30):
            with torch.no_grad():
                for k, p in enumerate(model.parameters()):
                    p.fill_(episode + 0.25 * k)
            validations.submit(episode, model)
            path = tmp_path / "last.pt"
            torch.save({"pending_validations": validations.snapshots()}, path)
            saved = torch.load(path, weights_only=True)["pending_validations"]
            assert [ep for ep, _ in saved] == [episode]
            expected = model.state_dict()
            for name, value in saved[0][1].items():
                assert torch.equal(value, expected[name]), (episode, name)
            (ep, weights, summary), = validations.results(wait=True)
            assert summary == _sum_of_weights(None, expected)
            # and the snapshot kept for last.pt never left this process's own memory
            assert not any(v.is_shared() for v in weights.values())
    finally:
        validations.close()
