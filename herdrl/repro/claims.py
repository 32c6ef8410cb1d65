"""The paper's numerical claims, checked against its own tables and against evaluations.

Each claim is one function of a *source*: `PaperSource` (the paper's printed numbers, point
values) or `MeasuredSource` (per-case records of evaluations in our simulator, e.g. the
authors' released checkpoints under one humans-after-goal setting). Comparisons between two
methods are paired over the test cases both were run on, with a percentile bootstrap 95 %
interval (herdrl.repro.stats); a comparison is *resolved* when its interval excludes zero.

Verdicts: `supported`, `contradicted`, `not resolved at 95 %`, or `not evaluated` (a method
the claim needs has no result from that source). For the paper's own numbers (no intervals)
a claim is either supported or contradicted by them.

A source may name methods it has no results for yet (`may_leave_out`, e.g. ST2 for our
trainings until its runs exist). A claim that compares HeR-DRL with such a method among
others is then checked against the others, and its verdict says so: "supported without ST2".
A claim about that method itself (HeR-DRL second to ST2) stays `not evaluated`.
"""
from __future__ import annotations

import copy
import itertools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from herdrl.repro.paper_values import (
    COLUMNS,
    DISPLAY_NAMES,
    TABLE_II_SCENARIOS,
    paper_value,
)
from herdrl.repro.stats import (
    CaseArrays,
    estimate,
    paired_mean,
    percentile,
    resample_indices,
)

SUPPORTED, CONTRADICTED, UNRESOLVED, NOT_EVALUATED = (
    "supported", "contradicted", "not resolved at 95 %", "not evaluated")

SINGLE = ("lstm-rl", "lm-sarl", "st2", "hor-drl")  # the paper's Table I rows besides HeR-DRL
MULTI = ("lstm-rl", "lm-sarl", "st2", "hor-drl-nocate", "hor-drl", "her-drl-nocate")
BASELINES = ("lstm-rl", "lm-sarl", "st2")
TABLE_II_METHODS = ("lstm-rl", "lm-sarl", "st2", "her-drl")
SERIES = (("5H2O", "5H3O", "5H4O", "5H5O"), ("5H2O", "6H2O", "7H2O", "8H2O"))
NON_TIME_METRICS = ("success_rate", "collision_rate", "danger_frequency", "min_dist_in_danger")
SMOOTHNESS = {"heading_change": "rad", "mean_abs_jerk": "m/s³", "path_length": "m"}


def _name(method: str) -> str:
    return DISPLAY_NAMES.get(method, method)


class Missing(LookupError):
    """A result the claim needs is not there (`method`: whose, where one method is)."""

    def __init__(self, message: str, method: str | None = None):
        super().__init__(message)
        self.method = method


def _others(src, methods: Sequence[str]) -> tuple[str, ...]:
    """`methods` less those the source leaves out of this check (see `check`)."""
    left_out = getattr(src, "left_out", frozenset())
    return tuple(m for m in methods if m not in left_out)


@dataclass(frozen=True)
class Estimate:
    value: float
    low: float
    high: float
    point: bool = False  # a printed number without an interval (the paper's)

    @classmethod
    def exact(cls, value: float) -> Estimate:
        return cls(value, value, value, point=True)

    @property
    def resolved(self) -> bool:
        return self.low > 0 or self.high < 0

    def text(self, digits: int, unit: str = "") -> str:
        unit = f" {unit}" if unit else ""
        if self.point:
            return f"{self.value:+.{digits}f}{unit}"
        return (f"{self.value:+.{digits}f}{unit} [{self.low:+.{digits}f}, "
                f"{self.high:+.{digits}f}]")


def _scale(metric: str) -> float:
    return COLUMNS[metric][3] if metric in COLUMNS else 1.0


def _better_sign(metric: str) -> float:
    """+1 where larger is better (SR, min distance), −1 where smaller is."""
    return 1.0 if COLUMNS[metric][2] == "max" else -1.0


