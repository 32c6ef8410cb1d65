"""RelationalValueNet (HeR-DRL, HoR-DRL) as 2-D matmuls, with its backward pass written out.

`RelationalValueNet.forward` is `RelationalKernel(model).forward(x)`; training
(`herdrl.learn.updates.KernelUpdate`) uses `forward(x, keep=True)` then `backward`, which writes every
parameter's gradient without autograd.

Why: at the training batch size (100 samples x 8 nodes) autograd's per-op bookkeeping, not the
arithmetic, was most of an update (2.8 ms, of which matmuls 16 %). The maths is the layer form of
`graph_conv.py` (tested against PyG there); only the bookkeeping differs:

  embeddings   x_g = mlp_g(rows of block g)            (B * n_g, F), ReLU after the last layer
  layer 1      ctx = [x_robot, sum x_humans, sum x_others] @ R1^T + c1         (B, G * o)
               out_g = ctx_g (one-node block)  or  x_g @ D_g^T + ctx_g  (per node), h_g = ReLU
  layer 2      h2 = ReLU([h_robot, sum h_humans, sum h_others] @ R2^T + c2)     robot only
  head         V = value_net(h2)

with R, D, c the per-block sums of the GraphConv weights that `graph_conv.block_plan` describes.
The backward pass is the chain rule through exactly these steps (tests/test_models.py compares
every gradient with autograd's).
"""
from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from herdrl.models.common import SELF_DIM, check_rows

_threshold_backward = torch.ops.aten.threshold_backward


class _Layer(NamedTuple):
    """One Linear: weight (out, in), its transpose view, bias, and where their gradients go."""

    w: torch.Tensor
    wt: torch.Tensor
    b: torch.Tensor
    gw: torch.Tensor | None
    gb: torch.Tensor | None


class _Conv(NamedTuple):
    """One DenseRelationalConv: rel_weight / root_weight stacked as (2E, out * in), rel_bias."""

    stacked: torch.Tensor | None  # a view when the two are adjacent in memory, else None
    rel_weight: torch.Tensor
    root_weight: torch.Tensor
    rel_bias: torch.Tensor
    g_stacked: torch.Tensor | None
    g_rel_bias: torch.Tensor | None

    def weights(self) -> torch.Tensor:
        if self.stacked is not None:
            return self.stacked
        e, o, i = self.rel_weight.shape
        return torch.cat([self.rel_weight, self.root_weight]).view(2 * e, o * i)


class _Plan(NamedTuple):
    sizes: tuple[int, ...]
    context: torch.Tensor  # (G * G, 2E)
    context_t: torch.Tensor
    robot_context: torch.Tensor  # (G, 2E): the rows of the robot's block
    robot_context_t: torch.Tensor
    self_term: torch.Tensor  # (G, 2E)
    multi_node: list[int]  # blocks with more than one node (those use self_term)
    self_term_multi_t: torch.Tensor  # (2E, len(multi_node))
    bias: torch.Tensor  # (G, E)
    bias_t: torch.Tensor
    robot_bias: torch.Tensor  # (E,)
    robot_bias_col: torch.Tensor  # (E, 1)


