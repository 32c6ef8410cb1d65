"""GraphConv on the fixed HeR/HoR graphs as a few dense matmuls, and the shared value network.

PyG's GraphConv for one edge type e, at destination node i:
    out_i = W_rel^e · Σ_{j -> i in e} x_j + b^e + W_root^e · x_i
and to_hetero(..., aggr='sum') sums this over all edge types that end at i's node type.

Group the nodes into contiguous blocks g (robot; humans; other robots). In every graph the
authors build, an edge type links a block pair (g <- g') either not at all, completely (J),
or, within one block, completely without self loops (J - I). With S_g = Σ_{j in g} x_j the
layer is then, for node i in block g,
    out_i = Σ_g' R_gg' · S_g' + c_g + D_g · x_i
    R_gg' = Σ_{e: J or J-I on (g, g')} W_rel^e,   c_g = Σ_{e ends at type(g)} b^e,
    D_g   = Σ_{e ends at type(g)} W_root^e - Σ_{e: J-I on (g, g)} W_rel^e,
and for a one-node block (the robot) S_g = x_i, so D_g moves into R_gg. One matmul gives
every block's context term from the concatenated block sums [S_robot, S_humans, S_others];
one more per multi-node block adds its self term. The maths is GraphConv's (only the
summation order differs) and the parameters stay GraphConv's: stacked per edge type,
rel_weight (E, out, in), rel_bias (E, out), root_weight (E, out, in). The selection
coefficients are computed once per block layout from the dense adjacency of herdrl.models.graphs.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from herdrl.models import relational_fused, relational_kernel
from herdrl.models.common import SELF_DIM, check_rows, mlp
from herdrl.models.graphs import DenseGraph


class BlockPlan(NamedTuple):
    """Constant coefficients for one graph and block layout (G blocks, E edge types).

    context: (G·G, 2E), row g·G + g' selects the [W_rel; W_root] terms of R_gg'.
    self_term: (G, 2E), the terms of D_g (used for multi-node blocks only).
    bias: (G, E), the terms of c_g. sizes: nodes per block.
    """

    context: torch.Tensor
    self_term: torch.Tensor
    bias: torch.Tensor
    sizes: tuple[int, ...]


def block_plan(graph: DenseGraph, sizes: tuple[int, ...],
               device: torch.device | str | None = None) -> BlockPlan:
    """Coefficients of `graph` for contiguous node blocks of the given sizes (robot first)."""
    if sum(sizes) != graph.num_nodes or min(sizes) < 1:
        raise ValueError(f"block sizes {sizes} do not partition {graph.num_nodes} nodes")
    starts = np.cumsum((0,) + tuple(sizes))
    blocks = [slice(starts[g], starts[g + 1]) for g in range(len(sizes))]
    block_type = [int(graph.node_type[b.start]) for b in blocks]
    if any((graph.node_type[b] != t).any() for b, t in zip(blocks, block_type)):
        raise ValueError("every node block must hold a single node type")
    num_g, num_e = len(sizes), len(graph.edge_names)
    rel = np.zeros((num_g, num_g, num_e), np.float32)  # R_gg' coefficients of W_rel^e
    self_rel = np.zeros((num_g, num_e), np.float32)  # D_g coefficients of W_rel^e
    ends = (graph.dst_type[None, :] == np.array(block_type)[:, None]).astype(np.float32)
    for e in range(num_e):
        for g, bg in enumerate(blocks):
            for h, bh in enumerate(blocks):
                a = graph.adjacency[e][bg, bh]
                if not a.any():
                    continue
                if a.all():
                    rel[g, h, e] = 1.0
                elif g == h and (a == 1 - np.eye(len(a), dtype=a.dtype)).all():
                    rel[g, h, e] = 1.0
                    self_rel[g, e] = -1.0
                else:
                    raise ValueError(f"edge type {graph.edge_names[e]} links blocks {g} <- {h} "
                                     "neither completely nor completely-without-self-loops")
    context = np.concatenate([rel, np.zeros_like(rel)], axis=2)  # (G, G, 2E)
    self_term = np.concatenate([self_rel, ends], axis=1)  # (G, 2E)
    for g, size in enumerate(sizes):
        if size == 1:  # S_g = x_i: the self term joins the context term
            context[g, g] += self_term[g]
    def as_t(a):
        return torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float32, device=device)

    return BlockPlan(as_t(context.reshape(num_g * num_g, -1)), as_t(self_term), as_t(ends),
                     tuple(int(s) for s in sizes))


class DenseRelationalConv(nn.Module):
    """One (hetero) GraphConv layer on a fixed complete-block graph, E edge types stacked.

    forward(blocks, plan, robot_only=False): blocks = per-block node features
    [(B, n_g, in)], robot first; returns [(B, n_g, out)] per block, or (B, out) for the robot
    (block 0, which must be a single node) when robot_only. No activation.
    """

    def __init__(self, in_dim: int, out_dim: int, num_edge_types: int):
        super().__init__()
        self.in_dim, self.out_dim = in_dim, out_dim
        self.rel_weight = nn.Parameter(torch.empty(num_edge_types, out_dim, in_dim))
        self.rel_bias = nn.Parameter(torch.empty(num_edge_types, out_dim))
        self.root_weight = nn.Parameter(torch.empty(num_edge_types, out_dim, in_dim))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Per edge type, the init of torch / PyG Linear (kaiming uniform, a = sqrt(5))."""
        bound = 1.0 / math.sqrt(self.in_dim)
        with torch.no_grad():
            for e in range(self.rel_weight.shape[0]):
                nn.init.kaiming_uniform_(self.rel_weight[e], a=math.sqrt(5))
                nn.init.kaiming_uniform_(self.root_weight[e], a=math.sqrt(5))
            nn.init.uniform_(self.rel_bias, -bound, bound)

    def forward(self, blocks: list[torch.Tensor], plan: BlockPlan,
                robot_only: bool = False) -> list[torch.Tensor] | torch.Tensor:
        num_g, (o, i) = len(plan.sizes), self.rel_weight.shape[1:]
        weights = torch.cat([self.rel_weight, self.root_weight]).view(-1, o * i)  # (2E, o·i)
        sums = torch.cat([x[:, 0] if x.shape[1] == 1 else x.sum(dim=1) for x in blocks], dim=1)
        if robot_only:
            if plan.sizes[0] != 1:
                raise ValueError("robot_only needs the robot alone in block 0")
            r = (plan.context[:num_g] @ weights).view(num_g, o, i).transpose(0, 1)
            return F.linear(sums, r.reshape(o, num_g * i), plan.bias[0] @ self.rel_bias)
        r = (plan.context @ weights).view(num_g, num_g, o, i).transpose(1, 2)
        context = F.linear(sums, r.reshape(num_g * o, num_g * i),
                           (plan.bias @ self.rel_bias).view(-1))  # (B, G·out)
        d = (plan.self_term @ weights).view(num_g, o, i)
        out = []
        for g, x in enumerate(blocks):
            c = context[:, g * o:(g + 1) * o].unsqueeze(1)
            out.append(c if x.shape[1] == 1 else F.linear(x, d[g]) + c)
        return out


