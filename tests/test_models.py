"""Value networks: shapes, parameter counts, dense GNN layers vs PyTorch Geometric, references."""
from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from herdrl.models import (
    METHODS,
    MULTI_ONLY,
    build_model,
    graphs,
    input_dim,
    num_parameters,
)
from herdrl.models.her_drl import HeRDRL
from herdrl.models.hor_drl import HoRDRL

# reference §9.9 totals
SPEC_PARAMS = {
    ("single", "her-drl"): 47_851, ("single", "hor-drl"): 39_531, ("single", "lm-sarl"): 96_502,
    ("single", "lstm-rl"): 86_601, ("single", "st2"): 466_433, ("single", "gat-drl"): 43_821,
    ("multi", "her-drl"): 71_371, ("multi", "her-drl-nocate"): 71_243,
    ("multi", "hor-drl"): 42_251, ("multi", "hor-drl-nocate"): 42_123,
    ("multi", "lm-sarl"): 96_652, ("multi", "lstm-rl"): 47_051, ("multi", "st2"): 466_561,
    ("multi", "gat-drl"): 43_885,
}
COMBOS = sorted(SPEC_PARAMS)


def _counts(variant):
    return (5, 2) if variant == "multi" else (5, 0)


def _input(method, variant, batch=4, agents=None, seed=0):
    g = torch.Generator().manual_seed(seed)
    h, o = _counts(variant)
    n = agents or h + o
    shape = (batch, 3, n, input_dim(method, variant)) if method == "st2" else \
        (batch, n, input_dim(method, variant))
    return torch.randn(shape, generator=g)


@pytest.mark.parametrize("variant,method", COMBOS)
def test_forward_shape_finite_and_param_count(variant, method):
    torch.manual_seed(0)
    model = build_model(method, variant, *_counts(variant))
    assert num_parameters(model) == SPEC_PARAMS[(variant, method)]
    model.eval()
    v = model(_input(method, variant, batch=6))
    assert v.shape == (6,) and v.dtype == torch.float32
    assert torch.isfinite(v).all()
    if method == "gat-drl":
        assert (v >= 0).all()  # final ReLU
    v.sum().backward()  # differentiable end to end


def test_every_method_has_its_variants():
    built = {(v, m) for v in ("single", "multi") for m in METHODS
             if not (v == "single" and m in MULTI_ONLY)}
    assert built == set(SPEC_PARAMS)


@pytest.mark.parametrize("method", ["her-drl", "hor-drl", "lm-sarl", "lstm-rl", "gat-drl", "st2"])
def test_single_variants_take_any_number_of_humans(method):
    model = build_model(method, "single", 5, 0).eval()
    for n in (1, 3, 8):
        assert model(_input(method, "single", batch=2, agents=n)).shape == (2,)


def test_multi_relational_models_need_the_configured_counts():
    model = build_model("her-drl", "multi", 5, 2)
    with pytest.raises(ValueError, match="exactly 7 agents"):
        model(torch.zeros(2, 6, 14))
    with pytest.raises(ValueError, match=r"\(B, N, 14\)"):
        model(torch.zeros(2, 7, 13))


def test_lstm_interaction_module_only_in_single():
    assert build_model("lstm-rl", "single", 5, 0).mlp1 is not None
    assert build_model("lstm-rl", "multi", 5, 2).mlp1 is None


@pytest.mark.parametrize("authors_attention", [True, False])
def test_st2_dropout_follows_module_mode(authors_attention):
    torch.manual_seed(0)
    model = build_model("st2", "multi", 5, 2, authors_attention=authors_attention)
    x = _input("st2", "multi", batch=5)
    model.eval()
    assert torch.equal(model(x), model(x))
    model.train()
    assert not torch.equal(model(x), model(x))


