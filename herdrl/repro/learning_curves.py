"""Learning curves: our training logs beside the authors' `data.txt` (reference §10).

The authors' file (copied as `<authors_dir>/<single|multi>/<Folder>/train_curve.txt`) has one
whitespace-separated row per 100 training episodes, columns c1..c5 = mean total reward, mean
average return, mean Discomfort steps per episode, mean nav time (collision or timeout counted as
30 s), mean steps (a timeout counted as 120); its first row is all zeros at episode 0 (a
placeholder, not a measurement: it is dropped here). Our trainer writes
`data/runs/<scenario>/<method>/seed<k>/train_log.csv` with the same five quantities per 100
episodes (column `episode` = episodes finished at the row) plus success/collision/timeout
rates, and `val_log.csv` (validation every 500 episodes, episode 0 included).

**Cache.** The authors' files are not committed (their repository has no licence), but the
numbers parsed from them are facts: `load_authors_curves` keeps them in
`data/results/authors_curves/<variant>.csv` (method, episode and the five quantities, exact
float reprs; the `.json` beside it names each source file and its sha256_16; HERDRL_CURVES_DIR
moves it). Where the release folder is here its files are parsed and the cache rewritten if it
differs; where it is not (a fresh clone) the cache is drawn, so the figure comes out the same.
Where neither is there, the figure says so once, under its title.
"""
from __future__ import annotations

import csv
import hashlib
import io
import json
import logging
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from herdrl.policies.authors import AUTHORS_MODELS
from herdrl.repro.figure_files import previous_table, relative, save_outputs
from herdrl.sim.config import Scenario
from herdrl.sim.variants import TRAIN_SCENARIO
from herdrl.util.atomic import write_texts_if_changed
from herdrl.util.paths import ROOT

log = logging.getLogger(__name__)

# (column, axis label) of the five data.txt quantities, in the authors' column order
QUANTITIES: tuple[tuple[str, str], ...] = (
    ("total_reward", "total reward per episode"),
    ("average_return", "average return"),
    ("discomfort_steps", "discomfort steps per episode"),
    ("nav_time", "navigation time (s; failure = 30 s)"),
    ("steps", "steps per episode (timeout = 120)"),
)
EPISODES_PER_ROW = 100
METHOD_ORDER = ("her-drl", "her-drl-nocate", "hor-drl", "hor-drl-nocate", "lm-sarl", "lstm-rl",
                "st2", "gat-drl")
METHOD_COLOURS = dict(zip(METHOD_ORDER, ("tab:red", "tab:orange", "tab:blue", "tab:cyan",
                                         "tab:green", "tab:purple", "tab:brown", "tab:pink")))


def method_colour(method: str) -> str:
    return METHOD_COLOURS.get(method, "tab:gray")


def read_authors_curve(path) -> pd.DataFrame:
    """One authors' train_curve.txt as a DataFrame (episode + the five quantities), without
    the all-zero first row."""
    data = np.loadtxt(path, ndmin=2)
    if data.shape[1] != len(QUANTITIES):
        raise ValueError(f"{path}: expected {len(QUANTITIES)} columns, got {data.shape[1]}")
    frame = pd.DataFrame(data, columns=[q for q, _ in QUANTITIES])
    frame.insert(0, "episode", np.arange(len(frame)) * EPISODES_PER_ROW)
    return frame.iloc[1:].reset_index(drop=True)


def authors_curves(authors_dir, variant: str) -> dict[str, pd.DataFrame]:
    """method -> the authors' curve for every released model of `variant` (empty when the
    folder is absent)."""
    base = Path(authors_dir) / variant
    out = {}
    for (var, folder), method in AUTHORS_MODELS.items():
        path = base / folder / "train_curve.txt"
        if var == variant and path.is_file():
            out[method] = read_authors_curve(path)
    return dict(sorted(out.items(), key=lambda kv: _method_rank(kv[0])))


def _method_rank(method: str) -> int:
    return METHOD_ORDER.index(method) if method in METHOD_ORDER else len(METHOD_ORDER)


# -- the cache of the authors' curves ---------------------------------------------------------

DEFAULT_CURVES_DIR = ROOT / "data" / "results" / "authors_curves"
CURVE_COLUMNS = ("method", "episode") + tuple(q for q, _ in QUANTITIES)


