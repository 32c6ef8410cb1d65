"""A run's portable snapshot: its last.pt without the replay buffer, small enough to commit.

last.pt holds the replay buffer, 100,000 transitions once full: ~165 MB for ST2 on 5H and
~240 MB on 5H2O (three stacked frames per state), too much to commit or move between
machines. A snapshot keeps everything else of the training state (weights, target network,
Adam, RNG states, the running episodes, logs, pending validations): 7.2 MiB for ST2, 9.0 MiB
while a validation is pending (it holds a copy of the weights to validate).

    python -m herdrl pack-run data/runs/5H2O/st2/seed0

writes `data/in_progress/5H2O/st2/seed0/` (portable.pt beside the run's best.pt, config.json
and logs), which can be committed while the run is unfinished: the tables never read it.
`make campaign` on another machine copies it back into the run folder when that folder holds
no run, and `python -m herdrl train --resume` continues from portable.pt where there is no
last.pt. Such a resume is not exact: the buffer starts empty, and no minibatch update runs
until it holds `refill_until` transitions (one episode's worth of minibatch samples,
batch_size x batches_per_episode, 5000 in the paper's schedule; ~125 ST2 episodes on 5H2O).
Everything else goes on as saved (the episode numbers, epsilon, the target copies, the
validations), so from then on the run differs from an uninterrupted one as another seed
would; config.json records each such resume ("replay": "dropped ...").
"""
from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import torch

from herdrl.learn.run_folder import RunFolder, TrainingState, load_training_state
from herdrl.policies import registry
from herdrl.util.atomic import atomic_write

PORTABLE = "portable.pt"
IN_PROGRESS_DIR = registry.RUNS_DIR.parent / "in_progress"
# the files of a run folder a snapshot carries besides portable.pt (best.pt: the best weights
# so far, which the resumed run keeps unless a later validation beats them)
RUN_FILES = ("best.pt", "config.json", "train_log.csv", "val_log.csv")


def refill_size(config: dict) -> int:
    """Transitions a resumed run stores before its first minibatch update."""
    return min(config["capacity"], config["batch_size"] * config["batches_per_episode"])


def without_replay(state: TrainingState) -> TrainingState:
    """`state` with an empty replay buffer that asks for `refill_size` transitions first."""
    empty = {name: state.buffer[name][:0].clone() for name in  # a view would keep the storage
             ("states", "next_states", "rewards", "terminal", "targets")}
    buffer = {**empty, "position": 0, "size": 0, "stale_from": 0, "stale": 0,
              "refill_until": refill_size(state.config),
              "dropped": int(state.buffer["size"])}
    return replace(state, buffer=buffer)


def dropped_replay(state: TrainingState) -> int | None:
    """How many transitions the snapshot `state` was made without (None: a full last.pt)."""
    return state.buffer.get("dropped")


def in_progress_folder(run_dir: Path) -> Path:
    """Where the snapshot of a run in data/runs goes: the same path under data/in_progress."""
    run_dir = Path(run_dir).resolve()
    try:
        relative = run_dir.relative_to(registry.RUNS_DIR.resolve())
    except ValueError:
        raise ValueError(f"{run_dir} is not under {registry.RUNS_DIR}: name the snapshot's "
                         "folder with --to") from None
    return IN_PROGRESS_DIR / relative


def pack(run_dir: Path, dest: Path | None = None) -> tuple[Path, TrainingState]:
    """Write the snapshot of the run in `run_dir` (from its last.pt) to `dest` (default
    `in_progress_folder(run_dir)`); returns the folder and the state written."""
    run_dir = Path(run_dir)
    last = RunFolder(run_dir).last
    if not last.is_file():
        raise FileNotFoundError(f"{run_dir} has no last.pt to pack (a run writes it every "
                                "checkpoint_every episodes)")
    state = load_training_state(last)
    if state.finished >= state.config["episodes"]:
        raise ValueError(f"{run_dir} is finished ({state.finished} episodes): commit its "
                         "best.pt and logs instead of a snapshot")
    dest = Path(dest) if dest is not None else in_progress_folder(run_dir)
    dest.mkdir(parents=True, exist_ok=True)
    snapshot = without_replay(state)
    payload = snapshot.to_file()
    atomic_write(dest / PORTABLE, lambda fh: torch.save(payload, fh))
    for name in RUN_FILES:
        if (run_dir / name).is_file():
            shutil.copy2(run_dir / name, dest / name)
    return dest, snapshot


def unpack(src: Path, run_dir: Path) -> TrainingState:
    """Copy the snapshot in `src` into the (empty) run folder `run_dir`; returns its state."""
    src, run_dir = Path(src), Path(run_dir)
    if (run_dir / "last.pt").is_file() or (run_dir / "train_log.csv").is_file():
        raise ValueError(f"{run_dir} already holds a run: a snapshot is copied only into an "
                         "empty run folder")
    state = load_training_state(src / PORTABLE)
    run_dir.mkdir(parents=True, exist_ok=True)
    for name in (PORTABLE, *RUN_FILES):
        if (src / name).is_file():
            shutil.copy2(src / name, run_dir / name)
    return state


def pack_cli(args) -> int:
    """`python -m herdrl pack-run RUN [--to DIR]`."""
    dest, state = pack(Path(args.run), Path(args.to) if args.to else None)
    size = (dest / PORTABLE).stat().st_size / 2**20
    print(f"{dest / PORTABLE}: episode {state.finished} of {state.config['episodes']}, "
          f"{size:.1f} MiB, without its {dropped_replay(state)} stored transitions (a run "
          f"resumed from it stores {state.buffer['refill_until']} before updating again)")
    return 0
