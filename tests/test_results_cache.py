"""herdrl.evaluation.results_cache: keys, compute-then-cache, subsets, the index without
checkpoint files, rebuilt positional models, and the committed cache's internal consistency;
merging another checkout's cache (herdrl.evaluation.cache_merge)."""
from __future__ import annotations

import json
import math
import shutil

import pytest
import torch

from herdrl.cli import main as cli_main
from herdrl.evaluation import cache_merge as cm
from herdrl.evaluation import results_cache as rc
from herdrl.models import build_model
from herdrl.policies.checkpoints import save_checkpoint
from herdrl.policies.registry import CheckpointRef
from herdrl.repro import tables as tb
from herdrl.repro.paper_values import METRICS
from herdrl.sim.settings import EvalSettings
from herdrl.util.provenance import machine


@pytest.fixture
def dirs(tmp_path, monkeypatch):
    cache, runs, authors = tmp_path / "cache", tmp_path / "runs", tmp_path / "authors"
    for d in (cache, runs, authors):
        d.mkdir()
    monkeypatch.setenv("HERDRL_CACHE_DIR", str(cache))
    monkeypatch.setenv("HERDRL_RUNS_DIR", str(runs))
    monkeypatch.setenv("HERDRL_AUTHORS_DIR", str(authors))
    return cache, runs


def _save_ours(runs, method="her-drl", scenario="5H2O", humans=5, other=2, seed=3):
    torch.manual_seed(seed)
    model = build_model(method, "multi", humans, other)
    path = runs / scenario / method / "seed0" / "best.pt"
    return save_checkpoint(path, model, {"profile": "paper", "source": "test"})


def test_cache_key_stem_and_cover():
    key = rc.CacheKey("0123456789abcdef", "5H2O", "authors", "numba", "new-goal", "test", 0, 1000)
    assert key.stem == "0123456789abcdef_5H2O_authors_numba_new-goal_test0-999"
    st2 = rc.CacheKey("0123456789abcdef", "5H", "authors", "numba", "new-goal", "test", 0, 100,
                      torch_seed=0, num_envs=100)
    assert st2.stem.endswith("_test0-99_seed0_envs100")
    sub = rc.CacheKey("0123456789abcdef", "5H2O", "authors", "numba", "new-goal", "test", 0, 20)
    assert key.covers(sub) and not sub.covers(key)
    assert not key.covers(rc.CacheKey(*("0123456789abcdef", "5H2O", "authors", "numba", "stop",
                                        "test", 0, 20)))
    assert rc.stochastic("st2", "authors") and not rc.stochastic("st2", "paper")


def test_compute_then_cache_then_subset(dirs):
    cache, runs = dirs
    _save_ours(runs)
    (known,) = rc.known_checkpoints("her-drl", "multi", "ours")
    assert known.seed == 0 and known.path is not None
    first = rc.lookup(known, EvalSettings.of("5H2O", cases=4))
    assert first.origin == "computed" and first.path.is_file()
    meta = json.loads(first.path.with_suffix(".json").read_text())
    assert meta["cache_key"]["cases"] == 4 and meta["profile"] == "paper"
    assert meta["rebuilt_for"] is None and meta["checkpoint_sha256_16"] == known.sha
    assert meta["skip_finished"] is False  # deterministic: the committed entries' batches
    assert meta["machine"] == machine()  # its wall time and the kernels that ran
    again = rc.lookup(known, EvalSettings.of("5H2O", cases=4))
    assert again.origin == "cache" and again.summary == first.summary
    # the log says how this call got it; tables say where it is, the same both times
    assert (first.label, again.label) == ("evaluated now", "cached")
    assert first.stored_label == again.stored_label == "cached"
    sub = rc.lookup(known, EvalSettings.of("5H2O", cases=2))
    assert sub.origin == "cache" and sub.subset and len(sub.records) == 2
    assert sub.stored_label == "cached, first 2 of 4 cases"
    assert sub.records == first.records[:2]
    summary, path = rc.evaluate_cached(known, "5H2O", cases=4)
    assert path == first.path and summary == first.summary
    index = rc.read_index(cache)
    assert index["checkpoints"]["her-drl/multi/ours/seed0"]["sha256_16"] == known.sha
    assert first.key.stem in index["entries"]
    # with the checkpoint file gone, the index still finds the cached result
    shutil.rmtree(runs / "5H2O")
    (cached,) = rc.known_checkpoints("her-drl", "multi", "ours")
    assert cached.path is None and cached.sha == known.sha
    assert rc.lookup(cached, EvalSettings.of("5H2O", cases=3)).origin == "cache"
    with pytest.raises(rc.NotAvailable, match="python -m herdrl train --policy her-drl"):
        rc.lookup(cached, EvalSettings.of("5H2O", cases=10))  # not cached, no file here