class PaperSource:
    """The paper's tables as a source: point values, no intervals."""

    name = "paper's table"

    @staticmethod
    def _table(scenario: str) -> str:
        return "I" if scenario in ("5H", "5H2O") else "II"

    def value(self, method: str, scenario: str, metric: str) -> float:
        v = paper_value(self._table(scenario), method, scenario, metric)
        if v is None:
            raise Missing(f"the paper has no {_name(method)} row for {scenario}", method)
        return v

    def diff(self, a: str, b: str, scenario: str, metric: str) -> Estimate:
        return Estimate.exact(self.value(a, scenario, metric) - self.value(b, scenario, metric))

    def mean_diff(self, a: str, b: str, scenarios: Sequence[str], metric: str) -> Estimate:
        return Estimate.exact(float(np.mean([self.diff(a, b, s, metric).value
                                             for s in scenarios])))

    def reduction(self, a: str, b: str, scenario: str, metric: str) -> Estimate:
        return Estimate.exact(100.0 * (1.0 - self.value(a, scenario, metric)
                                       / self.value(b, scenario, metric)))

    def step(self, method: str, s1: str, s2: str, metric: str) -> Estimate:
        return Estimate.exact(self.value(method, s2, metric) - self.value(method, s1, metric))

    def smooth_diff(self, a: str, b: str, scenario: str, field: str) -> Estimate:
        raise Missing("the paper reports no smoothness numbers (only Figure 5's two cases)")


class MeasuredSource:
    """Per-case records of evaluations: `records[(method, scenario)]` -> EpisodeRecords."""

    def __init__(self, name: str, records: Mapping[tuple[str, str], Sequence],
                 resamples: int = 2000, seed: int = 0, may_leave_out: Sequence[str] = ()):
        self.name, self._records = name, dict(records)
        self.resamples, self.seed = resamples, seed
        self.may_leave_out = tuple(may_leave_out)

    def _get(self, method: str, scenario: str) -> Sequence:
        recs = self._records.get((method, scenario))
        if not recs:
            raise Missing(f"no {_name(method)} result on {scenario}", method)
        return recs

    def _paired(self, a: str, b: str, scenario: str) -> tuple[CaseArrays, CaseArrays]:
        ra, rb = self._get(a, scenario), self._get(b, scenario)
        shared = sorted({r.case for r in ra} & {r.case for r in rb})
        pick = (lambda recs: CaseArrays.from_records(
            sorted((r for r in recs if r.case in set(shared)), key=lambda r: r.case)))
        return pick(ra), pick(rb)

    def value(self, method: str, scenario: str, metric: str) -> float:
        return estimate(CaseArrays.from_records(self._get(method, scenario)), metric) \
            * _scale(metric)

    def _boot(self, n: int, fn: Callable[[np.ndarray | None], np.ndarray | float]) -> Estimate:
        idx = resample_indices(n, self.resamples, self.seed)
        lo, hi = percentile(np.asarray(fn(idx), dtype=float))
        return Estimate(float(fn(None)), lo, hi)

    def diff(self, a: str, b: str, scenario: str, metric: str) -> Estimate:
        ca, cb = self._paired(a, b, scenario)
        return self._boot(len(ca), lambda idx: _scale(metric) * (
            estimate(ca, metric, idx) - estimate(cb, metric, idx)))

    def mean_diff(self, a: str, b: str, scenarios: Sequence[str], metric: str) -> Estimate:
        """The mean over `scenarios` of a − b: paired within a scenario, the scenarios' cases
        resampled independently, the mean taken per resample."""
        boots, points = [], []
        for k, s in enumerate(scenarios):
            ca, cb = self._paired(a, b, s)
            idx = resample_indices(len(ca), self.resamples, self.seed + k)
            boots.append(estimate(ca, metric, idx) - estimate(cb, metric, idx))
            points.append(estimate(ca, metric) - estimate(cb, metric))
        lo, hi = percentile(_scale(metric) * np.mean(boots, axis=0))
        return Estimate(_scale(metric) * float(np.mean(points)), lo, hi)

    def reduction(self, a: str, b: str, scenario: str, metric: str) -> Estimate:
        ca, cb = self._paired(a, b, scenario)
        return self._boot(len(ca), lambda idx: 100.0 * (
            1.0 - estimate(ca, metric, idx) / estimate(cb, metric, idx)))

    def step(self, method: str, s1: str, s2: str, metric: str) -> Estimate:
        """metric(s2) − metric(s1): different cases, resampled independently."""
        c1 = CaseArrays.from_records(self._get(method, s1))
        c2 = CaseArrays.from_records(self._get(method, s2))
        i1 = resample_indices(len(c1), self.resamples, self.seed)
        i2 = resample_indices(len(c2), self.resamples, self.seed + 1)
        boot = _scale(metric) * (estimate(c2, metric, i2) - estimate(c1, metric, i1))
        lo, hi = percentile(boot)
        d = _scale(metric) * (estimate(c2, metric) - estimate(c1, metric))
        return Estimate(d, lo, hi)

    def smooth_diff(self, a: str, b: str, scenario: str, field: str) -> Estimate:
        """Mean per-episode difference a − b of `field` over the cases both reach the goal."""
        ra = {r.case: r for r in self._get(a, scenario)}
        rb = {r.case: r for r in self._get(b, scenario)}
        both = [c for c in sorted(ra.keys() & rb.keys())
                if ra[c].status == "success" and rb[c].status == "success"]
        d = np.array([getattr(ra[c], field) - getattr(rb[c], field) for c in both])
        return Estimate(*paired_mean(d, self.resamples, self.seed))


