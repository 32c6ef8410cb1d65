"""Where every method's checkpoints live, and which command produces a missing one.

Two sources, each with a fixed home:
- ours: `data/runs/<scenario>/<method>/seed<k>/best.pt`, written by `python -m herdrl train`
  (single-robot models are trained on 5H, multi-robot ones on 5H2O);
- the authors' release: `data/checkpoints/authors/<single|multi>/<Folder>.pt`, written by
  `python -m herdrl import-authors ../shared/authors_release` (not committed: the authors'
  repository has no licence).

HERDRL_RUNS_DIR / HERDRL_AUTHORS_DIR, where set, move the two homes for every look-up (`find`,
`resolve`, `authors_path`); they are read at each call, so a test or notebook that sets them
needs to rebind nothing. Unset, the module's RUNS_DIR / AUTHORS_DIR are used.
"""
from __future__ import annotations

import csv
import json
import os
from dataclasses import dataclass
from pathlib import Path

from herdrl.policies.authors import AUTHORS_MODELS
from herdrl.sim.variants import TRAIN_SCENARIO
from herdrl.util.paths import ROOT  # noqa: E402  (the project root)

RUNS_DIR = ROOT / "data" / "runs"
# runs trained under the authors' observation profile sit in <scenario>/<method>/ of this
# folder, out of the registry's sight ("ours" are the paper-profile runs): campaign.py trains
# them there, repro/profiles.py reads them
AUTHORS_PROFILE_FOLDER = "authors-profile"
AUTHORS_DIR = ROOT / "data" / "checkpoints" / "authors"
SOURCES = ("ours", "authors")
SOURCE_LABELS = {"ours": "ours", "authors": "authors' release"}


@dataclass(frozen=True)
class CheckpointRef:
    method: str
    variant: str  # single | multi
    source: str  # ours | authors
    path: Path
    seed: int | None = None  # training seed (ours only)

    @property
    def label(self) -> str:
        if self.source != "ours":
            return SOURCE_LABELS[self.source]
        label = f"ours seed {self.seed}"
        done, total = run_progress(self.path.parent)
        if total is not None and done < total:
            label += f" (training in progress: {done}/{total} episodes)"
        return label


def run_progress(folder: Path) -> tuple[int, int | None]:
    """(episodes validated so far, episodes of the schedule) of a training run folder, from
    val_log.csv and config.json (the schedule is None when config.json is missing)."""
    total = None
    config = folder / "config.json"
    if config.is_file():
        total = json.loads(config.read_text())["train"]["episodes"]
    done = 0
    val = folder / "val_log.csv"
    if val.is_file():
        with val.open() as fh:
            episodes = [int(row["episode"]) for row in csv.DictReader(fh) if row.get("episode")]
        done = max(episodes, default=0)
    return done, total


def runs_dir() -> Path:
    """Where ours are looked up: HERDRL_RUNS_DIR where set (read now), else RUNS_DIR."""
    env = os.environ.get("HERDRL_RUNS_DIR")
    return Path(env) if env else RUNS_DIR


def authors_dir() -> Path:
    """Where the authors' imported checkpoints are looked up: HERDRL_AUTHORS_DIR where set
    (read now), else AUTHORS_DIR."""
    env = os.environ.get("HERDRL_AUTHORS_DIR")
    return Path(env) if env else AUTHORS_DIR


def run_dir(method: str, scenario: str, seed: int) -> Path:
    """Default output folder of `python -m herdrl train`."""
    return RUNS_DIR / scenario / method / f"seed{seed}"


def authors_path(method: str, variant: str) -> Path | None:
    """Where import-authors writes this method's checkpoint (None: the authors released none)."""
    for (var, folder), m in AUTHORS_MODELS.items():
        if var == variant and m == method:
            return authors_dir() / variant / f"{folder}.pt"
    return None


def produce_command(method: str, variant: str, source: str) -> str:
    if source == "authors":
        return "python -m herdrl import-authors ../shared/authors_release"
    return (f"python -m herdrl train --policy {method} --scenario {TRAIN_SCENARIO[variant]} "
            "--seed 0")


def find(method: str, variant: str, source: str) -> list[CheckpointRef]:
    """Existing checkpoints of (method, variant) from `source`, ours sorted by seed."""
    if variant not in TRAIN_SCENARIO:
        raise ValueError(f"variant must be 'single' or 'multi', got {variant!r}")
    if source == "authors":
        path = authors_path(method, variant)
        return [CheckpointRef(method, variant, "authors", path)] if path and path.is_file() else []
    if source == "ours":
        base = runs_dir() / TRAIN_SCENARIO[variant] / method
        refs = [CheckpointRef(method, variant, "ours", p / "best.pt", int(p.name[4:]))
                for p in base.glob("seed*") if p.name[4:].isdigit() and (p / "best.pt").is_file()]
        return sorted(refs, key=lambda r: r.seed)
    raise ValueError(f"source must be one of {SOURCES}, got {source!r}")


def resolve(method: str, variant: str, source: str = "auto") -> CheckpointRef:
    """One checkpoint: `source` 'auto' prefers ours (lowest seed), then the authors' release.
    A missing one raises FileNotFoundError naming the command that produces it."""
    sources = ("ours", "authors") if source == "auto" else (source,)
    for src in sources:
        refs = find(method, variant, src)
        if refs:
            return refs[0]
    hints = "; or ".join(produce_command(method, variant, s) for s in sources
                         if s == "ours" or authors_path(method, variant) is not None)
    raise FileNotFoundError(f"no {variant}-robot {method} checkpoint ({'/'.join(sources)}); "
                            f"produce one with: {hints}")
