"""Exploring cached evaluations case by case (the logic of notebooks/explore.ipynb).

    evs, problems = load_all(["her-drl", "hor-drl"], "5H2O", source="authors")
    disagreements(evs[0], evs[1])   # the cases where their outcomes differ
    failures(evs[0])                # collisions and timeouts, each with its replay command

Everything is read from the results cache (`herdrl.evaluation.results_cache.lookup(..., compute=False)`):
nothing is evaluated here. A request the cache does not hold raises `NotCached`, whose message
names what is cached for that method (`describe_cached`).

Per-episode distributions (`DISTRIBUTIONS`): navigation time of the successful episodes (the
paper's nav time is their mean), min separation (the clearance to the nearest human over the
episode, all episodes) and discomfort steps per episode (steps closer than the discomfort
distance to a human, all episodes).

Replay commands: `make replay POLICY=<m>[,<m2>] CASE=<c> SCENARIO=<s>` where that target loads
the very checkpoint of the evaluation (it resolves a method through `herdrl.policies.registry`: ours,
lowest seed, else the authors' release) with the default settings; otherwise
`python -m herdrl record --checkpoint <file> ... --case <c> [--humans-after-goal ...]`.
"""
from __future__ import annotations

import json
import shlex
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np

from herdrl.evaluation import results_cache as rc
from herdrl.policies import registry
from herdrl.sim.config import EnvConfig, Scenario
from herdrl.sim.metrics import EpisodeRecord
from herdrl.sim.settings import EvalSettings

DEFAULT_OUT = "explore_out"  # the notebook's out_dir default (git-ignored)
STATUSES = ("success", "collision", "timeout")
FAILURES = ("collision", "timeout")
DEFAULT_HUMANS_AFTER_GOAL = EnvConfig.humans_after_goal
DEFAULT_BACKEND = "numba"


@dataclass(frozen=True)
class Distribution:
    title: str
    unit: str
    successes_only: bool


DISTRIBUTIONS = {
    "nav_time": Distribution("navigation time (successful episodes)", "s", True),
    "min_separation": Distribution("min separation to a human (all episodes)", "m", False),
    "discomfort_steps": Distribution("discomfort steps per episode (all episodes)", "steps",
                                     False),
}
# the per-case columns the disagreement and failure tables show
CASE_COLUMNS = ("status", "steps", "nav_time", "min_separation", "discomfort_steps")


class NotCached(LookupError):
    """The requested evaluation is not in the results cache; the message says what is."""


# -- what the cache holds -------------------------------------------------------------------

@dataclass(frozen=True)
class CachedEntry:
    """One cached evaluation: whose checkpoint it is (method, variant, source, seed) and the
    cache key it is stored under (rc.CacheKey: scenario, settings, case range)."""

    method: str
    variant: str
    source: str
    seed: int | None
    key: rc.CacheKey

    def __getattr__(self, name: str):
        """The key's fields as the entry's own: e.scenario, e.humans_after_goal, e.first..."""
        if name in _KEY_FIELDS:
            return getattr(self.key, name)
        raise AttributeError(f"{type(self).__name__!s} has no attribute {name!r}")

    @property
    def sha(self) -> str:
        """The checkpoint's content hash (16 hex digits)."""
        return self.key.checkpoint


_KEY_FIELDS = frozenset(f.name for f in fields(rc.CacheKey))


def _parse_index_key(ikey: str) -> tuple[str, str, str, int | None] | None:
    parts = ikey.split("/")
    if len(parts) == 3:
        return parts[0], parts[1], parts[2], None
    if len(parts) == 4 and parts[3].startswith("seed") and parts[3][4:].isdigit():
        return parts[0], parts[1], parts[2], int(parts[3][4:])
    return None


def cached_entries(directory: Path | None = None) -> list[CachedEntry]:
    """Every cached evaluation of a checkpoint the cache's index knows, sorted (without
    `directory`: those of every folder the cache reads, rc.read_dirs(), once each)."""
    directories = [Path(directory)] if directory else rc.read_dirs()
    out = []
    for folder in directories:
        for entry in _entries_in(folder):
            if entry not in out:
                out.append(entry)
    return sorted(out, key=lambda e: (e.method, e.variant, e.source, e.seed or -1,
                                      e.humans_after_goal, e.scenario, e.first))


