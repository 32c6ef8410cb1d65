"""No machine paths or per-run dates in committed files: every git-tracked JSON, CSV, notebook
and HTML file and every tracked checkpoint's meta names files relative to the project
(herdrl.util.paths), the executed notebooks carry no timestamps, durations or run-specific kernel,
and the results cache is keyed by content hash. (Files written before these rules are fixed by
scripts/migrate_cache_keys.py, scripts/scrub_paths.py and regenerating paper_figures/.)"""
from __future__ import annotations

import json
import re
import subprocess
from itertools import pairwise

import pytest

from herdrl.evaluation import results_cache as rc
from herdrl.policies.checkpoints import read_checkpoint
from herdrl.policies.registry import ROOT
from herdrl.util.paths import absolute_paths

TEXT = (".json", ".csv", ".ipynb", ".html")
TIMESTAMP = re.compile(r"\d{4}-\d{2}-\d{2}[T ]\d{2}:\d{2}:\d{2}")


def _tracked():
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True,
                             check=True).stdout.decode()
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return [ROOT / n for n in out.split("\0") if n and (ROOT / n).is_file()]


def test_no_absolute_paths_in_committed_files():
    bad = []
    for path in _tracked():
        if path.suffix in TEXT:
            found = absolute_paths(path.read_text(encoding="utf-8", errors="replace"))
        elif path.name in ("last.pt", "portable.pt"):  # training states (the legacy-resume
            # fixture; the snapshots of unfinished runs in data/in_progress)
            from herdrl.learn.run_folder import load_training_state

            state = load_training_state(path)
            found = absolute_paths(json.dumps([state.config, state.log_rows, state.val_rows,
                                               state.window], default=str))
        elif path.suffix == ".pt":
            found = absolute_paths(json.dumps(read_checkpoint(path)["meta"]))
        else:
            continue
        bad += [f"{path.relative_to(ROOT)}: {p}" for p in sorted(set(found))]
    assert not bad, (f"{len(bad)} absolute paths (run scripts/migrate_cache_keys.py, then "
                     "scripts/scrub_paths.py, and regenerate paper_figures/):\n"
                     + "\n".join(bad[:40]))


def test_committed_cache_is_keyed_by_content_hash():
    assert not rc.legacy(rc.DEFAULT_CACHE_DIR), "run python scripts/migrate_cache_keys.py"


def test_executed_notebooks_carry_nothing_of_the_run():
    notebooks = sorted((ROOT / "paper_figures" / "notebooks").glob("*.ipynb"))
    if not notebooks:
        pytest.skip("no executed notebooks committed")
    for path in notebooks:
        name = path.relative_to(ROOT)
        text = path.read_text()
        assert not TIMESTAMP.search(text), (name, TIMESTAMP.search(text).group(0))
        nb = json.loads(text)
        pm = nb["metadata"].get("papermill", {})
        assert not {"start_time", "end_time", "duration"} & set(pm), name
        assert pm.get("input_path") == f"notebooks/{path.name}", name
        assert nb["metadata"]["kernelspec"]["name"] != "herdrl-reproduce", name
        source = json.loads((ROOT / "notebooks" / path.name).read_text())
        ids = [c["id"] for c in nb["cells"] if c["id"] != "injected-parameters"]
        assert ids == [c["id"] for c in source["cells"]], name
        for cell in nb["cells"]:
            assert "execution" not in cell["metadata"], name
            assert not {"start_time", "end_time", "duration"} & \
                set(cell["metadata"].get("papermill", {})), name
            outputs = cell.get("outputs", [])
            for a, b in pairwise(outputs):
                assert not (a["output_type"] == b["output_type"] == "stream"
                            and a["name"] == b["name"]), (name, "unmerged stream outputs")