class SeedsSource:
    """Several training seeds of each method: `records[(method, scenario)]` -> one list of
    EpisodeRecords per seed, every seed on the same test cases. A value is the mean over
    seeds; an interval resamples the seeds of each method (independently for two methods:
    they are separate trainings) and the test cases (once, shared by every seed and method
    of a comparison: the cases are the same), as stats.seed_level_interval does. A method
    with fewer than `min_seeds` seeds is Missing."""

    def __init__(self, name: str, records: Mapping[tuple[str, str], Sequence[Sequence]],
                 resamples: int = 2000, seed: int = 0, min_seeds: int = 2,
                 may_leave_out: Sequence[str] = ()):
        self.name, self._records = name, dict(records)
        self.resamples, self.seed, self.min_seeds = resamples, seed, min_seeds
        self.may_leave_out = tuple(may_leave_out)

    def _seeds(self, method: str, scenario: str) -> list[dict]:
        runs = [run for run in self._records.get((method, scenario), ()) if run]
        if len(runs) < self.min_seeds:
            raise Missing(f"{len(runs)} training seed(s) of {_name(method)} on {scenario}; "
                          f"a seed-level estimate needs {self.min_seeds}", method)
        return [{r.case: r for r in run} for run in runs]

    def _arrays(self, scenario: str, *methods: str) -> list[list[CaseArrays]]:
        """Each method's per-seed CaseArrays on the cases every seed of every method ran."""
        runs = [self._seeds(m, scenario) for m in methods]
        shared = sorted(set.intersection(*(set(r) for rs in runs for r in rs)))
        return [[CaseArrays.from_records([r[c] for c in shared]) for r in rs] for rs in runs]

    def _draws(self, sizes: Sequence[int], offset: int = 0) -> list[np.ndarray]:
        rng = np.random.default_rng(self.seed + 7919 * offset)
        return [rng.integers(0, k, size=(self.resamples, k)) for k in sizes]

    def _cases(self, n: int, offset: int = 0) -> np.ndarray:
        return resample_indices(n, self.resamples, self.seed + offset)

    @staticmethod
    def _mean(arrays: list[CaseArrays], metric: str, cases: np.ndarray | None,
              seeds: np.ndarray | None) -> np.ndarray | float:
        if cases is None:
            return float(np.mean([estimate(c, metric) for c in arrays]))
        values = np.stack([estimate(c, metric, cases) for c in arrays])  # (K, R)
        return values[seeds, np.arange(values.shape[1])[:, None]].mean(axis=1)

    def _estimate(self, point: float, replicates: np.ndarray) -> Estimate:
        lo, hi = percentile(np.asarray(replicates, dtype=float))
        return Estimate(float(point), lo, hi)

    def value(self, method: str, scenario: str, metric: str) -> float:
        (arrays,) = self._arrays(scenario, method)
        return self._mean(arrays, metric, None, None) * _scale(metric)

    def _two(self, a: str, b: str, scenario: str, metric: str, combine, offset: int = 0):
        """(point, replicates) of combine(mean_a, mean_b) on the shared cases."""
        xa, xb = self._arrays(scenario, a, b)
        sa, sb = self._draws([len(xa), len(xb)])
        idx = self._cases(len(xa[0]), offset)
        point = combine(self._mean(xa, metric, None, None), self._mean(xb, metric, None, None))
        boot = combine(self._mean(xa, metric, idx, sa), self._mean(xb, metric, idx, sb))
        return point, boot

    def diff(self, a: str, b: str, scenario: str, metric: str) -> Estimate:
        s = _scale(metric)
        return self._estimate(*self._two(a, b, scenario, metric, lambda x, y: s * (x - y)))

    def mean_diff(self, a: str, b: str, scenarios: Sequence[str], metric: str) -> Estimate:
        """The mean over `scenarios` of a − b; the seed draws are shared across scenarios (the
        same trained models), the cases drawn per scenario."""
        s = _scale(metric)
        parts = [self._two(a, b, sc, metric, lambda x, y: s * (x - y), k)
                 for k, sc in enumerate(scenarios)]
        return self._estimate(np.mean([p for p, _ in parts]),
                              np.mean([b for _, b in parts], axis=0))

    def reduction(self, a: str, b: str, scenario: str, metric: str) -> Estimate:
        return self._estimate(*self._two(a, b, scenario, metric,
                                         lambda x, y: 100.0 * (1.0 - x / y)))

    def step(self, method: str, s1: str, s2: str, metric: str) -> Estimate:
        """metric(s2) − metric(s1) of one method: the same seed draw, cases drawn apart."""
        (x1,), (x2,) = self._arrays(s1, method), self._arrays(s2, method)
        (seeds,) = self._draws([len(x1)])
        i1, i2 = self._cases(len(x1[0])), self._cases(len(x2[0]), 1)
        s = _scale(metric)
        point = s * (self._mean(x2, metric, None, None) - self._mean(x1, metric, None, None))
        boot = s * (self._mean(x2, metric, i2, seeds) - self._mean(x1, metric, i1, seeds))
        return self._estimate(point, boot)

    def smooth_diff(self, a: str, b: str, scenario: str, field: str) -> Estimate:
        """The mean over every (seed of a, seed of b) pair of the per-episode difference a − b
        of `field` over the cases both reach the goal."""
        ra, rb = self._seeds(a, scenario), self._seeds(b, scenario)
        cases = sorted(set.intersection(*(set(r) for r in ra + rb)))
        sa, sb = self._draws([len(ra), len(rb)])
        idx = self._cases(len(cases))
        points = np.empty((len(ra), len(rb)))
        boots = np.empty((len(ra), len(rb), self.resamples))
        for i, x in enumerate(ra):
            for j, y in enumerate(rb):
                both = np.array([x[c].status == "success" and y[c].status == "success"
                                 for c in cases], dtype=float)
                d = np.array([getattr(x[c], field) - getattr(y[c], field) for c in cases]) * both
                points[i, j] = d.sum() / both.sum() if both.sum() else np.nan
                with np.errstate(invalid="ignore", divide="ignore"):
                    boots[i, j] = d[idx].sum(axis=1) / both[idx].sum(axis=1)
        r = np.arange(self.resamples)
        boot = boots[sa[:, :, None], sb[:, None, :], r[:, None, None]].mean(axis=(1, 2))
        return self._estimate(np.nanmean(points), boot)