def curves_cache_dir() -> Path:
    env = os.environ.get("HERDRL_CURVES_DIR")
    return Path(env) if env else DEFAULT_CURVES_DIR


def _sha16(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def curves_csv(curves: dict[str, pd.DataFrame]) -> str:
    """One row per (method, episode), floats as their shortest exact repr."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CURVE_COLUMNS)
    for method, curve in curves.items():
        for row in curve.itertuples(index=False):
            writer.writerow([method, int(row.episode),
                             *(repr(float(getattr(row, q))) for q, _ in QUANTITIES)])
    return buf.getvalue()


def read_cached_curves(variant: str, directory: Path | None = None) -> dict[str, pd.DataFrame]:
    """method -> curve of the cached authors' curves of `variant` (empty without a cache)."""
    path = (Path(directory) if directory is not None else curves_cache_dir()) / f"{variant}.csv"
    if not path.is_file():
        return {}
    rows: dict[str, list] = {}
    with path.open(newline="") as fh:  # float() of each repr: exactly the numbers written
        for row in csv.DictReader(fh):
            rows.setdefault(row["method"], []).append(
                [int(row["episode"]), *(float(row[q]) for q, _ in QUANTITIES)])
    out = {m: pd.DataFrame(r, columns=list(CURVE_COLUMNS[1:])) for m, r in rows.items()}
    return dict(sorted(out.items(), key=lambda kv: _method_rank(kv[0])))


def write_cached_curves(variant: str, curves: dict[str, pd.DataFrame], sources: dict,
                        directory: Path | None = None) -> tuple[Path, bool]:
    """Store `curves` (sources: method -> {"file", "sha256_16"}) as the cache of `variant`;
    (csv path, True when something was written: an identical cache is left alone)."""
    directory = Path(directory) if directory is not None else curves_cache_dir()
    path = directory / f"{variant}.csv"
    text = curves_csv(curves)
    meta = json.dumps({
        "variant": variant, "sources": sources,
        "about": "numbers parsed from the authors' released train_curve.txt (their data.txt): "
                 "one row per 100 training episodes, the all-zero first row dropped "
                 "(herdrl.repro.learning_curves.read_authors_curve); the files themselves are not "
                 "committed"}, indent=1, sort_keys=True) + "\n"
    return path, write_texts_if_changed({path: text, path.with_suffix(".json"): meta})


@dataclass
class AuthorsCurves:
    """The authors' curves of one variant and where they came from: origin 'release' (parsed
    from the folder now), 'cache' (the committed numbers), 'release + cache' or 'none' (then
    `note` says why, without absolute paths)."""

    variant: str
    curves: dict[str, pd.DataFrame]
    origin: str
    note: str | None = None
    from_cache: list[str] = field(default_factory=list)
    cache_written: bool = False


def load_authors_curves(authors_dir, variant: str, *, directory: Path | None = None,
                        write_cache: bool = True) -> AuthorsCurves:
    """The authors' curves of `variant`: parsed from `authors_dir` where its files are (the
    cache is then rewritten when it differs, unless write_cache=False), the cached numbers for
    the others."""
    authors_dir = Path(authors_dir) if authors_dir is not None else None
    parsed = authors_curves(authors_dir, variant) if authors_dir is not None else {}
    cached = read_cached_curves(variant, directory)
    curves = dict(cached) | parsed
    curves = dict(sorted(curves.items(), key=lambda kv: _method_rank(kv[0])))
    written = False
    if parsed and write_cache:
        sources = {}
        for (var, folder), method in AUTHORS_MODELS.items():
            path = authors_dir / var / folder / "train_curve.txt"
            if var == variant and method in parsed:
                sources[method] = {"file": f"{var}/{folder}/train_curve.txt",
                                   "sha256_16": _sha16(path)}
        if set(parsed) >= set(cached):
            _, written = write_cached_curves(variant, curves, sources, directory)
    from_cache = [m for m in curves if m not in parsed]
    origin = ("none" if not curves else "release" if not from_cache
              else "cache" if not parsed else "release + cache")
    note = None
    if not curves:
        where = relative(directory if directory is not None else curves_cache_dir())
        note = ("the authors' curves are not available: no train_curve.txt under authors_dir "
                f"and no cached copy ({where}/{variant}.csv)")
    return AuthorsCurves(variant, curves, origin, note, from_cache, written)


@dataclass(frozen=True)
class Run:
    """One of our training runs: `train` (train_log.csv) and `val` (val_log.csv or None)."""

    scenario: str
    method: str
    seed: int
    path: Path
    train: pd.DataFrame
    val: pd.DataFrame | None

    @property
    def variant(self) -> str:
        return "multi" if Scenario.parse(self.scenario).multi_robot else "single"

    @property
    def label(self) -> str:
        where = "" if TRAIN_SCENARIO[self.variant] == self.scenario else f", {self.scenario}"
        return f"ours {self.method} seed {self.seed}{where}"


def _read_csv(path: Path) -> pd.DataFrame | None:
    try:
        # a log being written may end in a partial line
        frame = pd.read_csv(path, on_bad_lines="skip")
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as err:
        log.warning("skipping %s: %s", path, err)
        return None
    return frame.apply(pd.to_numeric, errors="coerce").dropna(subset=["episode"])


def find_runs(runs_dir) -> list[Run]:
    """Every `<runs_dir>/<scenario>/<method>/seed<k>/train_log.csv` with at least one row."""
    runs = []
    for path in sorted(Path(runs_dir).glob("*/*/seed*/train_log.csv")):
        seed_dir = path.parent
        scenario, method = seed_dir.parent.parent.name, seed_dir.parent.name
        if not re.fullmatch(r"seed\d+", seed_dir.name):
            continue
        try:
            scenario = str(Scenario.parse(scenario))
        except ValueError:
            continue
        train = _read_csv(path)
        if train is None or train.empty:
            continue
        missing = [q for q, _ in QUANTITIES if q not in train.columns]
        if missing:
            log.warning("skipping %s: no column(s) %s", path, missing)
            continue
        val = _read_csv(seed_dir / "val_log.csv") if (seed_dir / "val_log.csv").is_file() \
            else None
        runs.append(Run(scenario, method, int(seed_dir.name[4:]), path, train, val))
    return sorted(runs, key=lambda r: (r.scenario, _method_rank(r.method), r.method, r.seed))


def _smooth(values: pd.Series, window: int) -> pd.Series:
    return values.rolling(window, min_periods=1).mean() if window > 1 else values


@dataclass
class SeedBand:
    """Several seeds' curves of one method: on the episodes every seed logged, the mean and
    the band from the lowest to the highest seed."""

    method: str
    seeds: list[int]
    episode: pd.Series
    mean: dict  # column -> pd.Series
    low: dict
    high: dict


def seed_bands(runs: list[Run], columns) -> tuple[list[SeedBand], list[Run]]:
    """Methods with two or more runs become bands (on their shared episodes); the others stay
    single runs. Returns (bands, single runs)."""
    by_method: dict[str, list[Run]] = {}
    for run in runs:
        by_method.setdefault(run.method, []).append(run)
    bands, singles = [], []
    for method, group in by_method.items():
        if len(group) < 2:
            singles += group
            continue
        frames = [r.train.set_index("episode") for r in group]
        shared = sorted(set.intersection(*(set(f.index) for f in frames)))
        cols = [c for c in columns if all(c in f.columns for f in frames)]
        stack = {c: pd.concat([f.loc[shared, c] for f in frames], axis=1) for c in cols}
        bands.append(SeedBand(method, [r.seed for r in group], pd.Series(shared),
                              {c: s.mean(axis=1).reset_index(drop=True) for c, s in stack.items()},
                              {c: s.min(axis=1).reset_index(drop=True) for c, s in stack.items()},
                              {c: s.max(axis=1).reset_index(drop=True) for c, s in stack.items()}))
    return bands, singles


def plot_training_curves(variant: str, runs: list[Run], authors: dict[str, pd.DataFrame], *,
                         smooth: int = 1, authors_note: str | None = None):
    """One figure for `variant`: the five data.txt quantities and the success rate against
    training episodes. Each of our runs is a solid line beside the authors' curve of the same
    method (dashed, same colour); the authors' other methods are drawn faintly behind, or in
    full colour when we have no run yet. Returns the matplotlib Figure."""
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    runs = [r for r in runs if r.variant == variant]
    ours_methods = {r.method for r in runs}
    bands, singles = seed_bands(runs, [q for q, _ in QUANTITIES] + ["success_rate"])
    fig, axes = plt.subplots(2, 3, figsize=(14, 7.6))
    axes = axes.ravel()
    for ax, (col, label) in zip(axes, QUANTITIES):
        for method, curve in authors.items():
            paired = method in ours_methods
            background = bool(runs) and not paired
            ax.plot(curve["episode"], _smooth(curve[col], smooth), color=method_colour(method),
                    lw=0.8 if background else 1.2, alpha=0.3 if background else 0.9,
                    ls="--" if paired else "-", zorder=1 if background else 2)
        for run in singles:
            ax.plot(run.train["episode"], _smooth(run.train[col], smooth),
                    color=method_colour(run.method), lw=1.6, zorder=3)
        for band in bands:
            _draw_band(ax, band, col, smooth)
        ax.set_ylabel(label, fontsize=9)
    sr = axes[len(QUANTITIES)]
    has_sr = False
    for band in bands:
        if "success_rate" in band.mean:
            _draw_band(sr, band, "success_rate", smooth)
            has_sr = True
    for run in runs:
        if "success_rate" in run.train.columns and run in singles:
            sr.plot(run.train["episode"], _smooth(run.train["success_rate"], smooth),
                    color=method_colour(run.method), lw=1.6, zorder=3)
            has_sr = True
        if run.val is not None and "success_rate" in run.val.columns:
            sr.plot(run.val["episode"], run.val["success_rate"], color=method_colour(run.method),
                    lw=0.9, ls=":", marker="o", ms=3.5, zorder=3)
            has_sr = True
            if "best" in run.val.columns and (run.val["best"] == 1).any():
                best = run.val[run.val["best"] == 1].iloc[-1]  # the checkpoint best.pt holds
                sr.plot(best["episode"], best["success_rate"], marker="*", ms=11, ls="none",
                        color=method_colour(run.method), mec="black", mew=0.6, zorder=4)
    sr.set_ylabel("success rate", fontsize=9)
    sr.set_ylim(-0.02, 1.02)
    note = "the authors' data.txt has no success rate"
    if not has_sr:
        note += "\n(ours: no run yet)"
    sr.text(0.5, 0.04 if has_sr else 0.5, note, transform=sr.transAxes, ha="center",
            va="bottom" if has_sr else "center", fontsize=8, color="0.35")
    episodes = [c["episode"].max() for c in authors.values()]
    episodes += [r.train["episode"].max() for r in runs]
    if r_val := [r.val["episode"].max() for r in runs if r.val is not None and len(r.val)]:
        episodes += r_val
    xmax = max(episodes) if episodes else 10_000
    for ax in axes:
        ax.set_xlim(0, xmax * 1.01)
        ax.set_xlabel("training episodes", fontsize=9)
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.25, lw=0.5)
    notice = None if authors else (authors_note or "the authors' curves are not available")
    handles = []
    for method in sorted(set(authors) | ours_methods, key=_method_rank):
        colour = method_colour(method)
        for run in (r for r in singles if r.method == method):
            handles.append(Line2D([], [], color=colour, lw=1.6,
                                  label=f"{run.label} ({int(run.train['episode'].max())} "
                                        "episodes)"))
        for band in (b for b in bands if b.method == method):
            handles.append(Patch(facecolor=colour, alpha=0.25, edgecolor=colour,
                                 label=f"ours {method}, mean of seeds "
                                       f"{', '.join(map(str, band.seeds))} (band: min-max)"))
        if method in authors:
            paired = method in ours_methods
            handles.append(Line2D([], [], color=colour, ls="--" if paired else "-",
                                  lw=1.2 if paired or not runs else 0.8,
                                  alpha=0.9 if paired or not runs else 0.4,
                                  label=f"authors {method}"))
    if any(r.val is not None for r in runs):
        handles.append(Line2D([], [], color="0.3", ls=":", marker="o", ms=3.5,
                              label="ours, validation (100 cases)"))
    if any(r.val is not None and "best" in r.val.columns for r in runs):
        handles.append(Line2D([], [], color="0.5", ls="none", marker="*", ms=10, mec="black",
                              mew=0.6, label="ours, best validation return (best.pt)"))
    columns = _legend(fig, handles)
    scenario = TRAIN_SCENARIO[variant]
    what = (f"{len(runs)} run{'s' if len(runs) > 1 else ''} of ours" if runs
            else "no run of ours yet")
    smoothing = f", rolling mean over {smooth} rows" if smooth > 1 else ""
    fig.suptitle(f"Learning curves, {variant} robot ({scenario}): {what} vs the authors' "
                 f"data.txt (means over each 100 training episodes{smoothing})", fontsize=11)
    top = 0.96
    if notice:  # said once, under the title, clear of the panels
        fig.text(0.5, 0.945, notice, ha="center", va="top", fontsize=9, color="0.25")
        top = 0.925
    rows = -(-len(handles) // columns) if handles else 0
    fig.tight_layout(rect=(0, 0.035 * rows + 0.01, 1, top))
    return fig


def _legend(fig, handles: list, most: int = 6) -> int:
    """A figure legend under the panels with as many columns (at most `most`) as fit the
    figure's width; returns the column count (1 where there are no handles)."""
    if not handles:
        return 1
    width = fig.get_figwidth() * fig.dpi
    renderer = fig.canvas.get_renderer()
    for columns in range(min(len(handles), most), 0, -1):
        legend = fig.legend(handles=handles, loc="lower center", ncol=columns, fontsize=8,
                            frameon=False)
        if legend.get_window_extent(renderer).width <= 0.98 * width or columns == 1:
            return columns
        legend.remove()
    return 1


def _draw_band(ax, band: SeedBand, col: str, smooth: int) -> None:
    colour = method_colour(band.method)
    ax.fill_between(band.episode, _smooth(band.low[col], smooth),
                    _smooth(band.high[col], smooth), color=colour, alpha=0.3, lw=0, zorder=2.5)
    ax.plot(band.episode, _smooth(band.mean[col], smooth), color=colour, lw=1.6, zorder=3)


def final_means(variant: str, runs: list[Run], authors: dict[str, pd.DataFrame],
                window: int = 10) -> pd.DataFrame:
    """Means over the last `window` rows (1000 episodes) of every curve of `variant`: the
    authors' (who = 'authors') and each of our runs (who = 'ours seed k'); the same columns
    always, success_rate empty for the authors (their data.txt has none)."""
    rows = []
    for method, curve in authors.items():
        tail = curve.tail(window)
        rows.append({"who": "authors", "method": method,
                     "episodes": int(curve["episode"].max()),
                     **{q: tail[q].mean() for q, _ in QUANTITIES}})
    for run in runs:
        if run.variant == variant:
            tail = run.train.tail(window)
            rows.append({"who": f"ours seed {run.seed}", "method": run.method,
                         "episodes": int(run.train["episode"].max()),
                         **{q: tail[q].mean() for q, _ in QUANTITIES},
                         "success_rate": (tail["success_rate"].mean()
                                          if "success_rate" in tail else None)})
    columns = ["who", "method", "episodes", *(q for q, _ in QUANTITIES), "success_rate"]
    table = pd.DataFrame(rows, columns=columns)
    table["episodes"] = table["episodes"].astype("Int64")
    for col in columns[3:]:
        table[col] = table[col].astype(float).round(3)
    return table


def save_training_curves(fig, table: pd.DataFrame, out_dir, variant: str, *, dpi: int = 150,
                         force: bool = False) -> tuple[bool, str]:
    """Write training_curves_<variant>.png/.pdf/.csv (the csv: `final_means`), unless the
    files there hold a curve this table lacks (e.g. the authors' ones, on a clone without the
    release and without the cache) and not force."""
    stem = f"training_curves_{variant}"
    before = previous_table(Path(out_dir) / f"{stem}.csv")
    had = set() if before is None else set(zip(before["who"].astype(str),
                                                before["method"].astype(str)))
    lost = [f"{who} {method}" for who, method in sorted(had - set(zip(table["who"],
                                                                       table["method"])))]
    return save_outputs(fig, table, out_dir, stem, lost=lost, dpi=dpi, force=force)
