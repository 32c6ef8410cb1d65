"""The fence around the compiled HeR/HoR-DRL step (herdrl.models.fused_fence): it passes here,
and one flipped bit, a missing sgemm_ or an error turns the compiled step off for the process,
with one logged line, training and inference falling back to the torch kernel's results."""
from __future__ import annotations

import copy
import logging

import numpy as np
import pytest
import torch

from herdrl.learn.train import TrainConfig, Trainer
from herdrl.learn.updates import FusedUpdate, KernelUpdate, make_update
from herdrl.models import build_model, fused_fence, relational_fused
from herdrl.models.relational_kernel import RelationalKernel

needs_sgemm = pytest.mark.skipif(not relational_fused.HAVE_SGEMM,
                                 reason="this torch build exports no BLAS sgemm_")
LOGGER = "herdrl.models.relational_fused"


@pytest.fixture
def fresh_verdict(monkeypatch):
    """The fence runs again on the next fused_available() (the process's verdict comes back
    after the test)."""
    monkeypatch.setattr(relational_fused, "_VERDICT", [])


def fence_lines(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == LOGGER]


def flip_lowest_bit(a: np.ndarray, k: int) -> None:
    a[k:k + 1].view(np.int32)[0] ^= 1


@needs_sgemm
def test_the_fence_passes_here_once_per_process(fresh_verdict, monkeypatch, caplog):
    runs = []
    real = fused_fence.check_fused_step
    monkeypatch.setattr(fused_fence, "check_fused_step", lambda: runs.append(1) or real())
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        assert relational_fused.fused_available()
        assert relational_fused.fused_available()
        assert type(make_update(build_model("hor-drl", "multi", 5, 2), 1e-3)) is FusedUpdate
    assert runs == [1]  # cached: the steps ran once
    assert relational_fused.fused_fence().ok and "bitwise" in relational_fused.fused_fence().reason
    assert fence_lines(caplog) == []


@needs_sgemm
def test_the_fence_leaves_the_random_stream_alone():
    torch.manual_seed(123)
    before = torch.get_rng_state()
    assert fused_fence.check_fused_step().ok
    assert torch.equal(torch.get_rng_state(), before)


@needs_sgemm
def test_the_chunk_probe_leaves_the_random_stream_alone():
    # it runs at a process's first HeR/HoR-DRL forward, perhaps mid-training: a fresh process
    # (a resumed run) must draw what the uninterrupted one draws
    torch.manual_seed(123)
    before = torch.get_rng_state()
    relational_fused.chunks_exact.__wrapped__()  # the probe itself, not the cached verdict
    assert torch.equal(torch.get_rng_state(), before)


def _perturbing(monkeypatch, what: str, only_hor: bool) -> None:
    """Make the compiled step wrong by one bit: of one gradient, or of one weight (what the
    next step reads), only for HoR-DRL's one edge type when only_hor."""
    real = relational_fused.fused_step_rows

    def step_rows(S, T, idx, P, Gr, layout, plan):
        loss = real(S, T, idx, P, Gr, layout, plan)
        if not only_hor or layout.num_e == 1:
            flip_lowest_bit(Gr if what == "gradient" else P, int(layout.mlp_tab[0, 0, 0]) + 3)
        return loss

    monkeypatch.setattr(relational_fused, "fused_step_rows", step_rows)


@needs_sgemm
@pytest.mark.parametrize("what,only_hor,expected", [
    ("gradient", False, "her-drl multi 5 2: step 1: the gradient of w_r.0.weight differs"),
    ("weight", False, "her-drl multi 5 2: step 1: the values V(s) differ"),
    ("gradient", True, "hor-drl multi 5 2: step 1: the gradient of w_r.0.weight differs")])
def test_one_flipped_bit_turns_the_fused_step_off_and_training_falls_back(
        fresh_verdict, monkeypatch, caplog, tmp_path, what, only_hor, expected):
    _perturbing(monkeypatch, what, only_hor)
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        assert not relational_fused.fused_available()
        torch.manual_seed(0)
        model = build_model("her-drl", "multi", 5, 2)
        reference = KernelUpdate(copy.deepcopy(model), 1e-3)
        update = make_update(model, 1e-3)  # 'auto': the kernel, not the broken compiled step
        assert type(update) is KernelUpdate
        gen = torch.Generator().manual_seed(3)
        storage, targets = torch.randn(200, 1, 7, 14, generator=gen), torch.randn(200)
        for seed in range(3):
            idx = np.random.default_rng(seed).integers(0, 200, 100)
            assert update.step_rows(storage, targets, idx) == reference.step_rows(
                storage, targets, idx)
        assert torch.equal(update.flat, reference.flat)  # the kernel's result, bit for bit
        trainer = Trainer(TrainConfig(method="her-drl", scenario="3H1O", num_envs=1,
                                      val_workers=0), tmp_path / "run", progress=False)
        assert type(trainer.learner) is KernelUpdate  # what the trainer builds
        with pytest.raises(ValueError, match="off in this process"):
            make_update(model, 1e-3, "fused")
        relational_fused.fused_available()
    assert fence_lines(caplog) == [  # one line, however often it was asked
        ("herdrl: the compiled HeR/HoR-DRL step is off in this process, the torch kernel runs "
         f"instead: {expected}")]


@needs_sgemm
def test_inference_falls_back_too(fresh_verdict, monkeypatch, caplog):
    _perturbing(monkeypatch, "gradient", False)
    calls = []
    monkeypatch.setattr(relational_fused, "inference_value", lambda m, s: calls.append(1))
    model = build_model("her-drl", "single", 5, 0)
    x = torch.randn(20, 5, model.input_dim)
    with caplog.at_level(logging.WARNING, logger=LOGGER), torch.no_grad():
        assert torch.equal(model(x), RelationalKernel(model).forward(x))
        model(x)
    assert calls == [] and len(fence_lines(caplog)) == 1


@pytest.mark.parametrize("cause", ["no sgemm_", "an error"])
def test_a_missing_sgemm_or_an_error_turns_it_off_with_one_line(fresh_verdict, monkeypatch,
                                                               caplog, cause):
    if cause == "no sgemm_":
        monkeypatch.setattr(relational_fused, "HAVE_SGEMM", False)
        monkeypatch.setattr(relational_fused, "SGEMM_MISSING", "libtorch_cpu.so exports no "
                                                               "BLAS sgemm_")
        expected = "libtorch_cpu.so exports no BLAS sgemm_"
    else:
        if not relational_fused.HAVE_SGEMM:
            pytest.skip("this torch build exports no BLAS sgemm_")

        def changed(*args):
            raise TypeError("fused_step_rows() takes 7 positional arguments\nbut 8 were given")

        monkeypatch.setattr(relational_fused, "fused_step_rows", changed)
        expected = "the check raised TypeError: fused_step_rows() takes 7 positional arguments"
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        assert not relational_fused.fused_available()
        assert type(make_update(build_model("hor-drl", "single", 5, 0), 1e-3)) is KernelUpdate
    lines = fence_lines(caplog)
    assert len(lines) == 1 and lines[0].endswith(f"instead: {expected}")