# -- verdict helpers ------------------------------------------------------------------------

@dataclass(frozen=True)
class Finding:
    verdict: str
    text: str


def _combine(verdicts: Sequence[str]) -> str:
    if CONTRADICTED in verdicts:
        return CONTRADICTED
    if UNRESOLVED in verdicts:
        return UNRESOLVED
    return SUPPORTED


def _direction(e: Estimate, want_positive: bool) -> str:
    """Whether e's sign agrees with the claim: supported / contradicted / unresolved. A tie
    in point values (the paper's) is not an improvement: contradicted."""
    if e.point:
        return SUPPORTED if (e.value > 0 if want_positive else e.value < 0) else CONTRADICTED
    if not e.resolved:
        return UNRESOLVED
    return SUPPORTED if (e.low > 0) == want_positive else CONTRADICTED


def _digits(metric: str) -> int:
    return {"success_rate": 1, "collision_rate": 1, "nav_time": 3}.get(metric, 3)


def better_in(src, a: str, others: Sequence[str], scenario: str,
              metrics: Sequence[str]) -> Finding:
    """a better than every one of `others` in each metric (paired differences)."""
    verdicts, parts = [], []
    for metric in metrics:
        worst = []
        for b in others:
            e = src.diff(a, b, scenario, metric)
            v = _direction(e, _better_sign(metric) > 0)
            verdicts.append(v)
            if v != SUPPORTED:
                worst.append(f"{_name(b)} {e.text(_digits(metric))}")
        label = COLUMNS[metric][0]
        parts.append(f"{label}: better than all" if not worst else
                     f"{label}: not better than " + ", ".join(worst))
    return Finding(_combine(verdicts), "; ".join(parts) + f" ({_name(a)} − other)")


