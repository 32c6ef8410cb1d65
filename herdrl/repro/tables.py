"""Tables I, II: rows per method and source, best-per-column marks, Markdown / CSV / LaTeX.

A table is a list of groups (a scenario); in each group every method has a few rows: the
paper's (its printed digits), the authors' released checkpoint in our simulator under each
humans-after-goal setting, and ours per training seed. All values are in the paper's units
(rates in %). The best value of each column is bold among the rows of one source and setting
within a group, as the paper does among its own rows: highest SR and min distance, lowest CR,
time and danger frequency; values compared as printed, so ties are all bold. A row measured
on fewer cases than its peers is not ranked (a footnote says so).

Markdown and LaTeX show the values; intervals, differences to the paper and long notes are
footnotes or live in the CSV, which keeps every number. Statistics: `herdrl.repro.stats`.
"""
from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from herdrl.repro.paper_values import COLUMNS, DISPLAY_NAMES, METRICS, PaperRow
from herdrl.repro.stats import (
    RESAMPLES,
    SEED,
    CaseArrays,
    estimate,
    intervals,
    seed_level_interval,
)
from herdrl.sim.settings import EvalSettings
from herdrl.util.atomic import atomic_write_text

PAPER = "paper"
SEED_MEAN = "ours, mean over seeds"  # the source of a row averaging our training seeds


# -- formatting -----------------------------------------------------------------------------

def _finite(x) -> bool:
    return x is not None and isinstance(x, (int, float, np.floating)) and math.isfinite(x)


def fmt(x, digits: int, sign: bool = False) -> str:
    """x with `digits` decimals ('–' for None / NaN); sign=True prints +/-."""
    if not _finite(x):
        return "–"
    text = f"{x:+.{digits}f}" if sign else f"{x:.{digits}f}"
    return "+0." + "0" * digits if sign and float(text) == 0 else text


def bold(text: str, style: str) -> str:
    return {"md": f"**{text}**", "tex": f"\\textbf{{{text}}}"}.get(style, text)


def printed_digits(x) -> int:
    """Decimals of a value as typed or printed (0.16 -> 2, '99' -> 0, 10.415 -> 3)."""
    text = x if isinstance(x, str) else repr(float(x))
    return len(text.split(".")[1]) if "." in text and "e" not in text else 0


def best_indices(values: Sequence, better: str, digits: int) -> set[int]:
    """Indices of the best values (as printed with `digits` decimals; ties all count)."""
    shown = {i: round(float(v), digits) for i, v in enumerate(values) if _finite(v)}
    if not shown:
        return set()
    best = max(shown.values()) if better == "max" else min(shown.values())
    return {i for i, v in shown.items() if v == best}


# -- rows and tables ------------------------------------------------------------------------

@dataclass
class Row:
    """One row: a method in a group (scenario), from one source under one setting. `values`
    in the paper's units (see paper_values.COLUMNS); `paper` holds the paper's values of the
    same method and scenario, for the differences the CSV reports."""

    group: str
    method: str
    source: str  # "paper" | "authors' release" | "ours seed 0" ...
    setting: str = ""  # humans after goal: "new-goal" | "stop" ("" for the paper)
    status: str = ""  # paper | evaluated now | cached | not available | not evaluated yet
    values: dict = field(default_factory=dict)  # metric -> value
    ci: dict = field(default_factory=dict)  # metric -> (low, high)
    cases: int | None = None
    printed: dict = field(default_factory=dict)  # metric -> text (the paper's rows)
    paper: dict = field(default_factory=dict)  # metric -> the paper's value, or absent
    notes: list[str] = field(default_factory=list)
    best: dict = field(default_factory=dict)  # metric -> bool
    extra: dict = field(default_factory=dict)  # other numbers for the CSV (e.g. timeout_rate)
    detail: bool = False  # a per-seed row summarised by a seed-mean row: in the CSV only
    arrays: CaseArrays | None = field(default=None, repr=False, compare=False)  # per-case results

    @property
    def label(self) -> str:
        return DISPLAY_NAMES.get(self.method, self.method)

    @property
    def is_paper(self) -> bool:
        return self.source == PAPER

    def text(self, metric: str) -> str:
        """The value as shown: the paper's printed digits, ours with the column's decimals."""
        if metric in self.printed:
            return self.printed[metric]
        return fmt(self.values.get(metric), COLUMNS[metric][4])


