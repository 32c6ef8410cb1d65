"""The authors' released checkpoints load strictly into our models; checkpoints round-trip."""
from __future__ import annotations

from pathlib import Path

import pytest
import torch

from herdrl.models import build_model, input_dim, num_parameters
from herdrl.policies.authors import AUTHORS_MODELS, import_authors, load_authors_model
from herdrl.policies.checkpoints import (
    load_checkpoint,
    read_checkpoint,
    save_checkpoint,
)

SPEC_PARAMS = {  # reference §9.9 "parameters"
    ("single", "GAT_DRL"): 43_821, ("single", "HeR_DRL"): 47_851, ("single", "HoR_DRL"): 39_531,
    ("single", "LSTM_RL"): 86_601, ("single", "SARL"): 96_502, ("single", "st2_3frame"): 466_433,
    ("multi", "GAT_DRL"): 43_885, ("multi", "HeR_DRL"): 71_371, ("multi", "HeR_DRL_nocate"): 71_243,
    ("multi", "HoR_DRL"): 42_251, ("multi", "HoR_DRL_nocate"): 42_123,
    ("multi", "LSTM_RL"): 47_051, ("multi", "SARL"): 96_652, ("multi", "st2_3frame"): 466_561,
}


@pytest.fixture(scope="module")
def release(shared_dir) -> Path:
    path = shared_dir / "authors_release"
    if not (path / "multi" / "HeR_DRL" / "best_val.pth").is_file():
        pytest.skip(f"the authors' release is not under {path}")
    return path