def numeric_gap(src, e: Estimate, claimed: float, kind: str, digits: int, unit: str,
                what: str) -> Finding:
    """`kind` 'equal': the claimed number inside the interval; 'at least': the interval's
    position against the claimed bound."""
    if e.point:  # the paper's value, rounded as the claim is
        places = len(repr(float(claimed)).split(".")[1])
        ok = (round(e.value, places) == claimed if kind == "equal"
              else round(e.value, places) >= claimed)
        verdict = SUPPORTED if ok else CONTRADICTED
    elif kind == "equal":
        verdict = SUPPORTED if e.low <= claimed <= e.high else CONTRADICTED
    else:
        verdict = (SUPPORTED if e.low >= claimed else CONTRADICTED if e.high < claimed
                   else UNRESOLVED)
    return Finding(verdict, f"{what}: {e.text(digits, unit)} (claimed {claimed:g}{unit and ' ' + unit})")


# -- the claims -----------------------------------------------------------------------------

def _best(src, scenario, others):
    return better_in(src, "her-drl", _others(src, others), scenario, NON_TIME_METRICS)


def _at_gap(src, scenario, others, claimed):
    times = {m: src.value(m, scenario, "nav_time") for m in _others(src, others)}
    fastest = min(times, key=times.get)
    e = src.diff("her-drl", fastest, scenario, "nav_time")
    return numeric_gap(src, e, claimed, "equal", 3, "s",
                       f"HeR-DRL − fastest ({_name(fastest)})")


def _dr_reduction(src, scenario, claimed):
    red = {b: src.reduction("her-drl", b, scenario, "danger_frequency")
           for b in _others(src, BASELINES)}
    least = min(red, key=lambda b: red[b].value)
    return numeric_gap(src, red[least], claimed, "at least", 1, "%",
                       f"smallest reduction vs the baselines ({_name(least)})")


def _decline(src):
    verdicts, parts = [], []
    for method in _others(src, TABLE_II_METHODS):
        steps, rises = 0, []
        for series in SERIES:
            total = src.step(method, series[0], series[-1], "success_rate")
            verdicts.append(_direction(total, want_positive=False))
            for s1, s2 in itertools.pairwise(series):
                e = src.step(method, s1, s2, "success_rate")
                steps += 1
                if _direction(e, want_positive=False) == CONTRADICTED:
                    verdicts.append(CONTRADICTED)
                    rises.append(f"{s1}→{s2} {e.text(1)}")
        parts.append(f"{_name(method)}: " + (f"SR rises {', '.join(rises)}" if rises else
                                             f"no step of {steps} rises"))
    return Finding(_combine(verdicts), "; ".join(parts) + " (pp)")