class RelationalValueNet(nn.Module):
    """Embeddings -> two GraphConv layers (ReLU after each) -> value head, on the robot node.

    Shared body of HeR-DRL and HoR-DRL (reference §9.1-§9.3). Subclasses say which graph to use.
    single: x_r = w_r(s), x_k = w_h(a_k) for every row (all rows are humans).
    multi:  x_r = w_r(s), x_k = w_h(a_k) for rows k < H, x_k = w_o(a_k) for rows k >= H
            (a positional split: rows must be H humans, then O other robots).
    Then h = ReLU(conv1(X)) for all nodes, h_r = ReLU(conv2(h))[robot], V = value_net(h_r).
    forward(states: (B, N, D)) -> (B,).
    """

    name = "relational"

    def __init__(self, variant: str, humans: int, other_robots: int, num_edge_types: int,
                 category: bool = True, embed_dims=(64, 32), conv_dim: int = 32,
                 planning_dims=(150, 100, 100, 1)):
        super().__init__()
        self.variant, self.humans, self.other_robots = variant, humans, other_robots
        agent_dim = 8 if (variant == "multi" and category) else 7
        self.input_dim = SELF_DIM + agent_dim
        x_dim = embed_dims[-1]
        self.w_r = mlp(SELF_DIM, list(embed_dims), last_relu=True)
        self.w_h = mlp(agent_dim, list(embed_dims), last_relu=True)
        if variant == "multi":
            self.w_o = mlp(agent_dim, list(embed_dims), last_relu=True)
        self.conv1 = DenseRelationalConv(x_dim, conv_dim, num_edge_types)
        self.conv2 = DenseRelationalConv(conv_dim, conv_dim, num_edge_types)
        self.value_net = mlp(conv_dim, list(planning_dims))
        self._plans: dict = {}

    def graph(self, humans: int) -> DenseGraph:
        """The dense graph for `humans` human rows (and self.other_robots other robots)."""
        raise NotImplementedError

    def plan(self, humans: int, device: torch.device) -> BlockPlan:
        """Block coefficients for [robot, humans, other robots], cached per (humans, device)."""
        key = (humans, str(device))
        if key not in self._plans:
            sizes = (1, humans) + ((self.other_robots,) if self.other_robots else ())
            self._plans[key] = block_plan(self.graph(humans), sizes, device)
        return self._plans[key]

    def node_blocks(self, states: torch.Tensor) -> list[torch.Tensor]:
        """(B, N, D) rows -> embedded node blocks [(B, 1, F) robot, (B, H, F), (B, O, F)]."""
        agents = states[:, :, SELF_DIM:]
        blocks = [self.w_r(states[:, :1, :SELF_DIM])]
        if self.variant == "multi":
            blocks += [self.w_h(agents[:, :self.humans]), self.w_o(agents[:, self.humans:])]
        else:
            blocks.append(self.w_h(agents))
        return blocks

    def robot_feature(self, states: torch.Tensor) -> torch.Tensor:
        """(B, N, D) -> (B, conv_dim): the robot node after both graph layers."""
        multi = self.variant == "multi"
        _, n = check_rows(states, self.input_dim, self.name,
                          self.humans + self.other_robots if multi else None)
        plan = self.plan(self.humans if multi else n, states.device)
        hidden = [F.relu(h) for h in self.conv1(self.node_blocks(states), plan)]
        return F.relu(self.conv2(hidden, plan, robot_only=True))

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        """The same maths as value_net(robot_feature(states)), as few 2-D matmuls: torch ops
        when gradients are on, else one compiled call (relational_fused, bitwise the same V)."""
        if not torch.is_grad_enabled() and relational_fused.fused_available():
            return relational_fused.inference_value(self, states)
        return relational_kernel.RelationalKernel(self).forward(states)
