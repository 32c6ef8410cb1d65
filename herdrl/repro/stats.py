"""Statistics over the per-case rows of an evaluation (`CaseArrays`), in our fractions.

- success and collision rate: Wilson score 95 % interval;
- nav time (mean over the successful cases), danger frequency (discomfort steps / counted
  steps, a timeout counting time_limit / dt) and min distance in danger (sum of dmin over the
  discomfort steps / their number) are ratios of per-case sums; their 95 % interval is a
  percentile bootstrap over cases (2000 resamples, fixed seed). Resampling whole cases keeps
  the steps of one episode together (they are not independent);
- differences between two methods on the same cases: a paired bootstrap (the same resampled
  cases for both).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from herdrl.repro.paper_values import METRICS

Z95 = 1.959963984540054  # two-sided 95 % normal quantile
RESAMPLES = 2000
SEED = 0
CI_LABEL = "95% CI"


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion successes / n."""
    if n <= 0:
        raise ValueError("wilson_interval needs n >= 1")
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be in [0, {n}], got {successes}")
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


@dataclass(frozen=True)
class CaseArrays:
    """Per-case columns of one evaluation, enough for every table metric. Shapes (n,)."""

    case: np.ndarray
    success: np.ndarray  # bool
    collision: np.ndarray  # bool
    nav_time: np.ndarray  # s
    counted_steps: np.ndarray  # danger-frequency denominator: steps, or time_limit/dt (timeout)
    discomfort_steps: np.ndarray
    danger_dist_sum: np.ndarray  # sum of dmin over the discomfort steps, m

    @classmethod
    def from_records(cls, records, time_limit: float = 30.0, dt: float = 0.25) -> CaseArrays:
        status = np.array([r.status for r in records])
        steps = np.array([r.steps for r in records], dtype=float)
        timeout = status == "timeout"
        return cls(case=np.array([r.case for r in records]), success=status == "success",
                   collision=status == "collision",
                   nav_time=np.array([r.nav_time for r in records], dtype=float),
                   counted_steps=np.where(timeout, time_limit / dt, steps),
                   discomfort_steps=np.array([r.discomfort_steps for r in records], float),
                   danger_dist_sum=np.array([r.danger_dist_sum for r in records], float))

    def __len__(self) -> int:
        return int(self.case.shape[0])


def _ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray | float:
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1), np.nan)


def estimate(c: CaseArrays, metric: str, idx: np.ndarray | None = None):
    """The metric of `c` (idx=None) or of each resample c[idx[r]] (idx: (R, n)) -> (R,).

    Equal to herdrl.sim.metrics.summarize except that nav time without any success is NaN here
    (summarize reports time_limit). Besides METRICS, "timeout_rate" is known."""
    def total(x):
        return x.sum() if idx is None else x[idx].sum(axis=-1)

    n = len(c) if idx is None else idx.shape[-1]
    if metric == "timeout_rate":
        return total((~c.success & ~c.collision).astype(float)) / n
    if metric == "success_rate":
        return total(c.success.astype(float)) / n
    if metric == "collision_rate":
        return total(c.collision.astype(float)) / n
    if metric == "nav_time":
        out = _ratio(total(c.nav_time * c.success), total(c.success.astype(float)))
    elif metric == "danger_frequency":
        out = _ratio(total(c.discomfort_steps), total(c.counted_steps))
    elif metric == "min_dist_in_danger":
        out = _ratio(total(c.danger_dist_sum), total(c.discomfort_steps))
    else:
        raise KeyError(f"unknown metric {metric!r}; metrics: {', '.join(METRICS)}")
    return float(out) if idx is None else out


def resample_indices(n: int, resamples: int = RESAMPLES, seed: int = SEED) -> np.ndarray:
    """(resamples, n) case indices drawn with replacement, fixed seed."""
    return np.random.default_rng(seed).integers(0, n, size=(resamples, n))