def _second_to_st2(src):
    """Per Table II scenario: ST2 above HeR-DRL above LSTM-RL and LM-SARL in SR, and HeR-DRL
    better than ST2 in CR, DR and MD."""
    verdicts, notes = [], []
    for s in TABLE_II_SCENARIOS:
        checks = [("st2", "her-drl", "success_rate"), ("her-drl", "lstm-rl", "success_rate"),
                  ("her-drl", "lm-sarl", "success_rate")]
        checks += [("her-drl", "st2", m)
                   for m in ("collision_rate", "danger_frequency", "min_dist_in_danger")]
        for a, b, metric in checks:
            e = src.diff(a, b, s, metric)
            v = _direction(e, _better_sign(metric) > 0)
            verdicts.append(v)
            if v != SUPPORTED:
                notes.append(f"{s} {COLUMNS[metric][0]} {_name(a)} − {_name(b)} "
                             f"{e.text(_digits(metric))}")
    return Finding(_combine(verdicts), "not as claimed: " + ", ".join(notes) if notes else
                   "SR second to ST2 and better CR, DR, MD in all six")


def _at_lag(src):
    e = src.mean_diff("her-drl", "st2", TABLE_II_SCENARIOS, "nav_time")
    return numeric_gap(src, e, 0.77, "equal", 3, "s",
                       "mean over the six of HeR-DRL − ST2 time")


def _category_helps(src, with_cat, without):
    return better_in(src, with_cat, (without,), "5H2O", ("success_rate", "danger_frequency"))


def _trade(src):
    """HeR-DRL-nocate beats HoR-DRL-nocate in SR, and is slower (AT) and less comfortable (DR)."""
    diffs = {m: src.diff("her-drl-nocate", "hor-drl-nocate", "5H2O", m)
             for m in ("success_rate", "nav_time", "danger_frequency")}
    texts = [f"{COLUMNS[m][0]} {e.text(_digits(m))}" for m, e in diffs.items()]
    return Finding(_combine([_direction(e, True) for e in diffs.values()]),
                   "HeR-DRL-nocate − HoR-DRL-nocate: " + "; ".join(texts))


def _smoothest(src, scenario, others):
    verdicts, parts = [], []
    for field, unit in SMOOTHNESS.items():
        worse = []
        for b in _others(src, others):
            e = src.smooth_diff("her-drl", b, scenario, field)
            v = _direction(e, want_positive=False)
            if field == "heading_change":
                verdicts.append(v)
            if v != SUPPORTED:
                worse.append(f"{_name(b)} {e.text(2, unit)}")
        parts.append(f"{field}: " + ("lowest" if not worse else "not lower than " +
                                     ", ".join(worse)))
    return Finding(_combine(verdicts), "; ".join(parts) +
                   " (HeR-DRL − other, per episode both reach the goal; verdict on heading)")


@dataclass(frozen=True)
class Claim:
    key: str
    where: str
    says: str
    check: Callable


CLAIMS: tuple[Claim, ...] = (
    Claim("best-single", "Table I, 5H", "HeR-DRL has the best SR, CR, DR and MD",
          lambda s: _best(s, "5H", SINGLE)),
    Claim("best-multi", "Table I, 5H2O", "HeR-DRL has the best SR, CR, DR and MD",
          lambda s: _best(s, "5H2O", MULTI)),
    Claim("at-gap-single", "Table I, 5H", "HeR-DRL's AT is 0.248 s above the fastest method",
          lambda s: _at_gap(s, "5H", SINGLE, 0.248)),
    Claim("at-gap-multi", "Table I, 5H2O", "HeR-DRL's AT is 0.428 s above the fastest method",
          lambda s: _at_gap(s, "5H2O", MULTI, 0.428)),
    Claim("dr-single", "Table I, 5H", "HeR-DRL's DR is at least 34.2 % lower than the others'",
          lambda s: _dr_reduction(s, "5H", 34.2)),
    Claim("dr-multi", "Table I, 5H2O", "HeR-DRL's DR is at least 33.3 % lower than the others'",
          lambda s: _dr_reduction(s, "5H2O", 33.3)),
    Claim("decline", "Table II", "every method's performance (SR) declines as agents are added",
          _decline),
    Claim("second-to-st2", "Table II",
          "HeR-DRL is second to ST2 in SR but better in CR, DR and MD", _second_to_st2),
    Claim("at-lag", "Table II", "HeR-DRL's AT lags ST2's by 0.77 s on average", _at_lag),
    Claim("category-hor", "ablation, 5H2O",
          "the category raises SR and comfort: HoR-DRL vs HoR-DRL-nocate",
          lambda s: _category_helps(s, "hor-drl", "hor-drl-nocate")),
    Claim("category-her", "ablation, 5H2O",
          "the category raises SR and comfort: HeR-DRL vs HeR-DRL-nocate",
          lambda s: _category_helps(s, "her-drl", "her-drl-nocate")),
    Claim("nocate-trade", "ablation, 5H2O",
          "HeR-DRL-nocate trades efficiency (AT) and comfort (DR) for SR against HoR-DRL-nocate",
          _trade),
    Claim("her-vs-hor", "ablation, 5H2O",
          "HeR-DRL beats HoR-DRL on every metric except AT",
          lambda s: better_in(s, "her-drl", ("hor-drl",), "5H2O", NON_TIME_METRICS)),
    Claim("smooth-single", "Figure 5, 5H",
          "HeR-DRL's path has the fewest abrupt changes of direction",
          lambda s: _smoothest(s, "5H", SINGLE)),
    Claim("smooth-multi", "Figure 5, 5H2O",
          "HeR-DRL's path has the fewest abrupt changes of direction",
          lambda s: _smoothest(s, "5H2O", MULTI)),
)