def test_the_authors_st2_is_cached_under_its_dropout_masks(dirs, tmp_path):
    """ST2 under the authors' profile (dropout at test time) is evaluated with hashed masks:
    its entry's key and JSON say so, the torch seed decides the draws (a second lookup with the
    same seed is served from the entry, a computation with another seed is another entry), and
    an entry made with torch's masks (dropout None) is not what a lookup takes."""
    torch.manual_seed(4)
    path = save_checkpoint(tmp_path / "st2.pt", build_model("st2", "single", 5, 0),
                           {"profile": "authors", "source": "test"})
    settings = EvalSettings.of("5H", cases=2)
    first = rc.lookup(path, settings, num_envs=2)
    assert first.origin == "computed" and first.key.dropout == "hashed"
    assert first.path.name.endswith("_seed0_envs2_hashed.csv")
    assert first.meta["dropout_masks"] == "hashed"
    assert first.meta["skip_finished"] is True  # a draw anyway: finished envs not computed
    again = rc.lookup(path, settings, num_envs=2)
    assert again.origin == "cache" and again.records == first.records
    other = rc.lookup(path, settings, num_envs=2, torch_seed=1)
    assert other.origin == "computed" and other.path != first.path
    torch_key = rc.CacheKey.of(first.key.checkpoint, settings, "authors", torch_seed=0,
                               num_envs=2)
    assert torch_key.dropout is None and torch_key != first.key
    assert rc._find_entry(rc.read_dirs(), torch_key) is None
    # an entry made with torch's masks (here: the seed-0 rows stored as torch seed 5's) is
    # served where no hashed entry exists, under its own key
    old = rc.CacheKey.of(first.key.checkpoint, settings, "authors", torch_seed=5, num_envs=2)
    meta = dict(first.meta, cache_key=rc.asdict(old), dropout_masks="torch")
    (first.path.parent / f"{old.stem}.csv").write_bytes(first.path.read_bytes())
    (first.path.parent / f"{old.stem}.json").write_text(json.dumps(meta))
    served = rc.lookup(path, settings, num_envs=2, torch_seed=5, compute=False)
    assert served.origin == "cache" and served.key == old and served.records == first.records


def test_missing_checkpoint_names_the_command(dirs):
    _, runs = dirs
    ref = CheckpointRef("lm-sarl", "single", "ours", runs / "5H" / "lm-sarl" / "seed0" / "best.pt",
                        0)
    with pytest.raises(rc.NotAvailable, match="--policy lm-sarl --scenario 5H"):
        rc.lookup(ref, EvalSettings.of("5H", cases=2))
    assert rc.known_checkpoints("lm-sarl", "single", "ours") == []
    assert rc.known_checkpoints("her-drl", "multi", "authors") == []
    rows = tb.evaluation_rows("5H", "lm-sarl", "single", EvalSettings.of("5H", cases=2),
                              table="I", log=lambda *a: None)
    assert [r.source for r in rows] == ["paper", "authors' release", "ours"]
    assert [r.status for r in rows[1:]] == ["not imported", "not yet trained"]
    assert "import-authors" in rows[1].notes[0] and "make train" in rows[2].notes[0]


def test_positional_models_rebuilt_for_other_counts(dirs):
    """The cache evaluates through herdrl.policies.loader (tests/test_loader.py has the rule):
    a rebuilt model's entry records both scenarios; one that cannot run is a ValueError."""
    _, runs = dirs
    path = _save_ours(runs)
    with pytest.raises(ValueError, match="do not fit 5H1O"):
        rc.lookup(path, EvalSettings.of("5H1O", cases=2))  # one other robot: no ORORI edge type
    with pytest.raises(ValueError, match="multi-robot model"):
        rc.lookup(path, EvalSettings.of("5H", cases=2))
    result = rc.lookup(path, EvalSettings.of("5H3O", cases=2))
    assert result.meta["rebuilt_for"] == "5H3O" and result.meta["trained_on"] == "5H2O"


def test_committed_cache_is_consistent():
    entries = sorted(rc.DEFAULT_CACHE_DIR.glob("*.json"))
    entries = [p for p in entries if p.name != rc.INDEX_NAME]
    if not entries:
        pytest.skip("no committed cache entries")
    index = rc.read_index(rc.DEFAULT_CACHE_DIR)
    hashes = {v["sha256_16"] for v in index["checkpoints"].values()}
    # the runs a fresh clone has the files of but that the registry does not index: the
    # authors-profile runs (herdrl.repro.profiles reads their entries)
    authors_runs = sorted((rc.ROOT / "data" / "runs").glob("*/*/authors-profile/seed*/best.pt"))
    hashes |= {rc.checkpoint_hash(p) for p in authors_runs}
    for path in entries:
        meta = json.loads(path.read_text())
        key = rc.CacheKey(**meta["cache_key"])
        assert path.stem == key.stem and key.checkpoint in hashes, path.name
        records = rc.read_records(path.with_suffix(".csv"))
        assert [r.case for r in records] == list(range(key.first, key.first + key.cases))
        cases = tb.CaseArrays.from_records(records)
        for metric in METRICS:
            ours, stored = tb.estimate(cases, metric), meta["summary"][metric]
            assert (math.isnan(ours) and cases.success.sum() == 0) or \
                ours == pytest.approx(stored, rel=1e-9), (path.name, metric)


