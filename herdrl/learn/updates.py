"""One Adam step of MSE(V(s), y) on a minibatch: the trainer's learning step.

Two implementations of the same step, chosen by `make_update(model, lr, backward)`:
- `AutogradUpdate`: loss.backward(), then torch's fused Adam over the model's parameters.
- `KernelUpdate` (HeR-DRL / HoR-DRL, i.e. `RelationalValueNet`): the hand-written backward of
  `herdrl.models.relational_kernel`; `FusedUpdate` runs the same as one compiled call.
- `CompiledUpdate` (LM-SARL, LSTM-RL, GAT-DRL, ST2): forward and backward as one compiled call
  (`herdrl.models.compiled_step`), checked against autograd within 1e-4, not bit for bit. The model's parameters become views into one flat buffer,
  so Adam is one call of the same fused kernel over all of them (Adam is elementwise: the update
  is per-parameter Adam's). tests/test_updates.py checks both against each other.

`step(states, targets)` returns the minibatch loss as a 0-d tensor; `step_rows(storage,
targets, idx)` steps on rows idx of replay storage and returns it as a float (what the trainer
calls). Both keep `optimizer` (for checkpoints).
"""
from __future__ import annotations

import torch
from torch import nn

from herdrl.models.compiled_step import CompiledValueNet, compiled_available
from herdrl.models.compiled_step import parameter_order as model_order
from herdrl.models.flat_parameters import flatten_parameters, kernel_views
from herdrl.models.graph_conv import RelationalValueNet
from herdrl.models.relational_fused import (
    FusedRelational,
    fused_available,
    parameter_order,
)
from herdrl.models.relational_kernel import RelationalKernel

BACKWARDS = ("auto", "autograd", "kernel", "fused", "compiled")
PRECISIONS = ("float32", "bfloat16")


def squeeze_frames(x: torch.Tensor) -> torch.Tensor:
    """Replay rows (B, 1, M, D) -> (B, M, D) for single-frame models; stacks stay (B, F, M, D)."""
    return x[:, 0] if x.shape[1] == 1 else x


class _RowsStep:
    def step_rows(self, states: torch.Tensor, targets: torch.Tensor, idx) -> float:
        """One step on the minibatch states[idx], targets[idx] of replay storage (C, F, N, D)
        and (C,); returns the loss as a float."""
        i = torch.from_numpy(idx)
        return self.step(squeeze_frames(states.index_select(0, i)),
                         targets.index_select(0, i)).item()


def flat_adam(optimizer: torch.optim.Adam, flat: torch.Tensor) -> None:
    """optimizer.step() for an Adam over the one flat buffer `flat`, minus its Python
    bookkeeping: the same fused kernel on the same state tensors (torch.optim.Adam's
    `_fused_adam` for one parameter)."""
    state = optimizer.state[flat]
    if not state or not hasattr(torch, "_fused_adam_"):
        optimizer.step()  # creates the state on the first call
        return
    group = optimizer.param_groups[0]
    state["step"].add_(1)
    torch._fused_adam_([flat.data], [flat.grad], [state["exp_avg"]],
                       [state["exp_avg_sq"]], [], [state["step"]], amsgrad=False,
                       lr=group["lr"], beta1=group["betas"][0], beta2=group["betas"][1],
                       weight_decay=group["weight_decay"], eps=group["eps"],
                       maximize=False, grad_scale=None, found_inf=None)