def _entries_in(directory: Path) -> list[CachedEntry]:
    out = []
    for ikey, info in rc.read_index(directory)["checkpoints"].items():
        parsed = _parse_index_key(ikey)
        if parsed is None:
            continue
        sha = info["sha256_16"]
        for path in sorted(directory.glob(f"{sha}_*.json")):
            try:
                key = json.loads(path.read_text())["cache_key"]
            except (ValueError, KeyError, TypeError):
                continue
            if not path.with_suffix(".csv").is_file() or key.get("checkpoint") != sha:
                continue
            try:
                cache_key = rc.CacheKey(**{f: key[f] for f in _KEY_FIELDS if f in key})
            except TypeError:  # a key without the fields CacheKey needs
                continue
            out.append(CachedEntry(*parsed, cache_key))
    return out


def _scenario_order(name: str) -> tuple[int, int]:
    s = Scenario.parse(name)
    return s.other_robots > 0, s.humans, s.other_robots


def _source_label(source: str, seed: int | None) -> str:
    text = registry.SOURCE_LABELS.get(source, source)
    return text + (f" seed {seed}" if seed is not None else "")


def describe_cached(entries: Sequence[CachedEntry], method: str | None = None) -> str:
    """One line per cached checkpoint (of `method`, or all): its scenarios per setting."""
    groups: dict = {}
    for e in entries:
        if method is not None and e.method != method:
            continue
        where = groups.setdefault((e.method, e.source, e.seed), {})
        setting = (e.humans_after_goal, e.backend, e.phase, e.first, e.cases)
        where.setdefault(setting, set()).add(e.scenario)
    if not groups:
        return (f"nothing cached for {method}" if method else "the cache is empty") + \
            f" (in {rc.cache_dir()})"
    lines = []
    for (m, source, seed), settings in sorted(groups.items(), key=lambda g: (g[0][0], g[0][1],
                                                                            g[0][2] or -1)):
        parts = []
        for (hag, backend, phase, first, cases), scenarios in sorted(settings.items()):
            extra = "" if backend == DEFAULT_BACKEND else f", {backend}"
            rng = f"{phase} cases {first}-{first + cases - 1}"
            parts.append(f"{hag}{extra}: {' '.join(sorted(scenarios, key=_scenario_order))} "
                         f"({rng})")
        lines.append(f"{m} ({_source_label(source, seed)}): " + "; ".join(parts))
    return "\n".join(lines)


def cached_frame(entries: Sequence[CachedEntry]):
    """pandas DataFrame: one row per cached (method, source, seed, setting, case range), its
    scenarios in one column."""
    import pandas as pd

    rows: dict = {}
    for e in entries:
        key = (e.method, _source_label(e.source, e.seed), e.humans_after_goal, e.backend,
               f"{e.phase} {e.first}-{e.first + e.cases - 1}")
        rows.setdefault(key, []).append(e.scenario)
    return pd.DataFrame([(*k, " ".join(sorted(v, key=_scenario_order)))
                         for k, v in sorted(rows.items())],
                        columns=["method", "source", "humans after goal", "backend", "cases",
                                 "scenarios"])


# -- loading one evaluation from the cache --------------------------------------------------

@dataclass(frozen=True)
class Evaluation:
    """One cached evaluation: its per-case records and how to replay one of its cases."""

    method: str
    source: str
    seed: int | None
    scenario: str
    humans_after_goal: str
    backend: str
    profile: str
    records: tuple[EpisodeRecord, ...]
    cache_label: str  # "cached" / "cached, first n of N cases"
    checkpoint: str  # the checkpoint file (relative to the repository), here or not
    make_replay: bool  # `make replay POLICY=<method>` loads this very checkpoint
    replay_needs: str | None = None  # the command that produces the missing checkpoint file
    label: str = ""  # the name tables and plots use (unique among the loaded ones)

    @property
    def name(self) -> str:
        return self.label or self.method

    @property
    def description(self) -> str:
        return (f"{self.method} ({_source_label(self.source, self.seed)}) on {self.scenario}, "
                f"humans after goal '{self.humans_after_goal}', {len(self.records)} cases "
                f"({self.cache_label}), profile {self.profile}")

    @property
    def stochastic(self) -> bool:
        return rc.stochastic(self.method, self.profile)

    def by_case(self) -> dict[int, EpisodeRecord]:
        return {r.case: r for r in self.records}