def paper_table_row(group: str, entry: PaperRow) -> Row:
    values = {m: entry.value(m) for m in METRICS}
    return Row(group, entry.method, PAPER, "", PAPER, values, {}, None, dict(entry.printed),
               dict(values))


def result_row(group: str, method: str, source: str, setting: str, status: str,
               cases: CaseArrays, paper: dict | None = None, notes: Sequence[str] = (),
               resamples: int = RESAMPLES, seed: int = SEED) -> Row:
    """A row of measured values with their intervals, converted to the paper's units."""
    ci = intervals(cases, resamples, seed)
    values, scaled = {}, {}
    for metric in METRICS:
        scale = COLUMNS[metric][3]
        values[metric] = estimate(cases, metric) * scale
        scaled[metric] = tuple(v * scale for v in ci[metric])
    extra = {"timeout_rate": 100.0 * estimate(cases, "timeout_rate")}
    return Row(group, method, source, setting, status, values, scaled, len(cases), {},
               {k: v for k, v in (paper or {}).items() if v is not None}, list(notes),
               extra=extra, arrays=cases)


def seed_mean_row(seed_rows: Sequence[Row], seeds: Sequence[int], resamples: int = RESAMPLES,
                  seed: int = SEED) -> Row:
    """The mean over training seeds of rows of one method, scenario and setting (each with
    its per-case `arrays`, all on the same cases), with seed-level 95 % intervals
    (stats.seed_level_interval). The per-seed rows become CSV-only details; the notes every
    seed row has carry over to the mean."""
    first = seed_rows[0]
    if len({(r.group, r.method, r.setting) for r in seed_rows}) != 1:
        raise ValueError("a seed mean averages rows of one method, scenario and setting")
    per_seed = [r.arrays for r in seed_rows]
    values, ci, extra = {}, {}, {}
    for metric in (*METRICS, "timeout_rate"):
        scale = COLUMNS[metric][3] if metric in COLUMNS else 100.0
        point, lo, hi = seed_level_interval(per_seed, metric, resamples, seed)
        if metric in COLUMNS:
            values[metric], ci[metric] = point * scale, (lo * scale, hi * scale)
        else:
            extra[metric] = point * scale
    for r in seed_rows:
        r.detail = True
        r.extra["summarised_by_seed_mean"] = True
    extra["seeds"] = " ".join(str(s) for s in seeds)
    note = (f"mean of {len(seeds)} training seeds ({', '.join(map(str, seeds))}); "
            "[95 % interval over seeds and test cases]; each seed's row is in the CSV")
    shared = [n for n in first.notes if all(n in r.notes for r in seed_rows)]  # e.g. rebuilt
    return Row(first.group, first.method, SEED_MEAN, first.setting, first.status, values, ci,
               first.cases, {}, dict(first.paper), [note, *shared], extra=extra)


def missing_row(group: str, method: str, source: str, setting: str, status: str, reason: str,
                paper: dict | None = None) -> Row:
    return Row(group, method, source, setting, status, {}, {}, None, {},
               {k: v for k, v in (paper or {}).items() if v is not None}, [reason])


