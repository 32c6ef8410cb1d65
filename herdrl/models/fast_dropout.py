"""Dropout whose mask comes from a counter-based hash instead of torch's Bernoulli sampler.

torch's CPU dropout draws every mask element from its Mersenne-Twister generator: ~35-45 ns
per element here (benchmarks/step_speed.py's ST2 rows), which made dropout the largest cost
of ST2's training step and of its acting (81 candidates x 3 frames x N agents, in train mode
as the authors act). Here each call takes one 63-bit seed from torch's default generator (so
torch.manual_seed and the trainer's saved RNG state still decide every mask, and a resumed
run draws the same masks), and element i keeps its value iff the top 24 bits of
splitmix64(seed + i * golden) are >= round(p * 2^24): a keep probability of 1 - p to within
2^-25, independent across elements for every statistical purpose of training. (One hash per
two elements was slower: that loop did not vectorise.) Kept values are
scaled by 1 / (1 - p), as nn.Dropout does; the backward multiplies by the same mask.

The trainer switches it on (`use_fast_dropout`), and so does evaluation of the authors' ST2,
which keeps dropout on at test time (reference §9.7): herdrl.policies.loader.load_policy runs
it through the compiled forward with these masks (its results-cache entries say "hashed");
load_policy(..., compiled=False) keeps torch's own Bernoulli masks.
"""
from __future__ import annotations

import numpy as np
import torch
from numba import njit
from torch import nn

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1, _M2 = np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S40 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(40)


@njit(cache=True)
def hashed_mask_(x, mask, seed, offset, threshold, scale):
    """x *= mask in place, mask[i] = scale or 0 as the hash of element offset + i decides
    (1-D float32 arrays of one length). offset lets a part of a tensor (st2_compiled's chunks)
    draw the mask the whole tensor would."""
    zero = np.float32(0.0)
    for i in range(x.size):
        z = seed + np.uint64(offset + i) * _GOLDEN
        z = (z ^ (z >> _S30)) * _M1
        z = (z ^ (z >> _S27)) * _M2
        z = z ^ (z >> _S31)
        m = scale if (z >> _S40) >= threshold else zero
        mask[i] = m
        x[i] *= m


class _FastDropout(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor, p: float) -> torch.Tensor:
        seed = np.uint64(int(torch.randint(0, 2**63 - 1, (1,)).item()))
        src = x.detach().contiguous()
        out = src.clone()
        mask = torch.empty_like(src)
        hashed_mask_(out.numpy().reshape(-1), mask.numpy().reshape(-1), seed, 0,
                     np.uint64(round(p * 2**24)), np.float32(1.0 / (1.0 - p)))
        ctx.save_for_backward(mask)
        return out

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        (mask,) = ctx.saved_tensors
        return grad * mask, None


def fast_dropout(x: torch.Tensor, p: float) -> torch.Tensor:
    """Training-mode dropout of float32 CPU tensor x with the hashed mask (see the module)."""
    if not 0.0 <= p < 1.0:
        raise ValueError(f"dropout probability must be in [0, 1), got {p}")
    if x.dtype != torch.float32 or x.device.type != "cpu":
        raise ValueError(f"fast dropout takes float32 CPU tensors, got {x.dtype} on {x.device}")
    if p == 0.0:
        return x
    return _FastDropout.apply(x, p)


class Dropout(nn.Dropout):
    """nn.Dropout, or in training mode with `fast` set, fast_dropout (same p, same scaling)."""

    fast = False

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.fast and self.training and self.p > 0 and x.dtype == torch.float32:
            return fast_dropout(x, self.p)
        return super().forward(x)


def use_fast_dropout(model: nn.Module, on: bool = True) -> int:
    """Switch every herdrl Dropout in `model` to the hashed mask (or back); returns how many."""
    count = 0
    for module in model.modules():
        if isinstance(module, Dropout):
            module.fast = on
            count += 1
        if hasattr(module, "hashed_dropout"):  # attention whose dropout is inside SDPA
            module.hashed_dropout = on
    return count