# What the claims read: (method, scenario) pairs, for loading a MeasuredSource.
NEEDED: tuple[tuple[str, str], ...] = tuple(
    [(m, "5H") for m in ("her-drl",) + SINGLE] + [(m, "5H2O") for m in ("her-drl",) + MULTI]
    + [(m, s) for m in TABLE_II_METHODS for s in TABLE_II_SCENARIOS])


def check(claim: Claim, source) -> Finding:
    """The claim's finding from `source`. Where a method the source may leave out has no
    result there, the claim is checked again without it (the verdict and text say which);
    any other missing result makes it `not evaluated`."""
    left_out: list[str] = []
    reasons: list[str] = []  # why each left-out method is missing
    while True:
        view = source
        if left_out:
            view = copy.copy(source)
            view.left_out = frozenset(left_out)
        try:
            found = claim.check(view)
        except Missing as why:
            if why.method in getattr(source, "may_leave_out", ()) and why.method not in left_out:
                left_out.append(why.method)
                reasons.append(str(why))
                continue
            return Finding(NOT_EVALUATED, str(why))
        if not left_out:
            return found
        names = " and ".join(_name(m) for m in left_out)
        return Finding(f"{found.verdict} without {names}",
                       f"{found.text}; {names} left out: {'; '.join(reasons)}")


@dataclass(frozen=True)
class ClaimRow:
    claim: Claim
    findings: dict[str, Finding]  # source name -> finding


def check_all(sources: Sequence) -> list[ClaimRow]:
    """Every claim against every source (the paper's table first, by convention)."""
    return [ClaimRow(c, {s.name: check(c, s) for s in sources}) for c in CLAIMS]


def to_markdown(rows: Sequence[ClaimRow], title: str, notes: Sequence[str] = ()) -> str:
    """A verdict table (one column per source), the notes, then what each source shows."""
    names = list(rows[0].findings) if rows else []
    lines = [f"### {title}", "", "| # | Where | The paper says | " + " | ".join(names) + " |",
             "|---|---|---|" + "---|" * len(names)]
    for i, r in enumerate(rows, 1):
        lines.append(f"| {i} | {r.claim.where} | {r.claim.says} | "
                     + " | ".join(r.findings[n].verdict for n in names) + " |")
    lines += [""] + [f"- {n}" for n in notes] + ["", "#### What each source shows", ""]
    for i, r in enumerate(rows, 1):
        lines += [f"**{i}. {r.claim.where}: {r.claim.says}**", ""]
        lines += [f"- {n}: {r.findings[n].text}" for n in names] + [""]
    return "\n".join(lines)


def to_csv_rows(rows: Sequence[ClaimRow]) -> list[dict]:
    out = []
    for r in rows:
        row = {"claim": r.claim.key, "where": r.claim.where, "says": r.claim.says}
        for name, f in r.findings.items():
            row[f"{name}: verdict"] = f.verdict
            row[f"{name}: shows"] = f.text
        out.append(row)
    return out
