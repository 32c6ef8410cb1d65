"""The compiled learning step and forward of the baselines (LM-SARL, LSTM-RL, GAT-DRL, ST2),
behind one class.

`CompiledValueNet(model, flat)` binds one model whose parameters are views into the flat
buffer `flat` (flatten_parameters, in the model's own parameter order); `step` /
`step_rows` write the gradients of MSE(V(s), y) into flat.grad and return the loss, `value`
is V without gradients. Each method's maths lives in its own module (lm_sarl_compiled.py,
lstm_rl_compiled.py, gat_drl_compiled.py, st2_compiled.py); this one checks inputs and
dispatches, and for ST2 in training mode draws the dropout seeds from torch's generator. The paths
are checked against autograd within a tolerance (tests/test_compiled_baselines.py), not bit
for bit.
"""
from __future__ import annotations

import functools

import numpy as np
import torch
from torch import nn

from herdrl.models import gat_drl_compiled, lm_sarl_compiled, lstm_rl_compiled, st2_compiled
from herdrl.models.blas import (
    HAVE_BF16_GEMM,
    HAVE_SGEMM,
    SGEMM_MISSING,
    sgemm_agrees_with_torch,
)
from herdrl.models.common import check_rows
from herdrl.util.cores import check_threads, run_parts

KERNELS = {"lm-sarl": lm_sarl_compiled, "lstm-rl": lstm_rl_compiled,
           "gat-drl": gat_drl_compiled, "st2": st2_compiled}
# where the compiled forward beats torch's, for acting (benchmarks/step_speed.py) and for
# evaluation (benchmarks/eval_speed.py); for LSTM-RL torch's vectorised sigmoid / tanh win
# (evaluating the released multi-robot LSTM-RL took 60 s per 1000 cases compiled, 51 s torch)
FASTER_INFERENCE = ("lm-sarl", "gat-drl", "st2")
# evaluation (load_policy) runs every compiled model through its compiled forward: there it
# wins for LSTM-RL too once its chunks are shared out among threads (released multi-robot
# LSTM-RL on the AMD machine: torch 92, compiled 74 on 1 thread, 45 on 2, s per 1000 cases),
# and near-ties are settled by torch's layers, so the choices are torch's either way
EVALUATION_COMPILED = ("lm-sarl", "gat-drl", "lstm-rl", "st2")
# value() runs a large batch (evaluation: 64 environments x 81 actions) in chunks of about this
# many rows, so that the activations of a chunk stay in the L2 cache (LM-SARL 5H2O, 5184
# samples: ~2x faster than one call)
CHUNK_ROWS = 1024
# ST2's forward runs this many samples per pass (st2_compiled.value's chunk)
ST2_CHUNK = 48


@functools.cache
def _blas_agrees() -> bool:
    """Once per process: sgemm_ called as the compiled code calls it gives torch.mm's product
    (an ILP64 or otherwise different BLAS would not)."""
    return HAVE_SGEMM and sgemm_agrees_with_torch()


def compiled_available(model: nn.Module) -> bool:
    """True if `model` has a compiled step and this torch build's sgemm_ can serve it."""
    if getattr(model, "name", None) not in KERNELS:
        return False
    return _blas_agrees()


def parameter_spans(model: nn.Module) -> dict:
    """name -> (offset, size) of the model's parameters packed in their own order."""
    spans, offset = {}, 0
    for name, p in model.named_parameters():
        spans[name] = (offset, p.numel())
        offset += p.numel()
    return spans


def parameter_order(model: nn.Module) -> list[str]:
    return [name for name, _ in model.named_parameters()]


