"""The check that decides whether the compiled HeR/HoR-DRL step may run in this process.

`relational_fused` is bitwise the torch kernel only while some torch internals stay as they
were when it was written: the order in which torch's SumKernel adds a column, the LP64 MKL
`sgemm_` exported by libtorch_cpu.so, numpy arrays sharing the memory of the flat buffers Adam
updates. A torch upgrade, another CPU (another vector width) or a different BLAS can break any
of these silently, so before anything uses the compiled code, `check_fused_step` trains with
both implementations side by side: for each layout of FENCE_CASES, FENCE_STEPS Adam steps on
the same minibatches of a small fixed replay buffer, comparing every bit of the loss, the
values, every gradient, the weights after Adam and Adam's moments.
`relational_fused.fused_available()` runs it once per process and caches the verdict; where it
fails, training and inference use the torch kernel and one logged line says why.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from herdrl.models import relational_fused
from herdrl.models.flat_parameters import flatten_parameters, kernel_views
from herdrl.models.relational_kernel import RelationalKernel

# (method, variant, humans, other robots): both graphs (HeR-DRL's edge types, HoR-DRL's one),
# both layouts (three blocks, two), and a block of more than 16 nodes (its node sum follows
# torch's column-sum order instead of adding rows one by one)
FENCE_CASES = (("her-drl", "multi", 5, 2), ("hor-drl", "multi", 5, 2),
               ("her-drl", "single", 5, 0), ("hor-drl", "single", 20, 0))
FENCE_BATCH = 100  # the trainer's minibatch (TrainConfig.batch_size): sums depend on the count
FENCE_ROWS = 300  # replay rows the minibatches are drawn from
FENCE_STEPS = 2  # the first creates Adam's state; the second reads the weights Adam wrote


@dataclass(frozen=True)
class FenceResult:
    """The verdict: ok, or the reason the compiled step is off (one line, for the log)."""

    ok: bool
    reason: str


@dataclass
class _Learner:
    """One implementation's flat weights, their .grad and Adam, on its own copy of the model."""

    flat: torch.nn.Parameter
    spans: dict
    optimizer: torch.optim.Adam
    kernel: RelationalKernel
    fused: relational_fused.FusedRelational | None


def _learner(model, fused: bool) -> _Learner:
    flat, spans = flatten_parameters(model, relational_fused.parameter_order(model))
    views = kernel_views(model, flat, spans)
    compiled = (relational_fused.FusedRelational(model, spans, flat, require_fence=False)
                if fused else None)
    return _Learner(flat, spans, torch.optim.Adam([flat], lr=1e-3, fused=True),
                    RelationalKernel(model, *views), compiled)


@torch.no_grad()
def _kernel_step(learner: _Learner, x: torch.Tensor, y: torch.Tensor) -> float:
    """herdrl.learn.updates.KernelUpdate's step, before its Adam."""
    value, saved = learner.kernel.forward(x, keep=True)
    diff = value - y
    learner.kernel.backward(saved, diff * (2.0 / diff.numel()))
    return diff.square().mean().item()


def _first_difference(a: torch.Tensor, b: torch.Tensor, spans: dict) -> str | None:
    """None if a and b (flat buffers) hold the same bits, else the first parameter that differs."""
    same = a.view(torch.int32) == b.view(torch.int32)
    if bool(same.all()):
        return None
    first = int((~same).nonzero()[0])
    return next(name for name, (o, s) in spans.items() if o <= first < o + s)


def _disagreement(method: str, variant: str, humans: int, others: int) -> str | None:
    """Train both implementations on one layout; None if every bit agrees, else what differs."""
    from herdrl.models import build_model  # (herdrl.models imports this module's users)

    with torch.random.fork_rng(devices=[]):  # the caller's random stream stays untouched
        torch.manual_seed(0)
        model = build_model(method, variant, humans, others)
        twin = build_model(method, variant, humans, others)
    twin.load_state_dict(model.state_dict())
    kernel, fused = _learner(model, fused=False), _learner(twin, fused=True)
    gen = torch.Generator().manual_seed(1)
    storage = torch.randn(FENCE_ROWS, 1, humans + others, model.input_dim, generator=gen)
    targets = torch.randn(FENCE_ROWS, generator=gen)
    for step in range(1, FENCE_STEPS + 1):
        idx = torch.randint(0, FENCE_ROWS, (FENCE_BATCH,), generator=gen)
        x, y = storage.index_select(0, idx)[:, 0], targets.index_select(0, idx)
        fused.flat.grad.fill_(float("nan"))  # every gradient must be written
        loss_k = _kernel_step(kernel, x, y)
        loss_f = fused.fused.step_rows(storage, targets, idx.numpy())
        at = f"step {step}"
        if np.float32(loss_f).tobytes() != np.float32(loss_k).tobytes():
            return f"{at}: loss {loss_f!r} (fused) != {loss_k!r} (torch kernel)"
        with torch.no_grad():
            value = kernel.kernel.forward(x)
        if not torch.equal(fused.fused.value(x).view(torch.int32), value.view(torch.int32)):
            return f"{at}: the values V(s) differ"
        name = _first_difference(fused.flat.grad, kernel.flat.grad, kernel.spans)
        if name:
            return f"{at}: the gradient of {name} differs"
        kernel.optimizer.step()
        fused.optimizer.step()
        name = _first_difference(fused.flat.detach(), kernel.flat.detach(), kernel.spans)
        if name:
            return f"{at}: {name} after Adam differs"
        for moment in ("exp_avg", "exp_avg_sq"):
            name = _first_difference(fused.optimizer.state[fused.flat][moment],
                                     kernel.optimizer.state[kernel.flat][moment], kernel.spans)
            if name:
                return f"{at}: Adam's {moment} of {name} differs"
    return None


def check_fused_step() -> FenceResult:
    """Whether the compiled step agrees bit for bit with the torch kernel here (see the module
    docstring); never raises: an error on the way is a reason to stay off."""
    if not relational_fused.HAVE_SGEMM:
        return FenceResult(False, relational_fused.SGEMM_MISSING)
    try:
        if not relational_fused.sgemm_agrees_with_torch():
            return FenceResult(False, "libtorch's sgemm_ and torch.mm disagree on a 5x3 @ 3x4 "
                                      "product (an ILP64 or another BLAS?)")
        for case in FENCE_CASES:
            why = _disagreement(*case)
            if why:
                return FenceResult(False, f"{' '.join(map(str, case))}: {why}")
    except Exception as e:  # noqa: BLE001 - any failure (a changed torch internal) means off
        first = str(e).splitlines()[0] if str(e) else ""
        return FenceResult(False, f"the check raised {type(e).__name__}: {first}")
    return FenceResult(True, f"bitwise the torch kernel on {len(FENCE_CASES)} layouts, "
                             f"{FENCE_STEPS} Adam steps of {FENCE_BATCH} rows each")