class RelationalKernel:
    """forward / backward of one RelationalValueNet with its tensors looked up once.

    grads: name -> tensor shaped like that parameter, where `backward` writes dL/dp (required
    for backward only). stacked: conv name -> ((2E, out * in) weight view, its gradient view)
    when rel_weight and root_weight lie next to each other (herdrl.learn.updates lays them out so).
    """

    def __init__(self, model, grads: dict | None = None, stacked: dict | None = None):
        self.model = model
        self.multi = model.variant == "multi"
        grads, stacked = grads or {}, stacked or {}
        self.mlps = [self._layers(getattr(model, n), n, grads)
                     for n in (("w_r", "w_h", "w_o") if self.multi else ("w_r", "w_h"))]
        self.head = self._layers(model.value_net, "value_net", grads)
        self.convs = []
        for name in ("conv1", "conv2"):
            conv = getattr(model, name)
            view, g_view = stacked.get(name, (None, None))
            self.convs.append(_Conv(view, conv.rel_weight, conv.root_weight, conv.rel_bias,
                                    g_view, grads.get(f"{name}.rel_bias")))
        self._plans: dict = {}

    @staticmethod
    def _layers(seq: nn.Sequential, prefix: str, grads: dict) -> list[_Layer]:
        return [_Layer(m.weight, m.weight.t(), m.bias, grads.get(f"{prefix}.{k}.weight"),
                       grads.get(f"{prefix}.{k}.bias"))
                for k, m in enumerate(seq) if isinstance(m, nn.Linear)]

    def plan(self, humans: int, device) -> _Plan:
        key = (humans, device)
        if key not in self._plans:
            p = self.model.plan(humans, device)
            g = len(p.sizes)
            multi_node = [k for k in range(g) if p.sizes[k] > 1]
            self._plans[key] = _Plan(
                p.sizes, p.context, p.context.t().contiguous(), p.context[:g],
                p.context[:g].t().contiguous(), p.self_term, multi_node,
                p.self_term[multi_node].t().contiguous(), p.bias, p.bias.t().contiguous(),
                p.bias[0], p.bias[0][:, None].contiguous())
        return self._plans[key]

    # ------------------------------------------------------------------ forward
    @staticmethod
    def _mlp_forward(layers: list[_Layer], x: torch.Tensor, relu_last: bool):
        """[input, output of each layer (after its ReLU, if it has one)]."""
        outs = [x]
        last = len(layers) - 1
        for k, lay in enumerate(layers):
            x = torch.addmm(lay.b, x, lay.wt)
            if relu_last or k < last:
                x = x.relu_()
            outs.append(x)
        return outs

    def forward(self, x: torch.Tensor, keep: bool = False):
        """V(x) for rows x (B, N, D) -> (B,); with keep=True returns (V, saved) for backward."""
        model = self.model
        b, n = check_rows(x, model.input_dim, model.name,
                          model.humans + model.other_robots if self.multi else None)
        plan = self.plan(model.humans if self.multi else n, x.device)
        sizes = plan.sizes
        num_g = len(sizes)
        # node-major blocks: row k * B + j is node k of sample j, so sums and broadcasts over
        # a block's nodes are contiguous slab operations
        inputs, start = [x[:, 0, :SELF_DIM]], 0
        for g in range(1, num_g):
            inputs.append(x[:, start:start + sizes[g], SELF_DIM:].transpose(0, 1).reshape(
                sizes[g] * b, x.shape[-1] - SELF_DIM))
            start += sizes[g]
        emb_acts = [self._mlp_forward(m, inp, True) for m, inp in zip(self.mlps, inputs)]
        emb = [a[-1] for a in emb_acts]  # (n_g * B, F)

        c1, c2 = self.convs
        _, o, i = c1.rel_weight.shape
        w1 = c1.weights()
        r1t = (plan.context @ w1).view(num_g, num_g, o, i).permute(1, 3, 0, 2).reshape(
            num_g * i, num_g * o)
        d1 = plan.self_term @ w1  # (G, o * i), used by multi-node blocks
        sums1 = torch.cat([emb[g] if sizes[g] == 1 else emb[g].view(sizes[g], b, i).sum(0)
                           for g in range(num_g)], dim=1)
        ctx = torch.addmm((plan.bias @ c1.rel_bias).view(-1), sums1, r1t)  # (B, G * o)
        hidden = []  # (n_g * B, o) after the ReLU
        for g in range(num_g):
            c = ctx[:, g * o:(g + 1) * o]
            if sizes[g] == 1:
                hidden.append(c.relu())
            else:
                h = torch.mm(emb[g], d1[g].view(o, i).t()).view(sizes[g], b, o).add_(c)
                hidden.append(h.relu_().view(sizes[g] * b, o))

        o2, i2 = c2.rel_weight.shape[1:]
        r2t = (plan.robot_context @ c2.weights()).view(num_g, o2, i2).permute(0, 2, 1).reshape(
            num_g * i2, o2)
        sums2 = torch.cat([hidden[g] if sizes[g] == 1 else hidden[g].view(sizes[g], b, i2).sum(0)
                           for g in range(num_g)], dim=1)
        robot = torch.addmm(plan.robot_bias @ c2.rel_bias, sums2, r2t).relu_()  # (B, o2)
        head = self._mlp_forward(self.head, robot, False)
        value = head[-1].view(b)
        if not keep:
            return value
        return value, (plan, b, emb_acts, r1t, d1, sums1, hidden, r2t, sums2, head)

    # ------------------------------------------------------------------ backward
    @staticmethod
    def _mlp_backward(layers: list[_Layer], outs, dy: torch.Tensor, relu_last: bool,
                      need_input_grad: bool):
        """Weight and bias gradients of an _mlp_forward; returns the input's gradient."""
        last = len(layers) - 1
        for k in range(last, -1, -1):
            lay = layers[k]
            if relu_last or k < last:
                dy = _threshold_backward(dy, outs[k + 1], 0)
            torch.mm(dy.t(), outs[k], out=lay.gw)
            torch.sum(dy, 0, out=lay.gb)
            if k == 0 and not need_input_grad:
                return None
            dy = torch.mm(dy, lay.w)
        return dy

    def backward(self, saved, dvalue: torch.Tensor) -> None:
        """Write dL/dp of every parameter into the `grads` given at construction, from
        dvalue = dL/dV (B,) and the `saved` of forward(keep=True)."""
        plan, b, emb_acts, r1t, d1, sums1, hidden, r2t, sums2, head = saved
        sizes = plan.sizes
        num_g = len(sizes)
        c1, c2 = self.convs
        if c1.g_stacked is None or c2.g_stacked is None:
            raise ValueError("RelationalKernel.backward needs `grads` and `stacked` gradient "
                             "views (see herdrl.learn.updates.KernelUpdate)")
        _, o, i = c1.rel_weight.shape
        _, o2, i2 = c2.rel_weight.shape

        # head, then layer 2 (robot node only)
        d_robot = self._mlp_backward(self.head, head, dvalue.view(b, 1), False, True)
        d_robot = _threshold_backward(d_robot, head[0], 0)  # through layer 2's ReLU
        g_r2 = torch.mm(sums2.t(), d_robot).view(num_g, i2, o2).permute(0, 2, 1).reshape(
            num_g, o2 * i2)
        torch.mm(plan.robot_context_t, g_r2, out=c2.g_stacked)
        torch.mul(plan.robot_bias_col, d_robot.sum(0), out=c2.g_rel_bias)
        d_sums2 = torch.mm(d_robot, r2t.t())  # (B, G * i2)

        # layer 1: every node gets its block's share of d_sums2, through the ReLU
        d_out = []
        for g in range(num_g):
            d = d_sums2[:, g * i2:(g + 1) * i2]
            if sizes[g] > 1:
                d = d.expand(sizes[g], b, i2)
            d_out.append(_threshold_backward(d, hidden[g].view(d.shape), 0).view(sizes[g] * b, o))
        d_ctx = torch.cat([d_out[g] if sizes[g] == 1 else d_out[g].view(sizes[g], b, o).sum(0)
                           for g in range(num_g)], dim=1)  # (B, G * o)
        g_r1 = torch.mm(sums1.t(), d_ctx).view(num_g, i, num_g, o).permute(2, 0, 3, 1).reshape(
            num_g * num_g, o * i)
        g_w1 = torch.mm(plan.context_t, g_r1, out=c1.g_stacked)
        if plan.multi_node:
            g_d1 = torch.stack([torch.mm(d_out[g].t(), emb_acts[g][-1]).view(o * i)
                                for g in plan.multi_node])
            g_w1.addmm_(plan.self_term_multi_t, g_d1)
        torch.mm(plan.bias_t, d_ctx.sum(0).view(num_g, o), out=c1.g_rel_bias)
        d_sums1 = torch.mm(d_ctx, r1t.t())  # (B, G * i)

        # embeddings
        for g in range(num_g):
            d = d_sums1[:, g * i:(g + 1) * i]
            if sizes[g] > 1:
                d = torch.mm(d_out[g], d1[g].view(o, i)).view(sizes[g], b, i).add_(d).view(
                    sizes[g] * b, i)
            self._mlp_backward(self.mlps[g], emb_acts[g], d, True, False)