def _st2_reference_attention(attn, x):
    """The authors' attention: keys replaced by the token-mean of the queries (eval mode)."""
    b, n, c = x.shape
    q, k, v = (t.reshape(b, n, 8, c // 8).permute(0, 2, 1, 3) for t in attn.qkv(x).chunk(3, -1))
    k = q.mean(2, keepdim=True).expand(b, 8, n, -1).permute(0, 1, 3, 2)
    weights = torch.softmax(q @ k * (c // 8) ** -0.5, dim=-1)
    z = (weights @ v).permute(0, 2, 1, 3).reshape(b, n, c)
    return attn.out(z)


def test_st2_authors_attention_equals_key_replacement_reference():
    torch.manual_seed(1)
    model = build_model("st2", "single", 5, 0).eval()
    x = torch.randn(4, 6, 128)
    ours = model.spatial.attn(x).expand(4, 6, 128)
    assert torch.allclose(ours, _st2_reference_attention(model.spatial.attn, x), atol=1e-5)


def _gat_reference(model, states):
    """sg_dq3n as the authors compute it: a (n², 2F) pair tensor through w_a, -9e15 mask."""
    x = torch.cat([model.w_r(states[:, 0, :6]).unsqueeze(1), model.w_h(states[:, :, 6:])], 1)
    n = x.shape[1]
    adj = torch.ones(n, n)
    adj[1:, 0] = 0
    for gat in (model.gat0, model.gat1):
        idx = torch.tensor(list(itertools.product(range(n), repeat=2))).reshape(-1)
        pairs = x.index_select(1, idx).reshape(-1, n * n, 2 * x.shape[2])
        e = torch.nn.functional.leaky_relu(gat.w_a(pairs).reshape(-1, n, n), 0.04)
        x = torch.softmax(torch.where(adj > 0, e, torch.full_like(e, -9e15)), dim=2) @ x
    return model.value_net(x[:, 0]).squeeze(-1)


@pytest.mark.parametrize("variant", ["single", "multi"])
def test_gat_equals_pairwise_reference(variant):
    torch.manual_seed(2)
    model = build_model("gat-drl", variant, *_counts(variant))
    for p in model.parameters():  # non-zero biases, so every term is exercised
        torch.nn.init.normal_(p, std=0.3)
    x = _input("gat-drl", variant, batch=5)
    assert torch.allclose(model(x), _gat_reference(model, x), atol=1e-5)


def test_sarl_attention_weights_sum_to_one():
    model = build_model("lm-sarl", "multi", 5, 2)
    w, _ = model.attention_weights(_input("lm-sarl", "multi"))
    assert torch.allclose(w.sum(1), torch.ones(4))


@pytest.mark.parametrize("args,match", [
    (("sac", "multi", 5, 2), "accepted methods: her-drl, her-drl-nocate"),
    (("her-drl", "double", 5, 2), "unknown variant"),
    (("her-drl-nocate", "single", 5, 0), "her-drl-nocate has no single-robot variant"),
    (("hor-drl-nocate", "single", 5, 0), "no single-robot variant"),
    (("hor-drl", "multi", 5, 0), "hor-drl multi needs at least one other robot"),
    (("her-drl", "multi", 5, 0), "needs at least one other robot"),
    (("lm-sarl", "single", 5, 2), "single-robot variant has no other robots"),
    (("gat-drl", "single", 0, 0), "at least one human"),
])
def test_build_model_rejects_bad_combinations(args, match):
    with pytest.raises(ValueError, match=match):
        build_model(*args)


def test_build_model_rejects_unknown_options():
    with pytest.raises(ValueError, match="takes no option"):
        build_model("lm-sarl", "single", 5, 0, authors_attention=True)


# --- graphs ---------------------------------------------------------------------------------

def test_edge_types_follow_the_authors_rules():
    def names(*a):
        return [e.name for e in graphs.her_edge_types(*a)]

    assert len(names("multi", 5, 2)) == 8
    assert "other_robot__affect__other_robot" not in names("multi", 5, 1)
    assert "human__affect__human" not in names("multi", 1, 2)
    assert names("single", 5, 0) == ["robot__sence__human", "human__sence__robot",
                                     "human__affect__human"]
    assert {e.paper_relation for e in graphs.EDGE_TYPES} == set(graphs.RELATIONS)


@pytest.mark.parametrize("humans,others", [(5, 2), (5, 1), (5, 0), (8, 3), (1, 1)])
def test_dense_adjacency_edge_counts(humans, others):
    g = graphs.hetero_graph(graphs.her_edge_types("multi" if others else "single", humans, others),
                            humans, others)
    count = {"robot": 1, "human": humans, "other_robot": others}
    for name, adj in zip(g.edge_names, g.adjacency):
        e = graphs.EDGE_TYPE_BY_NAME[name]
        expected = count[e.src] * count[e.dst] - (count[e.src] if e.src == e.dst else 0)
        assert adj.sum() == expected
        assert np.trace(adj) == 0  # no self loops
    n = 1 + humans + others
    assert graphs.complete_graph(n).adjacency.sum() == n * (n - 1)


# --- dense GNN layers vs PyTorch Geometric ------------------------------------------------

COUNTS = [("multi", 5, 2), ("multi", 5, 1), ("single", 5, 0), ("multi", 8, 3),
          ("single", 1, 0), ("multi", 1, 1)]  # the last two: one-node blocks only


def _pyg_weights(model, layers):
    sd = {}
    for layer in layers:
        conv = getattr(model, f"conv{layer}")
        names = [e.name + "." for e in model.edge_types] if isinstance(model, HeRDRL) else [""]
        for k, name in enumerate(names):
            sd[f"conv{layer}.{name}lin_rel.weight"] = conv.rel_weight[k].detach()
            sd[f"conv{layer}.{name}lin_rel.bias"] = conv.rel_bias[k].detach()
            sd[f"conv{layer}.{name}lin_root.weight"] = conv.root_weight[k].detach()
    return sd


def _gnn_class(layers):
    from torch_geometric.nn import GraphConv

    class GNN(torch.nn.Module):  # the authors' two-layer GraphConv stack (or its first layer)
        def __init__(self, in_channels=-1):
            super().__init__()
            self.conv1 = GraphConv(in_channels, 32)
            if layers == 2:
                self.conv2 = GraphConv(in_channels, 32)

        def forward(self, x, edge_index):
            x = self.conv1(x, edge_index).relu()
            return self.conv2(x, edge_index).relu() if layers == 2 else x
    return GNN


@pytest.mark.parametrize("variant,humans,others", COUNTS)
def test_dense_hetero_layers_equal_pyg_to_hetero(variant, humans, others):
    pytest.importorskip("torch_geometric")
    from torch_geometric.data import Batch, HeteroData
    from torch_geometric.nn import to_hetero

    torch.manual_seed(3)
    model = HeRDRL(variant, humans, others)
    states = torch.randn(4, humans + others, model.input_dim)
    blocks = [b.detach() for b in model.node_blocks(states)]
    nodes = torch.cat(blocks, dim=1)  # (4, 1+H+O, 32)
    sl = graphs.type_slices(humans, others)
    types = ["robot", "human"] + (["other_robot"] if variant == "multi" else [])
    data = []
    for b in range(4):  # one HeteroData per sample, merged with Batch, as the authors do
        d = HeteroData()
        for t in types:
            d[t].x = nodes[b, sl[t]]
        for e in model.edge_types:
            d[e.triple].edge_index = torch.from_numpy(graphs.edge_index(e, humans, others))
        data.append(d)
    batch = Batch.from_data_list(data)
    plan = model.plan(humans, states.device)
    with torch.no_grad():
        ours1 = torch.relu(torch.cat(model.conv1(blocks, plan), dim=1))
        ours2 = model.robot_feature(states)
        for layers, ours in ((1, ours1), (2, ours2)):
            pyg = to_hetero(_gnn_class(layers)(), data[0].metadata(), aggr="sum")
            pyg(batch.x_dict, batch.edge_index_dict)  # materialise the lazy weights
            pyg.load_state_dict(_pyg_weights(model, range(1, layers + 1)), strict=True)
            out = pyg(batch.x_dict, batch.edge_index_dict)
            if layers == 1:
                for t in types:
                    ref = out[t].view(4, -1, 32)
                    assert torch.allclose(ours[:, sl[t]], ref, atol=1e-5), t
            else:
                assert torch.allclose(ours, out["robot"], atol=1e-5)


@pytest.mark.parametrize("variant,humans,others", COUNTS)
def test_dense_homogeneous_layers_equal_pyg_graphconv(variant, humans, others):
    pytest.importorskip("torch_geometric")
    torch.manual_seed(4)
    model = HoRDRL(variant, humans, others)
    states = torch.randn(4, humans + others, model.input_dim)
    n = 1 + humans + others
    blocks = [b.detach() for b in model.node_blocks(states)]
    nodes = torch.cat(blocks, dim=1)
    edge_index = torch.from_numpy(graphs.complete_edge_index(n))
    pyg = _gnn_class(2)(32)
    pyg.load_state_dict(_pyg_weights(model, (1, 2)), strict=True)
    plan = model.plan(humans, states.device)
    with torch.no_grad():
        # the authors apply GraphConv to the whole (B, n, 32) tensor (node_dim = -2)
        ref1 = torch.relu(pyg.conv1(nodes, edge_index))
        ours1 = torch.relu(torch.cat(model.conv1(blocks, plan), dim=1))
        assert torch.allclose(ours1, ref1, atol=1e-5)
        assert torch.allclose(model.robot_feature(states), pyg(nodes, edge_index)[:, 0], atol=1e-5)


@pytest.mark.parametrize("authors_attention", [True, False])
def test_st2_eval_fast_path_equals_train_path_without_dropout(authors_attention):
    from herdrl.models.st2 import ST2

    torch.manual_seed(6)
    model = ST2("multi", 5, 2, authors_attention=authors_attention, dropout=0.0)
    x = _input("st2", "multi", batch=3)
    with torch.no_grad():
        assert torch.allclose(model.train()(x), model.eval()(x), atol=1e-5)