def _gather(S: np.ndarray, T: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.ascontiguousarray(S[idx, 0]), np.ascontiguousarray(T[idx])


class CompiledValueNet:
    """The compiled step / forward of one LM-SARL, LSTM-RL or GAT-DRL model (see the module
    docstring)."""

    def __init__(self, model: nn.Module, flat: torch.Tensor | None = None,
                 precision: str = "float32", threads: int = 1):
        name = getattr(model, "name", type(model).__name__)
        if name not in KERNELS:
            raise ValueError(f"no compiled step for {name}; it exists for {sorted(KERNELS)}")
        if not HAVE_SGEMM:
            raise ValueError(f"the compiled step cannot run: {SGEMM_MISSING}")
        if not _blas_agrees():
            raise ValueError("the compiled step cannot run: this torch's sgemm_ does not give "
                             "torch.mm's products (another BLAS interface)")
        kernel = KERNELS[name]
        if precision not in kernel.PRECISIONS:
            raise ValueError(f"{name}'s compiled step runs in {' or '.join(kernel.PRECISIONS)}, "
                             f"not {precision!r}")
        if precision == "bfloat16" and not HAVE_BF16_GEMM:
            raise ValueError("bfloat16 products need MKL's gemm_bf16bf16f32_, which this torch "
                             "build does not export")
        self.model, self.kernel, self.precision = model, kernel, precision
        self.threads = check_threads(threads)
        self.frames = getattr(kernel, "FRAMES", 1)  # ST2: (B, 3, N, D) stacks, with dropout
        self.layout = kernel.layout(model, parameter_spans(model), precision)
        self.P = flat.detach().numpy() if flat is not None else None
        self.G = flat.grad.numpy() if flat is not None and flat.grad is not None else None

    def _rows(self, states: torch.Tensor) -> np.ndarray:
        if self.frames > 1:
            d = self.model.input_dim
            if states.dim() != 4 or states.shape[1] != self.frames or states.shape[-1] != d \
                    or states.shape[2] < 1:
                raise ValueError(f"{self.model.name} expects frames of shape (B, {self.frames}, "
                                 f"N, {d}), N >= 1, got {tuple(states.shape)}")
        else:
            check_rows(states, self.model.input_dim, self.model.name)
        if states.dtype != torch.float32:
            raise ValueError(f"{self.model.name} (compiled) expects float32 rows, "
                             f"got {states.dtype}")
        return states.detach().contiguous().numpy()

    def step(self, states: torch.Tensor, targets: torch.Tensor) -> float:
        if self.G is None:
            raise ValueError("CompiledValueNet.step needs a flat buffer with a .grad")
        x = self._rows(states)
        if x.shape[0] == 0:
            raise ValueError("a learning step needs at least one sample")
        if targets.shape != (x.shape[0],) or targets.dtype != torch.float32:
            raise ValueError(f"targets must be float32 of shape ({x.shape[0]},), got "
                             f"{targets.dtype} {tuple(targets.shape)}")
        y = targets.detach().contiguous().numpy()
        if self.frames > 1:
            drop, seeds = self._dropout_seeds()
            return float(self.kernel.step(x, y, self.P, self.G, *self.layout, drop=drop,
                                          seeds=seeds))
        return float(self.kernel.step(x, y, self.P, self.G, *self.layout))

    def _dropout_seeds(self) -> tuple[bool, np.ndarray | None]:
        """ST2 in training mode: its dropout sites' seeds, drawn from torch's generator one by
        one as fast_dropout draws them in the torch model's forward (so the masks, and what
        the generator gives next, are the same)."""
        if not (self.model.training and self.model.embedding_dropout.p > 0):
            return False, None
        seeds = [int(torch.randint(0, 2**63 - 1, (1,)).item())
                 for _ in range(self.kernel.SEEDS)]
        return True, np.array(seeds, np.uint64)

    def step_rows(self, states: torch.Tensor, targets: torch.Tensor, idx: np.ndarray) -> float:
        """step() on states[idx, 0] (ST2: states[idx]), targets[idx] of replay storage
        (C, F, N, D), F = 1 (ST2: 3), and (C,)."""
        if states.dim() != 4 or states.shape[1] != self.frames \
                or targets.shape != states.shape[:1]:
            raise ValueError(f"replay storage must be (C, {self.frames}, N, D) states with (C,) "
                             f"targets, got {tuple(states.shape)} and {tuple(targets.shape)}")
        idx = np.asarray(idx, dtype=np.int64)
        if idx.ndim != 1 or idx.size == 0 or idx.min() < 0 or idx.max() >= len(states):
            raise ValueError(f"minibatch indices must be a non-empty 1-D array in "
                             f"[0, {len(states)})")
        if self.frames > 1:
            x, y = np.ascontiguousarray(states.numpy()[idx]), targets.numpy()[idx]
        else:
            x, y = _gather(states.numpy(), targets.numpy(), idx)
        return self.step(torch.from_numpy(x), torch.from_numpy(y))

    def value(self, states: torch.Tensor, P: np.ndarray | None = None) -> torch.Tensor:
        """V(states) (B,) with the weights P (default: the bound flat buffer).

        The batch runs in fixed chunks (activations stay in cache) whose boundaries depend on
        the batch alone; with `threads` > 1 the chunks are shared out among that many threads
        (the kernels release the GIL). Each chunk is computed as it would be alone, so the
        values are the same bits whatever the thread count."""
        P = self.P if P is None else P
        x = self._rows(states)
        if x.shape[0] == 0:
            return torch.zeros(0)
        out = np.empty(x.shape[0], np.float32)
        if self.frames > 1:  # ST2 chunks itself; its masks are indexed by sample position
            drop, seeds = self._dropout_seeds()
            step = ST2_CHUNK * max(1, -(-x.shape[0] // (ST2_CHUNK * self.threads)))

            def part(i):
                out[i:i + step] = self.kernel.value(x[i:i + step], P, *self.layout, drop=drop,
                                                    seeds=seeds, chunk=ST2_CHUNK, sample0=i)
        else:
            step = max(1, CHUNK_ROWS // max(1, x.shape[1]))

            def part(i):
                out[i:i + step] = self.kernel.value(x[i:i + step], P, *self.layout)
        run_parts(part, range(0, x.shape[0], step), self.threads)
        return torch.from_numpy(out)

    def value_with_history(self, history: torch.Tensor, lookahead: torch.Tensor,
                           P: np.ndarray | None = None) -> torch.Tensor:
        """ST2 without dropout: V (E, A) of the stacks [history[e], lookahead[e, a]], history
        (E, 2, N, D) and lookahead (E, A, N, D), each environment's history frames encoded
        once (st2_compiled.value_shared: their spatial tokens and the temporal block's q, k, v
        of those tokens). Chunks and threads as in value()."""
        if self.frames == 1:
            raise ValueError(f"{self.model.name} takes no frame history")
        if self.model.training and self.model.embedding_dropout.p > 0:
            raise ValueError("value_with_history computes V without dropout: each candidate "
                             "would need its own masks (call model.eval())")
        d = self.model.input_dim
        if history.dim() != 4 or history.shape[1] != self.frames - 1 or lookahead.dim() != 4 \
                or history.shape[0] != lookahead.shape[0] \
                or history.shape[2] != lookahead.shape[2] or history.shape[2] < 1 \
                or history.shape[3] != d or lookahead.shape[3] != d:
            raise ValueError(f"{self.model.name} expects history (E, {self.frames - 1}, N, {d}) "
                             f"and lookahead (E, A, N, {d}) frames, got {tuple(history.shape)} "
                             f"and {tuple(lookahead.shape)}")
        if history.dtype != torch.float32 or lookahead.dtype != torch.float32:
            raise ValueError(f"{self.model.name} (compiled) expects float32 rows, got "
                             f"{history.dtype} and {lookahead.dtype}")
        P = self.P if P is None else P
        num_env, num_act = lookahead.shape[:2]
        if num_env * num_act == 0:
            return torch.zeros(num_env, num_act)
        shared = self.kernel.history_tokens(history.detach().contiguous().numpy(), P,
                                            *self.layout)
        L = lookahead.detach().reshape(num_env * num_act, *lookahead.shape[2:]).contiguous().numpy()
        env_of = np.repeat(np.arange(num_env, dtype=np.int64), num_act)
        out = np.empty(L.shape[0], np.float32)
        step = ST2_CHUNK * max(1, -(-L.shape[0] // (ST2_CHUNK * self.threads)))

        def part(i):
            j = min(L.shape[0], i + step)
            out[i:j] = self.kernel.value_shared(shared, L, env_of, P, *self.layout,
                                                chunk=ST2_CHUNK, start=i, stop=j)
        run_parts(part, range(0, L.shape[0], step), self.threads)
        return torch.from_numpy(out).reshape(num_env, num_act)


def use_compiled_inference(model: nn.Module, precision: str = "float32",
                           methods=FASTER_INFERENCE, threads: int = 1) -> bool:
    """Let `model` compute V without gradients through the compiled forward if it is one of
    `methods` (default FASTER_INFERENCE: where that beats torch's forward, for the trainer's
    acting and for evaluation's 64 environments x 81 actions alike), with its products in
    `precision`, its chunks shared out among `threads` threads (the same values whatever
    the count); returns whether it does. The trainer (one thread) and load_policy
    (evaluation, float32, near-ties settled by torch's layers) call it."""
    threads = check_threads(threads)
    if not (compiled_available(model) and model.name in methods):
        return False
    model.__dict__.pop("_compiled_net", None)
    model.__dict__["_compiled_precision"] = precision
    model.__dict__["_compiled_threads"] = threads
    model.compiled_inference = True
    return True


def _packed(model: nn.Module) -> tuple[CompiledValueNet, np.ndarray]:
    """The model's CompiledValueNet (made once, in the precision and threads
    use_compiled_inference set) and its current weights packed into the flat layout on this
    call (so no copy can go stale)."""
    net = model.__dict__.get("_compiled_net")
    if net is None:
        net = model.__dict__["_compiled_net"] = CompiledValueNet(
            model, precision=model.__dict__.get("_compiled_precision", "float32"),
            threads=model.__dict__.get("_compiled_threads", 1))
    return net, torch.cat([p.detach().reshape(-1) for p in model.parameters()]).numpy()


def packed_value(model: nn.Module, states: torch.Tensor) -> torch.Tensor:
    """V(states) through the model's compiled forward with its current weights."""
    net, flat = _packed(model)
    return net.value(states, flat)


def packed_value_with_history(model: nn.Module, history: torch.Tensor,
                              lookahead: torch.Tensor) -> torch.Tensor:
    """ST2's CompiledValueNet.value_with_history with the model's current weights."""
    net, flat = _packed(model)
    return net.value_with_history(history, lookahead, flat)
