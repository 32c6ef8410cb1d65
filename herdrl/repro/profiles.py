"""Does the paper's HeR-DRL / HoR-DRL comparison depend on the authors' observation bug?

The released code builds the multi-robot observation with a feature shift and an unpropagated
lookahead (reference §3; our `authors` profile). The campaign trains HeR-DRL and HoR-DRL on
5H2O under both profiles, seeds 0-2 (campaign/plan.toml; authors-profile runs in
data/runs/5H2O/<method>/authors-profile/seed<k>/). This module reads their evaluations from
the results cache (it computes nothing unless asked) and writes paper_figures/profiles.{md,csv}:
per profile and humans-after-goal setting, each method's success rate over its seeds with a
95 % interval over seeds and test cases (claims.SeedsSource, as the tables do), HeR-DRL minus
HoR-DRL under that profile, and each method's authors-minus-paper difference.

    python -m herdrl.repro.profiles [--out paper_figures] [--compute]
"""
from __future__ import annotations

import argparse
import csv
import io
from dataclasses import dataclass, field
from pathlib import Path

from herdrl.evaluation import results_cache as rc
from herdrl.policies.registry import AUTHORS_PROFILE_FOLDER, RUNS_DIR
from herdrl.repro.claims import Estimate, Missing, SeedsSource
from herdrl.repro.stats import intervals, seed_level_interval
from herdrl.sim.settings import EvalSettings
from herdrl.util.atomic import write_texts_if_changed
from herdrl.util.paths import ROOT

SCENARIO = "5H2O"
METHODS = ("her-drl", "hor-drl")
PROFILES = ("paper", "authors")
SETTINGS = ("new-goal", "stop")
CASES = 1000
NAMES = {"her-drl": "HeR-DRL", "hor-drl": "HoR-DRL"}


def _key(method: str, profile: str) -> str:
    """The SeedsSource name of a method under a profile."""
    return method if profile == "paper" else f"{method}@{profile}"


def authors_profile_runs(method: str, runs_dir: Path | None = None) -> list[tuple[int, Path]]:
    """(seed, best.pt) of the authors-profile runs of `method` on 5H2O, by seed."""
    base = Path(runs_dir or RUNS_DIR) / SCENARIO / method / AUTHORS_PROFILE_FOLDER
    found = []
    for best in sorted(base.glob("seed*/best.pt")):
        digits = best.parent.name[4:]
        if digits.isdigit():
            found.append((int(digits), best))
    return sorted(found)


def _runs(method: str, profile: str, runs_dir=None) -> list[tuple[int, object]]:
    """(seed, checkpoint) of a method's 5H2O runs under a profile: the registry's "ours"
    (a fresh clone knows them through the cache's index), or the authors-profile files."""
    if profile == "paper":
        return [(k.seed, k) for k in rc.known_checkpoints(method, "multi", "ours")]
    return authors_profile_runs(method, runs_dir)


def _seed_records(runs, settings: EvalSettings, compute: bool) -> list[tuple[int, list]]:
    """(seed, records) of the runs evaluated under `settings` (others are left out)."""
    out = []
    for seed, checkpoint in runs:
        try:
            out.append((seed, rc.lookup(checkpoint, settings, compute=compute).records))
        except (rc.NotAvailable, rc.NotComputed):
            continue
    return out


@dataclass
class Comparison:
    rows: list[dict] = field(default_factory=list)  # one per setting x profile x quantity
    seeds: dict = field(default_factory=dict)  # (method, profile, setting) -> [(seed, SR)]


def _cell(est) -> tuple[float, float, float]:
    return est.value, est.low, est.high


def build(compute: bool = False, runs_dir=None, resamples: int = 2000) -> Comparison:
    """The comparison from the results cache (compute=True: evaluate what it lacks)."""
    table = Comparison()
    for setting in SETTINGS:
        settings = EvalSettings.of(SCENARIO, humans_after_goal=setting, cases=CASES)
        records = {}
        for method in METHODS:
            for profile in PROFILES:
                runs = _seed_records(_runs(method, profile, runs_dir), settings, compute)
                records[_key(method, profile), SCENARIO] = [r for _, r in runs]
                table.seeds[method, profile, setting] = [
                    (s, 100.0 * sum(x.status == "success" for x in r) / len(r)) for s, r in runs]
        src = SeedsSource("ours", records, resamples=resamples, min_seeds=1)

        def add(what: str, profile: str, fn) -> None:
            row = {"humans_after_goal": setting, "profile": profile, "quantity": what}
            try:
                row["value"], row["ci_low"], row["ci_high"] = _cell(fn())
            except Missing as err:
                row["value"] = row["ci_low"] = row["ci_high"] = None
                row["missing"] = str(err)
            table.rows.append(row)

        for profile in PROFILES:
            for method in METHODS:
                add(f"{NAMES[method]} SR", profile,
                    lambda m=method, p=profile: _level(src, _key(m, p)))
            add("HeR-DRL − HoR-DRL SR", profile,
                lambda p=profile: src.diff(_key("her-drl", p), _key("hor-drl", p), SCENARIO,
                                           "success_rate"))
        for method in METHODS:
            add(f"{NAMES[method]}: authors − paper SR", "both",
                lambda m=method: src.diff(_key(m, "authors"), m, SCENARIO, "success_rate"))
    return table


