"""Validation beside training: snapshots of the weights, validated greedily in order.

Each validation takes a copy of the weights at an episode count. With one worker it runs in a
forked process while training goes on (same results as in the trainer's own process: one
thread, denormals flushed, the same episodes); with none it runs in the trainer's process
when its results are asked for. Results are handed back oldest first, each once, so the
validation log and best.pt follow the episode order whatever finishes when. Snapshots not yet
handed back are what last.pt keeps of the validations (`snapshots()` / `restore()`).

The worker gets a snapshot as torch.save bytes made at submit time (`frozen`), never as torch
tensors: the pool's feeder thread pickles its tasks later, and pickling a tensor for another
process moves its storage into shared memory there and then, freeing the old memory. A
last.pt written meanwhile (the checkpoint right after a validation is asked for) could save
the pending snapshot from freed memory: wrong weights, validated again on resume (CI saw a
resumed run's validation differ once; tests/test_validation.py shows the race).
"""
from __future__ import annotations

import io
import multiprocessing
import os
import signal
import sys
from collections.abc import Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass

import torch
from torch import nn

from herdrl.learn.config import TrainConfig
from herdrl.models import build_model
from herdrl.policies.value_policy import ValuePolicy, value_policy_for
from herdrl.sim.metrics import summarize
from herdrl.sim.rollout import run_episodes
from herdrl.util.memory import keep_freed_memory


def acting_policy(cfg: TrainConfig, model: nn.Module) -> ValuePolicy:
    """The greedy lookahead policy of `model` with the run's observation profile (frame
    stacks for ST2): what training acts with and validation evaluates."""
    return value_policy_for(model, cfg.method, cfg.variant, cfg.profile)


def _worker_init(parent_pid: int) -> None:
    """The validation process dies with the trainer, even a SIGKILLed one (a forked worker
    holds its own copy of the task pipe, so it would otherwise wait forever)."""
    if sys.platform.startswith("linux"):
        import ctypes

        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL))
    if os.getppid() != parent_pid:  # the trainer died before prctl took effect
        os._exit(0)
    # Ctrl-C reaches the whole process group: the trainer handles it (one line, exit 130) and
    # shuts this process down; here it would only print a traceback
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # one thread: it has the second core to itself, and a forked child must not enter the
    # OpenMP pool its parent may have started (--threads > 1)
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    keep_freed_memory()


def validation_summary(cfg: TrainConfig, state_dict: dict) -> dict:
    """Greedy episodes of the given weights on validation cases 0..val_cases-1 (seeds 10..):
    the summary of herdrl.sim.metrics. Runs in the validation process (or in the trainer's, with
    its thread settings)."""
    sc = cfg.parsed_scenario
    model = build_model(cfg.method, cfg.variant, sc.humans, sc.other_robots, **cfg.model_options)
    model.load_state_dict(state_dict)
    model.eval()
    records = run_episodes(acting_policy(cfg, model), sc, range(cfg.val_cases),
                           phase="val", num_envs=min(100, cfg.val_cases), config=cfg.env,
                           progress=False, skip_finished=True)
    return summarize(records, cfg.env)


def frozen(weights: dict) -> bytes:
    """`weights` as torch.save bytes, made now (see the module docstring)."""
    buffer = io.BytesIO()
    torch.save(weights, buffer)
    return buffer.getvalue()


def validate_frozen(cfg: TrainConfig, blob: bytes) -> dict:
    """validation_summary of the weights `frozen` made: what the validation process runs."""
    return validation_summary(cfg, torch.load(io.BytesIO(blob), weights_only=True))


@dataclass
class PendingValidation:
    """A validation whose result has not been handed back yet."""

    episode: int  # finished training episodes when the weights were taken
    weights: dict  # a copy of the model's state dict
    future: Future | None = None  # None: not submitted (no worker, or restored from last.pt)


class Validations:
    """The validations of one run, in the order they were asked for.

    `open()` starts the worker process (workers = 1) and submits what `restore()` brought back;
    `submit()` queues the current weights; `results()` yields (episode, weights, summary) of
    those done, oldest first; `close()` stops the worker, dropping what it had not finished."""

    def __init__(self, config: TrainConfig, workers: int):
        self.cfg = config
        self.workers = workers
        self.pending: list[PendingValidation] = []
        self.pool: ProcessPoolExecutor | None = None

    def open(self) -> None:
        if not self.workers:
            return
        context = multiprocessing.get_context(
            "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn")
        self.pool = ProcessPoolExecutor(1, mp_context=context, initializer=_worker_init,
                                        initargs=(os.getpid(),))
        for entry in self.pending:  # restored from last.pt: validate them again
            entry.future = self.pool.submit(validate_frozen, self.cfg, frozen(entry.weights))

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(cancel_futures=True)
            self.pool = None

    def submit(self, episode: int, model: nn.Module) -> None:
        """Queue a validation of `model`'s current weights (copied now)."""
        weights = {k: v.detach().clone() for k, v in model.state_dict().items()}
        future = (self.pool.submit(validate_frozen, self.cfg, frozen(weights)) if self.pool
                  else None)
        self.pending.append(PendingValidation(episode, weights, future))

    def results(self, wait: bool = False) -> Iterator[tuple[int, dict, dict]]:
        """(episode, weights, summary) of the validations that are done (all of them if
        `wait`; one not submitted to a worker is run here), oldest first, up to the first that
        is still running."""
        while self.pending:
            entry = self.pending[0]
            if entry.future is None:
                summary = validation_summary(self.cfg, entry.weights)
            elif wait or entry.future.done():
                summary = entry.future.result()
            else:
                return
            self.pending.pop(0)
            yield entry.episode, entry.weights, summary

    def snapshots(self) -> list[tuple[int, dict]]:
        """(episode, weights) of every validation not handed back yet (for last.pt)."""
        return [(entry.episode, entry.weights) for entry in self.pending]

    def restore(self, snapshots: list[tuple[int, dict]]) -> None:
        """Queue again the validations `snapshots()` returned (before `open()`)."""
        self.pending = [PendingValidation(int(ep), weights) for ep, weights in snapshots]
