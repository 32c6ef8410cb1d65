"""The files of a training run, and the training state that last.pt holds.

A run folder holds config.json (the settings, provenance, and one entry per resume),
train_log.csv (a row every log_every episodes), val_log.csv (a row per validation), best.pt
(the weights with the best validation average return, an ordinary herdrl checkpoint) and
last.pt (the resume point). Every file is written atomically (herdrl.util.atomic): a kill at
any moment leaves the previous version whole.

last.pt is a declared state (`TrainingState`, format "herdrl-training-state" version 2): state
dicts, tensors, RNG states, counters and plain lists / dicts of numbers and strings, so it
loads with torch.load(weights_only=True) and no module move can break a resume. A last.pt
written before herdrl's subpackages (version 1: the environment, the episode recorder and the
episode records pickled as live objects) still loads: its objects are unpickled under their
current module names (herdrl.policies.checkpoints.MOVED_MODULES) and turned into the same
declared state.
"""
from __future__ import annotations

import json
import warnings
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
from torch import nn

from herdrl.learn.config import TrainConfig
from herdrl.policies.checkpoints import (
    FORMAT,
    ZIP_MAGIC,
    load_torch_file,
    save_checkpoint,
)
from herdrl.sim.actions import ActionSet
from herdrl.sim.env import VecCrowdEnv
from herdrl.sim.metrics import EpisodeRecorder
from herdrl.util.atomic import atomic_write, atomic_write_text
from herdrl.util.paths import portable_path
from herdrl.util.provenance import git_revision, machine, package_versions

LOG_COLUMNS = ("episode", "total_reward", "average_return", "discomfort_steps", "nav_time",
               "steps", "success_rate", "collision_rate", "timeout_rate", "epsilon", "loss",
               "wall_time_s")
VAL_COLUMNS = ("episode", "success_rate", "collision_rate", "timeout_rate", "nav_time",
               "average_return", "total_reward", "best")

STATE_FORMAT = "herdrl-training-state"
STATE_VERSION = 2  # 1: the pickled objects of the code before the subpackages (no "format")
WHAT = "herdrl training state"
# what every last.pt of version 1 holds (those of its objects a resume reads)
LEGACY_KEYS = ("config", "model", "target", "optimizer", "buffer", "numpy_rng", "torch_rng",
               "env", "recorder", "finished", "started", "wall_time", "policy_state")


@dataclass
class TrainingState:
    """Everything a run needs to continue exactly where it was saved.

    env / recorder: VecCrowdEnv / EpisodeRecorder `state_dict()`s; policy: the acting policy's
    per-environment memory (the ST2 frame history: numpy arrays or None; empty for the others);
    window: the rows (`EpisodeRecord.as_row()`) of the episodes finished since the last log
    row; pending_validations: (episode, weights) of the validations not recorded yet.
    """

    config: dict  # asdict(TrainConfig)
    model: dict
    target: dict
    optimizer: dict
    buffer: dict  # ReplayBuffer.state_dict()
    numpy_rng: dict  # the trainer's numpy Generator's bit_generator.state
    torch_rng: torch.Tensor
    env: dict
    recorder: dict
    policy: dict
    epsilon: np.ndarray  # (E,) epsilon of the episode running in each environment
    running: np.ndarray  # (E,) bool
    history: torch.Tensor | None  # (E, F, M, D) current (stacked) rotated states
    started: int
    finished: int
    best_return: float
    best_episode: int
    wall_time: float  # training seconds so far
    window: list[dict]
    window_losses: list[float]
    log_rows: list[dict]
    val_rows: list[dict]
    pending_validations: list[tuple[int, dict]]

    # fields kept as numpy arrays in memory (tensors in the file)
    NUMPY_FIELDS = ("env", "recorder", "policy", "epsilon", "running")

    def to_file(self) -> dict:
        """What last.pt holds: plain data and tensors only (numpy arrays become tensors)."""
        payload = {"format": STATE_FORMAT, "version": STATE_VERSION}
        payload.update({f.name: _tensors(getattr(self, f.name)) for f in fields(self)})
        return payload

    @classmethod
    def from_file(cls, payload: dict) -> TrainingState:
        """The inverse of `to_file`."""
        return cls(**{f.name: _arrays(payload[f.name]) if f.name in cls.NUMPY_FIELDS
                      else payload[f.name] for f in fields(cls)})

    @classmethod
    def from_legacy(cls, old: dict) -> TrainingState:
        """The same state from a version-1 last.pt (its objects already unpickled)."""
        return cls(
            config=old["config"], model=old["model"], target=old["target"],
            optimizer=old["optimizer"], buffer=old["buffer"], numpy_rng=old["numpy_rng"],
            torch_rng=old["torch_rng"], env=old["env"].state_dict(),
            recorder=old["recorder"].state_dict(), policy=dict(old["policy_state"]),
            epsilon=old["epsilon"], running=old["running"], history=old["history"],
            started=old["started"], finished=old["finished"], best_return=old["best_return"],
            best_episode=old["best_episode"], wall_time=old["wall_time"],
            window=[record.as_row() for record in old["window"]],
            window_losses=list(old["window_losses"]), log_rows=old["log_rows"],
            val_rows=old["val_rows"],
            pending_validations=list(old.get("pending_validations", [])))


