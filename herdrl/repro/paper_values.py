"""The paper's numbers (arXiv:2403.10083, Tables I and II), as data, in the digits it printed.

Table I: the single-robot (5H) and multi-robot (5H2O) circle crossing, 12 rows. Table II: LSTM-RL,
LM-SARL, ST2 and HeR-DRL trained on 5H2O and tested on 5H3O ... 8H2O, 24 rows (the paper has no
HoR-DRL or no-category rows there). Each row keeps the paper's text ("99", not "99.0") and the
columns the paper set in bold ("top performer within each environment configuration"). A test
checks these rows against the transcription in ../shared/paper/ when it is present.

Columns, in the paper's units (herdrl/sim/metrics.py computes them as the authors' code does):
- success_rate (SR): % of the test episodes that reach the goal;
- collision_rate (CR): % that collide (with a human or, multi-robot, another robot);
- nav_time (AT): mean navigation time in s of the successful episodes only;
- danger_frequency (DR): (#steps with a human closer than 0.2 m) / (total steps, a timeout
  counting time_limit / dt), a fraction (the paper's header says %, its values are fractions);
- min_dist_in_danger (MD): mean closest human distance (m, between boundaries) over those steps.
SR + CR is below 100 in many rows: the paper's runs had timeouts there.

`AUTHORS_LOG` is a different source: the authors' own 1000-case TEST lines at the end of their
single-robot training logs, kept for comparison, not paper values.
"""
from __future__ import annotations

from dataclasses import dataclass

from herdrl.sim.variants import TRAIN_SCENARIO

METRICS: tuple[str, ...] = ("success_rate", "collision_rate", "nav_time", "danger_frequency",
                            "min_dist_in_danger")
# metric -> (column label, unit, "max" or "min" is best, factor from our fractions to the
# paper's unit, decimals the tables print)
COLUMNS: dict[str, tuple[str, str, str, float, int]] = {
    "success_rate": ("SR", "%", "max", 100.0, 1),
    "collision_rate": ("CR", "%", "min", 100.0, 1),
    "nav_time": ("Time", "s", "min", 1.0, 3),
    "danger_frequency": ("Danger freq.", "", "min", 1.0, 3),
    "min_dist_in_danger": ("Min dist.", "m", "max", 1.0, 3),
}
# the paper's column names (as in ../shared/paper/*.csv) -> ours
PAPER_COLUMNS: dict[str, str] = {"SR_pct": "success_rate", "CR_pct": "collision_rate",
                                 "AT_s": "nav_time", "DR": "danger_frequency",
                                 "MD_m": "min_dist_in_danger"}
# the paper's method names -> ours
PAPER_METHODS: dict[str, str] = {
    "LSTM-RL": "lstm-rl", "LM-SARL": "lm-sarl", "ST2": "st2", "HoR-DRL": "hor-drl",
    "HoR-DRL-nocate": "hor-drl-nocate", "HeR-DRL": "her-drl", "HeR-DRL-nocate": "her-drl-nocate",
}

SOURCE = "arXiv:2403.10083, Tables I and II, as printed"

# The methods of each of our tables, in the paper's row order; gat-drl is in the authors'
# release but not in the paper: an extra row. Table II also shows the release's HoR-DRL and
# no-category models, which the paper's Table II leaves out.
TABLE_I_METHODS: dict[str, tuple[str, ...]] = {
    "single": ("lstm-rl", "lm-sarl", "st2", "hor-drl", "her-drl", "gat-drl"),
    "multi": ("lstm-rl", "lm-sarl", "st2", "hor-drl-nocate", "hor-drl", "her-drl-nocate",
              "her-drl", "gat-drl"),
}
TABLE_I_SCENARIOS: dict[str, str] = TRAIN_SCENARIO  # each variant on its training scenario
TABLE_II_METHODS: tuple[str, ...] = ("lstm-rl", "lm-sarl", "st2", "hor-drl-nocate", "hor-drl",
                                     "her-drl-nocate", "her-drl")
TABLE_II_SCENARIOS: tuple[str, ...] = ("5H3O", "5H4O", "5H5O", "6H2O", "7H2O", "8H2O")
NOT_IN_PAPER: tuple[str, ...] = ("gat-drl",)

DISPLAY_NAMES: dict[str, str] = {**{ours: paper for paper, ours in PAPER_METHODS.items()},
                                 "gat-drl": "GAT-DRL", "orca": "ORCA"}