def test_not_computed_rows_and_adoption(dirs, tmp_path, monkeypatch):
    cache, runs = dirs
    path = _save_ours(runs)
    with pytest.raises(rc.NotComputed):
        rc.lookup(path, EvalSettings.of("5H2O", cases=2), compute=False)
    rows = tb.evaluation_rows("5H2O", "her-drl", "multi", EvalSettings.of("5H2O", cases=2),
                              table="I", compute=False, pending="later", sources=("ours",),
                              humans_after_goal=("new-goal",), log=lambda *a: None)
    assert [(r.source, r.status, r.notes) for r in rows] == [
        ("paper", "paper", []), ("ours seed 0", "not evaluated yet",
                                 ["not evaluated yet: later"])]
    # an evaluation made elsewhere, adopted as this checkpoint's entry
    elsewhere = tmp_path / "elsewhere"
    monkeypatch.setenv("HERDRL_CACHE_DIR", str(elsewhere))
    made = rc.lookup(path, EvalSettings.of("5H2O", cases=2))
    monkeypatch.setenv("HERDRL_CACHE_DIR", str(cache))
    target = rc.adopt_result(made.path, path, cases=2, note="test")
    got = rc.lookup(path, EvalSettings.of("5H2O", cases=2), compute=False)
    assert got.origin == "cache" and got.path == target and got.records == made.records
    assert got.meta["adopted_from"].endswith(made.path.name)
    with pytest.raises(ValueError, match="exactly cases"):
        rc.adopt_result(made.path, path, cases=3)


def _files(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def test_merge_another_checkouts_cache(tmp_path, monkeypatch):
    here, there, runs = tmp_path / "here", tmp_path / "there", tmp_path / "data" / "runs"
    runs.mkdir(parents=True)
    monkeypatch.setenv("HERDRL_RUNS_DIR", str(runs))
    monkeypatch.setenv("HERDRL_AUTHORS_DIR", str(tmp_path / "authors"))
    _save_ours(runs)
    (path,) = rc.known_checkpoints("her-drl", "multi", "ours")
    settings = EvalSettings.of("5H2O", cases=2)
    monkeypatch.setenv("HERDRL_CACHE_DIR", str(there))
    made = rc.lookup(path, settings)  # evaluated in the other checkout
    shutil.copytree(there, tmp_path / "before_retraining")
    monkeypatch.setenv("HERDRL_CACHE_DIR", str(here))
    planned = cm.merge(there, dry_run=True)
    assert planned.copied == [made.key.stem] and not (here / rc.INDEX_NAME).exists()
    report = cm.merge(there)
    assert report.copied == [made.key.stem] and report.same == [] and report.conflicts == []
    assert report.checkpoints == [f"her-drl/multi/ours/seed0 -> {made.key.checkpoint}"]
    got = rc.lookup(path, settings, compute=False)
    assert got.origin == "cache" and got.records == made.records
    index = (here / rc.INDEX_NAME).read_bytes()
    again = cm.merge(there)  # idempotent
    assert (again.copied, again.same) == ([], [made.key.stem])
    assert (here / rc.INDEX_NAME).read_bytes() == index
    # the other checkout's entry of the same key holds other rows: nothing changes
    csv = there / f"{made.key.stem}.csv"
    original = csv.read_bytes()
    lines = original.decode().splitlines(keepends=True)
    csv.write_text("".join(lines[:-1]) + lines[-1].replace(",", ",9", 1))
    before = _files(here)
    with pytest.raises(cm.MergeConflict, match="other per-case rows here"):
        cm.merge(there)
    kept = cm.merge(there, keep_existing=True)
    assert len(kept.conflicts) == 1 and kept.copied == [] and _files(here) == before
    csv.write_bytes(original)
    # the run was retrained there: the checkpoint file here decides which record is right
    _save_ours(runs, seed=4)
    (retrained,) = rc.known_checkpoints("her-drl", "multi", "ours")
    monkeypatch.setenv("HERDRL_CACHE_DIR", str(there))
    new = rc.lookup(retrained, settings)
    monkeypatch.setenv("HERDRL_CACHE_DIR", str(here))
    assert new.key.checkpoint != made.key.checkpoint
    report = cm.merge(there)
    assert report.copied == [new.key.stem]
    assert report.checkpoints == [f"her-drl/multi/ours/seed0 -> {new.key.checkpoint}"]
    assert rc.read_index(here)["checkpoints"]["her-drl/multi/ours/seed0"]["sha256_16"] == \
        new.key.checkpoint
    # an index naming the old checkpoint, with no file here to decide: a conflict
    (runs / "5H2O" / "her-drl" / "seed0" / "best.pt").unlink()
    before = _files(here)
    with pytest.raises(cm.MergeConflict, match="no file at data/runs/5H2O/her-drl/seed0"):
        cm.merge(tmp_path / "before_retraining")
    assert _files(here) == before
    assert cli_main(["merge-results", str(tmp_path / "nowhere")]) == 2
    assert cli_main(["merge-results", str(there), "--dry-run"]) == 0
