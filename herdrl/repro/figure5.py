"""Figure 5 as the notebook `trajectories` draws it: its settings, where the checkpoints are
looked up, and one call per variant from panels to saved files.

The panels, the drawing and the files are herdrl.repro.trajectories'; this module ties them to
the notebook's parameters and reports, one line per panel, where each panel came from.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path

from herdrl.policies import registry
from herdrl.repro import trajectories as tr
from herdrl.repro.figure_files import relative
from herdrl.repro.notebook_setup import under_root
from herdrl.sim.config import HUMANS_AFTER_GOAL_CHOICES, EnvConfig, check_choice
from herdrl.sim.scenarios import PHASES

SOURCES: tuple[str, ...] = ("authors", "ours", "auto")
# a panel's origin (trajectories.Panel.origin) as the notebook reports it
ORIGINS: dict[str, str] = {"computed": "run now",
                           "cache": "the cached rollout (no checkpoint here)",
                           "missing": "not available"}
SMOKE_DPI = 80  # the most a smoke run draws at


def use_checkpoint_dirs(runs_dir=None, authors_checkpoints_dir=None) -> None:
    """Point the registry at other checkpoint folders: the arguments, else HERDRL_RUNS_DIR /
    HERDRL_AUTHORS_DIR where set (relative paths: under the repository root); without
    either, the registry keeps its own."""
    runs_dir = runs_dir or os.environ.get("HERDRL_RUNS_DIR")
    authors_checkpoints_dir = authors_checkpoints_dir or os.environ.get("HERDRL_AUTHORS_DIR")
    if runs_dir is not None:
        registry.RUNS_DIR = under_root(runs_dir)
    if authors_checkpoints_dir is not None:
        registry.AUTHORS_DIR = under_root(authors_checkpoints_dir)


@dataclass(frozen=True)
class Figure5Settings:
    """What one Figure 5 shows and where it goes (the notebook's parameters). cache_dir None:
    trajectories.cache_dir(); smoke caps dpi at SMOKE_DPI."""

    case: int = 12
    phase: str = "test"
    methods: tuple[str, ...] = tr.PAPER_METHODS
    source: str = "authors"  # of the panels in `methods`: authors | ours | auto
    ours_methods: tuple[str, ...] = ("her-drl",)  # extra panels of ours, where they exist
    out_dir: Path = Path("paper_figures")
    humans_after_goal: str = "new-goal"
    backend: str = "numba"
    torch_seed: int = 0
    every: int = 4  # a circle every `every` steps
    label_every: float = 4.0  # a numbered dot every `label_every` s
    cache_dir: Path | None = None
    write_cache: bool = True
    force: bool = False
    smoke: bool = False
    dpi: int = 300

    def __post_init__(self) -> None:
        if int(self.case) != self.case or self.case < 0:
            raise ValueError(f"case must be a non-negative integer, got {self.case!r}")
        check_choice("phase", self.phase, PHASES)
        check_choice("source", self.source, SOURCES)
        check_choice("humans_after_goal", self.humans_after_goal, HUMANS_AFTER_GOAL_CHOICES)
        for name in ("every", "label_every", "dpi"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        object.__setattr__(self, "methods", tuple(self.methods))
        object.__setattr__(self, "ours_methods", tuple(self.ours_methods))
        object.__setattr__(self, "out_dir", under_root(self.out_dir))
        object.__setattr__(self, "cache_dir", under_root(self.cache_dir)
                           if self.cache_dir is not None else tr.cache_dir())
        if self.smoke:
            object.__setattr__(self, "dpi", min(self.dpi, SMOKE_DPI))

    @property
    def config(self) -> EnvConfig:
        return replace(EnvConfig(), humans_after_goal=self.humans_after_goal)

    def describe(self) -> str:
        """Two lines: the case and settings, then where checkpoints and rollouts are read."""
        return (f"test case {self.case}, humans after goal: {self.humans_after_goal}, ORCA "
                f"backend {self.backend}\n"
                f"checkpoints: {relative(registry.RUNS_DIR)} (ours), "
                f"{relative(registry.AUTHORS_DIR)} (authors); cached rollouts: "
                f"{relative(self.cache_dir)}")


def panel_line(p: tr.Panel) -> str:
    """Where one panel came from, e.g. '  HeR-DRL (authors' release): run now'."""
    extra = (", cache entry written" if p.cache_written else "") if p.drawn else f": {p.note}"
    return f"  {tr.NAMES.get(p.method, p.method)} ({p.label}): {ORIGINS[p.origin]}{extra}"


def draw(settings: Figure5Settings, variant: str, log=print):
    """Figure 5 of one variant: its panels (checkpoint, else cached rollout), the figure and
    its table, saved under settings.out_dir unless that would lose a panel (see
    trajectories.save_figure5). Logs one line per panel and the save message; returns
    (figure, table)."""
    s, config = settings, settings.config
    panels = tr.figure5_panels(variant, case=s.case, methods=s.methods, source=s.source,
                               ours_methods=s.ours_methods, phase=s.phase, config=config,
                               backend=s.backend, torch_seed=s.torch_seed,
                               directory=s.cache_dir, write_cache=s.write_cache)
    for p in panels:
        log(panel_line(p))
    fig = tr.plot_figure5(panels, variant, case=s.case, phase=s.phase,
                          humans_after_goal=s.humans_after_goal, every=s.every,
                          label_every=s.label_every, circle_radius=config.circle_radius)
    table = tr.figure5_table(panels, variant, s.case)
    _, message = tr.save_figure5(fig, table, s.out_dir, variant, dpi=s.dpi, force=s.force)
    log(message)
    return fig, table