@dataclass
class Table:
    title: str
    rows: list[Row]
    metrics: tuple[str, ...] = METRICS
    notes: list[str] = field(default_factory=list)

    def groups(self) -> list[str]:
        return list(dict.fromkeys(r.group for r in self.rows))

    def mark_best(self) -> Table:
        """Bold the best of each column among the rows of one source and setting in a group
        (the paper's rows among themselves). Rows on fewer cases than the most their peers
        have are not ranked, and say so."""
        peers: dict[tuple, list[Row]] = {}
        for r in self.rows:
            if not r.detail:
                peers.setdefault((r.group, r.source, r.setting), []).append(r)
        for rows in peers.values():
            most = max((r.cases or 0) for r in rows)
            ranked = [r for r in rows if r.is_paper or (r.values and r.cases == most)]
            if len(ranked) < 2:  # a lone row is not the best of anything
                ranked = []
            for r in rows:
                if r.values and not r.is_paper and r.cases != most:
                    r.notes.append(f"{r.cases} cases only: not ranked against the "
                                   f"{most}-case rows")
                r.best = dict.fromkeys(self.metrics, False)
            for metric in self.metrics:
                better, digits = COLUMNS[metric][2], COLUMNS[metric][4]
                if ranked and ranked[0].is_paper:  # as printed: the paper's own digits
                    shown = [float(r.printed[metric]) for r in ranked]
                    digits = max(printed_digits(r.printed[metric]) for r in ranked)
                else:
                    shown = [r.values.get(metric) for r in ranked]
                for i in best_indices(shown, better, digits):
                    ranked[i].best[metric] = True
        return self


def header(metric: str) -> str:
    label, unit = COLUMNS[metric][0], COLUMNS[metric][1]
    return f"{label} ({unit})" if unit else label


def _md_escape(text: str) -> str:
    return str(text).replace("|", "\\|")


class _Footnotes:
    """Numbered notes in order of first use; the same text gets the same number."""

    def __init__(self) -> None:
        self.texts: list[str] = []

    def mark(self, text: str) -> int:
        if text not in self.texts:
            self.texts.append(text)
        return self.texts.index(text) + 1


def _source_text(r: Row) -> str:
    return r.source if not r.setting else f"{r.source}, {r.setting}"


def _with_interval(r: Row, metric: str, text: str) -> str:
    """A seed-mean row's value with its interval: '97.6 [96.1, 98.9]'."""
    if r.source != SEED_MEAN or metric not in r.ci:
        return text
    digits = COLUMNS[metric][4]
    lo, hi = r.ci[metric]
    return f"{text} [{fmt(lo, digits)}, {fmt(hi, digits)}]"


def _md_value(r: Row, metric: str) -> str:
    text = r.text(metric)
    return _with_interval(r, metric, bold(text, "md") if r.best.get(metric) and text != "–"
                          else text)


def to_markdown(table: Table) -> str:
    """One Markdown table per group: method, source (setting), cases and the five metrics,
    the paper's row first; notes as numbered footnotes below."""
    notes = _Footnotes()
    cols = ["Method", "Source", "Cases"] + [header(m) for m in table.metrics]
    lines = [f"### {table.title}", ""]
    for group in table.groups():
        lines += [f"#### {group}", "", "| " + " | ".join(cols) + " |",
                  "|" + "---|" * 2 + "---:|" * (len(cols) - 2)]
        previous = None
        for r in (r for r in table.rows if r.group == group and not r.detail):
            source = _source_text(r) + "".join(f" [{notes.mark(n)}]" for n in r.notes)
            method = r.label if r.method != previous else ""
            previous = r.method
            values = ([_md_value(r, m) for m in table.metrics] if r.values
                      else [r.status] + [""] * (len(table.metrics) - 1))
            cells = [method, source, str(r.cases) if r.cases else ""] + values
            lines.append("| " + " | ".join(map(_md_escape, cells)) + " |")
        lines.append("")
    if notes.texts:
        lines += ["Notes on rows:", ""] + [f"{i}. {_md_escape(t)}"
                                            for i, t in enumerate(notes.texts, 1)] + [""]
    if table.notes:
        lines += [f"- {n}" for n in table.notes] + [""]
    return "\n".join(lines)


