"""The replay buffer: a ring of transitions (s, r, terminal, s') and their TD targets.

The target y = r + discount * V_target(s') * (1 - terminal) of a transition is computed when it
enters (in the batch of all transitions stored since the last computation) and for the whole
buffer after each target-network copy (herdrl.learn.train's module docstring, choice 4).
"""
from __future__ import annotations

import torch
from torch import nn

from herdrl.learn.updates import squeeze_frames


class ReplayBuffer:
    """Ring buffer of (s, r, terminal, s') with the TD target y kept beside each transition.

    states / next_states: (capacity, F, M, D) float32 (F = 1, or 3 stacked frames for ST2).
    """

    def __init__(self, capacity: int, frame_shape: tuple[int, ...]):
        self.capacity = capacity
        self.states = torch.zeros((capacity, *frame_shape))
        self.next_states = torch.zeros((capacity, *frame_shape))
        self.rewards = torch.zeros(capacity)
        self.terminal = torch.zeros(capacity)
        self.targets = torch.zeros(capacity)
        self.position = 0  # next slot to write
        self.size = 0
        self.stale_from = 0  # slots written since the last target computation start here
        self.stale = 0
        # no minibatch update while the buffer holds fewer transitions than this: 0, except
        # after a resume from a snapshot without the buffer (herdrl/learn/snapshot.py)
        self.refill_until = 0

    def push(self, states, rewards, terminal, next_states) -> None:
        n = states.shape[0]
        idx = (self.position + torch.arange(n)) % self.capacity
        self.states[idx] = states
        self.next_states[idx] = next_states
        self.rewards[idx] = rewards
        self.terminal[idx] = terminal
        if self.stale == 0:
            self.stale_from = self.position
        self.stale = min(self.stale + n, self.capacity)
        self.position = (self.position + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    @torch.no_grad()
    def refresh_targets(self, target_net: nn.Module, discount: float, mask: bool,
                        everything: bool = False, chunk: int = 4096) -> None:
        """y = r + discount * V_target(s') * (1 - terminal) for the stale (or all) slots."""
        if everything:
            idx = torch.arange(self.size)
        else:
            idx = (self.stale_from + torch.arange(self.stale)) % self.capacity
        for part in idx.split(chunk) if len(idx) else ():  # nothing stale: no forward at all
            value = target_net(squeeze_frames(self.next_states[part]))
            keep = 1.0 - self.terminal[part] if mask else 1.0
            self.targets[part] = self.rewards[part] + discount * value * keep
        self.stale = 0

    def state_dict(self) -> dict:
        n = self.size
        return {"states": self.states[:n].clone(), "next_states": self.next_states[:n].clone(),
                "rewards": self.rewards[:n].clone(), "terminal": self.terminal[:n].clone(),
                "targets": self.targets[:n].clone(), "position": self.position, "size": n,
                "stale_from": self.stale_from, "stale": self.stale,
                "refill_until": self.refill_until}

    def load_state_dict(self, state: dict) -> None:
        n = state["size"]
        for name in ("states", "next_states", "rewards", "terminal", "targets"):
            getattr(self, name)[:n] = state[name]
        self.position, self.size = state["position"], n
        self.stale_from, self.stale = state["stale_from"], state["stale"]
        self.refill_until = int(state.get("refill_until", 0))

    @property
    def ready(self) -> bool:
        """Whether minibatch updates may run (always, but while a resumed run refills)."""
        return self.size >= self.refill_until
