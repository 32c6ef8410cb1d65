"""Evaluate the authors' 14 released checkpoints in our simulator on the 1000 test cases of
their scenario, under both humans-after-goal settings, and write one results table.

    python scripts/authors_release_table.py [--src ../shared/authors_release] [--cases 1000]

Writes data/results/authors_release.csv (one row per checkpoint and setting: SR, CR, timeout,
nav time, danger frequency, min distance in danger, returns and our extra metrics), a .json
beside it (config, git hash, versions), the per-case CSVs under data/results/authors_release/,
and the share of cases whose status and time agree between the numba and the real-RVO2 backend
(released setting, humans stop at their goal). Profile: `authors` (ST2 with its test-time
dropout; torch seeded with 0 for a repeatable sample).
"""
from __future__ import annotations

import argparse
import csv
import json
import time
from dataclasses import asdict, replace
from pathlib import Path

import herdrl  # noqa: F401, I001  (before torch: herdrl/util/mkl_on_amd.py)
import torch

from herdrl.evaluation.evaluate import write_results
from herdrl.policies.authors import AUTHORS_MODELS, load_authors_model
from herdrl.policies.observation import ObservationSpec
from herdrl.policies.value_policy import FrameStackValuePolicy, ValuePolicy
from herdrl.sim.config import EnvConfig
from herdrl.sim.rollout import run_episodes
from herdrl.util.provenance import git_revision, package_versions

ROOT = Path(__file__).resolve().parents[1]


def make_policy(src: Path, variant: str, folder: str):
    method = AUTHORS_MODELS[(variant, folder)]
    model = load_authors_model(src / variant / folder / "best_val.pth", method, variant)
    model.train(method == "st2")  # the authors' ST2 keeps dropout on at test time
    spec = ObservationSpec("authors", multi=(variant == "multi"),
                           category=not method.endswith("-nocate"))
    cls = FrameStackValuePolicy if method == "st2" else ValuePolicy
    return cls(model, spec, name=method), method


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--src", default=str(ROOT.parent / "shared" / "authors_release"))
    parser.add_argument("--cases", type=int, default=1000)
    parser.add_argument("--num-envs", type=int, default=100)
    parser.add_argument("--out", default=str(ROOT / "data" / "results" / "authors_release.csv"))
    parser.add_argument("--st2-cases", type=int, default=200,
                        help="ST2 acts ~100x slower (466k parameters, dropout on): fewer cases")
    parser.add_argument("--skip-rvo2", action="store_true")
    args = parser.parse_args()
    git_revision()  # snapshot the code version now; every result file records it
    torch.set_num_threads(1)
    src, out = Path(args.src), Path(args.out)
    per_case = out.with_suffix("")
    rows = []
    # ST2 last: it is by far the slowest to act
    order = sorted(AUTHORS_MODELS.items(), key=lambda kv: kv[1] == "st2")
    for (variant, folder), method in order:
        scenario = "5H2O" if variant == "multi" else "5H"
        cases = args.st2_cases if method == "st2" else args.cases
        runs = {}
        for mode, backend in (("new-goal", "numba"), ("stop", "numba"), ("stop", "rvo2")):
            if backend == "rvo2" and (args.skip_rvo2 or method == "st2"):
                continue
            torch.manual_seed(0)
            policy, _ = make_policy(src, variant, folder)
            cfg = replace(EnvConfig(), humans_after_goal=mode)
            start = time.perf_counter()
            records = run_episodes(policy, scenario, range(cases), config=cfg,
                                   orca_backend=backend, num_envs=args.num_envs,
                                   progress=False)
            seconds = time.perf_counter() - start
            runs[mode, backend] = records
            name = f"{variant}_{folder}_{mode}_{backend}.csv"
            meta = {"checkpoint": f"{variant}/{folder}", "method": method, "profile": "authors",
                    "scenario": scenario, "cases": cases, "backend": backend,
                    "humans_after_goal": mode, "wall_time_s": seconds}
            summary = write_results(records, per_case / name, meta, cfg)
            if backend == "numba":
                rows.append({"checkpoint": f"{variant}/{folder}", "method": method,
                             "scenario": scenario, "humans_after_goal": mode,
                             "wall_time_s": round(seconds, 1), **summary})
            print(f"{variant}/{folder:15s} {mode:8s} {backend}: SR {summary['success_rate']:.3f} "
                  f"CR {summary['collision_rate']:.3f} TO {summary['timeout_rate']:.3f} "
                  f"time {summary['nav_time']:.3f} ({seconds:.0f} s)", flush=True)
        if ("stop", "rvo2") in runs:
            pairs = list(zip(runs["stop", "numba"], runs["stop", "rvo2"]))
            same = sum(a.status == b.status and a.steps == b.steps for a, b in pairs)
            for row in rows:
                if row["checkpoint"] == f"{variant}/{folder}":
                    row["numba_rvo2_same_status_time"] = same / len(pairs)
        write_table(rows, out, args.cases)  # after every checkpoint: partial runs keep results
    print(f"wrote {out}")


def write_table(rows: list[dict], out: Path, cases: int) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    fields = list(rows[0].keys()) + ["numba_rvo2_same_status_time"]
    fields = list(dict.fromkeys(fields))
    with out.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields, restval="")
        writer.writeheader()
        writer.writerows(rows)
    out.with_suffix(".json").write_text(json.dumps({
        "what": "authors' released checkpoints in herdrl's simulator, test cases 0..N-1",
        "profile": "authors", "cases": cases, "config": asdict(EnvConfig()),
        "git": git_revision(), "versions": package_versions(), "torch": torch.__version__,
    }, indent=2) + "\n")


if __name__ == "__main__":
    main()
