"""Building blocks shared by the value networks."""
from __future__ import annotations

import torch
from torch import nn

SELF_DIM = 6  # the robot's own part of every rotated row (reference §8.2)


def mlp(in_dim: int, dims: list[int], last_relu: bool = False) -> nn.Sequential:
    """Linear layers with ReLU between them (and after the last one if `last_relu`).

    Keys are `0.weight, 0.bias, 2.weight, ...`, as in the authors' `mlp` helper.
    """
    layers: list[nn.Module] = []
    sizes = [in_dim] + list(dims)
    for k in range(len(dims)):
        layers.append(nn.Linear(sizes[k], sizes[k + 1]))
        if k < len(dims) - 1 or last_relu:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def init_xavier_uniform_zero_bias(module: nn.Module) -> None:
    """The authors' GAT_DRL `init_weights`: xavier_uniform weights, zero biases, every Linear."""
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.xavier_uniform_(m.weight)
            nn.init.zeros_(m.bias)


def check_rows(states: torch.Tensor, input_dim: int, name: str,
               num_agents: int | None = None) -> tuple[int, int]:
    """Validate a (B, N, D) batch of rotated rows; returns (B, N)."""
    if states.dim() != 3 or states.shape[-1] != input_dim:
        raise ValueError(f"{name} expects rows of shape (B, N, {input_dim}), "
                         f"got {tuple(states.shape)}")
    if num_agents is not None and states.shape[1] != num_agents:
        raise ValueError(f"{name} was built for exactly {num_agents} agents per row set "
                         f"(humans first, then other robots), got N = {states.shape[1]}")
    if states.shape[1] < 1:
        raise ValueError(f"{name} needs at least one agent row")
    return int(states.shape[0]), int(states.shape[1])


def compiled_value(model: nn.Module, states: torch.Tensor) -> torch.Tensor | None:
    """V(states) through the model's compiled forward when it is switched on
    (compiled_step.use_compiled_inference) and no gradient is wanted; None otherwise, so that
    forward() goes on with torch's layers."""
    if not (getattr(model, "compiled_inference", False) and not torch.is_grad_enabled()):
        return None
    from herdrl.models.compiled_step import packed_value  # it imports the model modules

    return packed_value(model, states)