def percentile(values: np.ndarray, level: float = 0.95) -> tuple[float, float]:
    values = values[np.isfinite(values)]
    if values.size == 0:
        return math.nan, math.nan
    lo, hi = np.percentile(values, [50 * (1 - level), 50 * (1 + level)])
    return float(lo), float(hi)


def intervals(c: CaseArrays, resamples: int = RESAMPLES, seed: int = SEED) -> dict:
    """metric -> (low, high) 95 % interval: Wilson for the rates, bootstrap for the rest."""
    n = len(c)
    out = {"success_rate": wilson_interval(int(c.success.sum()), n),
           "collision_rate": wilson_interval(int(c.collision.sum()), n)}
    idx = resample_indices(n, resamples, seed)
    for metric in ("nav_time", "danger_frequency", "min_dist_in_danger"):
        out[metric] = percentile(estimate(c, metric, idx))
    return out


def paired_difference(a: CaseArrays, b: CaseArrays, metric: str, resamples: int = RESAMPLES,
                      seed: int = SEED) -> tuple[float, float, float]:
    """(a - b, low, high): the difference of `metric` between two evaluations of the same
    cases with a paired bootstrap 95 % interval (both resampled with the same cases)."""
    if len(a) != len(b) or not np.array_equal(a.case, b.case):
        raise ValueError("a paired difference needs the same cases in the same order")
    idx = resample_indices(len(a), resamples, seed)
    diff = estimate(a, metric, idx) - estimate(b, metric, idx)
    return (estimate(a, metric) - estimate(b, metric), *percentile(diff))


def paired_mean(diff: np.ndarray, resamples: int = RESAMPLES,
                seed: int = SEED) -> tuple[float, float, float]:
    """(mean, low, high) of per-case differences `diff` (n,) with a percentile bootstrap 95 %
    interval over the cases (NaN for no cases)."""
    diff = np.asarray(diff, dtype=float)
    if diff.size == 0:
        return math.nan, math.nan, math.nan
    idx = resample_indices(diff.size, resamples, seed)
    return (float(diff.mean()), *percentile(diff[idx].mean(axis=-1)))


def seed_level_interval(per_seed: list[CaseArrays], metric: str, resamples: int = RESAMPLES,
                        seed: int = SEED, level: float = 0.95) -> tuple[float, float, float]:
    """(mean over training seeds, low, high) of `metric`: each seed's value on its test
    cases, averaged with equal weight per seed, and a 95 % interval that accounts for both
    the training seeds and the test cases.

    Every seed is evaluated on the same test cases (a crossed design: seed x case), so one
    replicate draws K seeds with replacement and one set of n case indices, shared by the
    drawn seeds, and averages the drawn seeds' values on those cases; the interval is the
    percentile interval of the replicates. Resampling cases once for all seeds keeps the
    difficulty of a case common to every seed, as it is. With few seeds (3: only 10 distinct
    seed draws) the seed level is coarse and the interval tends to be too narrow; the number
    of seeds is always printed beside it."""
    if len(per_seed) < 2:
        raise ValueError(f"a seed-level interval needs at least 2 seeds, got {len(per_seed)}")
    first = per_seed[0]
    for c in per_seed[1:]:
        if len(c) != len(first) or not np.array_equal(c.case, first.case):
            raise ValueError("every seed must be evaluated on the same cases in the same order "
                             f"(got {len(first)} and {len(c)} cases)")
    k, n = len(per_seed), len(first)
    rng = np.random.default_rng(seed)
    seeds = rng.integers(0, k, size=(resamples, k))
    cases = rng.integers(0, n, size=(resamples, n))
    values = np.stack([estimate(c, metric, cases) for c in per_seed])  # (K, R)
    replicates = values[seeds, np.arange(resamples)[:, None]].mean(axis=1)  # (R,)
    point = float(np.mean([estimate(c, metric) for c in per_seed]))
    return (point, *percentile(replicates, level))
