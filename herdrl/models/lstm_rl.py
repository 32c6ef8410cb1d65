"""LSTM-RL (reference §9.5): an LSTM over the agents' rows, in observation order (no sorting).

single (the authors' ValueNetwork2, with the interaction module):
    g_k = mlp1(row_k) (13 -> 150 -> 100 -> 100 -> 50), h_N = LSTM(50 -> 50)(g_1..g_N)
multi (their ValueNetwork1, `with_interaction_module = False`):
    h_N = LSTM(D -> 50)(row_1..row_N)
V = mlp([s; h_N]) (56 -> 150 -> 100 -> 100 -> 1). h0 = c0 = 0.
"""
from __future__ import annotations

import torch
from torch import nn

from herdrl.models.common import SELF_DIM, check_rows, compiled_value, mlp


class LSTMRL(nn.Module):
    """LSTM-RL value network. forward(states: (B, N, D)) -> (B,). D = 13 single / 14 multi."""

    name = "lstm-rl"

    def __init__(self, variant: str = "single", humans: int = 5, other_robots: int = 0,
                 interaction_module: bool | None = None, hidden: int = 50):
        super().__init__()
        self.variant, self.humans, self.other_robots = variant, humans, other_robots
        self.input_dim = 14 if variant == "multi" else 13
        if interaction_module is None:
            interaction_module = variant == "single"  # the authors' two configurations
        self.mlp1 = mlp(self.input_dim, [150, 100, 100, hidden]) if interaction_module else None
        self.lstm = nn.LSTM(hidden if interaction_module else self.input_dim, hidden,
                            batch_first=True)
        self.mlp = mlp(SELF_DIM + hidden, [150, 100, 100, 1])
        # True: V without gradients through the compiled forward (use_compiled_inference)
        self.compiled_inference = False

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        fast = compiled_value(self, states)
        if fast is not None:
            return fast
        check_rows(states, self.input_dim, self.name)
        seq = self.mlp1(states) if self.mlp1 is not None else states
        _, (h_n, _) = self.lstm(seq)
        return self.mlp(torch.cat([states[:, 0, :SELF_DIM], h_n[-1]], dim=1)).squeeze(-1)