def to_csv_rows(table: Table) -> list[dict]:
    out = []
    for r in table.rows:
        row = {"group": r.group, "method": r.method, "label": r.label, "source": r.source,
               "humans_after_goal": r.setting, "status": r.status, "cases": r.cases or "",
               "note": "; ".join(r.notes)}
        for m in table.metrics:
            value, paper = r.values.get(m), r.paper.get(m)
            lo, hi = r.ci.get(m, (None, None))
            row.update({f"{m}": r.printed.get(m, value), f"{m}_ci_low": lo,
                        f"{m}_ci_high": hi, f"{m}_paper": paper,
                        f"{m}_diff": (value - paper if not r.is_paper and _finite(value)
                                      and _finite(paper) else None),
                        f"{m}_best": bool(r.best.get(m, False))})
        row.update(r.extra)
        out.append({k: ("" if v is None else round(v, 6) if isinstance(v, float) else v)
                    for k, v in row.items()})
    return out


def write_csv_rows(rows: list[dict], path) -> Path:
    buffer = io.StringIO(newline="")
    names = list(dict.fromkeys(k for row in rows for k in row)) or ["empty"]
    writer = csv.DictWriter(buffer, fieldnames=names, restval="")
    writer.writeheader()
    writer.writerows(rows)
    return atomic_write_text(path, buffer.getvalue())


_TEX_ESCAPES = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
                "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}",
                "^": r"\textasciicircum{}", "–": "--", "−": "-", "≈": r"$\approx$",
                "±": r"$\pm$", "≤": r"$\le$", "≥": r"$\ge$", "’": "'"}


def tex_escape(text: str) -> str:
    return "".join(_TEX_ESCAPES.get(ch, ch) for ch in str(text))


def to_latex(table: Table, label: str = "") -> str:
    """A booktabs table*: a header row per group, the paper's row first in each method."""
    notes = _Footnotes()
    ncols = 3 + len(table.metrics)
    lines = ["% generated by herdrl.repro.tables; needs \\usepackage{booktabs}", "\\begin{table*}[t]",
             "\\centering", f"\\caption{{{tex_escape(table.title)}}}"]
    if label:
        lines.append(f"\\label{{{label}}}")
    lines += ["\\scriptsize", "\\begin{tabular}{ll r " + "r" * len(table.metrics) + "}",
              "\\toprule",
              "Method & Source & Cases & " +
              " & ".join(tex_escape(header(m)) for m in table.metrics) + " \\\\"]
    for group in table.groups():
        lines += ["\\midrule",
                  f"\\multicolumn{{{ncols}}}{{l}}{{\\emph{{{tex_escape(group)}}}}} \\\\"]
        previous = None
        for r in (r for r in table.rows if r.group == group and not r.detail):
            source = tex_escape(_source_text(r))
            if r.notes:
                source += "$^{" + ",".join(str(notes.mark(n)) for n in r.notes) + "}$"
            method = tex_escape(r.label) if r.method != previous else ""
            previous = r.method
            if r.values:
                values = [tex_escape(_with_interval(r, m, r.text(m))) for m in table.metrics]
                values = [bold(v, "tex") if r.best.get(m) else v
                          for v, m in zip(values, table.metrics)]
            else:
                values = [(f"\\multicolumn{{{len(table.metrics)}}}{{l}}"
                           f"{{{tex_escape(r.status)}}}")]
            cells = [method, source, str(r.cases) if r.cases else ""] + values
            lines.append(" & ".join(cells) + " \\\\")
    lines += ["\\bottomrule", "\\end{tabular}"]
    texts = [f"$^{{{i}}}$ {tex_escape(t)}" for i, t in enumerate(notes.texts, 1)]
    texts += [tex_escape(n) for n in table.notes]
    if texts:
        lines += ["\\par\\smallskip\\parbox{\\textwidth}{\\scriptsize " +
                  " \\\\ ".join(texts) + "}"]
    lines.append("\\end{table*}")
    return "\n".join(lines) + "\n"