def _checkpoint_file(k: rc.Known) -> str:
    if k.path is not None:
        return rc._relative(k.path)
    info = rc.read_index()["checkpoints"].get(k.index_key, {})
    if info.get("path"):
        return info["path"]
    if k.source == "authors":
        return rc._relative(registry.authors_path(k.method, k.variant))
    return rc._relative(registry.run_dir(registry.TRAIN_SCENARIO[k.variant], k.method,
                                         k.seed or 0) / "best.pt")


def make_replay_loads(k: rc.Known) -> bool:
    """Whether `make replay POLICY=<method>` (registry.resolve: ours with the lowest seed, else
    the authors' release) loads the checkpoint `k`, once its file is here."""
    ours = rc.known_checkpoints(k.method, k.variant, "ours")
    ours_files = [o for o in ours if o.path is not None]
    if k.source == "ours":
        pool = ours_files or ours
        return bool(pool) and pool[0].seed == k.seed and pool[0].sha == k.sha
    return k.source == "authors" and not ours_files


def _max_cached_cases(sha: str, scenario: str, humans_after_goal: str, backend: str) -> int:
    best = 0
    for e in cached_entries():
        if (e.sha, e.scenario, e.humans_after_goal, e.backend, e.phase, e.first) == \
                (sha, scenario, humans_after_goal, backend, "test", 0):
            best = max(best, e.cases)
    return best


def load_evaluation(method: str, scenario: str, *, source: str = "authors",
                    humans_after_goal: str = DEFAULT_HUMANS_AFTER_GOAL, seed: int | None = None,
                    cases: int | None = None, backend: str = DEFAULT_BACKEND) -> Evaluation:
    """The cached test-case evaluation of `method` (checkpoint from `source`: authors | ours;
    ours: `seed`, default the lowest) on `scenario`, cases 0..cases-1 (None: all cached).
    Raises NotCached (naming what is cached) or ValueError (a bad scenario, setting, case
    count or source)."""
    evaluation = EvalSettings.of(scenario, humans_after_goal=humans_after_goal, backend=backend,
                                 **({} if cases is None else {"cases": cases}))
    scen, variant = str(evaluation.scenario), evaluation.variant
    if source not in registry.SOURCES:
        raise ValueError(f"source must be one of {', '.join(registry.SOURCES)}, got {source!r}")
    what = (f"{method} ({_source_label(source, seed)}) on {scen}, humans after goal "
            f"'{humans_after_goal}'")

    def missing(why: str) -> NotCached:
        cached = describe_cached(cached_entries(), method)
        return NotCached(f"{what}: {why}. This notebook only reads the cache (nothing is "
                         f"evaluated here). Cached for {method}:\n{cached}")

    known = rc.known_checkpoints(method, variant, source)
    if seed is not None:
        known = [k for k in known if k.seed == seed]
    if not known:
        raise missing(f"no {variant}-robot checkpoint of it here and none in the cache's index")
    k = known[0]
    n = cases if cases is not None else _max_cached_cases(k.sha, scen, humans_after_goal,
                                                          backend)
    if n <= 0:
        indexed = rc.read_index()["checkpoints"].get(k.index_key, {}).get("sha256_16")
        if k.path is not None and indexed not in (None, k.sha):
            raise missing(f"not in the cache: the checkpoint file here ({rc._relative(k.path)}, "
                          f"sha256 {k.sha}) is not the one the cache holds results of "
                          f"({indexed}); `python -m herdrl.repro.reproduce table1 table2` evaluates "
                          "and caches it")
        raise missing("not in the cache")
    try:
        res = rc.lookup(k, evaluation.but(cases=n), compute=False)
    except rc.NotAvailable as err:
        raise missing(f"not in the cache for {n} cases ({str(err).split(': ', 1)[-1]})") \
            from None
    needs = None if k.path is not None else registry.produce_command(method, variant, source)
    return Evaluation(method, source, k.seed, scen, humans_after_goal, backend,
                      res.key.profile, tuple(res.records), res.label, _checkpoint_file(k),
                      make_replay_loads(k), needs)


