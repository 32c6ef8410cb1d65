"""herdrl.repro.profiles: HeR-DRL and HoR-DRL under the paper's and the authors' observation
profile, from the committed results cache."""
from __future__ import annotations

import pytest

from herdrl.repro import profiles
from herdrl.repro.reproduce import PAPER_FIGURES


def test_committed_comparison_is_what_the_committed_cache_gives(fresh_clone, tmp_path):
    """paper_figures/profiles.{md,csv} are rebuilt byte for byte from the committed cache and
    the committed authors-profile runs, as a fresh clone builds them."""
    for name in ("profiles.md", "profiles.csv"):
        if not (PAPER_FIGURES / name).is_file():
            pytest.fail(f"paper_figures/{name} is not committed (make tables)")
    out = tmp_path / "out"
    out.mkdir()
    profiles.write(profiles.build(), out)
    for name in ("profiles.md", "profiles.csv"):
        assert (out / name).read_text() == (PAPER_FIGURES / name).read_text(), (
            f"paper_figures/{name} differs from what the cache gives: python -m "
            "herdrl.repro.profiles")


def test_rows_without_runs_say_what_is_missing(fresh_clone, tmp_path):
    """No authors-profile runs: their rows read 'not available' with the reason, the paper
    profile's rows keep their values, and the numbers follow the per-seed ones."""
    table = profiles.build(runs_dir=tmp_path / "no_runs", resamples=200)
    rows = {(r["humans_after_goal"], r["profile"], r["quantity"]): r for r in table.rows}
    authors = rows["new-goal", "authors", "HeR-DRL SR"]
    assert authors["value"] is None and "0 training seed(s)" in authors["missing"]
    paper = rows["new-goal", "paper", "HeR-DRL SR"]
    seeds = table.seeds["her-drl", "paper", "new-goal"]
    assert len(seeds) >= 2 and paper["value"] == pytest.approx(
        sum(v for _, v in seeds) / len(seeds))
    assert paper["ci_low"] <= paper["value"] <= paper["ci_high"]
    diff = rows["new-goal", "paper", "HeR-DRL − HoR-DRL SR"]
    her, hor = (rows["new-goal", "paper", f"{m} SR"]["value"] for m in ("HeR-DRL", "HoR-DRL"))
    assert diff["value"] == pytest.approx(her - hor)
    assert "not available" in profiles.markdown(table)


def test_authors_profile_runs_are_found_by_seed(tmp_path):
    base = tmp_path / "5H2O" / "her-drl" / "authors-profile"
    for name in ("seed2", "seed0", "seedx", "notes"):
        (base / name).mkdir(parents=True)
        (base / name / "best.pt").write_bytes(b"")
    (base / "seed1").mkdir()  # unfinished: no best.pt
    assert [s for s, _ in profiles.authors_profile_runs("her-drl", tmp_path)] == [0, 2]
