"""The ablation table: pairs of methods compared on the same test cases (notebook `ablation`).

Each pair (A, B) is evaluated on the same cases, so A - B is estimated with a paired bootstrap
over the cases (herdrl.repro.stats.paired_difference), per metric and per checkpoint source.
A pair one of whose methods has no result yields a row that says why (not trained, not
imported, or not evaluated yet); a method nobody trained outranks one merely not evaluated.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from herdrl.evaluation import results_cache as rc
from herdrl.policies import registry
from herdrl.repro import paper_values as pv
from herdrl.repro import stats
from herdrl.repro import tables as tb
from herdrl.sim.config import Scenario
from herdrl.sim.settings import EvalSettings

PENDING = "not evaluated yet"
PENDING_REASON = f"{PENDING}: python -m herdrl.repro.reproduce ablation computes it"
SOURCES: tuple[str, ...] = ("authors", "ours")
TITLE = "Ablation: paired differences between methods on the same test cases"
COLUMNS: tuple[str, ...] = (
    "Scenario", "A vs B", "Source", "Cases", "SR A / B (%)", "dSR (pp) [95% CI]",
    "dCR (pp) [95% CI]", "dTime (s) [95% CI]", "dDanger [95% CI]", "dMin dist (m) [95% CI]",
    "successes only A / only B", "paper dSR (pp)", "Note")
# the rates whose interval decides a finding (printed under the table)
FINDING_METRICS: tuple[str, ...] = ("success_rate", "collision_rate")


@dataclass(frozen=True)
class Pair:
    """Method A against method B in one scenario (the variant both were trained as)."""

    variant: str
    scenario: str
    a: str
    b: str

    @property
    def name(self) -> str:
        return f"{pv.DISPLAY_NAMES[self.a]} vs {pv.DISPLAY_NAMES[self.b]}"


# heterogeneous vs homogeneous relations, and each with vs without the category flag (which
# exists only in the multi-robot state)
PAIRS: tuple[Pair, ...] = (Pair("multi", "5H2O", "her-drl", "hor-drl"),
                           Pair("multi", "5H2O", "her-drl", "her-drl-nocate"),
                           Pair("multi", "5H2O", "hor-drl", "hor-drl-nocate"),
                           Pair("single", "5H", "her-drl", "hor-drl"))


@dataclass(frozen=True)
class Settings:
    """How each method of a pair is evaluated (the notebook's parameters)."""

    cases: int = 1000
    humans_after_goal: str = "new-goal"
    backend: str = "numba"
    resamples: int = 2000
    compute: bool = True

    def __post_init__(self) -> None:
        if self.cases < 1:
            raise ValueError(f"the ablation needs at least one test case, got cases={self.cases}")
        if self.resamples < 1:
            raise ValueError(f"resamples must be positive, got {self.resamples}")
        self.evaluation("5H")  # humans_after_goal, backend and cases as an evaluation checks them

    def evaluation(self, scenario: str | Scenario) -> EvalSettings:
        """How each checkpoint is evaluated on `scenario` (test cases 0 .. cases-1)."""
        return EvalSettings.of(scenario, humans_after_goal=self.humans_after_goal,
                               backend=self.backend, cases=self.cases)


@dataclass
class Ablation:
    """The table's text cells, its CSV rows (numbers) and one finding line per rate and pair."""

    cells: list[list[str]] = field(default_factory=list)
    csv_rows: list[dict] = field(default_factory=list)
    findings: list[str] = field(default_factory=list)


def result_of(method: str, variant: str, scenario: str, source: str, settings: Settings):
    """(Result, None) for the first known checkpoint of (method, variant, source) on
    `scenario`, or (None, the reason there is none)."""
    known = rc.known_checkpoints(method, variant, source)
    if not known:
        return None, ("not yet trained: " if source == "ours" else "not imported: ") + \
            registry.produce_command(method, variant, source)
    evaluation = settings.evaluation(scenario)  # bad settings are errors, not missing rows
    try:
        return rc.lookup(known[0], evaluation, compute=settings.compute), None
    except rc.NotComputed:
        return None, PENDING_REASON
    except (rc.NotAvailable, ValueError) as err:
        return None, str(err)


def seed_results_of(method: str, variant: str, scenario: str, settings: Settings):
    """([(training seed, Result)], None) of our checkpoints of (method, variant), or
    ([], the reason) where one is missing or not evaluated."""
    known = rc.known_checkpoints(method, variant, "ours")
    if not known:
        return [], "not yet trained: " + registry.produce_command(method, variant, "ours")
    evaluation = settings.evaluation(scenario)
    results = []
    for k in known:
        try:
            results.append((k.seed, rc.lookup(k, evaluation, compute=settings.compute)))
        except rc.NotComputed:
            return [], PENDING_REASON
        except (rc.NotAvailable, ValueError) as err:
            return [], str(err)
    return results, None


def paper_diff(metric: str, scenario: str, a: str, b: str) -> float | None:
    """A - B in the paper's Table I, None where the paper lacks either method."""
    pa, pb = pv.paper_value("I", a, scenario, metric), pv.paper_value("I", b, scenario, metric)
    return None if pa is None or pb is None else pa - pb


def _missing(table: Ablation, pair: Pair, label: str, source: str, why_a, why_b) -> None:
    reasons = [why for why in (why_a, why_b) if why]
    reason = next((w for w in reasons if not w.startswith(PENDING)), reasons[0])
    pending = reason.startswith(PENDING)
    table.cells.append([pair.scenario, pair.name, label, "–"] + ["–"] * (len(pv.METRICS) + 3)
                       + [reason if pending else f"not available ({reason})"])
    table.csv_rows.append({"scenario": pair.scenario, "a": pair.a, "b": pair.b,
                           "source": source, "status": PENDING if pending else "not available",
                           "note": reason})


def _compared(table: Ablation, pair: Pair, label: str, source: str, ra, rb,
              resamples: int) -> None:
    ca, cb = (stats.CaseArrays.from_records(r.records) for r in (ra, rb))
    row = {"scenario": pair.scenario, "a": pair.a, "b": pair.b, "source": source,
           "status": f"{ra.stored_label} / {rb.stored_label}", "cases": len(ca)}
    texts = []
    for metric in pv.METRICS:
        scale, digits = pv.COLUMNS[metric][3], pv.COLUMNS[metric][4]
        d, lo, hi = (v * scale for v in stats.paired_difference(ca, cb, metric, resamples))
        row.update({f"d_{metric}": d, f"d_{metric}_ci_low": lo, f"d_{metric}_ci_high": hi,
                    f"d_{metric}_paper": paper_diff(metric, pair.scenario, pair.a, pair.b)})
        texts.append(f"{tb.fmt(d, digits, sign=True)} [{tb.fmt(lo, digits, sign=True)}, "
                     f"{tb.fmt(hi, digits, sign=True)}]")
        if metric in FINDING_METRICS:
            sig = "excludes" if lo > 0 or hi < 0 else "includes"
            table.findings.append(
                f"{pair.scenario} {pair.name} ({label}): d{pv.COLUMNS[metric][0]} = "
                f"{d:+.1f} pp, 95% CI [{lo:+.1f}, {hi:+.1f}] {sig} 0")
    only_a = int((ca.success & ~cb.success).sum())
    only_b = int((cb.success & ~ca.success).sum())
    row.update({"success_only_a": only_a, "success_only_b": only_b,
                "sr_a": 100 * ca.success.mean(), "sr_b": 100 * cb.success.mean()})
    pd_sr = paper_diff("success_rate", pair.scenario, pair.a, pair.b)
    table.cells.append([pair.scenario, pair.name, label, str(len(ca)),
                        f"{100 * ca.success.mean():.1f} / {100 * cb.success.mean():.1f}"]
                       + texts + [f"{only_a} / {only_b}", tb.fmt(pd_sr, 1, sign=True), ""])
    table.csv_rows.append(row)


def _pooled(table: Ablation, pair: Pair, seeds_a: list, seeds_b: list, resamples: int) -> None:
    """Our A - B pooled over training seeds: the mean over each method's seeds, its interval
    resampling each method's seeds and the shared test cases (claims.SeedsSource)."""
    from herdrl.repro.claims import SeedsSource

    runs = {(pair.a, pair.scenario): [r.records for _, r in seeds_a],
            (pair.b, pair.scenario): [r.records for _, r in seeds_b]}
    src = SeedsSource("ours", runs, resamples=resamples, min_seeds=1)
    names = [", ".join(str(s) for s, _ in seeds) for seeds in (seeds_a, seeds_b)]
    label = f"ours, seeds {names[0]} / {names[1]}"
    n = len(set.intersection(*({r.case for r in recs} for recs in
                                 runs[pair.a, pair.scenario] + runs[pair.b, pair.scenario])))
    row = {"scenario": pair.scenario, "a": pair.a, "b": pair.b, "source": "ours",
           "status": f"pooled over seeds {names[0]} / {names[1]}", "cases": n,
           "seeds_a": names[0], "seeds_b": names[1]}
    texts = []
    for metric in pv.METRICS:
        digits = pv.COLUMNS[metric][4]
        e = src.diff(pair.a, pair.b, pair.scenario, metric)
        row.update({f"d_{metric}": e.value, f"d_{metric}_ci_low": e.low,
                    f"d_{metric}_ci_high": e.high,
                    f"d_{metric}_paper": paper_diff(metric, pair.scenario, pair.a, pair.b)})
        texts.append(f"{tb.fmt(e.value, digits, sign=True)} [{tb.fmt(e.low, digits, sign=True)}, "
                     f"{tb.fmt(e.high, digits, sign=True)}]")
        if metric in FINDING_METRICS:
            sig = "excludes" if e.resolved else "includes"
            table.findings.append(
                f"{pair.scenario} {pair.name} ({label}): d{pv.COLUMNS[metric][0]} = "
                f"{e.value:+.1f} pp, 95% CI [{e.low:+.1f}, {e.high:+.1f}] {sig} 0")
    sr_a = src.value(pair.a, pair.scenario, "success_rate")
    sr_b = src.value(pair.b, pair.scenario, "success_rate")
    row.update({"sr_a": sr_a, "sr_b": sr_b})
    pd_sr = paper_diff("success_rate", pair.scenario, pair.a, pair.b)
    table.cells.append([pair.scenario, pair.name, label, str(n), f"{sr_a:.1f} / {sr_b:.1f}"]
                       + texts + ["–", tb.fmt(pd_sr, 1, sign=True),
                                  "mean over seeds; interval over seeds and cases"])
    table.csv_rows.append(row)


def build(settings: Settings, pairs=PAIRS, sources=SOURCES) -> Ablation:
    """Every pair under every source, in that order (a row per pair and source); ours pooled
    over training seeds where either method has more than one."""
    table = Ablation()
    for pair in pairs:
        for source in sources:
            if source == "ours":
                (sa, why_a), (sb, why_b) = (seed_results_of(m, pair.variant, pair.scenario,
                                                            settings) for m in (pair.a, pair.b))
                if sa and sb and max(len(sa), len(sb)) > 1:
                    _pooled(table, pair, sa, sb, settings.resamples)
                    continue
            (ra, why_a), (rb, why_b) = (result_of(m, pair.variant, pair.scenario, source,
                                                  settings) for m in (pair.a, pair.b))
            label = registry.SOURCE_LABELS[source]
            if ra is None or rb is None:
                _missing(table, pair, label, source, why_a, why_b)
            else:
                _compared(table, pair, label, source, ra, rb, settings.resamples)
    return table


def notes(settings: Settings) -> list[str]:
    """The lines under the table: what d and its interval are, and the settings."""
    return [("d = A - B on the same cases; 95% CI: paired bootstrap over cases (2000 resamples, "
             "seed 0). dTime compares the mean time of each method's own successes."),
            "paper dSR: the difference of the two methods' SR in the paper's Table I.",
            ("ours, seeds X / Y: pooled over our training seeds where either method has more "
             "than one: each side is the mean over its seeds, and the interval resamples each "
             "method's seeds and the shared test cases (herdrl.repro.claims.SeedsSource)."),
            ("The no-category ablation removes only the category flag: HeR/HoR still split "
             "humans from robots by position, with separate embedding MLPs, so 'no category' "
             "keeps the type information."),
            (f"Settings: {settings.cases} test cases, humans after goal "
             f"'{settings.humans_after_goal}', ORCA {settings.backend}, observation profile = "
             "the checkpoint's.")]


def write(table: Ablation, settings: Settings, out_dir: Path) -> dict[str, Path]:
    """`<out_dir>/ablation.md`, `.csv` and `.tex`; returns their paths by suffix."""
    return tb.write_plain(TITLE, list(COLUMNS), table.cells, Path(out_dir) / "ablation",
                          csv_rows=table.csv_rows, notes=notes(settings))