def _rows(method, variant, batch=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    n = 7 if variant == "multi" else 5
    d = input_dim(method, variant)
    return torch.randn((batch, 3, n, d) if method == "st2" else (batch, n, d), generator=g)


def test_the_table_names_the_14_released_models():
    assert set(AUTHORS_MODELS) == set(SPEC_PARAMS)


@pytest.mark.parametrize("variant,folder", sorted(SPEC_PARAMS))
def test_released_checkpoint_loads_strictly(release, variant, folder):
    path = release / variant / folder / "best_val.pth"
    method = AUTHORS_MODELS[(variant, folder)]
    model = load_authors_model(path, method, variant)
    assert num_parameters(model) == SPEC_PARAMS[(variant, folder)]
    authors = torch.load(path, map_location="cpu", weights_only=True)
    assert sum(t.numel() for t in authors.values()) == SPEC_PARAMS[(variant, folder)]
    model.eval()
    v = model(_rows(method, variant))
    assert v.shape == (5,) and torch.isfinite(v).all()


def test_wrong_method_is_a_clear_error(release):
    with pytest.raises(ValueError, match=r"not the authors' multi her-drl.*missing keys.*"
                                         r"fits the authors' multi/lm-sarl"):
        load_authors_model(release / "multi" / "SARL" / "best_val.pth", "her-drl", "multi")
    with pytest.raises(ValueError, match=r"shape \(64, 7\) does not fit"):
        load_authors_model(release / "multi" / "HoR_DRL_nocate" / "best_val.pth", "hor-drl",
                           "multi")
    with pytest.raises(FileNotFoundError):
        load_authors_model(release / "multi" / "nothing.pth", "hor-drl", "multi")


def _pyg_her_value(sd, states, variant, humans=5, others=2):
    """The authors' HeR-DRL forward with PyG's to_hetero(GraphConv), their keys loaded as-is."""
    from torch_geometric.data import Batch, HeteroData
    from torch_geometric.nn import GraphConv, to_hetero

    from herdrl.models import graphs
    from herdrl.models.common import mlp

    class GNN(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.conv1, self.conv2 = GraphConv(-1, 32), GraphConv(-1, 32)

        def forward(self, x, edge_index):
            return self.conv2(self.conv1(x, edge_index).relu(), edge_index).relu()

    prefix = "GNN." if variant == "single" else "conv."
    def part(p):
        return {k[len(p):]: v for k, v in sd.items() if k.startswith(p)}
    emb = {name: mlp(sd[f"{name}.0.weight"].shape[1], [64, 32], True)
           for name in ("w_r", "w_h", "w_o") if f"{name}.0.weight" in sd}
    for name, net in emb.items():
        net.load_state_dict(part(name + "."))
    head = mlp(32, [150, 100, 100, 1])
    head.load_state_dict(part("value_net."))
    edges = graphs.her_edge_types(variant, humans, others)
    data = []
    for row in states:
        d = HeteroData()
        d["robot"].x = emb["w_r"](row[:1, :6])
        if variant == "multi":
            d["human"].x = emb["w_h"](row[:humans, 6:])
            d["other_robot"].x = emb["w_o"](row[humans:, 6:])
        else:
            d["human"].x = emb["w_h"](row[:, 6:])
        for e in edges:
            d[e.triple].edge_index = torch.from_numpy(graphs.edge_index(e, humans, others))
        data.append(d)
    batch = Batch.from_data_list(data)
    gnn = to_hetero(GNN(), data[0].metadata(), aggr="sum")
    gnn(batch.x_dict, batch.edge_index_dict)
    gnn.load_state_dict(part(prefix), strict=True)
    return head(gnn(batch.x_dict, batch.edge_index_dict)["robot"]).squeeze(-1)


@pytest.mark.parametrize("variant,folder", [("multi", "HeR_DRL"), ("multi", "HeR_DRL_nocate"),
                                            ("single", "HeR_DRL")])
def test_released_her_equals_pyg_forward(release, variant, folder):
    pytest.importorskip("torch_geometric")
    path = release / variant / folder / "best_val.pth"
    method = AUTHORS_MODELS[(variant, folder)]
    sd = torch.load(path, map_location="cpu", weights_only=True)
    states = _rows(method, variant, batch=6, seed=1)
    with torch.no_grad():
        ours = load_authors_model(path, method, variant)(states)
        ref = _pyg_her_value(sd, states, variant, 5, 2 if variant == "multi" else 0)
    assert torch.allclose(ours, ref, atol=1e-5)


def test_import_authors_writes_and_reloads_all_14(release, tmp_path):
    written = import_authors(release, tmp_path / "ckpt")
    assert len(written) == 14
    assert {p.relative_to(tmp_path / "ckpt").as_posix() for p in written} == \
        {f"{v}/{f}.pt" for v, f in AUTHORS_MODELS}
    for (variant, folder), method in AUTHORS_MODELS.items():
        model, meta = load_checkpoint(tmp_path / "ckpt" / variant / f"{folder}.pt")
        assert (meta["method"], meta["variant"], meta["profile"]) == (method, variant, "authors")
        assert (meta["humans"], meta["other_robots"]) == (5, 2 if variant == "multi" else 0)
        assert meta["source"].endswith(f"{variant}/{folder}/best_val.pth")
        assert meta.get("authors_attention", None) == (True if method == "st2" else None)
        direct = load_authors_model(release / variant / folder / "best_val.pth", method, variant)
        x = _rows(method, variant)
        assert torch.equal(model.eval()(x), direct.eval()(x))


def test_import_authors_reads_a_repository_clone(release, tmp_path):
    data = tmp_path / "HeR-DRL" / "crowd_nav" / "data" / "single" / "SARL"
    data.mkdir(parents=True)
    (data / "best_val.pth").symlink_to(release / "single" / "SARL" / "best_val.pth")
    written = import_authors(tmp_path / "HeR-DRL", tmp_path / "out")
    assert written == [tmp_path / "out" / "single" / "SARL.pt"]


def test_lazy_or_foreign_files_are_clear_errors(tmp_path):
    from collections import OrderedDict

    from torch.nn.parameter import UninitializedParameter

    torch.save(OrderedDict(w=torch.zeros(2), lazy=UninitializedParameter()), tmp_path / "in.pth")
    with pytest.raises(ValueError, match="use best_val.pth"):
        load_authors_model(tmp_path / "in.pth", "her-drl", "multi")
    torch.save([1, 2], tmp_path / "list.pth")
    with pytest.raises(ValueError, match="expected a flat state dict"):
        load_authors_model(tmp_path / "list.pth", "her-drl", "multi")


def test_import_authors_rejects_other_folders(tmp_path):
    with pytest.raises(ValueError, match="expected"):
        import_authors(tmp_path, tmp_path / "out")
    (tmp_path / "multi").mkdir()
    with pytest.raises(FileNotFoundError, match="no authors' best_val.pth"):
        import_authors(tmp_path, tmp_path / "out")


# --- herdrl checkpoints -------------------------------------------------------------------

META = {"profile": "paper", "source": "test"}


@pytest.mark.parametrize("method,variant", [("her-drl", "multi"), ("st2", "single"),
                                            ("hor-drl-nocate", "multi")])
def test_checkpoint_round_trip(tmp_path, method, variant):
    torch.manual_seed(5)
    model = build_model(method, variant, 5, 2 if variant == "multi" else 0).eval()
    path = save_checkpoint(tmp_path / "sub" / "model.pt", model, {**META, "episode": 7})
    assert [p.name for p in path.parent.iterdir()] == ["model.pt"]  # no temp file left
    loaded, meta = load_checkpoint(path)
    assert meta["episode"] == 7 and meta["method"] == method
    x = _rows(method, variant)
    assert torch.equal(loaded.eval()(x), model(x))


def test_checkpoint_keeps_st2_options(tmp_path):
    model = build_model("st2", "multi", 5, 2, authors_attention=False)
    _, meta = load_checkpoint(save_checkpoint(tmp_path / "st2.pt", model, META))
    assert meta["authors_attention"] is False


def test_checkpoint_bad_meta_and_files(tmp_path):
    model = build_model("lm-sarl", "single", 5, 0)
    with pytest.raises(ValueError, match="was built with"):
        save_checkpoint(tmp_path / "a.pt", model, {**META, "method": "lstm-rl"})
    with pytest.raises(ValueError, match="lacks"):
        save_checkpoint(tmp_path / "a.pt", torch.nn.Linear(2, 2), META)
    with pytest.raises(ValueError, match="plain data"):
        save_checkpoint(tmp_path / "a.pt", model, {**META, "source": Path("x")})
    assert not list(tmp_path.iterdir())
    torch.save(model.state_dict(), tmp_path / "raw.pth")
    with pytest.raises(ValueError, match="not a herdrl checkpoint"):
        read_checkpoint(tmp_path / "raw.pth")
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "missing.pt")
