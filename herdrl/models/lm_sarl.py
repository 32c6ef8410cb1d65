"""LM-SARL: the authors' SARL (socially attentive RL; reference §9.4), with the global state.

e_k = mlp1(row_k) (D -> 150 -> 100, ReLU), f_k = mlp2(e_k) (100 -> 100 -> 50),
m = mean_k e_k, w = softmax_k(attention([e_k; m])) (200 -> 100 -> 100 -> 1),
V = mlp3([s; Σ_k w_k f_k]) (56 -> 150 -> 100 -> 100 -> 1).
"""
from __future__ import annotations

import torch
from torch import nn

from herdrl.models.common import SELF_DIM, check_rows, compiled_value, mlp


class LMSARL(nn.Module):
    """SARL value network. forward(states: (B, N, D)) -> (B,). D = 13 single / 14 multi; any N."""

    name = "lm-sarl"

    def __init__(self, variant: str = "single", humans: int = 5, other_robots: int = 0):
        super().__init__()
        self.variant, self.humans, self.other_robots = variant, humans, other_robots
        self.input_dim = 14 if variant == "multi" else 13
        self.mlp1 = mlp(self.input_dim, [150, 100], last_relu=True)
        self.mlp2 = mlp(100, [100, 50])
        self.attention = mlp(200, [100, 100, 1])
        self.mlp3 = mlp(SELF_DIM + 50, [150, 100, 100, 1])
        # True: V without gradients through the compiled forward (use_compiled_inference)
        self.compiled_inference = False

    def attention_weights(self, states: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(weights: (B, N), pooled feature: (B, 50))."""
        check_rows(states, self.input_dim, self.name)
        e = self.mlp1(states)  # (B, N, 100)
        f = self.mlp2(e)  # (B, N, 50)
        m = e.mean(dim=1, keepdim=True).expand_as(e)
        w = torch.softmax(self.attention(torch.cat([e, m], dim=-1)).squeeze(-1), dim=1)
        return w, torch.bmm(w.unsqueeze(1), f).squeeze(1)

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        fast = compiled_value(self, states)
        if fast is not None:
            return fast
        _, pooled = self.attention_weights(states)
        return self.mlp3(torch.cat([states[:, 0, :SELF_DIM], pooled], dim=1)).squeeze(-1)
