"""ORCA speed: our numba kernels vs RVO2 (pyrvo) on 5H2O-like scenes.

Each environment has 8 agents: agent 0 is the learning robot (not ORCA-driven: it sees nobody
and its result is ignored), agents 1..5 are humans that see only the humans 1..5, agents 6 and 7
are other robots that see everyone. They start on a radius-4 circle (with noise) heading for
their antipodes, and the timed state is taken after a random number of ORCA steps, so
velocities and neighbour interactions are realistic. With a visibility mask the rvo2 backend
builds one simulator per agent, as CrowdNav does.

Usage: python benchmarks/orca_speed.py [--min-time SECONDS]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

try:
    import herdrl  # noqa: F401
except ImportError:  # running from a checkout without installing the package
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from herdrl.sim.orca import OrcaParams, _orca_batch, compute_velocities  # noqa: E402

N_AGENTS = 8
HUMANS = range(1, 6)
POOL = 256  # scenes per timing pass
OTHER_ROBOTS = (6, 7)


def visibility() -> np.ndarray:
    """(8, 8) bool mask: humans see humans, other robots see all, robot 0 sees nobody."""
    vis = np.zeros((N_AGENTS, N_AGENTS), dtype=bool)
    for i in HUMANS:
        vis[i, list(HUMANS)] = True
    for i in OTHER_ROBOTS:
        vis[i, :] = True
    np.fill_diagonal(vis, False)
    return vis


def pref_velocity(pos: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """CrowdNav rule: unit vector to the goal, or the raw offset within 1 m of it."""
    to_goal = goals - pos
    dist = np.linalg.norm(to_goal, axis=-1, keepdims=True)
    return np.where(dist > 1, to_goal / np.maximum(dist, 1e-12), to_goal)


def make_scenes(num_envs: int, seed: int = 0):
    """Return (pos, vel, radii, max_speeds, pref) batched over num_envs, mid-episode states."""
    rng = np.random.default_rng(seed)
    angle = rng.uniform(0, 2 * np.pi, (num_envs, N_AGENTS))
    ring = 4.0 * np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    pos = ring + rng.uniform(-0.5, 0.5, ring.shape)
    goals = -ring + rng.uniform(-0.5, 0.5, ring.shape)
    vel = np.zeros_like(pos)
    radii = np.full((num_envs, N_AGENTS), 0.31)
    vmax = np.ones((num_envs, N_AGENTS))
    vis = visibility().copy()
    vis[0, 1:] = True  # while warming up, let the robot avoid the others too
    params = OrcaParams()
    steps = rng.integers(0, 20, num_envs)
    for t in range(int(steps.max())):
        new_vel = compute_velocities(pos, vel, radii, vmax, pref_velocity(pos, goals), vis,
                                     params)
        moving = (t < steps)[:, None, None]
        vel = np.where(moving, new_vel, vel)
        pos = np.where(moving, pos + vel * params.time_step, pos)
    return pos, vel, radii, vmax, pref_velocity(pos, goals)


def time_call(fn, min_time: float) -> float:
    """Median seconds per call of fn over 5 blocks of repeats, after warm-up."""
    fn()
    t0 = time.perf_counter()
    fn()
    once = max(time.perf_counter() - t0, 1e-7)
    reps = max(1, int(min_time / 5 / once))
    blocks = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(reps):
            fn()
        blocks.append((time.perf_counter() - t0) / reps)
    return statistics.median(blocks)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--min-time", type=float, default=1.0,
                        help="seconds spent timing each (backend, num_envs) cell")
    args = parser.parse_args()
    params = OrcaParams()
    vis = visibility()
    # One pool of scenes, cut into batches of num_envs, so every row times the same states.
    pool = make_scenes(POOL)
    f32 = lambda a: np.ascontiguousarray(a, dtype=np.float32)  # noqa: E731
    print(f"ORCA step on {POOL} 5H2O-like scenes (8 agents: robot + 5 humans + 2 other robots), "
          "µs per environment step (median of 5)")
    print("numba: compute_velocities(backend='numba'), incl. validation; kernel: the numba "
          "kernel alone on ready float32 arrays;\nrvo2: compute_velocities(backend='rvo2'), "
          "pyrvo 0.4.3 wheel, one simulator per agent (CrowdNav style, fresh each call)")
    print(f"{'num_envs':>8} {'numba':>9} {'kernel':>9} {'rvo2':>9} {'rvo2/numba':>11}")
    for num_envs in (1, 16, 64, 256):
        batches = [tuple(a[k:k + num_envs] for a in pool) for k in range(0, POOL, num_envs)]
        k_batches = [(f32(pos), f32(vel), f32(rad), f32(vmax), f32(pref),
                      np.ascontiguousarray(np.broadcast_to(vis, (num_envs,) + vis.shape)), True,
                      np.float32(params.time_step), np.float32(params.neighbor_dist),
                      params.max_neighbors, np.float32(params.time_horizon),
                      np.empty(pos.shape, np.float32))
                     for pos, vel, rad, vmax, pref in batches]

        def run(backend):
            for pos, vel, rad, vmax, pref in batches:
                compute_velocities(pos, vel, rad, vmax, pref, vis, params, backend)

        def run_kernel():
            for k_args in k_batches:
                _orca_batch(*k_args)

        us = 1e6 / POOL
        t_nb = time_call(lambda: run("numba"), args.min_time) * us
        t_k = time_call(run_kernel, args.min_time) * us
        t_rv = time_call(lambda: run("rvo2"), args.min_time) * us
        print(f"{num_envs:>8} {t_nb:>9.2f} {t_k:>9.2f} {t_rv:>9.1f} {t_rv / t_nb:>10.1f}x")


if __name__ == "__main__":
    main()
