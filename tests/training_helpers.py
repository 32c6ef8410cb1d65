"""Helpers shared by the training tests."""
from __future__ import annotations

import shutil
from pathlib import Path


def copy_run_at(trainer, out: Path, dest: Path, episode: int) -> None:
    """Make `trainer` copy its run folder `out` to `dest` right after it saves at `episode`
    (the folder as a run killed just then leaves it)."""
    save = trainer.save

    def save_and_copy():
        save()
        if trainer.finished == episode:
            shutil.copytree(out, dest)

    trainer.save = save_and_copy
