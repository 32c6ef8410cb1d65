"""ST2: the authors' spatial-temporal transformer over 3 stacked frames (reference §9.7).

Input (B, T=3, N, D): frames [o_{t-1}, o_t, lookahead], each N rotated rows.
embedding Linear(D, 128) + Dropout -> spatial block over the N agents of each frame ->
temporal block over the 3 frames of each agent -> mean of the 3N tokens ⊕ s (the self part
of the newest frame's first row) -> Linear(134, 256), GELU, Linear(256, 128), GELU,
Linear(128, 1).
Block (pre-LN): h = x + Attn(LN(x)); y = h + MLP(LN(h)); LN(y). MLP = 128 -> 512 (GELU) -> 128.
Attention: 8 heads of 16. `authors_attention=True` is the authors' version, in which the keys
are replaced by the token-mean of the queries: every logit of a row is equal, so the softmax
is uniform and a token's output is the mean of the values (then attention dropout). False is
ordinary softmax(q·kᵀ/4) attention. Dropout p = 0.1 everywhere, active in train() mode only;
note the authors evaluate with dropout on (they never call eval()). The trainer switches its
networks to hashed dropout masks (fast_dropout.py: the same dropout, ~30x cheaper masks), and
so does the evaluation of the authors' ST2 (through st2_compiled.py's forward; see
herdrl.policies.loader.load_policy).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from herdrl.models.common import SELF_DIM, compiled_value
from herdrl.models.fast_dropout import Dropout, fast_dropout

FRAMES = 3


def _xavier(linear: nn.Linear) -> nn.Linear:
    """The authors' init of every transformer Linear: xavier_normal weight, zero bias."""
    nn.init.xavier_normal_(linear.weight)
    nn.init.zeros_(linear.bias)
    return linear


