"""GAT-DRL: the authors' `sg_dq3n` graph-attention value network (reference §9.6).

x_r = w_r(s), x_k = w_h(a_k); X = [x_r; x_1..x_N] (n = 1+N nodes). Two attention layers
without feature transform or activation: A_ij = w_a([X_i; X_j]), w_a = Linear(64, 64), ReLU,
Linear(64, 1); e = LeakyReLU_0.04(A); agents do not attend to the robot (A_i0 masked for
i >= 1, with -9e15 as the authors); H' = softmax_j(e)·X. V = ReLU-terminated
mlp(32, [150, 100, 100, 1])(H2[robot]), so V >= 0.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from herdrl.models.common import (
    SELF_DIM,
    check_rows,
    compiled_value,
    init_xavier_uniform_zero_bias,
    mlp,
)

MASKED = -9e15


class PairAttention(nn.Module):
    """One attention layer. forward(queries: (B, r, F), nodes: (B, n, F), blocked: (r, n) bool)
    -> (B, r, F), the attention-weighted sums of `nodes` for the r query nodes.

    w_a([x_i; x_j]) is computed as W1[:, :F]·x_i + W1[:, F:]·x_j + b1 (the same linear map
    split in two), so no (n², 2F) pair tensor is built.
    """

    def __init__(self, dim: int = 32):
        super().__init__()
        self.dim = dim
        self.w_a = mlp(2 * dim, [2 * dim, 1])

    def forward(self, queries: torch.Tensor, nodes: torch.Tensor,
                blocked: torch.Tensor) -> torch.Tensor:
        first, second = self.w_a[0], self.w_a[2]
        left = F.linear(queries, first.weight[:, :self.dim])  # (B, r, 2F)
        right = F.linear(nodes, first.weight[:, self.dim:], first.bias)  # (B, n, 2F)
        hidden = F.relu(left.unsqueeze(2) + right.unsqueeze(1))  # (B, r, n, 2F)
        logits = F.linear(hidden, second.weight, second.bias).squeeze(-1)  # (B, r, n)
        scores = F.leaky_relu(logits, 0.04).masked_fill(blocked, MASKED)
        return torch.softmax(scores, dim=-1) @ nodes


class GATDRL(nn.Module):
    """GAT-DRL value network. forward(states: (B, N, D)) -> (B,) >= 0.

    D = 13 (single) or 14 (multi; the category flag is part of the agent features). Any N.
    """

    name = "gat-drl"
    nonnegative_value = True  # V ends in a ReLU: herdrl.learn.diagnostics watches it die

    def __init__(self, variant: str = "single", humans: int = 5, other_robots: int = 0):
        super().__init__()
        self.variant, self.humans, self.other_robots = variant, humans, other_robots
        agent_dim = 8 if variant == "multi" else 7
        self.input_dim = SELF_DIM + agent_dim
        self.gat0 = PairAttention(32)
        self.gat1 = PairAttention(32)
        self.w_r = mlp(SELF_DIM, [64, 32], last_relu=True)
        self.w_h = mlp(agent_dim, [64, 32], last_relu=True)
        self.value_net = mlp(32, [150, 100, 100, 1], last_relu=True)
        init_xavier_uniform_zero_bias(self)  # the authors' training-time init
        self._masks: dict = {}
        # True: V without gradients through the compiled forward (use_compiled_inference)
        self.compiled_inference = False

    def blocked(self, n: int, device: torch.device) -> torch.Tensor:
        """(n, n) bool, True where i may not attend to j: (i >= 1, j = 0)."""
        key = (n, str(device))
        if key not in self._masks:
            mask = torch.zeros(n, n, dtype=torch.bool, device=device)
            mask[1:, 0] = True
            self._masks[key] = mask
        return self._masks[key]

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        fast = compiled_value(self, states)
        if fast is not None:
            return fast
        _, n = check_rows(states, self.input_dim, self.name)
        x = torch.cat([self.w_r(states[:, 0, :SELF_DIM]).unsqueeze(1),
                       self.w_h(states[:, :, SELF_DIM:])], dim=1)  # (B, 1+N, 32)
        blocked = self.blocked(n + 1, states.device)
        h1 = self.gat0(x, x, blocked)
        h2 = self.gat1(h1[:, :1], h1, blocked[:1])  # only the robot node feeds the head
        return self.value_net(h2[:, 0]).squeeze(-1)
