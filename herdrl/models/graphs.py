"""Fixed-topology interaction graphs of HeR-DRL and HoR-DRL, as dense arrays (numpy only).

Nodes are ordered like the network input: node 0 = the controlled (center) robot, nodes
1..H = the humans, nodes H+1..H+O = the other robots.

The paper names five relation classes; the authors' code turns them into directed edge types
(`src__relation__dst`, the names of their checkpoint keys), each with its own GraphConv:

    HCRI  human <-> center robot         robot__sence__human, human__sence__robot
    CRORI center robot <-> other robot   other_robot__sence__robot, robot__sence__other_robot
    HORI  human <-> other robot          other_robot__sence__human, human__sence__other_robot
    HHI   human -> human (i != j)        human__affect__human
    ORORI other robot -> other robot     other_robot__affect__other_robot

The cross-type relations are complete bipartite; HHI and ORORI link all ordered pairs i != j.
There are no self loops (a node's own feature enters through GraphConv's root weight).
HoR-DRL instead uses one complete directed graph without self loops over all 1+H+O nodes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ROBOT, HUMAN, OTHER_ROBOT = "robot", "human", "other_robot"
NODE_TYPES: tuple[str, ...] = (ROBOT, HUMAN, OTHER_ROBOT)
RELATIONS: tuple[str, ...] = ("HCRI", "CRORI", "HORI", "HHI", "ORORI")


@dataclass(frozen=True)
class EdgeType:
    """A directed edge type: messages flow from `src` nodes to `dst` nodes."""

    src: str
    relation: str  # the authors' middle word: "sence" (cross-type) or "affect" (same type)
    dst: str
    paper_relation: str  # one of RELATIONS

    @property
    def name(self) -> str:
        """The authors' key, e.g. 'robot__sence__human'."""
        return f"{self.src}__{self.relation}__{self.dst}"

    @property
    def triple(self) -> tuple[str, str, str]:
        """PyG's (src, relation, dst) edge-type tuple."""
        return (self.src, self.relation, self.dst)


# The 8 directed edge types of the multi-robot HeR-DRL, in the authors' construction order.
EDGE_TYPES: tuple[EdgeType, ...] = (
    EdgeType(ROBOT, "sence", HUMAN, "HCRI"),
    EdgeType(HUMAN, "sence", ROBOT, "HCRI"),
    EdgeType(OTHER_ROBOT, "sence", ROBOT, "CRORI"),
    EdgeType(ROBOT, "sence", OTHER_ROBOT, "CRORI"),
    EdgeType(OTHER_ROBOT, "sence", HUMAN, "HORI"),
    EdgeType(HUMAN, "sence", OTHER_ROBOT, "HORI"),
    EdgeType(HUMAN, "affect", HUMAN, "HHI"),
    EdgeType(OTHER_ROBOT, "affect", OTHER_ROBOT, "ORORI"),
)
EDGE_TYPE_BY_NAME: dict[str, EdgeType] = {e.name: e for e in EDGE_TYPES}


def her_edge_types(variant: str, humans: int, other_robots: int) -> tuple[EdgeType, ...]:
    """The edge types the authors' HeR-DRL builds (hence the GraphConvs its checkpoint holds).

    single: robot and human node types only; HCRI both ways and HHI, always (reference §9.2).
    multi: all six cross-type edge types; HHI only if humans > 1, ORORI only if other_robots > 1
    (reference §9.1). An edge type with no edges still has its GraphConv (root and bias terms act).
    """
    if variant == "single":
        return tuple(e for e in EDGE_TYPES if OTHER_ROBOT not in (e.src, e.dst))
    if variant == "multi":
        keep = []
        for e in EDGE_TYPES:
            if e.paper_relation == "HHI" and humans <= 1:
                continue
            if e.paper_relation == "ORORI" and other_robots <= 1:
                continue
            keep.append(e)
        return tuple(keep)
    raise ValueError(f"unknown variant {variant!r}; expected 'single' or 'multi'")