# (scenario, method, SR %, CR %, AT s, DR, MD m, bold columns), exactly as printed
_TABLE_I_PRINTED = (
    ("5H", "LSTM-RL", "95.5", "4.5", "10.167", "0.06", "0.16", ""),
    ("5H", "LM-SARL", "98.5", "1.3", "10.187", "0.038", "0.17", "MD_m"),
    ("5H", "ST2", "98.9", "1.1", "10.038", "0.04", "0.17", "AT_s MD_m"),
    ("5H", "HoR-DRL", "97.7", "2.3", "10.328", "0.022", "0.17", "DR MD_m"),
    ("5H", "HeR-DRL", "99", "1", "10.415", "0.025", "0.16", "SR_pct CR_pct"),
    ("5H2O", "LSTM-RL", "89.2", "10.7", "11.776", "0.03", "0.13", ""),
    ("5H2O", "LM-SARL", "94.1", "4.7", "10.698", "0.039", "0.15", "AT_s"),
    ("5H2O", "ST2", "95.5", "4.5", "10.949", "0.035", "0.14", ""),
    ("5H2O", "HoR-DRL-nocate", "93.3", "6.6", "10.841", "0.025", "0.15", ""),
    ("5H2O", "HoR-DRL", "95.7", "3.6", "10.779", "0.021", "0.15", ""),
    ("5H2O", "HeR-DRL-nocate", "95.8", "4.1", "10.964", "0.034", "0.15", ""),
    ("5H2O", "HeR-DRL", "96.3", "3.5", "11.126", "0.02", "0.16", "SR_pct CR_pct DR MD_m"),)
_TABLE_II_PRINTED = (
    ("5H3O", "LSTM-RL", "83.3", "7.8", "11.672", "0.032", "0.14", ""),
    ("5H4O", "LSTM-RL", "84.2", "7.7", "11.782", "0.033", "0.16", ""),
    ("5H5O", "LSTM-RL", "82.5", "9.1", "12.079", "0.032", "0.15", ""),
    ("6H2O", "LSTM-RL", "80.4", "8.1", "11.734", "0.047", "0.14", ""),
    ("7H2O", "LSTM-RL", "75.8", "14.3", "12.187", "0.045", "0.13", "DR"),
    ("8H2O", "LSTM-RL", "68.5", "18.1", "12.411", "0.06", "0.14", ""),
    ("5H3O", "LM-SARL", "88.3", "10.1", "10.7", "0.044", "0.14", "AT_s"),
    ("5H4O", "LM-SARL", "85.8", "13.3", "10.794", "0.052", "0.14", "AT_s"),
    ("5H5O", "LM-SARL", "83.9", "14.7", "10.942", "0.062", "0.13", ""),
    ("6H2O", "LM-SARL", "87.7", "11.2", "10.859", "0.057", "0.14", "AT_s"),
    ("7H2O", "LM-SARL", "84.6", "14.5", "11.011", "0.079", "0.14", "AT_s"),
    ("8H2O", "LM-SARL", "79.6", "18.5", "11.196", "0.112", "0.14", "AT_s"),
    ("5H3O", "ST2", "95.7", "4", "10.887", "0.037", "0.15", "SR_pct CR_pct"),
    ("5H4O", "ST2", "93.4", "6.3", "10.929", "0.046", "0.15", "SR_pct"),
    ("5H5O", "ST2", "92.7", "7.2", "10.926", "0.048", "0.15", "SR_pct AT_s"),
    ("6H2O", "ST2", "95.2", "4.4", "11.087", "0.046", "0.14", "SR_pct CR_pct"),
    ("7H2O", "ST2", "91.4", "8.2", "11.139", "0.063", "0.15", "SR_pct"),
    ("8H2O", "ST2", "89", "10.5", "11.235", "0.082", "0.15", "SR_pct CR_pct MD_m"),
    ("5H3O", "HeR-DRL", "93.4", "4.3", "11.283", "0.021", "0.17", "DR MD_m"),
    ("5H4O", "HeR-DRL", "91.5", "4.8", "11.653", "0.025", "0.17", "CR_pct DR MD_m"),
    ("5H5O", "HeR-DRL", "85.6", "6.3", "12.492", "0.02", "0.17", "CR_pct DR MD_m"),
    ("6H2O", "HeR-DRL", "92.3", "4.9", "11.434", "0.035", "0.17", "DR MD_m"),
    ("7H2O", "HeR-DRL", "87.5", "7.9", "11.756", "0.045", "0.16", "CR_pct DR MD_m"),
    ("8H2O", "HeR-DRL", "80.6", "11.3", "12.216", "0.059", "0.15", "DR MD_m"),)


