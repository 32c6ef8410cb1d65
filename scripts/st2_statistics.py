"""The authors' ST2 is stochastic (dropout stays on at test time, unseeded), so its per-case
reference (reference §14.2) is one random sample. This script samples our run of the same checkpoint
(`authors` profile, dropout on) with torch seeds 0..K-1 on test cases 0-4 and writes the
statistics beside the authors' samples.

    python scripts/st2_statistics.py [--samples 10]

Writes data/results/st2_authors_cases_0_4.csv (one row per variant, case and seed) and prints
per case: success share, nav time min / mean / max, and the authors' sample(s).
"""
from __future__ import annotations

import argparse
import csv
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import herdrl  # noqa: F401, I001  (before torch: herdrl/util/mkl_on_amd.py)
import torch

from herdrl.policies.authors import load_authors_model
from herdrl.policies.observation import ObservationSpec
from herdrl.policies.value_policy import FrameStackValuePolicy
from herdrl.sim.config import EnvConfig
from herdrl.sim.rollout import run_episodes
from herdrl.util.provenance import git_revision

ROOT = Path(__file__).resolve().parents[1]
# the authors' second samples of the same cases (reference §14.2)
RERUN = {"single": {0: 10.50, 1: 9.50, 2: 8.75}, "multi": {0: 14.25, 1: 10.75}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--src", default=str(ROOT.parent / "shared" / "authors_release"))
    parser.add_argument("--samples", type=int, default=10)
    parser.add_argument("--out", default=str(ROOT / "data" / "results" /
                                              "st2_authors_cases_0_4.csv"))
    args = parser.parse_args()
    revision = git_revision()
    torch.set_num_threads(1)
    ref = json.loads((ROOT / "tests" / "data" / "authors_reference.json").read_text())
    cfg = replace(EnvConfig(), humans_after_goal="stop")  # the released configuration
    rows = []
    for variant, scenario in (("single", "5H"), ("multi", "5H2O")):
        path = Path(args.src) / variant / "st2_3frame" / "best_val.pth"
        model = load_authors_model(path, "st2", variant).train()  # dropout on, as the authors
        policy = FrameStackValuePolicy(model, ObservationSpec("authors", multi=variant == "multi"),
                                       name="st2")
        for seed in range(args.samples):
            torch.manual_seed(seed)
            for rec in run_episodes(policy, scenario, range(5), config=cfg, num_envs=5,
                                    progress=False):
                rows.append({"variant": variant, "case": rec.case, "torch_seed": seed,
                             "status": rec.status, "nav_time": rec.nav_time,
                             "total_reward": rec.total_reward,
                             "discounted_return": rec.discounted_return})
        authors = ref["released_stop_humans"][f"{variant}/st2_3frame"]["cases"]
        for case in range(5):
            mine = [r for r in rows if r["variant"] == variant and r["case"] == case]
            times = np.array([r["nav_time"] for r in mine])
            ok = np.mean([r["status"] == "success" for r in mine])
            extra = f", rerun {RERUN[variant][case]:.2f}" if case in RERUN[variant] else ""
            print(f"{variant} case {case}: success {ok:.2f}, time min {times.min():.2f} mean "
                  f"{times.mean():.2f} max {times.max():.2f} | authors: {authors[case]['status']} "
                  f"{authors[case]['time']:.2f}{extra}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    out.with_suffix(".json").write_text(json.dumps(
        {"what": "authors' ST2 checkpoints, dropout on, torch seeds 0..K-1, test cases 0-4, "
                 "humans stop at their goal (released config), rvo2-identical numba ORCA",
         "samples": args.samples, "git": revision}, indent=2) + "\n")


if __name__ == "__main__":
    main()