def node_types(humans: int, other_robots: int) -> tuple[str, ...]:
    """Type of every node in input order: robot, humans, other robots. Length 1+H+O."""
    return (ROBOT,) + (HUMAN,) * humans + (OTHER_ROBOT,) * other_robots


def type_slices(humans: int, other_robots: int) -> dict[str, slice]:
    """Node-index range of each node type."""
    return {ROBOT: slice(0, 1), HUMAN: slice(1, 1 + humans),
            OTHER_ROBOT: slice(1 + humans, 1 + humans + other_robots)}


def edge_index(edge: EdgeType, humans: int, other_robots: int) -> np.ndarray:
    """(2, M) int64 [src; dst] indices *local to each node type*, in the authors' order
    (PyG's HeteroData convention). Same-type edge types skip i == j."""
    count = {ROBOT: 1, HUMAN: humans, OTHER_ROBOT: other_robots}
    pairs = [(i, j) for i in range(count[edge.src]) for j in range(count[edge.dst])
             if edge.src != edge.dst or i != j]
    return np.array(pairs, dtype=np.int64).reshape(-1, 2).T.copy()


def adjacency(edge: EdgeType, humans: int, other_robots: int) -> np.ndarray:
    """(n, n) float32 global adjacency with A[i, j] = 1 iff there is an edge j -> i, n = 1+H+O."""
    n = 1 + humans + other_robots
    sl = type_slices(humans, other_robots)
    a = np.zeros((n, n), dtype=np.float32)
    src, dst = edge_index(edge, humans, other_robots)
    a[dst + sl[edge.dst].start, src + sl[edge.src].start] = 1.0
    return a


@dataclass(frozen=True)
class DenseGraph:
    """A fixed graph in dense form, for `herdrl.models.graph_conv.DenseRelationalConv`.

    node_type: (n,) int, index into `type_names` of each node.
    dst_type: (E,) int, index into `type_names` of each edge type's destination.
    adjacency: (E, n, n) float32, adjacency[e, i, j] = 1 iff edge j -> i of edge type e.
    """

    type_names: tuple[str, ...]
    edge_names: tuple[str, ...]
    node_type: np.ndarray
    dst_type: np.ndarray
    adjacency: np.ndarray

    @property
    def num_nodes(self) -> int:
        return int(self.node_type.shape[0])


def hetero_graph(edges: tuple[EdgeType, ...], humans: int, other_robots: int) -> DenseGraph:
    """HeR-DRL's heterogeneous graph for the given edge types and agent counts."""
    types = node_types(humans, other_robots)
    return DenseGraph(
        type_names=NODE_TYPES,
        edge_names=tuple(e.name for e in edges),
        node_type=np.array([NODE_TYPES.index(t) for t in types], dtype=np.int64),
        dst_type=np.array([NODE_TYPES.index(e.dst) for e in edges], dtype=np.int64),
        adjacency=np.stack([adjacency(e, humans, other_robots) for e in edges]).astype(np.float32),
    )


def complete_graph(num_nodes: int) -> DenseGraph:
    """HoR-DRL's homogeneous graph: all ordered pairs i != j (n(n-1) edges), one node type."""
    adj = np.ones((num_nodes, num_nodes), dtype=np.float32) - np.eye(num_nodes, dtype=np.float32)
    return DenseGraph(type_names=("agent",), edge_names=("agent__interacts__agent",),
                      node_type=np.zeros(num_nodes, dtype=np.int64),
                      dst_type=np.zeros(1, dtype=np.int64), adjacency=adj[None])


def complete_edge_index(num_nodes: int) -> np.ndarray:
    """(2, n(n-1)) [src; dst] of the complete graph without self loops (the authors' order)."""
    pairs = [(i, j) for i in range(num_nodes) for j in range(num_nodes) if i != j]
    return np.array(pairs, dtype=np.int64).reshape(-1, 2).T.copy()