@dataclass(frozen=True)
class PaperRow:
    """One row of the paper's Table I or II: the printed text of each metric and the metrics
    the paper set in bold."""

    table: str  # "I" | "II"
    scenario: str
    method: str  # ours, e.g. "her-drl"
    printed: dict[str, str]  # metric -> text as printed
    bold: frozenset[str]  # metrics

    def value(self, metric: str) -> float:
        return float(self.printed[metric])


def _rows(table: str, printed: tuple[tuple[str, ...], ...]) -> tuple[PaperRow, ...]:
    return tuple(PaperRow(table, scenario, PAPER_METHODS[method], dict(zip(METRICS, cells)),
                          frozenset(PAPER_COLUMNS[c] for c in bold.split()))
                 for scenario, method, *cells, bold in printed)


PAPER_ROWS: tuple[PaperRow, ...] = _rows("I", _TABLE_I_PRINTED) + _rows("II", _TABLE_II_PRINTED)


def _nested(table: str) -> dict[str, dict[str, dict[str, float]]]:
    out: dict[str, dict[str, dict[str, float]]] = {}
    for r in PAPER_ROWS:
        if r.table == table:
            out.setdefault(r.method, {})[r.scenario] = {m: r.value(m) for m in METRICS}
    return out


# TABLE_I[method][scenario][metric], paper units (see COLUMNS); only the paper's rows
TABLE_I = _nested("I")
TABLE_II = _nested("II")
TABLES = {"I": TABLE_I, "II": TABLE_II}

# The authors' single-robot training logs, final 1000-case TEST, paper units.
AUTHORS_LOG: dict[str, dict[str, dict[str, float]]] = {
    method: {"5H": dict(zip(METRICS, cells))} for method, cells in {
        "gat-drl": (94.1, 5.2, 10.151, 0.027, 0.17),
        "hor-drl": (97.7, 2.3, 10.328, 0.022, 0.17),
        "her-drl": (99.0, 1.0, 10.415, 0.025, 0.16),
        "lstm-rl": (95.5, 4.5, 10.167, 0.060, 0.16),
        "lm-sarl": (98.1, 1.9, 10.164, 0.034, 0.17),
        "st2": (98.9, 1.1, 10.038, 0.040, 0.17),
    }.items()}


def _check(table: str, metric: str | None = None) -> None:
    if table not in TABLES:
        raise KeyError(f"unknown table {table!r}; tables: I, II")
    if metric is not None and metric not in METRICS:
        raise KeyError(f"unknown metric {metric!r}; metrics: {', '.join(METRICS)}")


def paper_entry(table: str, method: str, scenario: str) -> PaperRow | None:
    """The paper's row of (method, scenario) in `table`, or None where the paper has none."""
    _check(table)
    return next((r for r in PAPER_ROWS if r.table == table and r.method == method
                 and r.scenario == str(scenario)), None)


def paper_value(table: str, method: str, scenario: str, metric: str) -> float | None:
    """One cell of the paper's table `table` ('I' or 'II'), or None where the paper has no
    such row. Raises KeyError for an unknown table or metric."""
    _check(table, metric)
    return TABLES[table].get(method, {}).get(str(scenario), {}).get(metric)


def printed(table: str, method: str, scenario: str, metric: str) -> str | None:
    """The paper's cell as printed ('99', '0.16'), or None where the paper has no such row."""
    _check(table, metric)
    row = paper_entry(table, method, scenario)
    return None if row is None else row.printed[metric]


def paper_row(table: str, method: str, scenario: str) -> dict[str, float | None]:
    """All metrics of one row (None where the paper has no such row)."""
    return {m: paper_value(table, method, scenario, m) for m in METRICS}


def missing_cells() -> list[tuple[str, str, str, str]]:
    """(table, method, scenario, metric) of every cell of the paper's rows that is unknown:
    empty now that both tables are transcribed (kept as the check that they stay complete)."""
    return [(r.table, r.method, r.scenario, m) for r in PAPER_ROWS for m in METRICS
            if not r.printed.get(m)]