def write_table(table: Table, stem, label: str = "") -> dict[str, Path]:
    """Write `stem`.md, .csv and .tex; returns the paths by extension."""
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = {"md": stem.with_suffix(".md"), "csv": stem.with_suffix(".csv"),
             "tex": stem.with_suffix(".tex")}
    atomic_write_text(paths["md"], to_markdown(table))
    write_csv_rows(to_csv_rows(table), paths["csv"])
    atomic_write_text(paths["tex"], to_latex(table, label))
    return paths


# -- plain tables (the ablation, the claims) ------------------------------------------------

def write_plain(title: str, columns: Sequence[str], rows: Sequence[Sequence[str]], stem,
                csv_rows: list[dict] | None = None, notes: Sequence[str] = ()) -> dict:
    """A table of ready-made text cells as .md / .tex, with `csv_rows` (numbers) as .csv."""
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    md = [f"### {title}", "", "| " + " | ".join(map(_md_escape, columns)) + " |",
          "|" + "---|" * len(columns)]
    md += ["| " + " | ".join(map(_md_escape, r)) + " |" for r in rows]
    md += [""] + [f"- {n}" for n in notes] if notes else []
    tex = ["% generated by herdrl.repro.tables; needs \\usepackage{booktabs}", "\\begin{table*}[t]",
           "\\centering", f"\\caption{{{tex_escape(title)}}}", "\\scriptsize",
           "\\begin{tabular}{" + "l" * 2 + "c" * (len(columns) - 2) + "}", "\\toprule",
           " & ".join(map(tex_escape, columns)) + " \\\\", "\\midrule"]
    tex += [" & ".join(map(tex_escape, r)) + " \\\\" for r in rows]
    tex += ["\\bottomrule", "\\end{tabular}"]
    if notes:
        tex.append("\\par\\smallskip\\parbox{\\textwidth}{\\scriptsize " +
                   " \\\\ ".join(map(tex_escape, notes)) + "}")
    tex.append("\\end{table*}")
    paths = {"md": stem.with_suffix(".md"), "tex": stem.with_suffix(".tex"),
             "csv": stem.with_suffix(".csv")}
    atomic_write_text(paths["md"], "\n".join(md) + "\n")
    atomic_write_text(paths["tex"], "\n".join(tex) + "\n")
    write_csv_rows(list(csv_rows) if csv_rows is not None else
                   [dict(zip(columns, r)) for r in rows], paths["csv"])
    return paths


# -- rows from evaluations (cached or computed) ---------------------------------------------

