"""A model's parameters as views into one flat buffer, and the gradient views the hand-written
HeR/HoR-DRL backward writes into.

With every parameter inside one buffer (and every gradient inside a second one, its .grad),
Adam is one fused call over all of them, and the compiled step of `relational_fused` reads and
writes the same memory as torch does. `herdrl.learn.updates.KernelUpdate` builds its learner
from these; `fused_fence` builds the torch kernel path it checks the compiled step against.
"""
from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn


def flatten_parameters(model: nn.Module, order: list[str]) -> tuple[nn.Parameter, dict]:
    """Move the parameters named in `order` (all of the model's, each once) into one flat buffer,
    values kept, and return it as a Parameter whose .grad is a second flat buffer, with
    name -> (offset, size). The module's parameters stay Parameters (views into the buffer)."""
    params = dict(model.named_parameters())
    if sorted(order) != sorted(params):
        raise ValueError(f"order must list every parameter once: {sorted(params)}")
    total = sum(params[n].numel() for n in order)
    flat = nn.Parameter(torch.empty(total, dtype=params[order[0]].dtype))
    flat.grad = torch.zeros_like(flat)
    spans, offset = {}, 0
    with torch.no_grad():
        for name in order:
            p, size = params[name], params[name].numel()
            flat[offset:offset + size].copy_(p.reshape(-1))
            p.data = flat.data[offset:offset + size].view_as(p)
            spans[name] = (offset, size)
            offset += size
    return flat, spans


class KernelViews(NamedTuple):
    """What `RelationalKernel(model, grads, stacked)` needs to write its gradients into a flat
    buffer's .grad."""

    grads: dict  # parameter name -> its gradient, a view shaped like the parameter
    stacked: dict  # conv name -> ((2E, out * in) weight view, its gradient view)


def kernel_views(model: nn.Module, flat: nn.Parameter, spans: dict) -> KernelViews:
    """The gradient views of `flatten_parameters(model, relational_fused.parameter_order(model))`
    (that order puts each conv's rel_weight right before its root_weight, so the two are one
    (2E, out * in) matrix)."""
    params = dict(model.named_parameters())
    grads = {n: flat.grad[o:o + s].view_as(params[n]) for n, (o, s) in spans.items()}
    stacked = {}
    for c in ("conv1", "conv2"):
        e, out, inp = params[f"{c}.rel_weight"].shape
        start = spans[f"{c}.rel_weight"][0]
        if spans[f"{c}.root_weight"][0] != start + e * out * inp:
            raise ValueError(f"{c}.root_weight must follow {c}.rel_weight in the flat buffer")
        span = slice(start, start + 2 * e * out * inp)
        stacked[c] = (flat.data[span].view(2 * e, out * inp),
                      flat.grad[span].view(2 * e, out * inp))
    return KernelViews(grads, stacked)