def _level(src: SeedsSource, name: str) -> Estimate:
    """A method's mean SR over its seeds with the seed-and-case interval (one seed: the
    case-level Wilson interval of that run)."""
    (arrays,) = src._arrays(SCENARIO, name)
    if len(arrays) == 1:
        lo, hi = intervals(arrays[0], resamples=src.resamples)["success_rate"]
        return Estimate(100.0 * float(arrays[0].success.mean()), 100.0 * lo, 100.0 * hi)
    point, lo, hi = seed_level_interval(arrays, "success_rate", resamples=src.resamples)
    return Estimate(100.0 * point, 100.0 * lo, 100.0 * hi)


def _parts(quantity: str, profile: str) -> list[tuple[str, str]]:
    """The (method, profile) runs a row's quantity is made of."""
    methods = [m for m in METHODS if NAMES[m] in quantity]
    profiles = PROFILES if profile == "both" else (profile,)
    return [(m, p) for m in methods for p in profiles]


def _seeds_text(table: Comparison, quantity: str, profile: str, setting: str) -> str:
    parts = []
    for m, p in _parts(quantity, profile):
        seeds = table.seeds.get((m, p, setting), [])
        parts.append(f"{NAMES[m]} {p}: " + (", ".join(f"s{s} {v:.1f}" for s, v in seeds)
                                             or "none"))
    return "; ".join(parts)


def _seed_counts(table: Comparison, quantity: str, profile: str, setting: str) -> str:
    return " / ".join(str(len(table.seeds.get((m, p, setting), [])))
                      for m, p in _parts(quantity, profile))


def markdown(table: Comparison) -> str:
    lines = ["# HeR-DRL and HoR-DRL under the paper's and the authors' observation profile", "",
             f"{SCENARIO}, {CASES} test cases, our trainings (full schedule, humans pick a new "
             "goal in training). Success rate in %: the mean over training seeds, with a 95 % "
             "interval over seeds and test cases (one seed: over test cases only); a "
             "difference whose interval excludes 0 is marked. The authors' profile is the "
             "released code's multi-robot observation (feature shift, unpropagated lookahead; "
             "docs/reference_behaviour.md §3). Built by `python -m herdrl.repro.profiles` "
             "from the results cache.", "",
             "| humans after goal | profile | quantity | seeds | value [95 % CI] | per seed |",
             "|---|---|---|---|---|---|"]
    for row in table.rows:
        if row["value"] is None:
            cell = f"not available ({row['missing']})"
        else:
            sign = "+" if "−" in row["quantity"] else ""
            mark = " *" if sign and (row["ci_low"] > 0 or row["ci_high"] < 0) else ""
            cell = (f"{row['value']:{sign}.1f} [{row['ci_low']:{sign}.1f}, "
                    f"{row['ci_high']:{sign}.1f}]{mark}")
        where = (row["quantity"], row["profile"], row["humans_after_goal"])
        lines.append(f"| {row['humans_after_goal']} | {row['profile']} | {row['quantity']} | "
                     f"{_seed_counts(table, *where)} | {cell} | {_seeds_text(table, *where)} |")
    lines += ["", "\\* the 95 % interval excludes 0. A run with one seed adds no seed-to-seed "
              "variation to an interval, which then understates the uncertainty (seeds column: "
              "how many seeds each part has); with 2-3 seeds the seed level is coarse (see "
              "herdrl/repro/stats.py, seed_level_interval).", ""]
    return "\n".join(lines)


def csv_text(table: Comparison) -> str:
    buf = io.StringIO()
    cols = ["humans_after_goal", "profile", "quantity", "seeds", "value", "ci_low", "ci_high",
            "per_seed", "missing"]
    writer = csv.DictWriter(buf, cols, lineterminator="\n")
    writer.writeheader()
    for row in table.rows:
        out = {k: row.get(k) for k in cols}
        for k in ("value", "ci_low", "ci_high"):
            out[k] = "" if row.get(k) is None else f"{row[k]:.4f}"
        where = (row["quantity"], row["profile"], row["humans_after_goal"])
        out["seeds"] = _seed_counts(table, *where)
        out["per_seed"] = _seeds_text(table, *where)
        out["missing"] = row.get("missing", "")
        writer.writerow(out)
    return buf.getvalue()


def write(table: Comparison, out_dir: Path | str) -> list[Path]:
    out = Path(out_dir)
    files = {out / "profiles.md": markdown(table), out / "profiles.csv": csv_text(table)}
    write_texts_if_changed(files)
    return list(files)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=str(ROOT / "paper_figures"))
    parser.add_argument("--compute", action="store_true",
                        help="evaluate the runs whose results are not cached (slow)")
    args = parser.parse_args(argv)
    for path in write(build(compute=args.compute), args.out):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
