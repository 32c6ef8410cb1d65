"""herdrl.policies.registry reads HERDRL_RUNS_DIR / HERDRL_AUTHORS_DIR at each call."""
from __future__ import annotations

from herdrl.models import build_model
from herdrl.policies import registry
from herdrl.policies.checkpoints import save_checkpoint


def test_the_environment_moves_both_homes_at_call_time(tmp_path, monkeypatch):
    runs, authors = tmp_path / "runs", tmp_path / "authors"
    model = build_model("her-drl", "multi", 5, 2)
    ours = save_checkpoint(runs / "5H2O" / "her-drl" / "seed3" / "best.pt", model,
                           {"profile": "paper", "source": "test"})
    theirs = save_checkpoint(authors / "multi" / "HeR_DRL.pt", model,
                             {"profile": "authors", "source": "test"})
    monkeypatch.setenv("HERDRL_RUNS_DIR", str(runs))
    monkeypatch.setenv("HERDRL_AUTHORS_DIR", str(authors))
    assert registry.runs_dir() == runs and registry.authors_dir() == authors
    [ref] = registry.find("her-drl", "multi", "ours")
    assert (ref.path, ref.seed) == (ours, 3)
    assert registry.resolve("her-drl", "multi", "authors").path == theirs
    assert registry.authors_path("her-drl", "multi") == theirs
    monkeypatch.setenv("HERDRL_RUNS_DIR", str(tmp_path / "empty"))
    assert registry.find("her-drl", "multi", "ours") == []  # no module global to rebind
    monkeypatch.delenv("HERDRL_RUNS_DIR")
    monkeypatch.delenv("HERDRL_AUTHORS_DIR")
    assert registry.runs_dir() == registry.RUNS_DIR
    assert registry.authors_dir() == registry.AUTHORS_DIR