class ST2Attention(nn.Module):
    """Multi-head self-attention. forward(x: (B, L, C)) -> (B, L, C), or (B, 1, C) when every
    token's output is the same (authors' attention without dropout: broadcasts in the residual)."""

    def __init__(self, dim: int = 128, heads: int = 8, dropout: float = 0.1,
                 authors_attention: bool = True):
        super().__init__()
        self.dim, self.heads, self.authors_attention = dim, heads, authors_attention
        self.qkv = _xavier(nn.Linear(dim, 3 * dim))
        self.out = _xavier(nn.Linear(dim, dim))
        self.attn_dropout = Dropout(dropout)
        self.proj_dropout = Dropout(dropout)
        self.hashed_dropout = False  # use_fast_dropout sets it for the trainer's networks

    def _heads(self, t: torch.Tensor) -> torch.Tensor:  # (B, L, C) -> (B, heads, L, C/heads)
        return t.unflatten(-1, (self.heads, self.dim // self.heads)).transpose(1, 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, length, c = x.shape
        if self.authors_attention:
            w_v, b_v = self.qkv.weight[2 * c:], self.qkv.bias[2 * c:]
            if self.training and self.attn_dropout.p > 0:
                uniform = x.new_full((b, self.heads, length, length), 1.0 / length)
                z = self.attn_dropout(uniform) @ self._heads(F.linear(x, w_v, b_v))
                z = z.transpose(1, 2).reshape(b, length, c)
            else:  # mean_j v_j = W_v·mean_j x_j + b_v, the same for every token
                z = F.linear(x.mean(dim=1, keepdim=True), w_v, b_v)
        else:
            q, k, v = (self._heads(t) for t in self.qkv(x).chunk(3, dim=-1))
            p = self.attn_dropout.p if self.training else 0.0
            if self.hashed_dropout and p > 0 and q.dtype == torch.float32:  # SDPA: torch RNG
                weights = torch.softmax(q @ k.transpose(-2, -1) * q.shape[-1] ** -0.5, dim=-1)
                z = fast_dropout(weights, p) @ v
            else:
                z = F.scaled_dot_product_attention(q, k, v, dropout_p=p)
            z = z.transpose(1, 2).reshape(b, length, c)
        return self.proj_dropout(self.out(z))


class ST2Mlp(nn.Module):
    """fc1 (C -> 4C), GELU, Dropout, fc2 (4C -> C), Dropout."""

    def __init__(self, dim: int = 128, ratio: int = 4, dropout: float = 0.1):
        super().__init__()
        self.fc1 = _xavier(nn.Linear(dim, ratio * dim))
        self.fc2 = _xavier(nn.Linear(ratio * dim, dim))
        self.dropout1 = Dropout(dropout)
        self.dropout2 = Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.dropout2(self.fc2(self.dropout1(F.gelu(self.fc1(x)))))


class ST2Block(nn.Module):
    """One pre-LN transformer layer plus the encoder's final LayerNorm. (B, L, C) -> (B, L, C)."""

    def __init__(self, dim: int = 128, heads: int = 8, dropout: float = 0.1,
                 authors_attention: bool = True):
        super().__init__()
        self.attn_norm = nn.LayerNorm(dim)
        self.attn = ST2Attention(dim, heads, dropout, authors_attention)
        self.mlp_norm = nn.LayerNorm(dim)
        self.mlp = ST2Mlp(dim, 4, dropout)
        self.final_norm = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.attn_norm(x))
        x = x + self.mlp(self.mlp_norm(x))
        return self.final_norm(x)


class ST2(nn.Module):
    """ST2 value network. forward(frames: (B, 3, N, D)) -> (B,). D = 13 single / 14 multi."""

    name = "st2"

    def __init__(self, variant: str = "single", humans: int = 5, other_robots: int = 0,
                 authors_attention: bool = True, dropout: float = 0.1, dim: int = 128):
        super().__init__()
        self.variant, self.humans, self.other_robots = variant, humans, other_robots
        self.input_dim = 14 if variant == "multi" else 13
        self.authors_attention = authors_attention
        self.embedding = _xavier(nn.Linear(self.input_dim, dim))
        self.embedding_dropout = Dropout(dropout)
        self.spatial = ST2Block(dim, 8, dropout, authors_attention)
        self.temporal = ST2Block(dim, 8, dropout, authors_attention)
        self.head = nn.Sequential(nn.Linear(dim + SELF_DIM, 256), nn.GELU(),
                                  nn.Linear(256, 128), nn.GELU(), nn.Linear(128, 1))
        # True: V without gradients through the compiled forward (use_compiled_inference)
        self.compiled_inference = False

    def value_with_history(self, history: torch.Tensor,
                           lookahead: torch.Tensor) -> torch.Tensor | None:
        """V (E, A) of the stacks [history[e], lookahead[e, a]] (history (E, 2, N, D), lookahead
        (E, A, N, D)) through the compiled forward, which encodes each environment's history
        frames once for all its candidates; None where that does not apply (the compiled
        forward off, gradients wanted, or dropout on: then each candidate draws its own masks,
        as the authors' code does)."""
        if not getattr(self, "compiled_inference", False) or torch.is_grad_enabled() or (
                self.training and self.embedding_dropout.p > 0):
            return None
        from herdrl.models.compiled_step import packed_value_with_history

        return packed_value_with_history(self, history, lookahead)

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        if frames.dim() != 4 or frames.shape[1] != FRAMES or frames.shape[-1] != self.input_dim:
            raise ValueError(f"st2 expects frames of shape (B, {FRAMES}, N, {self.input_dim}), "
                             f"got {tuple(frames.shape)}")
        fast = compiled_value(self, frames)
        if fast is not None:
            return fast
        b, t, n, d = frames.shape
        robot = frames[:, -1, 0, :SELF_DIM]  # the newest (lookahead) frame's self part
        x = self.embedding_dropout(self.embedding(frames.reshape(b * t, n, d)))
        x = self.spatial(x)  # (B·T, N, C): attention over the agents of one frame
        x = x.view(b, t, n, -1).transpose(1, 2).reshape(b * n, t, -1)
        x = self.temporal(x)  # (B·N, T, C): attention over the frames of one agent
        pooled = x.reshape(b, n * t, -1).mean(dim=1)
        return self.head(torch.cat([pooled, robot], dim=1)).squeeze(-1)
