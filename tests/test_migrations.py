"""scripts/migrate_cache_keys.py and scripts/scrub_paths.py on a cache built the old way (file
hashes, absolute sources) in a temporary project: entries re-keyed by content hash, no
absolute path left, the same records served, checkpoint metas rewritten without changing their
key; the content hash ignores where a checkpoint was imported from."""
from __future__ import annotations

import importlib.util
import json
from dataclasses import asdict
from pathlib import Path

import pytest
import torch

from herdrl.evaluation import results_cache as rc
from herdrl.evaluation.evaluate import write_results
from herdrl.models import build_model
from herdrl.policies.checkpoints import (
    HASH_SCHEME,
    content_hash,
    read_checkpoint,
    save_checkpoint,
)
from herdrl.policies.registry import ROOT
from herdrl.sim.settings import EvalSettings
from herdrl.util.paths import absolute_paths, portable_path, scrub

ABS_SOURCE = "/machine/x/authors_release/single/SARL/best_val.pth"
ABS_RUN = "herdrl train (/tmp/elsewhere/data/runs/5H/her-drl/seed0)"


def _script(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _records():
    return rc.read_records(ROOT / "data" / "results" / "orca_5H_new-goal.csv")[:3]


def _legacy_entry(cache, sha, ikey, path, meta, humans_after_goal):
    """An entry and index item as the file-hash cache wrote them."""
    key = rc.CacheKey(sha, "5H", meta["profile"], "numba", humans_after_goal, "test", 0, 3)
    info = {"policy": meta["method"], "scenario": "5H", "checkpoint": path,
            "checkpoint_sha256_16": sha, "checkpoint_index_key": ikey,
            "method": meta["method"], "variant": "single", "profile": meta["profile"],
            "checkpoint_source": meta["source"], "cache_key": asdict(key)}
    write_results(_records(), cache / f"{key.stem}.csv", info)
    index = rc.read_index(cache)
    index["checkpoints"][ikey] = {"sha256_16": sha, "path": path,
                                  "meta": {k: meta[k] for k in ("method", "variant", "humans",
                                                                "other_robots", "profile",
                                                                "source")}}
    index["entries"][key.stem] = {**asdict(key), "checkpoint": sha}
    (cache / rc.INDEX_NAME).write_text(json.dumps(index, indent=1, sort_keys=True) + "\n")
    return key


@pytest.fixture
def project(tmp_path, monkeypatch):
    """A project root with one authors' and one of our checkpoints (absolute sources) and a
    legacy cache of two entries each."""
    root = tmp_path / "project"
    cache = root / "data" / "results" / "cache"
    authors = root / "data" / "checkpoints" / "authors"
    runs = root / "data" / "runs"
    cache.mkdir(parents=True)
    torch.manual_seed(0)
    a = save_checkpoint(authors / "single" / "SARL.pt", build_model("lm-sarl", "single", 5, 0),
                        {"profile": "authors", "source": ABS_SOURCE, "authors_folder": "SARL"})
    o = save_checkpoint(runs / "5H" / "her-drl" / "seed0" / "best.pt",
                        build_model("her-drl", "single", 5, 0),
                        {"profile": "paper", "source": ABS_RUN, "train_seed": 0})
    for ikey, path in (("lm-sarl/single/authors", a), ("her-drl/single/ours/seed0", o)):
        meta = read_checkpoint(path)["meta"]
        for setting in ("new-goal", "stop"):
            _legacy_entry(cache, rc.file_hash(path), ikey, str(path.relative_to(root)), meta,
                          setting)
    monkeypatch.setenv("HERDRL_CACHE_DIR", str(cache))
    monkeypatch.setenv("HERDRL_AUTHORS_DIR", str(authors))
    monkeypatch.setenv("HERDRL_RUNS_DIR", str(runs))
    monkeypatch.delenv("HERDRL_CACHE_READ", raising=False)
    return root, cache, a, o


def _lookups(setting="stop"):
    out = {}
    for method, source in (("lm-sarl", "authors"), ("her-drl", "ours")):
        (known,) = rc.known_checkpoints(method, "single", source)
        out[method] = rc.lookup(known, EvalSettings.of("5H", humans_after_goal=setting, cases=3),
                                compute=False)
    return out


def test_content_hash_ignores_the_source(tmp_path):
    torch.manual_seed(1)
    model = build_model("lstm-rl", "single", 5, 0)
    a = save_checkpoint(tmp_path / "a.pt", model, {"profile": "authors", "source": "/x/a.pth"})
    b = save_checkpoint(tmp_path / "b.pt", model, {"profile": "authors", "source": "b.pth"})
    assert rc.checkpoint_hash(a) == rc.checkpoint_hash(b)
    c = save_checkpoint(tmp_path / "c.pt", model, {"profile": "paper", "source": "b.pth"})
    assert rc.checkpoint_hash(c) != rc.checkpoint_hash(b)  # the meta counts, less source
    payload = read_checkpoint(b)
    payload["state_dict"] = {k: v.clone() for k, v in payload["state_dict"].items()}
    next(iter(payload["state_dict"].values())).view(-1)[0] += 1e-6
    assert content_hash(payload) != rc.checkpoint_hash(b)  # and every weight


def test_paths_are_portable(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert portable_path(ROOT / "data" / "runs" / "5H") == "data/runs/5H"
    assert portable_path("/a/b/authors_release/multi/X/best_val.pth") == \
        "authors_release/multi/X/best_val.pth"
    assert portable_path("/a/b/rel/m/best_val.pth", base="/a/b/rel") == "rel/m/best_val.pth"
    assert portable_path("/q/r/5H/her-drl/seed0", tail=3) == "5H/her-drl/seed0"
    assert portable_path(tmp_path / "x" / "y.csv") == "x/y.csv"
    assert scrub({"s": [ABS_RUN], "n": 1}) == {
        "s": ["herdrl train (data/runs/5H/her-drl/seed0)"], "n": 1}
    text = "https://x.org/a/b, m/s, {out_dir}/f.png, iVBO+/ab/cd="
    assert absolute_paths(text) == [] and scrub(text) == text


def test_migrate_then_scrub(project, capsys):
    root, cache, authors_pt, ours_pt = project
    with pytest.raises(rc.LegacyCache, match="migrate_cache_keys"):
        _lookups()
    legacy = {p.name for p in cache.iterdir()}
    migrate = _script("migrate_cache_keys")
    assert migrate.main(["--cache", str(cache), "--root", str(root), "--dry-run"]) == 0
    assert {p.name for p in cache.iterdir()} == legacy  # a dry run writes nothing
    assert migrate.main(["--cache", str(cache), "--root", str(root)]) == 0
    new = {rc.checkpoint_hash(authors_pt), rc.checkpoint_hash(ours_pt)}
    index = rc.read_index(cache)
    assert index["hash_scheme"] == HASH_SCHEME
    assert {v["sha256_16"] for v in index["checkpoints"].values()} == new
    assert {s.split("_")[0] for s in index["entries"]} == new
    names = sorted(p.name for p in cache.iterdir())
    assert len(names) == 9 and {n.split("_")[0] for n in names if "_" in n} == new
    for path in cache.iterdir():
        text = path.read_text()
        assert absolute_paths(text) == [], (path.name, absolute_paths(text))
        if path.suffix == ".json" and path.name != rc.INDEX_NAME:
            meta = json.loads(text)
            assert meta["checkpoint_sha256_16"] == meta["cache_key"]["checkpoint"] \
                == path.name.split("_")[0] and meta["results_csv"] == path.stem + ".csv"
    sources = {v["meta"]["source"] for v in index["checkpoints"].values()}
    assert sources == {"authors_release/single/SARL/best_val.pth",
                       "herdrl train (data/runs/5H/her-drl/seed0)"}
    got = _lookups()
    assert all(r.origin == "cache" and r.records == _records() for r in got.values())
    # idempotent
    assert migrate.main(["--cache", str(cache), "--root", str(root)]) == 0
    assert sorted(p.name for p in cache.iterdir()) == names
    # the checkpoint metas: new file bytes, the same key
    scrub_paths = _script("scrub_paths")
    before = {p: (p.read_bytes(), rc.checkpoint_hash(p)) for p in (authors_pt, ours_pt)}
    assert scrub_paths.main(["--root", str(root), str(authors_pt), str(ours_pt)]) == 0
    for path, (raw, sha) in before.items():
        meta = read_checkpoint(path)["meta"]
        assert absolute_paths(json.dumps(meta)) == [] and path.read_bytes() != raw
        assert rc.checkpoint_hash(path) == sha
    assert read_checkpoint(authors_pt)["meta"]["source"] == \
        "authors_release/single/SARL/best_val.pth"
    assert all(r.origin == "cache" for r in _lookups("new-goal").values())


def test_migration_refuses_what_it_cannot_map(project, capsys):
    root, cache, authors_pt, _ = project
    names = sorted(p.name for p in cache.iterdir())
    authors_pt.unlink()
    assert _script("migrate_cache_keys").main(["--cache", str(cache), "--root", str(root)]) == 1
    assert "no checkpoint file at data/checkpoints/authors/single/SARL.pt" in \
        capsys.readouterr().err
    assert sorted(p.name for p in cache.iterdir()) == names  # nothing changed
    # scrubbing checkpoint metas waits for the migration (it changes their file hashes)
    assert _script("scrub_paths").main(["--root", str(root), str(root / "x.pt")]) == 1
    assert "migrate_cache_keys" in capsys.readouterr().err


def test_scrub_text_files(tmp_path):
    path = tmp_path / "r.json"
    path.write_text('{\n  "checkpoint_source": "' + ABS_SOURCE + '",\n  "n": 1\n}\n')
    assert _script("scrub_paths").main(["--root", str(tmp_path), str(path)]) == 0
    assert path.read_text() == ('{\n  "checkpoint_source": '
                                '"authors_release/single/SARL/best_val.pth",\n  "n": 1\n}\n')


def test_new_writes_are_relative(project):
    """A result computed now records the checkpoint and its source without machine paths."""
    root, cache, _, _ = project
    _script("migrate_cache_keys").main(["--cache", str(cache), "--root", str(root)])
    (known,) = rc.known_checkpoints("her-drl", "single", "ours")
    res = rc.lookup(known, EvalSettings.of("5H", cases=2, first=5))
    assert res.origin == "computed"
    text = res.path.with_suffix(".json").read_text()
    assert absolute_paths(text) == [] and absolute_paths(
        (cache / rc.INDEX_NAME).read_text()) == []
    assert json.loads(text)["checkpoint_source"] == "herdrl train (data/runs/5H/her-drl/seed0)"


def test_import_authors_records_a_relative_source(tmp_path):
    from herdrl.policies import authors

    release = tmp_path / "somewhere" / "authors_release"
    (release / "single" / "SARL").mkdir(parents=True)
    model = build_model("lm-sarl", "single", 5, 0)
    torch.save(model.state_dict(), release / "single" / "SARL" / "best_val.pth")
    (path,) = authors.import_authors(release, tmp_path / "out")
    assert read_checkpoint(path)["meta"]["source"] == "authors_release/single/SARL/best_val.pth"
    moved = tmp_path / "elsewhere" / "authors_release"
    Path(moved).parent.mkdir()
    release.rename(moved)
    (again,) = authors.import_authors(moved, tmp_path / "out2")
    assert rc.checkpoint_hash(again) == rc.checkpoint_hash(path)
