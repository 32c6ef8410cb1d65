"""The hashed dropout masks of herdrl/models/fast_dropout.py (used by the trainer's ST2)."""
from __future__ import annotations

import math

import pytest
import torch

from herdrl.models import build_model
from herdrl.models.fast_dropout import Dropout, fast_dropout, use_fast_dropout


def test_the_mask_keeps_one_minus_p_and_scales_as_nn_dropout():
    x = torch.ones(1_000_000)
    for p in (0.1, 0.5):
        y = fast_dropout(x, p)
        kept = (y != 0).float().mean().item()
        sigma = math.sqrt(p * (1 - p) / x.numel())
        assert abs(kept - (1 - p)) < 5 * sigma
        assert torch.allclose(y[y != 0], torch.full_like(y[y != 0], 1 / (1 - p)))
    # neighbouring elements are not correlated (the hash of consecutive counters)
    y = (fast_dropout(x, 0.5) != 0).float()
    corr = torch.corrcoef(torch.stack([y[:-1], y[1:]]))[0, 1].item()
    assert abs(corr) < 5 / math.sqrt(x.numel())


def test_torch_seed_decides_the_mask_and_the_backward_uses_it():
    x = torch.randn(10_000, requires_grad=True)
    torch.manual_seed(7)
    a = fast_dropout(x, 0.1)
    torch.manual_seed(7)
    b = fast_dropout(x, 0.1)
    c = fast_dropout(x, 0.1)  # the generator moved on: another mask
    assert torch.equal(a, b) and not torch.equal(b, c)
    a.sum().backward()
    assert torch.equal(x.grad, (a != 0).float() / 0.9)


def test_bad_input_is_refused_and_p_zero_is_the_identity():
    x = torch.randn(5)
    assert fast_dropout(x, 0.0) is x
    with pytest.raises(ValueError, match=r"in \[0, 1\)"):
        fast_dropout(x, 1.0)
    with pytest.raises(ValueError, match="float32 CPU tensors"):
        fast_dropout(x.double(), 0.1)


def test_st2_switches_every_dropout_and_eval_mode_is_untouched():
    torch.manual_seed(0)
    model = build_model("st2", "multi", 5, 2, authors_attention=False)
    frames = torch.randn(4, 3, 7, 14)
    model.eval()
    with torch.no_grad():
        before = model(frames)
    # embedding, 2 blocks x (attention 2, MLP 2) dropouts
    assert use_fast_dropout(model) == 9
    assert all(m.fast for m in model.modules() if isinstance(m, Dropout))
    assert model.spatial.attn.hashed_dropout and model.temporal.attn.hashed_dropout
    with torch.no_grad():
        assert torch.equal(model(frames), before)  # eval(): no dropout either way
    model.train()
    torch.manual_seed(1)
    hashed = model(frames)
    use_fast_dropout(model, False)
    torch.manual_seed(1)
    sampled = model(frames)
    assert not torch.equal(hashed, sampled)  # a different mask source in train mode
    hashed.sum().backward()  # and it is differentiable end to end
    assert model.embedding.weight.grad is not None


def test_the_trainer_uses_it_for_st2(tmp_path):
    from herdrl.learn.train import TrainConfig, Trainer

    from tests.test_train import TINY

    cfg = TrainConfig(**{**TINY, "method": "st2", "episodes": 1, "num_envs": 1,
                         "val_workers": 0})
    trainer = Trainer(cfg, tmp_path, progress=False)
    assert all(m.fast for m in trainer.model.modules() if isinstance(m, Dropout))
