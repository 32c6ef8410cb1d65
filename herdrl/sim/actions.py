"""The robot's discrete action set (one home for it; reference §6).

The authors' released code uses 81 unicycle actions: index 0 = stop, then for speed index j
(outer) and rotation index i (inner) the action 1 + 16 j + i = (speed s_j, rotation r_i) with
linear speeds s_j = (j + 1) / 5 * v_pref = 0.2 .. 1.0 and 16 rotations evenly spaced over
[-pi/6, +pi/6], both ends included (so there is no 0 deg rotation). The published numbers come
from this set, so it is the default everywhere.

The paper's text describes another set: 80 holonomic actions, 5 exponentially spaced speeds
(e^((j+1)/5) - 1) / (e - 1) * v_pref = 0.129 .. 1.0 times 16 absolute headings evenly spaced over
[0, 2 pi) (index 16 j + i); `paper_action_set()` builds it. For a holonomic set the `rotation`
array holds the absolute heading of the velocity.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SPEED_SAMPLES = 5
ROTATION_SAMPLES = 16
ROTATION_CONSTRAINT = np.pi / 6


@dataclass(frozen=True)
class ActionSet:
    """Actions: speed (A,) in m/s and rotation (A,) in rad. Unicycle: the rotation is applied
    to the heading before moving; holonomic: it is the absolute direction of the velocity."""

    speed: np.ndarray
    rotation: np.ndarray
    holonomic: bool = False

    def __post_init__(self) -> None:
        if self.speed.shape != self.rotation.shape or self.speed.ndim != 1:
            raise ValueError(f"speed {self.speed.shape} and rotation {self.rotation.shape} "
                             "must be equal 1-D shapes")

    def __len__(self) -> int:
        return int(self.speed.shape[0])

    def check_ids(self, action_ids: np.ndarray) -> np.ndarray:
        """Validate integer action ids; returns them as an int64 array."""
        ids = np.asarray(action_ids)
        if not np.issubdtype(ids.dtype, np.integer):
            raise ValueError(f"action ids must be integers, got dtype {ids.dtype}")
        if ids.size and (ids.min() < 0 or ids.max() >= len(self)):
            raise ValueError(f"action ids must lie in [0, {len(self)}), got "
                             f"min {ids.min()} max {ids.max()}")
        return ids.astype(np.int64)


def authors_action_set(v_pref: float = 1.0) -> ActionSet:
    """The 81 actions of the authors' `build_action_space` (values bit-identical)."""
    speeds = [(j + 1) / SPEED_SAMPLES * v_pref for j in range(SPEED_SAMPLES)]
    rotations = np.linspace(-ROTATION_CONSTRAINT, ROTATION_CONSTRAINT, ROTATION_SAMPLES)
    speed = [0.0] + [s for s in speeds for _ in rotations]
    rotation = [0.0] + [float(r) for _ in speeds for r in rotations]
    return ActionSet(np.array(speed, dtype=np.float64), np.array(rotation, dtype=np.float64))


def paper_action_set(v_pref: float = 1.0) -> ActionSet:
    """The 80 holonomic actions the paper describes (5 exponential speeds x 16 headings)."""
    speeds = [(np.exp((j + 1) / SPEED_SAMPLES) - 1) / (np.e - 1) * v_pref
              for j in range(SPEED_SAMPLES)]
    headings = np.linspace(0, 2 * np.pi, ROTATION_SAMPLES, endpoint=False)
    speed = [s for s in speeds for _ in headings]
    heading = [float(h) for _ in speeds for h in headings]
    return ActionSet(np.array(speed), np.array(heading), holonomic=True)


ACTION_SETS = {"authors": authors_action_set, "paper": paper_action_set}
