"""HeR-DRL: heterogeneous relational value network (reference §9.1 multi, §9.2 single).

Node types: center robot, human, other robot (multi only). Edge types per `herdrl.models.graphs`:
multi has up to 8 (HCRI, CRORI, HORI both ways; HHI; ORORI), single has 3 (HCRI both ways,
HHI). Each edge type has its own GraphConv; messages arriving at a node are summed over edge
types, then ReLU. Two such layers (32 -> 32); V = mlp(32, [150, 100, 100, 1])(robot node).
"""
from __future__ import annotations

from herdrl.models.graph_conv import RelationalValueNet
from herdrl.models.graphs import DenseGraph, EdgeType, her_edge_types, hetero_graph


class HeRDRL(RelationalValueNet):
    """HeR-DRL value network. forward(states: (B, N, D)) -> (B,).

    variant 'multi': rows = `humans` humans then `other_robots` other robots (N fixed),
    D = 14, or 13 without the category flag (`category=False`, the *nocate* ablation).
    variant 'single': every row is a human, D = 13, any N (the graph follows N).
    Parameters conv{1,2}.{rel_weight, rel_bias, root_weight} stack the edge types in the order
    of `self.edge_types`.
    """

    name = "her-drl"

    def __init__(self, variant: str = "multi", humans: int = 5, other_robots: int = 2,
                 category: bool = True):
        edges = her_edge_types(variant, humans, other_robots)
        super().__init__(variant, humans, other_robots if variant == "multi" else 0, len(edges),
                         category=category)
        self.edge_types: tuple[EdgeType, ...] = edges

    def graph(self, humans: int) -> DenseGraph:
        return hetero_graph(self.edge_types, humans, self.other_robots)
