"""Put the authors' released checkpoints into the results cache under both humans-after-goal
settings, for every row of the paper's Tables I and II: which setting made the paper's numbers?

    python -m herdrl import-authors ../shared/authors_release    # once
    python scripts/cache_both_settings.py [--table I II] [--methods her-drl lstm-rl ...]

Table I (5H, 5H2O): the `stop` evaluations made by scripts/authors_release_table.py
(data/results/authors_release/*_stop_numba.csv, the same weights, cases and, for ST2, torch
seed and number of environments as a cache run) are adopted into the cache; missing ones
are computed. Table II (5H3O ... 8H2O): each multi-robot model is evaluated on 1000 test cases
per scenario and setting (ST2: skipped unless --st2, ~10 min per 100 cases). Existing cache
entries are reused, so the script resumes where it stopped.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from herdrl.evaluation import results_cache as rc
from herdrl.policies import registry
from herdrl.policies.authors import AUTHORS_MODELS
from herdrl.repro.paper_values import TABLE_I_SCENARIOS, TABLE_II_SCENARIOS
from herdrl.sim.settings import EvalSettings

ROOT = Path(__file__).resolve().parents[1]
ADOPT_DIR = ROOT / "data" / "results" / "authors_release"
SETTINGS = ("new-goal", "stop")
# paper rows first, the release's extra models after them
TABLE_II_ORDER = ("her-drl", "lstm-rl", "lm-sarl", "hor-drl", "hor-drl-nocate",
                  "her-drl-nocate", "gat-drl", "st2")


def _cases(method: str, st2_cases: int) -> int:
    return st2_cases if method == "st2" else 1000


def adopt_or_compute(variant: str, folder: str, method: str, setting: str, st2_cases: int):
    ref = registry.find(method, variant, "authors")
    if not ref:
        raise SystemExit(f"{variant}/{folder} not imported: {registry.produce_command(method, variant, 'authors')}")
    path, n = ref[0].path, _cases(method, st2_cases)
    evaluation = EvalSettings.of(TABLE_I_SCENARIOS[variant], humans_after_goal=setting, cases=n)
    try:
        return rc.lookup(ref[0], evaluation, compute=False)
    except rc.NotComputed:
        pass
    made = ADOPT_DIR / f"{variant}_{folder}_{setting}_numba.csv"
    if made.is_file():
        rc.adopt_result(made, path, cases=n, note="made by scripts/authors_release_table.py "
                        "with the same weights, cases, torch seed 0 and 100 environments")
        return rc.lookup(ref[0], evaluation, compute=False)
    return rc.lookup(ref[0], evaluation, progress=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--table", nargs="+", choices=("I", "II"), default=["I", "II"])
    parser.add_argument("--methods", nargs="+", default=list(TABLE_II_ORDER))
    parser.add_argument("--st2", action="store_true", help="also ST2 in Table II (slow)")
    parser.add_argument("--st2-cases", type=int, default=100)
    parser.add_argument("--settings", nargs="+", choices=SETTINGS, default=list(SETTINGS))
    parser.add_argument("--scenarios", nargs="+", choices=TABLE_II_SCENARIOS,
                        default=list(TABLE_II_SCENARIOS), help="Table II scenarios to run")
    args = parser.parse_args()
    if "I" in args.table:
        for (variant, folder), method in AUTHORS_MODELS.items():
            if method not in args.methods:
                continue
            for setting in args.settings:
                res = adopt_or_compute(variant, folder, method, setting, args.st2_cases)
                print(f"I  {variant:6s} {method:15s} {setting:8s} {res.label:6s} "
                      f"SR {res.summary['success_rate']:.3f}", flush=True)
    if "II" in args.table:
        for method in args.methods:
            if method == "st2" and not args.st2:
                continue
            refs = registry.find(method, "multi", "authors")
            if not refs:
                print(f"II {method}: not imported, skipped")
                continue
            for scenario in args.scenarios:
                for setting in args.settings:
                    start = time.perf_counter()
                    res = rc.lookup(refs[0], EvalSettings.of(
                        scenario, humans_after_goal=setting, cases=_cases(method, args.st2_cases)))
                    print(f"II {method:15s} {scenario} {setting:8s} {res.label:6s} "
                          f"SR {res.summary['success_rate']:.3f} "
                          f"({time.perf_counter() - start:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