class AutogradUpdate(_RowsStep):
    def __init__(self, model: nn.Module, lr: float):
        self.model = model
        self.optimizer = torch.optim.Adam(model.parameters(), lr=lr, fused=True)

    def step(self, states: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        loss = nn.functional.mse_loss(self.model(states), targets)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return loss.detach()


class KernelUpdate(_RowsStep):
    def __init__(self, model: RelationalValueNet, lr: float):
        if not isinstance(model, RelationalValueNet):
            raise ValueError(f"the hand-written backward exists for HeR-DRL / HoR-DRL only, "
                             f"not {type(model).__name__}; use backward='autograd'")
        self.model = model
        # rel_weight then root_weight of each conv: together one (2E, o*i) matrix
        self.flat, spans = flatten_parameters(model, parameter_order(model))
        self.kernel = RelationalKernel(model, *kernel_views(model, self.flat, spans))
        self.spans = spans
        self.optimizer = torch.optim.Adam([self.flat], lr=lr, fused=True)

    @torch.no_grad()
    def step(self, states: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        value, saved = self.kernel.forward(states, keep=True)
        diff = value - targets
        self.kernel.backward(saved, diff * (2.0 / diff.numel()))
        self._adam()
        return diff.square().mean()

    def _adam(self) -> None:
        flat_adam(self.optimizer, self.flat)


class FusedUpdate(KernelUpdate):
    """KernelUpdate's parameter layout and Adam, with forward + backward as one compiled call
    (herdrl.models.relational_fused); refused (ValueError) where its fence failed."""

    def __init__(self, model: RelationalValueNet, lr: float):
        super().__init__(model, lr)
        self.fused = FusedRelational(model, self.spans, self.flat)

    def step(self, states: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        loss = self.fused.step(states, targets)  # no autograd anywhere: no no_grad() needed
        self._adam()
        return torch.tensor(loss)

    def step_rows(self, states: torch.Tensor, targets: torch.Tensor, idx) -> float:
        loss = self.fused.step_rows(states, targets, idx)  # the gather is compiled too
        self._adam()
        return float(loss)


class CompiledUpdate(_RowsStep):
    """LM-SARL / LSTM-RL / GAT-DRL / ST2: the parameters become views into one flat buffer (in the
    model's own order), the compiled step writes the gradients into its .grad, and Adam is one
    fused call over it."""

    def __init__(self, model: nn.Module, lr: float, precision: str = "float32"):
        if not compiled_available(model):
            raise ValueError(f"no compiled step for {getattr(model, 'name', type(model).__name__)}"
                             f" here (it exists for LM-SARL, LSTM-RL, GAT-DRL and paper-attention"
                             f" ST2 where torch exports BLAS sgemm_); use backward='autograd'")
        self.model = model
        self.flat, _ = flatten_parameters(model, model_order(model))
        self.net = CompiledValueNet(model, self.flat, precision)
        self.precision = precision
        self.optimizer = torch.optim.Adam([self.flat], lr=lr, fused=True)

    def step(self, states: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        loss = self.net.step(states, targets)
        flat_adam(self.optimizer, self.flat)
        return torch.tensor(loss)

    def step_rows(self, states: torch.Tensor, targets: torch.Tensor, idx) -> float:
        loss = self.net.step_rows(states, targets, idx)
        flat_adam(self.optimizer, self.flat)
        return loss


def make_update(model: nn.Module, lr: float, backward: str = "auto",
                precision: str = "float32"):
    """'fused' or 'kernel' (HeR/HoR only), 'compiled' (LM-SARL, LSTM-RL, GAT-DRL, ST2),
    'autograd', or 'auto' = the fastest that exists for the model:
    compiled for those where sgemm_ is exported (`precision` 'bfloat16': LM-SARL's or ST2's
    compiled step with bfloat16 products, a ValueError elsewhere); for HeR/HoR fused where
    `fused_available()` (the compiled step trains bit for bit like the kernel in this process:
    relational_fused's fence, checked once; if not, one logged line says why), else kernel.
    'fused' where the fence failed is a ValueError."""
    if backward not in BACKWARDS:
        raise ValueError(f"unknown backward {backward!r}; expected one of {BACKWARDS}")
    if precision != "float32":  # bfloat16 products: LM-SARL's and ST2's compiled steps only
        if backward not in ("auto", "compiled"):
            raise ValueError(f"precision {precision!r} needs the compiled step, "
                             f"not backward={backward!r}")
        return CompiledUpdate(model, lr, precision)
    relational = isinstance(model, RelationalValueNet)
    if backward == "fused" or (backward == "auto" and relational and fused_available()):
        return FusedUpdate(model, lr)
    if backward == "kernel" or (backward == "auto" and relational):
        return KernelUpdate(model, lr)
    if backward == "compiled" or (backward == "auto" and compiled_available(model)):
        return CompiledUpdate(model, lr)
    return AutogradUpdate(model, lr)
