"""Writes the legacy-resume fixtures with the trainer as it was before the subpackage move
(commit f0ed951, where it was herdrl/train.py and last.pt pickled live objects):

    cd <a checkout of f0ed951> && PYTHONPATH=. OMP_NUM_THREADS=1 \
        python <this file> <herdrl checkout>/tests/data/legacy_resume

It trains a tiny HoR-DRL run (HeR-DRL's network without the heterogeneous relations: the same
trainer code, with the smallest relational model, so the file stays small: its weights, target
and Adam moments are most of it), keeps a copy of its last.pt as it was at episode 4
(`<case>/last.pt`), then resumes that copy with the same old code and lets it finish: that
continuation's train_log.csv / val_log.csv and digests of its final and best weights are the
expected result (`<case>/expected/`). It also checks that the old code's own continuation equals its straight
run, as its rerun tests promise. tests/test_train.py resumes the copies with today's code.
"""
from __future__ import annotations

import csv
import json
import shutil
import sys
import tempfile
from pathlib import Path

import torch

from herdrl.train import TrainConfig, Trainer  # the module before the move

sys.path.insert(0, str(Path(__file__).resolve().parent))
from digest import weights_digest  # noqa: E402

SAVED_AT = 4
CASES = {"hor-drl_5H": {"method": "hor-drl", "scenario": "5H"}}
COMMON = {"episodes": 8, "num_envs": 3, "batches_per_episode": 4, "val_every": 4,
          "val_cases": 2, "log_every": 2, "checkpoint_every": SAVED_AT,
          "target_update_episodes": 3, "epsilon_decay_episodes": 10, "capacity": 2000,
          "backward": "kernel", "val_workers": 0}




def rows(path: Path) -> list[dict]:
    with open(path) as fh:
        return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in csv.DictReader(fh)]


def make(case: str, settings: dict, dest: Path, scratch: Path) -> None:
    straight, resumed = scratch / f"{case}_straight", scratch / f"{case}_resumed"
    trainer = Trainer(TrainConfig(**settings, **COMMON), straight, progress=False)
    save = trainer.save

    def save_and_keep():
        save()
        if trainer.finished == SAVED_AT:
            shutil.copytree(straight, resumed)

    trainer.save = save_and_keep
    trainer.run()
    (dest / case / "expected").mkdir(parents=True, exist_ok=True)
    shutil.copy(resumed / "last.pt", dest / case / "last.pt")
    for name in ("config.json", "best.pt", "train_log.csv", "val_log.csv"):
        (resumed / name).unlink()  # the test resumes a folder holding only last.pt
    old = Trainer.resume(resumed, progress=False)
    old.run()
    for name in ("train_log.csv", "val_log.csv"):
        assert rows(resumed / name) == rows(straight / name), f"{case}: {name} differs"
        shutil.copy(resumed / name, dest / case / "expected" / name)
    # best.pt is rewritten only by a new best after the resume point
    best = (weights_digest(torch.load(resumed / "best.pt", weights_only=True)["state_dict"])
            if old.best_episode > SAVED_AT else None)
    expected = {"finished": old.finished, "best_episode": old.best_episode,
                "best_weights": best,
                "final_weights": weights_digest(old.model.state_dict()),
                "made_by": "herdrl/train.py of commit f0ed951 (tests/data/legacy_resume/"
                           "make_fixtures.py)"}
    (dest / case / "expected" / "expected.json").write_text(json.dumps(expected, indent=2)
                                                            + "\n")
    print(case, (dest / case / "last.pt").stat().st_size, "bytes;", expected)


if __name__ == "__main__":
    out = Path(sys.argv[1])
    with tempfile.TemporaryDirectory() as tmp:
        for case, settings in CASES.items():
            make(case, settings, out, Path(tmp))