def evaluation_rows(group: str, method: str, variant: str, evaluation: EvalSettings, *,
                    table: str, sources: Sequence[str] = ("authors", "ours"),
                    st2_cases: int = 100, expect_ours: bool = True,
                    humans_after_goal: Sequence[str] = ("new-goal", "stop"),
                    compute: bool = True, pending: str = "", resamples: int = RESAMPLES,
                    seed: int = SEED, log=print) -> list[Row]:
    """The rows of one method in `evaluation`'s scenario: the paper's (where it has one), then
    one per checkpoint found (authors' release, ours per seed) and humans-after-goal setting
    (`humans_after_goal` replaces the one in `evaluation`; ST2 runs `st2_cases` cases instead
    of evaluation.cases), each evaluated through herdrl.evaluation.results_cache (profile: the
    checkpoint's), or a "not available" row naming the command that produces the checkpoint.
    expect_ours=False leaves out the ours row of a method nobody has trained. With
    compute=False a checkpoint that is here but not cached gives a "not evaluated yet
    (`pending`)" row."""
    from herdrl.evaluation import results_cache as rc
    from herdrl.policies import registry
    from herdrl.repro.paper_values import paper_entry, paper_row

    scenario = str(evaluation.scenario)
    entry = paper_entry(table, method, scenario)
    paper = paper_row(table, method, scenario)
    rows: list[Row] = [paper_table_row(group, entry)] if entry else []
    fewer = method == "st2" and st2_cases < evaluation.cases
    if method == "st2":
        evaluation = evaluation.but(cases=st2_cases)
    for source in sources:
        label = registry.SOURCE_LABELS[source]
        if source == "authors" and registry.authors_path(method, variant) is None:
            continue
        known = rc.known_checkpoints(method, variant, source)
        if not known:
            if source == "ours" and not expect_ours:
                continue
            what = "not yet trained" if source == "ours" else "not imported"
            command = (registry.produce_command(method, variant, source) if source != "ours"
                       else "make train POLICY=<method> SCENARIO=<5H|5H2O> SEED=<k>")
            rows.append(missing_row(group, method, label, "", what, f"{what}: {command}",
                                    paper))
            log(f"{label} {method} {variant} {scenario}: {what}")
            continue
        for setting in humans_after_goal:
            how = _RowOptions(group, method, evaluation.but(humans_after_goal=setting), paper,
                              fewer, compute, pending, resamples, seed, log)
            evaluated = [(k, _evaluated_row(rc, how, k)) for k in known]
            rows += [row for _, row in evaluated]
            seeded = [(k.seed, row) for k, row in evaluated
                      if source == "ours" and row.arrays is not None]
            if len(seeded) >= 2 and len({len(row.arrays) for _, row in seeded}) == 1:
                rows.append(seed_mean_row([row for _, row in seeded],
                                          [s for s, _ in seeded], resamples, seed))
    return rows


@dataclass(frozen=True)
class _RowOptions:
    """What evaluation_rows fixes for the rows of one setting: the group, the method, the
    evaluation, the paper's row they are compared with, whether ST2 runs fewer cases than the
    table, and the table's options."""

    group: str
    method: str
    evaluation: EvalSettings
    paper: PaperRow | None
    fewer_cases: bool
    compute: bool
    pending: str
    resamples: int
    seed: int
    log: Callable[[str], object]


def _evaluated_row(rc, how: _RowOptions, k) -> Row:
    from herdrl.repro.paper_values import NOT_IN_PAPER

    group, method, paper, log = how.group, how.method, how.paper, how.log
    scenario, setting = how.evaluation.scenario, how.evaluation.humans_after_goal
    try:
        res = rc.lookup(k, how.evaluation, compute=how.compute)
    except rc.NotComputed:
        why = how.pending or "compute=False; the checkpoint is here"
        log(f"{k.label} {method} {scenario} {setting}: not evaluated yet")
        return missing_row(group, method, k.label, setting, "not evaluated yet",
                           f"not evaluated yet: {why}", paper)
    except (rc.NotAvailable, ValueError) as err:
        log(f"{k.label} {method} {scenario} {setting}: not available: {err}")
        return missing_row(group, method, k.label, setting, "not available", str(err), paper)
    notes = []
    if res.meta.get("rebuilt_for"):
        notes.append(f"weights trained on {res.meta['trained_on']}, network rebuilt for "
                     f"{res.meta['rebuilt_for']} (same state dict)")
    if method in NOT_IN_PAPER:
        notes.append("in the authors' release, not in the paper")
    if method == "gat-drl" and k.source == "ours":
        notes.append("its V >= 0 value head (the authors') can be dead from the start: such a "
                     "seed never learns (docs/training.md, 'GAT-DRL: a value head that can "
                     "die')")
    if how.fewer_cases:
        notes.append(f"{how.evaluation.cases} test cases (ST2 acts ~100x slower)")
    row = result_row(group, method, k.label, setting, res.stored_label,
                     CaseArrays.from_records(res.records), paper, notes, how.resamples,
                     how.seed)
    wall = res.meta.get("wall_time_s")
    log(f"{k.label} {method} {scenario} {setting}: {res.label}"
        + (f" (evaluation took {wall:.0f} s)" if wall else "")
        + f", SR {row.values['success_rate']:.1f} %")
    return row
