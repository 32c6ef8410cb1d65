"""Tables I and II as the notebooks `table1` and `table2` build them, and their text views.

Both tables are made of herdrl.repro.tables.evaluation_rows (the paper's row, then the authors'
release and ours under every humans-after-goal setting) and share their settings and notes;
this module holds them once. The views under each table are lists of lines: where the paper's
numbers fall in our intervals (Table I), the authors' own single-robot logs beside our
evaluation of their checkpoints (Table I), and the success-rate ranking per scenario (Table II).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from herdrl.repro import paper_values as pv
from herdrl.repro import tables as tb
from herdrl.sim.config import HUMANS_AFTER_GOAL_CHOICES, Scenario, check_choice
from herdrl.sim.settings import ORCA_BACKENDS, EvalSettings

TABLE_I_GROUPS: dict[str, str] = {"single": "Single robot, 5 humans (5H)",
                                  "multi": "Multi-robot, 5 humans + 2 other robots (5H2O)"}
TABLE_I_TITLE = "Table I: navigation in the 5H (single-robot) and 5H2O (multi-robot) test cases"
TABLE_II_TITLE = ("Table II: multi-robot navigation, checkpoints trained on 5H2O, other numbers "
                  "of humans (H) and other robots (O)")
TABLE_I_PENDING = "python -m herdrl.repro.reproduce table1 computes it"
TABLE_II_PENDING = "python -m herdrl.repro.reproduce table2 computes it"
ST2_PENDING = "ST2: ~10-15 min per 1000 cases; make tables TABLE_PARAMS= computes them"


@dataclass(frozen=True)
class TableSettings:
    """How every checkpoint of a table is evaluated (the notebooks' parameters)."""

    cases: int = 1000  # test cases per evaluation (0 .. cases-1)
    st2_cases: int = 100  # ST2 acts ~100x slower: fewer cases
    humans_after_goal: tuple[str, ...] = ("new-goal", "stop")  # one row per setting
    backend: str = "numba"
    compute: bool = True  # evaluate what the cache lacks
    resamples: int = 2000  # bootstrap resamples of the intervals

    def __post_init__(self) -> None:
        given = self.humans_after_goal  # one setting may be given as a plain string
        object.__setattr__(self, "humans_after_goal",
                           (given,) if isinstance(given, str) else tuple(given))
        unknown = [s for s in self.humans_after_goal if s not in HUMANS_AFTER_GOAL_CHOICES]
        if unknown or not self.humans_after_goal:
            raise ValueError(f"humans_after_goal: expected settings among "
                             f"{', '.join(HUMANS_AFTER_GOAL_CHOICES)}, got "
                             f"{list(self.humans_after_goal)}")
        check_choice("backend", self.backend, ORCA_BACKENDS)
        for name in ("cases", "st2_cases", "resamples"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")

    def evaluation(self, scenario: str | Scenario) -> EvalSettings:
        """How a checkpoint is evaluated on `scenario` (test cases 0 .. cases-1; the
        humans-after-goal setting is each row's)."""
        return EvalSettings.of(scenario, backend=self.backend, cases=self.cases)

    def row_options(self) -> dict:
        """The keyword arguments of tables.evaluation_rows these settings fix (beside the
        evaluation)."""
        return {"st2_cases": self.st2_cases, "humans_after_goal": self.humans_after_goal,
                "compute": self.compute, "resamples": self.resamples}


def common_notes(settings: TableSettings) -> list[str]:
    """The notes under Tables I and II: units, bold, how ours were evaluated, intervals."""
    return [
        ("Values in the paper's units: SR and CR in %, time in s (successful episodes), danger "
         "frequency a fraction, min distance in m. Each method's first row is the paper's, as "
         "printed (arXiv:2403.10083); then the authors' released checkpoint and ours, evaluated "
         "in our simulator under each rule for humans at their goal: *new-goal* (they walk on; "
         "the authors' test code, our default) or *stop* (the released config)."),
        ("Bold: the best of each column among the rows of one source and setting within a group "
         "(highest SR and min distance; lowest CR, time and danger), compared as printed; ties "
         "all bold. For the paper's rows this reproduces the paper's own bold marks."),
        (f"Ours: {settings.cases} test cases (seeds 2100 + c; ST2 {settings.st2_cases}), ORCA "
         f"backend {settings.backend}, observation profile = the checkpoint's (authors' release: "
         "authors; ours: paper). 'cached': read from data/results/cache/ (keyed by the "
         "checkpoint's sha256)."),
        ("95 % intervals (Wilson for SR and CR; a bootstrap over cases, 2000 resamples, for the "
         "rest), the differences to the paper and the timeout share are in the CSV beside this "
         "file."),
        ("Which setting made the paper's numbers: see paper_settings.md (Table I: mostly "
         "new-goal; Table II: stop)."),
        ("The authors' ST2 keeps its dropout on at test time, as their code does, so each of "
         "its rows is one draw of the masks (torch seed 0, 100 environments): torch's "
         "Bernoulli masks in the entries made before 2026-12-18, hashed masks (2.8x faster, "
         "other draws) since (the cache entry's JSON: dropout_masks \"hashed\"; absent: torch's)."),
    ]


def table1(settings: TableSettings) -> tb.Table:
    """Table I: every method of each variant on its training scenario (5H, 5H2O)."""
    rows = []
    for variant, group in TABLE_I_GROUPS.items():
        evaluation = settings.evaluation(pv.TABLE_I_SCENARIOS[variant])
        for method in pv.TABLE_I_METHODS[variant]:
            rows += tb.evaluation_rows(group, method, variant, evaluation, table="I",
                                       pending=TABLE_I_PENDING, **settings.row_options())
    return tb.Table(TABLE_I_TITLE, rows, notes=common_notes(settings)).mark_best()


def table2(settings: TableSettings, scenarios: Sequence[str] = pv.TABLE_II_SCENARIOS,
           ours_expected: Sequence[str] = ("her-drl",), compute_st2: bool = True) -> tb.Table:
    """Table II: the multi-robot checkpoints trained on 5H2O on other agent counts.
    ours_expected: the methods whose missing ours row reads "not yet trained" (others' are
    left out); compute_st2=False leaves the ST2 rows the cache lacks "not evaluated yet"."""
    rows = []
    options = settings.row_options()
    for scenario in scenarios:
        evaluation = settings.evaluation(scenario)
        for method in pv.TABLE_II_METHODS:
            st2 = method == "st2"
            rows += tb.evaluation_rows(
                scenario, method, "multi", evaluation, table="II",
                expect_ours=method in ours_expected,
                pending=ST2_PENDING if st2 else TABLE_II_PENDING,
                **{**options, "compute": settings.compute and (compute_st2 or not st2)})
    return tb.Table(TABLE_II_TITLE, rows, notes=common_notes(settings)).mark_best()


def printed_tolerance(text: str) -> float:
    """Half a unit of the last digit the paper printed ("96.3" -> 0.05)."""
    return 0.5 * 10 ** -tb.printed_digits(text)


def _table_i_scenario(row: tb.Row) -> str:
    return pv.TABLE_I_SCENARIOS["single" if "(5H)" in row.group else "multi"]


def paper_inside_ci(table: tb.Table) -> list[str]:
    """Per evaluated row of Table I: the metrics whose paper value lies inside our 95 %
    interval widened by the paper's printed tolerance."""
    lines = []
    for r in table.rows:
        if r.is_paper or not r.values or not r.paper:
            continue
        entry = pv.paper_entry("I", r.method, _table_i_scenario(r))
        inside = [pv.COLUMNS[m][0] for m in pv.METRICS
                  if r.ci[m][0] - printed_tolerance(entry.printed[m]) <= r.paper[m]
                  <= r.ci[m][1] + printed_tolerance(entry.printed[m])]
        lines.append(f"{r.group[:12]:12s} {r.label:15s} {r.source:22s} {r.setting:8s} paper "
                     f"inside our 95% CI: {', '.join(inside) or 'none'}")
    return lines


def authors_log_comparison(table: tb.Table) -> list[str]:
    """The authors' single-robot training-log TEST lines beside our new-goal evaluation of
    the same released checkpoints (Table I's 5H rows)."""
    lines = []
    for r in table.rows:
        log = pv.AUTHORS_LOG.get(r.method, {}).get("5H")
        if log is None or "(5H)" not in r.group or not r.values or r.is_paper \
                or not r.source.startswith("authors") or r.setting != "new-goal":
            continue
        cells = ", ".join(f"{pv.COLUMNS[m][0]} {log[m]:g} vs {r.values[m]:.{pv.COLUMNS[m][4]}f}"
                          for m in pv.METRICS)
        lines.append(f"{r.label:10s} log vs ours: {cells}")
    return lines


def success_ranking(table: tb.Table, humans_after_goal: Sequence[str]) -> list[str]:
    """One line per group and setting: the evaluated rows by success rate, best first, each
    with its Wilson interval."""
    lines = []
    for group in table.groups():
        for setting in humans_after_goal:
            rows = [r for r in table.rows if r.group == group and r.values
                    and r.setting == setting]
            ranked = sorted(rows, key=lambda r: -r.values["success_rate"])
            lines.append(f"{group} {setting}: " + "; ".join(
                f"{r.label} ({r.source}) {r.values['success_rate']:.1f} % "
                f"[{r.ci['success_rate'][0]:.1f}, {r.ci['success_rate'][1]:.1f}]"
                for r in ranked) if ranked else f"{group} {setting}: no results")
    return lines