def unique_labels(evs: Sequence[Evaluation]) -> list[Evaluation]:
    """The evaluations labelled by method, with the source added where a method repeats."""
    counts: dict[str, int] = {}
    for ev in evs:
        counts[ev.method] = counts.get(ev.method, 0) + 1
    out = []
    for ev in evs:
        label = ev.method if counts[ev.method] == 1 else \
            f"{ev.method} ({_source_label(ev.source, ev.seed)})"
        out.append(replace(ev, label=label))
    return out


def load_all(methods: Sequence[str] | str, scenario: str, *,
             source: str | Sequence[str] = "authors",
             humans_after_goal: str = DEFAULT_HUMANS_AFTER_GOAL, seed: int | None = None,
             cases: int | None = None, backend: str = DEFAULT_BACKEND
             ) -> tuple[list[Evaluation], list[str]]:
    """(the evaluations found, one message per request that is not in the cache). `source` is
    one source for every method or one per method."""
    methods = [methods] if isinstance(methods, str) else list(methods)
    sources = [source] * len(methods) if isinstance(source, str) else list(source)
    if len(sources) != len(methods):
        raise ValueError(f"source: one for all methods or one per method ({len(methods)}), "
                         f"got {len(sources)}")
    evs, problems = [], []
    for method, src in zip(methods, sources):
        try:
            evs.append(load_evaluation(method, scenario, source=src,
                                       humans_after_goal=humans_after_goal, seed=seed,
                                       cases=cases, backend=backend))
        except (NotCached, ValueError) as err:
            problems.append(str(err))
    return unique_labels(evs), problems


# -- replay commands ------------------------------------------------------------------------

def _file_name(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "-" for c in text)


def _replay_name(ev: Evaluation) -> str:
    if ev.make_replay:
        return ev.method
    return f"{ev.method}-{ev.source}" + (f"-seed{ev.seed}" if ev.seed is not None else "")


def replay_command(evs: Sequence[Evaluation] | Evaluation, case: int) -> str:
    """The one command that records `case` of these evaluations (the same scenario and
    settings) side by side as a rerun replay."""
    evs = [evs] if isinstance(evs, Evaluation) else list(evs)
    if not evs:
        raise ValueError("replay_command needs at least one evaluation")
    first = evs[0]
    for ev in evs[1:]:
        if (ev.scenario, ev.humans_after_goal, ev.backend) != \
                (first.scenario, first.humans_after_goal, first.backend):
            raise ValueError("one replay needs the same scenario and settings for all")
    methods = [ev.method for ev in evs]
    defaults = (first.humans_after_goal == DEFAULT_HUMANS_AFTER_GOAL
                and first.backend == DEFAULT_BACKEND)
    if defaults and all(ev.make_replay for ev in evs) and len(set(methods)) == len(methods):
        return f"make replay POLICY={','.join(methods)} CASE={int(case)} SCENARIO={first.scenario}"
    parts = ["python -m herdrl record"]
    parts += [f"--checkpoint {shlex.quote(ev.checkpoint)}" for ev in evs]
    parts.append(f"--scenario {first.scenario} --case {int(case)}")
    if first.humans_after_goal != DEFAULT_HUMANS_AFTER_GOAL:
        parts.append(f"--humans-after-goal {first.humans_after_goal}")
    if first.backend != DEFAULT_BACKEND:
        parts.append(f"--backend {first.backend}")
    names = "+".join(_file_name(_replay_name(ev)) for ev in evs)
    setting = "" if first.humans_after_goal == DEFAULT_HUMANS_AFTER_GOAL else \
        f"_{first.humans_after_goal}"
    parts.append(f"--out replays/{names}_{first.scenario}{setting}_case{int(case)}.rrd")
    return " ".join(parts)


def replay_notes(evs: Sequence[Evaluation]) -> list[str]:
    """What a reader must know before running the replay commands of these evaluations."""
    notes = []
    for ev in evs:
        if ev.replay_needs:
            notes.append(f"{ev.name}: its checkpoint {ev.checkpoint} is not here; first run "
                         f"`{ev.replay_needs}`")
        if not ev.make_replay:
            why = ("`make replay POLICY=" + ev.method + "` would load another checkpoint"
                   + (" (ours)" if ev.source == "authors" else ""))
            notes.append(f"{ev.name}: replayed with --checkpoint {ev.checkpoint}: {why}")
        if ev.stochastic:
            notes.append(f"{ev.name}: keeps its dropout on at test time; a replay draws other "
                         "dropout masks than the cached evaluation, so its outcome may differ")
    return notes


