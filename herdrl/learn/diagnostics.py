"""Checks on a training run's value network that warn, and change nothing.

GAT-DRL's value head ends in a ReLU (V >= 0, the authors' design, reference §9.6), with
xavier-initialised, zero-bias layers and no imitation learning. Where the head's last
pre-activation is negative on every state the run visits, V is 0 everywhere, every gradient
is 0 and the run never learns: its policy is greedy on the immediate reward. Some seeds start
that way (5H, training seed 0) and some get there within the first 500 episodes (5H, seed 1);
docs/training.md ("GAT-DRL: a value head that can die") has the runs.
"""
from __future__ import annotations

import torch
from torch import nn

from herdrl.learn.updates import squeeze_frames

PROBE_STATES = 1000  # the most recent stored states the check evaluates V on


def dead_value_head(model: nn.Module, states: torch.Tensor) -> bool:
    """Whether V is exactly 0 on every one of `states` (replay rows (n, F, M, D), n >= 1)."""
    if len(states) == 0:
        raise ValueError("dead_value_head needs at least one state")
    with torch.no_grad():
        return bool((model(squeeze_frames(states)) == 0).all())


def recent_states(states: torch.Tensor, position: int, size: int,
                  count: int = PROBE_STATES) -> torch.Tensor:
    """The last min(count, size) rows written to a ring buffer whose next slot is `position`."""
    n = min(count, size)
    capacity = len(states)
    return states[(position - n + torch.arange(n)) % capacity]


def dead_head_message(method: str, episode: int, states: int) -> str:
    return (f"warning: {method}'s value is exactly 0 on the last {states} stored states "
            f"at episode {episode}: the ReLU that ends its value head is dead, every gradient "
            "is 0, and this run will not learn (a known hazard of the authors' V >= 0 head; "
            "see docs/training.md, 'GAT-DRL: a value head that can die')")
