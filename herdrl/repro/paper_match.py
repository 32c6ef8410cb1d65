"""Which environment made the paper's numbers? Each paper row against the authors' released
checkpoint of the same method, evaluated in our simulator under both humans-after-goal
settings on the same 1000 test cases.

The released config lets humans stop at their goal (`stop`); the authors' test code, like
CrowdNav's, gives them a new goal instead (`new-goal`, our default). Stopped humans block the
robot and cause timeouts, so the paper's timeout share (100 − SR − CR) tells the two apart.

Per row and setting: the differences ours − paper in SR, CR, timeout (percentage points) and
time, their mean absolute value over SR, CR and timeout (the distance used to pick the closer
setting), and whether the paper's row *fits* the setting: every one of SR, CR and timeout of
the paper inside our 95 % Wilson interval, widened by half a unit of the paper's last printed
digit (what 1000 cases and the paper's rounding allow). `exact` means SR, CR and time agree
to every printed digit. A row that fits neither setting is reported as such.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from herdrl.repro.paper_values import PaperRow
from herdrl.repro.stats import CaseArrays, estimate, wilson_interval

SETTINGS: tuple[str, ...] = ("new-goal", "stop")
RATES = ("success_rate", "collision_rate", "timeout_rate")


def _digits(text: str) -> int:
    return len(text.split(".")[1]) if "." in text else 0


def paper_rates(entry: PaperRow) -> dict[str, tuple[float, int]]:
    """SR, CR and the implied timeout share of a paper row in %, each with its printed
    decimals (the timeout carries the finer of SR's and CR's)."""
    sr, cr = entry.printed["success_rate"], entry.printed["collision_rate"]
    digits = max(_digits(sr), _digits(cr))
    timeout = round(100.0 - float(sr) - float(cr), digits) + 0.0  # no -0.0
    return {"success_rate": (float(sr), _digits(sr)), "collision_rate": (float(cr), _digits(cr)),
            "timeout_rate": (timeout, digits)}


@dataclass(frozen=True)
class SettingFit:
    """One paper row against the release under one setting."""

    setting: str
    cases: int
    ours: dict[str, float]  # SR, CR, timeout in %, nav_time in s
    diff: dict[str, float]  # ours − paper
    mean_abs_rate_diff: float  # over SR, CR, timeout, percentage points
    fits: bool
    exact: bool


def fit_setting(entry: PaperRow, setting: str, cases: CaseArrays) -> SettingFit:
    n = len(cases)
    paper = paper_rates(entry)
    ours, diff, fits = {}, {}, True
    for rate in RATES:
        value = 100.0 * estimate(cases, rate)
        count = round(value * n / 100.0)
        lo, hi = (100.0 * v for v in wilson_interval(count, n))
        p, digits = paper[rate]
        slack = 0.5 * 10.0 ** -digits
        fits &= lo - slack <= p <= hi + slack
        ours[rate], diff[rate] = value, value - p
    ours["nav_time"] = estimate(cases, "nav_time")
    diff["nav_time"] = ours["nav_time"] - entry.value("nav_time")
    exact = all(f"{ours[m]:.{_digits(entry.printed[m])}f}" ==
                f"{float(entry.printed[m]):.{_digits(entry.printed[m])}f}"
                for m in ("success_rate", "collision_rate", "nav_time"))
    mean_abs = sum(abs(diff[r]) for r in RATES) / len(RATES)
    return SettingFit(setting, n, ours, diff, mean_abs, bool(fits), exact)


@dataclass(frozen=True)
class RowMatch:
    entry: PaperRow
    fits: dict[str, SettingFit]  # setting -> fit (only the settings evaluated)

    @property
    def closer(self) -> str | None:
        """The setting with the smaller mean |Δ| of SR, CR and timeout (None: none run)."""
        if not self.fits:
            return None
        return min(self.fits.values(), key=lambda f: f.mean_abs_rate_diff).setting

    @property
    def verdict(self) -> str:
        if len(self.fits) < len(SETTINGS):
            missing = [s for s in SETTINGS if s not in self.fits]
            return f"not evaluated under {', '.join(missing)}"
        exact = [s for s, f in self.fits.items() if f.exact]
        fitting = [s for s, f in self.fits.items() if f.fits]
        if exact:
            return f"exact: {' and '.join(exact)}"
        if not fitting:
            return f"fits neither (closer: {self.closer})"
        if len(fitting) == 1:
            return f"fits {fitting[0]} only"
        return f"fits both (closer: {self.closer})"


def match_rows(entries: Sequence[PaperRow],
               results: Mapping[tuple[str, str, str], CaseArrays]) -> list[RowMatch]:
    """`results[(method, scenario, setting)]` -> the release's per-case arrays; entries with
    no result under a setting are reported as not evaluated there."""
    out = []
    for e in entries:
        fits = {s: fit_setting(e, s, results[e.method, e.scenario, s]) for s in SETTINGS
                if (e.method, e.scenario, s) in results}
        out.append(RowMatch(e, fits))
    return out


def summary_by_table(matches: Sequence[RowMatch]) -> list[dict]:
    """Per table and setting: rows compared, mean |ΔSR|, |ΔCR|, |Δtimeout| (pp), rows where
    the setting is the closer one, rows it fits, rows exact."""
    out = []
    for table in dict.fromkeys(m.entry.table for m in matches):
        rows = [m for m in matches if m.entry.table == table]
        for setting in SETTINGS:
            fits = [m.fits[setting] for m in rows if setting in m.fits]
            if not fits:
                continue
            out.append({
                "table": table, "setting": setting, "rows": len(fits),
                **{f"mean_abs_d_{r}": sum(abs(f.diff[r]) for f in fits) / len(fits)
                   for r in RATES},
                "closer_rows": sum(m.closer == setting for m in rows if len(m.fits) == 2),
                "fitting_rows": sum(f.fits for f in fits),
                "exact_rows": sum(f.exact for f in fits)})
    return out


def csv_rows(matches: Sequence[RowMatch]) -> list[dict]:
    out = []
    for m in matches:
        paper = paper_rates(m.entry)
        row = {"table": m.entry.table, "scenario": m.entry.scenario, "method": m.entry.method,
               **{f"paper_{r}": paper[r][0] for r in RATES},
               "paper_nav_time": m.entry.value("nav_time")}
        for s, f in m.fits.items():
            row.update({f"{s}_cases": f.cases,
                        **{f"{s}_{k}": round(v, 4) for k, v in f.ours.items()},
                        **{f"{s}_d_{k}": round(v, 4) for k, v in f.diff.items()},
                        f"{s}_mean_abs_rate_diff": round(f.mean_abs_rate_diff, 4),
                        f"{s}_fits": f.fits, f"{s}_exact": f.exact})
        row.update({"closer": m.closer or "", "verdict": m.verdict})
        out.append(row)
    return out


def settings_markdown(matches: Sequence[RowMatch]) -> str:
    """The summary per table and setting, then one line per paper row."""
    head = ("| Table | Humans after goal | Rows | mean abs. dSR (pp) | mean abs. dCR (pp) | "
            "mean abs. dTimeout (pp) | Rows closer | Rows that fit | Rows exact |")
    lines = [head, "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for s in summary_by_table(matches):
        lines.append(f"| {s['table']} | {s['setting']} | {s['rows']} | "
                     f"{s['mean_abs_d_success_rate']:.2f} | {s['mean_abs_d_collision_rate']:.2f}"
                     f" | {s['mean_abs_d_timeout_rate']:.2f} | {s['closer_rows']} | "
                     f"{s['fitting_rows']} | {s['exact_rows']} |")
    head = ("| Table | Scenario | Method | Paper SR / CR / TO (%) | new-goal SR / CR / TO "
            "| stop SR / CR / TO | Verdict |")
    lines += ["", head, "|---|---|---|---|---|---|---|"]
    for m in matches:
        paper = paper_rates(m.entry)
        cells = [" / ".join(f"{paper[r][0]:.{paper[r][1]}f}" for r in RATES)]
        for s in SETTINGS:
            f = m.fits.get(s)
            cells.append(" / ".join(f"{f.ours[r]:.1f}" for r in RATES) if f else "–")
        lines.append(f"| {m.entry.table} | {m.entry.scenario} | {m.entry.method} | "
                     + " | ".join(cells) + f" | {m.verdict} |")
    return "\n".join(lines) + "\n"