# -- per-episode distributions --------------------------------------------------------------

def values(ev: Evaluation, metric: str) -> np.ndarray:
    """The per-episode values of `metric` (see DISTRIBUTIONS) of one evaluation."""
    if metric not in DISTRIBUTIONS:
        raise KeyError(f"unknown metric {metric!r}; one of {', '.join(DISTRIBUTIONS)}")
    records = [r for r in ev.records
               if r.status == "success" or not DISTRIBUTIONS[metric].successes_only]
    return np.array([getattr(r, metric) for r in records], dtype=float)


def ecdf(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sorted values, fraction of values <= each)."""
    x = np.sort(np.asarray(x, dtype=float))
    return x, np.arange(1, x.size + 1) / max(x.size, 1)


def episodes_frame(evs: Sequence[Evaluation]):
    """pandas DataFrame, one row per (evaluation, case): every EpisodeRecord column."""
    import pandas as pd

    rows = [{"evaluation": ev.name, "method": ev.method,
             "source": _source_label(ev.source, ev.seed), **r.as_row()}
            for ev in evs for r in ev.records]
    return pd.DataFrame(rows, columns=["evaluation", "method", "source",
                                       *EpisodeRecord.columns()])


def summary_frame(evs: Sequence[Evaluation]):
    """pandas DataFrame, one row per evaluation: outcome counts and, per distribution, its
    mean, median and 10th / 90th percentiles."""
    import pandas as pd

    rows = []
    for ev in evs:
        status = [r.status for r in ev.records]
        row = {"evaluation": ev.name, "cases": len(status),
               **{s: status.count(s) for s in STATUSES}}
        for metric in DISTRIBUTIONS:
            v = values(ev, metric)
            stats = (np.mean(v), *np.percentile(v, [50, 10, 90])) if v.size else (np.nan,) * 4
            for name, x in zip(("mean", "median", "p10", "p90"), stats):
                row[f"{metric} {name}"] = float(x)
        rows.append(row)
    return pd.DataFrame(rows)


def _edges(metric: str, x: np.ndarray, bins: int) -> np.ndarray:
    """Histogram bin edges: whole steps for the discomfort steps, multiples of dt for the
    navigation time (its values are multiples of dt; other edges alias), else `bins` bins."""
    if not x.size:
        return np.histogram_bin_edges([0, 1], bins=bins)
    if metric in ("discomfort_steps", "nav_time"):
        unit = 1.0 if metric == "discomfort_steps" else EnvConfig().dt
        step = unit * max(1, int(np.ceil((x.max() - x.min()) / unit / bins)))
        return np.arange(x.min() - step / 2, x.max() + step, step)
    return np.histogram_bin_edges(x, bins=bins)


def plot_distributions(evs: Sequence[Evaluation], metrics: Sequence[str] = tuple(DISTRIBUTIONS),
                       bins: int = 30):
    """A matplotlib Figure: per metric a histogram (left) and the ECDF (right) of every
    evaluation."""
    import matplotlib.pyplot as plt

    cfg = EnvConfig()
    fig, axes = plt.subplots(len(metrics), 2, figsize=(11, 3.2 * len(metrics)), squeeze=False)
    for (hist, cdf), metric in zip(axes, metrics):
        d = DISTRIBUTIONS[metric]
        data = {ev.name: values(ev, metric) for ev in evs}
        finite = np.concatenate([v[np.isfinite(v)] for v in data.values()] or [np.zeros(0)])
        edges = _edges(metric, finite, bins)
        for name, v in data.items():
            v = v[np.isfinite(v)]
            hist.hist(v, bins=edges, histtype="step", linewidth=1.5, label=f"{name} (n={v.size})")
            x, y = ecdf(v)
            cdf.step(x, y, where="post", label=name)
        hist.set_xlabel(f"{d.title} [{d.unit}]")
        hist.set_ylabel("episodes")
        cdf.set_xlabel(f"{d.title} [{d.unit}]")
        cdf.set_ylabel("fraction of episodes ≤ x")
        cdf.set_ylim(0, 1.02)
        if metric == "min_separation":
            for x, what in ((0.0, "collision"), (cfg.reward.discomfort_dist, "discomfort")):
                for ax in (hist, cdf):
                    ax.axvline(x, color="grey", linestyle=":", linewidth=1)
                hist.annotate(what, (x, 1), xycoords=("data", "axes fraction"), fontsize=7,
                              rotation=90, va="top", ha="right", color="grey")
        hist.legend(fontsize=8)
        cdf.legend(fontsize=8, loc="lower right")
        hist.grid(alpha=0.3)
        cdf.grid(alpha=0.3)
    scen = {(ev.scenario, ev.humans_after_goal) for ev in evs}
    if len(scen) == 1:
        s, hag = scen.pop()
        fig.suptitle(f"per-episode distributions, {s}, humans after goal '{hag}'")
    fig.tight_layout()
    return fig


# -- case by case ---------------------------------------------------------------------------

def common_cases(a: Evaluation, b: Evaluation) -> list[int]:
    if (a.scenario, a.humans_after_goal) != (b.scenario, b.humans_after_goal):
        raise ValueError(f"{a.name} and {b.name} are evaluations of different settings "
                         f"({a.scenario}/{a.humans_after_goal} vs {b.scenario}/"
                         f"{b.humans_after_goal}); case numbers do not match")
    cb = set(b.by_case())
    return [c for c in a.by_case() if c in cb]


def outcome_table(a: Evaluation, b: Evaluation):
    """pandas DataFrame of case counts: rows a's outcome, columns b's, over their common
    cases (the off-diagonal cells are the disagreements)."""
    import pandas as pd

    ra, rb = a.by_case(), b.by_case()
    table = pd.DataFrame(0, index=pd.Index(STATUSES, name=a.name),
                         columns=pd.Index(STATUSES, name=b.name))
    for c in common_cases(a, b):
        table.loc[ra[c].status, rb[c].status] += 1
    return table


def _pair_rank(sa: str, sb: str) -> int:
    pair = {sa, sb}
    return 0 if pair == {"success", "collision"} else 1 if "success" in pair else 2


def disagreements(a: Evaluation, b: Evaluation):
    """pandas DataFrame: the common cases where a and b end differently (success / collision
    first, then success / timeout, then collision / timeout; by case within), with both
    sides' per-case values and the command that replays the case with both."""
    import pandas as pd

    if a.name == b.name:
        raise ValueError(f"two evaluations labelled {a.name!r}: label them apart "
                         "(unique_labels)")
    ra, rb = a.by_case(), b.by_case()
    rows = []
    for c in common_cases(a, b):
        x, y = ra[c], rb[c]
        if x.status == y.status:
            continue
        row = {"case": c, "outcome": f"{a.name} {x.status}, {b.name} {y.status}"}
        for col in CASE_COLUMNS:
            row[f"{col} ({a.name})"] = getattr(x, col)
            row[f"{col} ({b.name})"] = getattr(y, col)
        row["replay"] = replay_command([a, b], c)
        rows.append((_pair_rank(x.status, y.status), c, row))
    columns = ["case", "outcome",
               *(f"{col} ({n})" for col in CASE_COLUMNS for n in (a.name, b.name)), "replay"]
    return pd.DataFrame([r for _, _, r in sorted(rows, key=lambda t: t[:2])], columns=columns)


def failures(ev: Evaluation, statuses: Sequence[str] = FAILURES):
    """pandas DataFrame: the cases of `ev` that end in one of `statuses` (collisions first,
    then by case), their per-case values and the command that replays each."""
    import pandas as pd

    cols = ["steps", "nav_time", "min_separation", "min_other_robot_dist", "discomfort_steps"]
    order = {s: i for i, s in enumerate(statuses)}
    rows = [{"evaluation": ev.name, "case": r.case, "status": r.status,
             **{c: getattr(r, c) for c in cols}, "replay": replay_command(ev, r.case)}
            for r in sorted(ev.records, key=lambda r: (order.get(r.status, 0), r.case))
            if r.status in statuses]
    return pd.DataFrame(rows, columns=["evaluation", "case", "status", *cols, "replay"])
