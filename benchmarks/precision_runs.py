"""Does a bfloat16 run learn what a float32 run learns? One method, the same seed, both
precisions, side by side with what changing the seed does.

    OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE python benchmarks/precision_runs.py \
        [--float32 data/runs/5H2O/lm-sarl/seed0] [--bfloat16 data/runs/5H2O/lm-sarl/bfloat16/seed0]
        [--other-seeds data/runs/5H2O/lm-sarl/seed1 ...] [--plot paper_figures/precision_lm-sarl_5H2O.png]

For each run folder it reads the validation curve (val_log.csv: 100 validation cases every 500
episodes) and evaluates best.pt on the 1000 test cases of its training scenario under both
humans-after-goal settings (through the results cache: computed once, then read). It prints
the curves and the test results side by side and the float32 - bfloat16 difference against
the spread over the float32 seeds given (--other-seeds; default: the campaign's other seeds of
the same method that exist). The plot overlays the validation success rates.

The bfloat16 run is not a campaign checkpoint (the registry does not index it), so the cache
entries this writes for it must not be committed (tests/test_results_cache.py); its figures
are in docs/speed.md.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from herdrl.evaluation.results_cache import evaluate_cached  # noqa: E402

SETTINGS = ("new-goal", "stop")


def read_curve(run: Path) -> list[dict]:
    with open(run / "val_log.csv") as fh:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def run_info(run: Path) -> tuple[str, str, str]:
    cfg = json.loads((run / "config.json").read_text())["train"]
    return cfg["method"], cfg["scenario"], cfg.get("precision", "float32")


def test_results(run: Path, scenario: str) -> dict:
    out = {}
    for setting in SETTINGS:
        summary, _ = evaluate_cached(run / "best.pt", scenario, humans_after_goal=setting,
                                     cases=1000)
        out[setting] = summary
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--float32", type=Path, default=Path("data/runs/5H2O/lm-sarl/seed0"))
    parser.add_argument("--bfloat16", type=Path,
                        default=Path("data/runs/5H2O/lm-sarl/bfloat16/seed0"))
    parser.add_argument("--other-seeds", type=Path, nargs="*", default=None)
    parser.add_argument("--plot", type=Path, default=None)
    args = parser.parse_args()
    runs = {"float32": args.float32, "bfloat16": args.bfloat16}
    for name, run in runs.items():
        if not (run / "best.pt").is_file():
            parser.error(f"--{name}: no finished run at {run} (no best.pt)")
    method, scenario, precision = run_info(args.float32)
    other_method, other_scenario, other_precision = run_info(args.bfloat16)
    if (method, scenario) != (other_method, other_scenario):
        parser.error(f"the runs differ in method or scenario: {method} {scenario} against "
                     f"{other_method} {other_scenario}")
    if (precision, other_precision) != ("float32", "bfloat16"):
        parser.error(f"--float32 trained in {precision}, --bfloat16 in {other_precision}")
    seeds = args.other_seeds
    if seeds is None:
        seeds = [p for p in sorted(args.float32.parent.glob("seed*"))
                 if p != args.float32 and (p / "best.pt").is_file()]
    curves = {name: read_curve(run) for name, run in runs.items()}
    print(f"{method} {scenario}: validation (100 cases) success rate / average return")
    print(f"{'episode':>8s} " + " ".join(f"{n:>18s}" for n in curves))
    for rows in zip(*curves.values()):
        print(f"{int(rows[0]['episode']):8d} " + " ".join(
            f"{r['success_rate']:8.2f} / {r['average_return']:7.3f}" for r in rows))
    results = {name: test_results(run, scenario) for name, run in runs.items()}
    spread = {s: [test_results(p, scenario)[s]["success_rate"] for p in [args.float32, *seeds]]
              for s in SETTINGS}
    print(f"\n1000 test cases ({scenario}), best.pt:")
    print(f"{'setting':9s} {'precision':9s} {'success':>8s} {'collision':>9s} {'time s':>7s} "
          f"{'avg return':>10s}")
    for setting in SETTINGS:
        for name in runs:
            r = results[name][setting]
            print(f"{setting:9s} {name:9s} {r['success_rate']:8.3f} {r['collision_rate']:9.3f} "
                  f"{r['nav_time']:7.2f} {r['average_return']:10.4f}")
        gap = results["float32"][setting]["success_rate"] - \
            results["bfloat16"][setting]["success_rate"]
        rates = spread[setting]
        across = (f"float32 seeds {', '.join(f'{x:.3f}' for x in rates)}: range "
                  f"{max(rates) - min(rates):.3f}" if len(rates) > 1 else
                  "no other float32 seed finished yet: the seed spread is not known")
        print(f"{'':9s} float32 - bfloat16 success: {gap:+.3f}; {across}")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 3.5))
        for name, rows in curves.items():
            ax.plot([r["episode"] for r in rows], [r["success_rate"] for r in rows],
                    marker="o", ms=3, label=f"{name} (seed {args.float32.name[4:]})")
        for p in seeds:
            rows = read_curve(p)
            ax.plot([r["episode"] for r in rows], [r["success_rate"] for r in rows],
                    color="grey", alpha=0.5, lw=1, label=f"float32 {p.name}")
        ax.set_xlabel("training episode")
        ax.set_ylabel("validation success rate (100 cases)")
        ax.set_title(f"{method} {scenario}: float32 and bfloat16 products")
        ax.legend(fontsize=8)
        fig.tight_layout()
        args.plot.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.plot, dpi=120)
        print(f"wrote {args.plot}")


if __name__ == "__main__":
    main()
