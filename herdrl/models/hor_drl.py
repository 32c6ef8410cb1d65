"""HoR-DRL: homogeneous relational value network (reference §9.3).

Same embeddings, layers and head as HeR-DRL, but one GraphConv (shared by all node pairs) on
the complete directed graph without self loops over the robot and all agents.
"""
from __future__ import annotations

from herdrl.models.graph_conv import RelationalValueNet
from herdrl.models.graphs import DenseGraph, complete_graph


class HoRDRL(RelationalValueNet):
    """HoR-DRL value network. forward(states: (B, N, D)) -> (B,).

    multi: rows = `humans` humans then `other_robots` other robots, embedded by w_h and w_o
    (positional split), D = 14 (13 with `category=False`). single: all rows humans, any N.
    Parameters conv{1,2}.{rel_weight, rel_bias, root_weight} have a leading edge-type axis of 1.
    """

    name = "hor-drl"

    def __init__(self, variant: str = "multi", humans: int = 5, other_robots: int = 2,
                 category: bool = True):
        super().__init__(variant, humans, other_robots if variant == "multi" else 0, 1,
                         category=category)

    def graph(self, humans: int) -> DenseGraph:
        return complete_graph(1 + humans + self.other_robots)
