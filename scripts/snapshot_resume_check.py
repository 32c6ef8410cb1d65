"""Does a resume from a snapshot (herdrl/learn/snapshot.py: no replay buffer) change what a run
learns more than another seed does? Trains METHOD on SCENARIO with SEED (the paper profile and
full schedule, as the campaign does) to episode --at, keeps that folder, packs it without its
buffer, resumes the snapshot in a fresh folder and trains it to the end. Then evaluate
OUT/resumed/best.pt beside the uninterrupted runs' best.pt on the test cases:

    python scripts/snapshot_resume_check.py --method her-drl --scenario 5H2O --seed 0 \
        --at 7500 --out /tmp/snapcheck
    python -m herdrl evaluate --checkpoint /tmp/snapcheck/resumed/best.pt --scenario 5H2O \
        --cases 1000 --humans-after-goal new-goal --out resumed.csv

The first part (OUT/first, to --at) is the same run as an uninterrupted one of the same seed,
so OUT/first/train_log.csv is a prefix of data/runs/<scenario>/<method>/seed<k>/train_log.csv
on a machine that computes the same bits (docs/training.md says what was measured).
"""
from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import herdrl  # noqa: F401  (sets up the math libraries before torch loads)
from herdrl.learn.run_folder import load_training_state
from herdrl.learn.snapshot import PORTABLE, pack, unpack
from herdrl.learn.train import TrainConfig, Trainer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--method", default="her-drl")
    parser.add_argument("--scenario", default="5H2O")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--at", type=int, default=7500, help="episode of the snapshot")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    first, mid, resumed = args.out / "first", args.out / f"at{args.at}", args.out / "resumed"
    for folder in (first, mid, resumed):
        if folder.exists():
            raise SystemExit(f"{folder} exists: give another --out")
    trainer = Trainer(TrainConfig(method=args.method, scenario=args.scenario, seed=args.seed),
                      first, progress=True)
    if not 0 < args.at < trainer.cfg.episodes:
        raise SystemExit(f"--at must be within 1..{trainer.cfg.episodes - 1}, got {args.at}")
    save = trainer.save

    class Reached(Exception):
        pass

    def save_and_stop() -> None:
        save()
        if trainer.finished >= args.at:  # the first checkpoint at or past --at
            shutil.copytree(first, mid)
            raise Reached

    trainer.save = save_and_stop
    try:
        trainer.run()
    except Reached:
        pass
    snapshot, state = pack(mid, args.out / "snapshot")
    print(f"snapshot at episode {state.finished}: {snapshot / PORTABLE}")
    unpack(snapshot, resumed)
    again = Trainer.resume(resumed, progress=True, state=load_training_state(resumed / PORTABLE))
    again.run()
    print(f"resumed run: {again.finished} episodes, best validation return at episode "
          f"{again.best_episode}: {resumed / 'best.pt'}")


if __name__ == "__main__":
    main()