def _tensors(value):
    """`value` with every numpy array turned into a tensor (a copy) and numpy scalars into
    Python numbers, through dicts, lists and tuples."""
    if isinstance(value, np.ndarray):
        return torch.from_numpy(np.array(value))
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {k: _tensors(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(_tensors(v) for v in value)
    return value


def _arrays(value):
    """The inverse of `_tensors` for the NUMPY_FIELDS: tensors become (writable) numpy arrays."""
    if isinstance(value, torch.Tensor):
        return value.numpy().copy()
    if isinstance(value, dict):
        return {k: _arrays(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(_arrays(v) for v in value)
    return value


def _zip_file(path: Path) -> bool:
    try:
        with open(path, "rb") as fh:
            return fh.read(4) == ZIP_MAGIC
    except OSError:
        return False


def _pickles_herdrl_objects(path: Path) -> bool:
    """Whether the torch zip file `path` is a version-1 last.pt: what a weights-only load would
    refuse in it are herdrl's and numpy's classes only (a foreign file's other objects are
    never unpickled: its weights-only load fails and says which)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            names = torch.serialization.get_unsafe_globals_in_checkpoint(path)
    except Exception:  # noqa: BLE001 - unreadable: the weights-only load below says why
        return False
    return bool(names) and all(name.split(".")[0] in ("herdrl", "numpy")
                               or name in _NUMBER_TYPES for name in names)


_NUMBER_TYPES = ("builtins.float", "builtins.int", "builtins.bool")  # what numpy's pickles use


def load_training_state(path: Path) -> TrainingState:
    """The training state in a last.pt of either version. A missing, empty, truncated or
    foreign file is one ValueError (FileNotFoundError if missing) naming the file and the
    reason; nothing but a torch zip file is ever opened."""
    path = Path(path)
    # weights_only=False for a file that is not a torch zip file only makes load_torch_file
    # refuse it (it says why) before unpickling anything
    weights_only = _zip_file(path) and not _pickles_herdrl_objects(path)
    payload = load_torch_file(path, weights_only=weights_only, what=WHAT)
    if isinstance(payload, dict) and payload.get("format") == FORMAT:
        raise ValueError(f"{path} is a model checkpoint (like best.pt), not a herdrl training "
                         "state (last.pt)")
    current = isinstance(payload, dict) and payload.get("format") == STATE_FORMAT
    if current and payload.get("version") != STATE_VERSION:
        raise ValueError(f"{path} is a herdrl training state of version "
                         f"{payload.get('version')!r}; this code reads versions 1 to "
                         f"{STATE_VERSION}")
    keys = [f.name for f in fields(TrainingState)] if current else LEGACY_KEYS
    missing = [k for k in keys if k not in payload] if isinstance(payload, dict) else None
    if missing is None or missing or not (current or _legacy_objects(payload)):
        raise ValueError(f"{path} is not a herdrl training state (last.pt)"
                         + (f": it lacks {', '.join(missing[:3])}{', ...' * (len(missing) > 3)}"
                            if missing else ""))
    return TrainingState.from_file(payload) if current else TrainingState.from_legacy(payload)


def _legacy_objects(payload: dict) -> bool:
    return (isinstance(payload["env"], VecCrowdEnv)
            and isinstance(payload["recorder"], EpisodeRecorder))


def _write_csv(path: Path, rows: list[dict]) -> None:
    def write(fh):
        text = ",".join(rows[0]) + "\n" + "".join(
            ",".join(_fmt(v) for v in row.values()) + "\n" for row in rows)
        fh.write(text.encode())
    if rows:
        atomic_write(path, write)


def _fmt(value) -> str:
    return f"{value:.6g}" if isinstance(value, float) else str(value)


class RunFolder:
    """Reads and writes the files of the run in `path` (see the module docstring)."""

    def __init__(self, path: Path):
        self.path = Path(path)

    @property
    def last(self) -> Path:
        return self.path / "last.pt"

    def write_config(self, cfg: TrainConfig, action_set: ActionSet, finished: int,
                     note: dict | None = None) -> None:
        """config.json: written when the run starts; a resume appends (episode, git hash,
        machine, and `note`). The machine is recorded because the run's wall times depend on
        it."""
        path = self.path / "config.json"
        if path.exists() and finished > 0:
            info = json.loads(path.read_text())
            info.setdefault("resumed", []).append({"episode": finished, "git": git_revision(),
                                                   "machine": machine(), **(note or {})})
        else:
            info = {"train": asdict(cfg), "profile": cfg.profile,
                    "action_set": f"{len(action_set)} actions "
                                  f"({'holonomic' if action_set.holonomic else 'unicycle'})",
                    "git": git_revision(), "versions": {**package_versions(),
                                                        "torch": torch.__version__},
                    "machine": machine(),
                    "inferred_choices": "see herdrl/learn/train.py module docstring"}
        atomic_write_text(path, json.dumps(info, indent=2) + "\n")

    def write_train_log(self, rows: list[dict]) -> None:
        _write_csv(self.path / "train_log.csv", rows)

    def write_val_log(self, rows: list[dict]) -> None:
        _write_csv(self.path / "val_log.csv", rows)

    def write_best(self, model: nn.Module, cfg: TrainConfig, episode: int,
                   val_average_return: float) -> None:
        """best.pt: `model`'s weights, validated after `episode` episodes. Its source names
        the run folder as committed files do (herdrl.util.paths: data/runs/... inside the
        project, else the folder's last three parts), never the machine's absolute path."""
        sc = cfg.parsed_scenario
        meta = {"method": cfg.method, "variant": cfg.variant, "humans": sc.humans,
                "other_robots": sc.other_robots, "profile": cfg.profile,
                "source": f"herdrl train ({portable_path(self.path.resolve(), tail=3)})",
                "train_seed": cfg.seed, "episode": episode,
                "val_average_return": float(val_average_return), "git": git_revision()}
        save_checkpoint(self.path / "best.pt", model, meta)

    def save_state(self, state: TrainingState) -> None:
        """last.pt, atomically: a crash while saving keeps the previous one."""
        payload = state.to_file()
        atomic_write(self.last, lambda fh: torch.save(payload, fh))

    def load_state(self) -> TrainingState:
        return load_training_state(self.last)

    def remove_interrupted_writes(self) -> None:
        """Delete the temp files of writes a kill cut short (the files they were replacing
        are intact)."""
        for stale in self.path.glob(".*.tmp"):
            stale.unlink()
