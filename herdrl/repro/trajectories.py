"""One episode's trajectories, their committed cache, and the paper's Figure 5.

`rollout_trajectory` runs one case through `herdrl.sim.rollout.run_episodes` with one
environment (so the same seed, reset, lookahead/act/step order and `EpisodeRecorder` as an
evaluation) and keeps every agent's state after each step through the loop's hooks.

**Cache.** A rollout of a checkpoint is our own data (our simulator, their or our weights), so
`panel` keeps it in `data/results/trajectories/` (committed; HERDRL_TRAJECTORIES_DIR moves it):
`<scenario>_<phase><case>_<method>_<source>[-seed<k>]_<humans after goal>_<backend>[_torch<s>]`
`.csv` holds every agent's state after each step (exact float reprs: `read_cached` gives back
the very arrays), the `.json` beside it the status, the episode's metrics, the panel's label
and the checkpoint's content hash (herdrl.policies.checkpoints.content_hash). Where the checkpoint file
is here, the rollout is run and the entry rewritten if its content (or the checkpoint's hash)
changed; where it is not (a fresh clone: the authors' checkpoints are not committed), the entry
is drawn instead, so Figure 5 comes out the same either way. The ORCA robot has no weights and
is always run.

**Figure.** `figure5_panels` -> `plot_figure5` -> `save_figure5`: one panel per method drawn by
`plot_trajectory` (one circle of the agent's radius every `every` steps, light to dark within
the agent's colour family: robot reds, humans blues, other robots greens; a dot on every path
every `label_every` s, numbered on the robot's path only, beside it on a white halo; the
robot's arrival time beside its goal star; squares at the starts, a green star at each other
robot's goal), laid out for the paper's double-column width (7.2 in, text >= 6 pt). A method
with neither checkpoint nor cached rollout is left out and named once in a notice under the
title; `save_figure5` keeps an existing output that drew a panel this run cannot (unless
force=True). `figure5_<variant>.csv` has the same columns in every case (integers as
integers, min_other_robot_dist empty without other robots, no wall-clock times).
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from herdrl.repro.figure_files import previous_table, relative, save_outputs
from herdrl.sim.config import EnvConfig, Scenario
from herdrl.sim.env import VecCrowdEnv
from herdrl.sim.metrics import EpisodeRecord
from herdrl.sim.rollout import Step, run_episodes
from herdrl.util.atomic import write_texts_if_changed
from herdrl.util.paths import ROOT

ROBOT, HUMAN, OTHER_ROBOT = "robot", "human", "other_robot"
CATEGORY_LABELS = {ROBOT: "robot", HUMAN: "human", OTHER_ROBOT: "other robot"}
# Colour family of each category: (colormap, lightest and darkest shade used)
CATEGORY_CMAPS = {ROBOT: ("Reds", 0.35, 0.95), HUMAN: ("Blues", 0.3, 0.9),
                  OTHER_ROBOT: ("Greens", 0.35, 0.95)}
GOAL_STAR = {"marker": "*", "ms": 8, "color": "gold", "mec": "black", "mew": 0.5}
OTHER_GOAL = {"marker": "*", "ms": 6, "color": "#a1d99b", "mec": "#006d2c", "mew": 0.5}
START = {"marker": "s", "ms": 2.6, "mec": "black", "mew": 0.4}
TIME_DOT = {"marker": "o", "ms": 1.8, "mew": 0}
MIN_FONT = 6.0  # pt, at the saved size (the paper's column widths)
DOUBLE_COLUMN_IN, SINGLE_COLUMN_IN = 7.2, 3.5


@dataclass(frozen=True)
class Trajectory:
    """One episode. Agent order as everywhere in herdrl: robot, humans, other robots.

    positions / velocities: (T+1, N, 2), row 0 = the start, row t = after step t;
    goals: (T+1, N, 2), each agent's goal at that time (humans get new goals in 'new-goal' mode);
    theta: (T+1,) the robot's heading; radii (N,); categories (N,) of 'robot' | 'human' |
    'other_robot'; status 'success' | 'collision' | 'timeout'; time = steps * dt (s).
    """

    policy: str
    scenario: str
    phase: str
    case: int
    positions: np.ndarray
    velocities: np.ndarray
    goals: np.ndarray
    theta: np.ndarray
    radii: np.ndarray
    categories: np.ndarray
    status: str
    steps: int
    time: float
    dt: float
    record: EpisodeRecord  # the per-episode metrics run_episodes would report

    @property
    def num_agents(self) -> int:
        return int(self.positions.shape[1])

    @property
    def times(self) -> np.ndarray:
        """(T+1,) time of each row of `positions`."""
        return np.arange(self.positions.shape[0]) * self.dt


class _TrajectoryRecorder:
    """run_episodes' hooks that keep env 0's agents' states after the reset and every step."""

    def __init__(self):
        self.pos: list[np.ndarray] = []
        self.vel: list[np.ndarray] = []
        self.goal: list[np.ndarray] = []
        self.theta: list[float] = []
        self.env: VecCrowdEnv | None = None

    def start(self, env: VecCrowdEnv, env_ids) -> None:
        self.env = env
        self._keep(env)

    def step(self, step: Step) -> None:
        self._keep(step.env)

    def _keep(self, env: VecCrowdEnv) -> None:
        self.pos.append(env.pos[0].copy())
        self.vel.append(env.vel[0].copy())
        self.goal.append(env.goal[0].copy())
        self.theta.append(float(env.theta[0]))


def rollout_trajectory(policy, scenario: Scenario | str, case: int, *, phase: str = "test",
                       config: EnvConfig | None = None, backend: str = "numba") -> Trajectory:
    """Run `policy` on one case of `phase` and keep every agent's state after each step.

    The episode is run_episodes' with one environment (its hooks keep the states), so status,
    steps and the metrics in `record` equal run_episodes(policy, scenario, [case], phase=phase,
    config=config, orca_backend=backend)[0] (seed torch first for a policy that samples, e.g.
    ST2's dropout).
    """
    cfg = config or EnvConfig()
    case = int(case)
    keep = _TrajectoryRecorder()
    [record] = run_episodes(policy, scenario, [case], phase=phase, num_envs=1, config=cfg,
                            orca_backend=backend, progress=False, on_start=keep.start,
                            on_step=keep.step)
    env = keep.env
    sc = env.scenario
    categories = np.array([ROBOT] + [HUMAN] * sc.humans + [OTHER_ROBOT] * sc.other_robots)
    return Trajectory(policy=getattr(policy, "name", type(policy).__name__), scenario=str(sc),
                      phase=phase, case=case, positions=np.stack(keep.pos),
                      velocities=np.stack(keep.vel), goals=np.stack(keep.goal),
                      theta=np.array(keep.theta), radii=env.radius.copy(),
                      categories=categories, status=record.status, steps=record.steps,
                      time=record.nav_time, dt=cfg.dt, record=record)


def method_policy(method: str, variant: str, source: str = "authors",
                  config: EnvConfig | None = None, backend: str = "numba"):
    """(policy, label) for a method name resolved through herdrl.policies.registry, or 'orca'
    (the ORCA robot, always available), to run the variant's training scenario; the label
    names the source (and, for ours, the training episode the checkpoint was saved at). A
    missing checkpoint raises FileNotFoundError naming the command that produces it
    (herdrl.policies.registry.resolve)."""
    if method == "orca":
        from herdrl.policies.orca_robot import OrcaRobotPolicy

        return OrcaRobotPolicy(config, backend=backend), "no weights"
    from herdrl.policies import registry

    return _load_ref(registry.resolve(method, variant, source))[:2]


def _load_ref(ref):
    """(policy, label, meta, dropout masks) of a registry.CheckpointRef, for its variant's
    training scenario (masks: LoadedPolicy.dropout_masks)."""
    from herdrl.policies import registry
    from herdrl.policies.loader import load_policy

    loaded = load_policy(ref.path, registry.TRAIN_SCENARIO[ref.variant])
    meta = loaded.meta
    episode = meta.get("episode") if ref.source == "ours" else None
    return loaded.policy, ref.label + (f", episode {episode}" if episode is not None else ""), \
        meta, loaded.dropout_masks


# -- the cache of rollouts --------------------------------------------------------------------

DEFAULT_CACHE_DIR = ROOT / "data" / "results" / "trajectories"
CSV_COLUMNS = ("step", "time", "agent", "category", "radius", "x", "y", "vx", "vy", "goal_x",
               "goal_y", "theta")


def cache_dir() -> Path:
    env = os.environ.get("HERDRL_TRAJECTORIES_DIR")
    return Path(env) if env else DEFAULT_CACHE_DIR


@dataclass(frozen=True)
class RolloutKey:
    """What a cached rollout depends on besides the checkpoint's weights."""

    scenario: str
    phase: str
    case: int
    method: str
    source: str  # authors | ours
    seed: int | None  # ours: the training seed
    humans_after_goal: str
    backend: str
    torch_seed: int | None = None  # stochastic policies only (ST2 under the authors' profile)
    # stochastic policies: their dropout masks ("hashed"; None: torch's, the entries made
    # before load_policy drew hashed masks)
    dropout: str | None = None

    @property
    def stem(self) -> str:
        source = self.source + (f"-seed{self.seed}" if self.seed is not None else "")
        stem = (f"{self.scenario}_{self.phase}{self.case}_{self.method}_{source}_"
                f"{self.humans_after_goal}_{self.backend}")
        stem += f"_torch{self.torch_seed}" if self.torch_seed is not None else ""
        return stem + (f"_{self.dropout}" if self.dropout is not None else "")

    def serves(self, other: RolloutKey) -> bool:
        """True if this entry is the rollout `other` asks for, the training seed aside (a
        fresh clone does not know which seeds exist) and the torch seed and dropout masks
        only where they matter (a stochastic entry)."""
        free = {"seed": None, "torch_seed": None, "dropout": None}
        mine, theirs = asdict(self) | free, asdict(other) | free
        return mine == theirs and (self.torch_seed is None or (
            self.torch_seed == other.torch_seed and self.dropout == other.dropout))


def _num(x) -> str:
    x = float(x)
    return repr(x) if math.isfinite(x) else ("" if math.isnan(x) else str(x))


def trajectory_csv(traj: Trajectory) -> str:
    """The per-step state of every agent, one row per (step, agent); floats as their shortest
    exact repr, so reading the text back gives the same arrays."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for t in range(traj.positions.shape[0]):
        for i in range(traj.num_agents):
            writer.writerow([t, _num(t * traj.dt), i, traj.categories[i], _num(traj.radii[i]),
                             *map(_num, traj.positions[t, i]), *map(_num, traj.velocities[t, i]),
                             *map(_num, traj.goals[t, i]), _num(traj.theta[t]) if i == 0 else ""])
    return buf.getvalue()


def _json_text(data: dict) -> str:
    return json.dumps(data, indent=1, sort_keys=True) + "\n"


def write_cached(traj: Trajectory, key: RolloutKey, info: dict,
                 directory: Path | None = None) -> tuple[Path, bool]:
    """Store `traj` as the entry of `key` (info: label, checkpoint hash, ...); (csv path,
    True when something was written). An entry with the same content is left alone."""
    directory = Path(directory) if directory is not None else cache_dir()
    csv_path = directory / f"{key.stem}.csv"
    meta = {"key": asdict(key), **info, "policy": traj.policy, "status": traj.status,
            "steps": traj.steps, "time": traj.time, "dt": traj.dt,
            "num_agents": traj.num_agents, "record": asdict(traj.record),
            "about": "per-step states of one episode of herdrl's simulator with this "
                     "checkpoint (herdrl.repro.trajectories.rollout_trajectory)"}
    text, meta_text = trajectory_csv(traj), _json_text(meta)
    return csv_path, write_texts_if_changed({csv_path: text,
                                             csv_path.with_suffix(".json"): meta_text})


def read_cached(csv_path) -> tuple[Trajectory, dict]:
    """(Trajectory, the entry's JSON) of a cached rollout."""
    csv_path = Path(csv_path)
    meta = json.loads(csv_path.with_suffix(".json").read_text())
    with csv_path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    n = int(meta["num_agents"])
    T1 = len(rows) // n
    if T1 * n != len(rows) or T1 != int(meta["steps"]) + 1:
        raise ValueError(f"{relative(csv_path)}: {len(rows)} rows do not make {meta['steps']} "
                         f"steps of {n} agents")

    def grid(*cols) -> np.ndarray:
        return np.array([[float(r[c]) for c in cols] for r in rows]).reshape(T1, n, len(cols))

    record = EpisodeRecord(**{k: (float(v) if isinstance(v, float) else v)
                              for k, v in meta["record"].items()})
    key = meta["key"]
    traj = Trajectory(policy=meta["policy"], scenario=key["scenario"], phase=key["phase"],
                      case=int(key["case"]), positions=grid("x", "y"), velocities=grid("vx", "vy"),
                      goals=grid("goal_x", "goal_y"),
                      theta=np.array([float(r["theta"]) for r in rows[::n]]),
                      radii=np.array([float(r["radius"]) for r in rows[:n]]),
                      categories=np.array([r["category"] for r in rows[:n]]),
                      status=meta["status"], steps=int(meta["steps"]), time=float(meta["time"]),
                      dt=float(meta["dt"]), record=record)
    return traj, meta


def cached_entries(directory: Path | None = None) -> list[tuple[RolloutKey, Path]]:
    """Every (key, csv path) of the cache; half-written or foreign files are skipped."""
    directory = Path(directory) if directory is not None else cache_dir()
    out = []
    for path in sorted(directory.glob("*.json")):
        try:
            key = RolloutKey(**json.loads(path.read_text())["key"])
        except (ValueError, KeyError, TypeError):
            continue
        if path.with_suffix(".csv").is_file():
            out.append((key, path.with_suffix(".csv")))
    return out


# -- one panel: the rollout of a checkpoint, else its cached entry -----------------------------

@dataclass
class Panel:
    """One method's rollout for Figure 5. origin: 'computed' (run now), 'cache' (the committed
    entry: no checkpoint file here) or 'missing' (neither; `note` names the command)."""

    method: str
    source: str  # authors | ours | none (ORCA)
    label: str
    trajectory: Trajectory | None
    origin: str
    note: str = ""
    seed: int | None = None
    cache_path: Path | None = None
    cache_written: bool = False

    @property
    def drawn(self) -> bool:
        return self.trajectory is not None


def panel(method: str, variant: str, source: str = "authors", case: int = 12, *,
          phase: str = "test", config: EnvConfig | None = None, backend: str = "numba",
          torch_seed: int = 0, directory: Path | None = None, write_cache: bool = True) -> Panel:
    """The rollout of (method, variant, source) on one case (source 'auto': ours, else the
    authors'). With the checkpoint here it is run (torch seeded with `torch_seed` first) and
    its cache entry written when missing or different (write_cache); without it the cached
    entry is used (for ours: the lowest training seed cached)."""
    import torch

    from herdrl.evaluation.results_cache import (STOCHASTIC_MASKS, key_dropout,
                                                 mask_fallbacks, stochastic)
    from herdrl.policies import registry
    from herdrl.policies.checkpoints import HASH_SCHEME, content_hash, read_checkpoint

    cfg = config or EnvConfig()
    scenario = registry.TRAIN_SCENARIO[variant]
    if method == "orca":
        policy, label = method_policy("orca", variant, config=cfg, backend=backend)
        traj = rollout_trajectory(policy, scenario, case, phase=phase, config=cfg,
                                  backend=backend)
        return Panel(method, "none", label, traj, "computed")
    directory = Path(directory) if directory is not None else cache_dir()
    sources = ("ours", "authors") if source == "auto" else (source,)
    base = {"scenario": scenario, "phase": phase, "case": int(case), "method": method,
            "humans_after_goal": cfg.humans_after_goal, "backend": backend}
    problems = []
    for src in sources:
        refs = registry.find(method, variant, src)
        if not refs:
            continue
        ref = refs[0]
        try:
            policy, label, meta, masks = _load_ref(ref)
        except Exception as err:  # noqa: BLE001 (a damaged file: say so, try the cache)
            problems.append(f"{ref.path.name}: {type(err).__name__}: {err}")
            continue
        sto = stochastic(meta["method"], meta.get("profile", "paper"))
        key = RolloutKey(**base, source=src, seed=ref.seed,
                         torch_seed=int(torch_seed) if sto else None,
                         dropout=key_dropout(masks))
        torch.manual_seed(torch_seed)
        traj = rollout_trajectory(policy, scenario, case, phase=phase, config=cfg,
                                  backend=backend)
        path, written = None, False
        if write_cache:
            path, written = write_cached(traj, key, {
                "label": label, "checkpoint_sha256_16": content_hash(read_checkpoint(ref.path)),
                "hash_scheme": HASH_SCHEME, "checkpoint": relative(ref.path),
                "profile": meta.get("profile"),
                "trained_on": str(Scenario(meta["humans"], meta["other_robots"]))}, directory)
        return Panel(method, src, label, traj, "computed", seed=ref.seed, cache_path=path,
                     cache_written=written)
    entries = cached_entries(directory)
    for src in sources:
        hits = []
        for masks in mask_fallbacks(STOCHASTIC_MASKS):  # as the results cache does
            want = RolloutKey(**base, source=src, seed=None, torch_seed=int(torch_seed),
                              dropout=masks)
            hits = sorted(((k, p) for k, p in entries if k.source == src and k.serves(want)),
                          key=lambda kp: -1 if kp[0].seed is None else kp[0].seed)
            if hits:
                break
        if hits:
            key, path = hits[0]
            traj, meta = read_cached(path)
            return Panel(method, src, meta["label"], traj, "cache", seed=key.seed,
                         cache_path=path)
    commands = [registry.produce_command(method, variant, s) for s in sources
                if s == "ours" or registry.authors_path(method, variant) is not None]
    note = "; ".join(problems) or ("produce it with: " + " or ".join(commands) if commands
                                   else f"the {'/'.join(sources)} source has no {method}")
    return Panel(method, sources[0], registry.SOURCE_LABELS.get(sources[0], sources[0]), None,
                 "missing", note=note)


# -- drawing ----------------------------------------------------------------------------------

def _shades(category: str, n: int) -> np.ndarray:
    """(n, 4) RGBA colours from light to dark in the category's family."""
    import matplotlib

    name, lo, hi = CATEGORY_CMAPS[category]
    return matplotlib.colormaps[name](np.linspace(lo, hi, max(n, 1)))


def _halo(width: float = 1.6) -> list:
    from matplotlib import patheffects

    return [patheffects.withStroke(linewidth=width, foreground="white")]


def _place(anchor, candidates, obstacles, lim: float):
    """The candidate offset of `anchor` farthest from every obstacle point (inside the axes)."""
    best, best_d = candidates[0], -1.0
    for off in candidates:
        p = anchor + off
        if np.abs(p).max() > lim - 0.3:
            continue
        d = float(np.min(np.linalg.norm(obstacles - p, axis=1))) if len(obstacles) else 9.0
        if d > best_d + 1e-9:
            best, best_d = off, d
    return best


def plot_trajectory(ax, traj: Trajectory, title: str | None = None, *, every: int = 4,
                    label_every: float = 4.0, circle_radius: float | None = None,
                    margin: float = 1.0, fontsize: float = MIN_FONT, legend: bool = False,
                    xlabel: bool = True, ylabel: bool = True) -> list:
    """Draw `traj` on `ax` in the style of the paper's Figure 5; returns one list of artists
    per agent (robot first), so callers and tests can check what was drawn.

    every: a circle every `every` steps (plus the last position); label_every: a dot on every
    path at multiples of this many seconds, numbered (s) beside the robot's path; the robot's
    arrival time is written beside its goal star. circle_radius: the crossing circle (default
    EnvConfig().circle_radius) fixes the axis limits (+ margin). xlabel / ylabel: draw the
    axis labels (a grid labels its outer panels only).
    """
    from matplotlib.patches import Circle

    every = max(int(every), 1)
    radius = EnvConfig().circle_radius if circle_radius is None else float(circle_radius)
    lim = radius + margin
    T = traj.positions.shape[0] - 1
    shown = sorted(set(range(0, T + 1, every)) | {T})
    label_steps = max(round(label_every / traj.dt), 1)
    marks = list(range(label_steps, T + 1, label_steps))
    artists: list[list] = []
    ax.add_patch(Circle((0, 0), radius, fill=False, ls=":", lw=0.5, color="0.6", zorder=0))
    others = traj.positions[:, 1:][shown].reshape(-1, 2)  # where labels should not go
    for i in range(traj.num_agents):
        cat = str(traj.categories[i])
        colours = _shades(cat, len(shown))
        agent: list = []
        xy = traj.positions[:, i]
        is_robot = cat == ROBOT
        line, = ax.plot(xy[:, 0], xy[:, 1], color=colours[-1], lw=0.9 if is_robot else 0.5,
                        alpha=0.9 if is_robot else 0.7, zorder=2 if is_robot else 1)
        agent.append(line)
        for k, t in enumerate(shown):
            circ = Circle(xy[t], traj.radii[i],
                          facecolor=(*colours[k][:3], 0.4 if is_robot else 0.18),
                          edgecolor=(*colours[k][:3], 1.0 if is_robot else 0.7),
                          lw=0.5 if is_robot else 0.3, zorder=4 if is_robot else 3)
            ax.add_patch(circ)
            agent.append(circ)
        if marks:
            agent.append(ax.plot(xy[marks, 0], xy[marks, 1], ls="none", color="black"
                                 if is_robot else colours[-1], zorder=5, **TIME_DOT)[0])
        agent.append(ax.plot(*xy[0], ls="none", color=colours[0], zorder=6, **START)[0])
        if cat == OTHER_ROBOT:
            agent.append(ax.plot(*traj.goals[0, i], ls="none", zorder=6, **OTHER_GOAL)[0])
        if is_robot:
            agent += _robot_labels(ax, traj, marks, others, lim, fontsize)
        artists.append(agent)
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ticks = [-radius, 0, radius] if radius >= 2 else [0]
    ax.set_xticks(ticks)
    ax.set_yticks(ticks)
    ax.tick_params(labelsize=fontsize, length=2, pad=1.5)
    if xlabel:
        ax.set_xlabel("x (m)", fontsize=fontsize + 1, labelpad=1)
    if ylabel:
        ax.set_ylabel("y (m)", fontsize=fontsize + 1, labelpad=0)
    if title is not None:
        ax.set_title(title, fontsize=fontsize + 1, pad=3, linespacing=1.1)
    if legend:
        ax.legend(handles=legend_handles(traj.categories, label_every), fontsize=fontsize,
                  loc="lower left", framealpha=0.8)
    return artists


def _robot_labels(ax, traj: Trajectory, marks: list, others: np.ndarray, lim: float,
                  fontsize: float) -> list:
    """The goal star, the time (s) beside the robot's dots, its arrival time beside the star."""
    xy = traj.positions[:, 0]
    T = len(xy) - 1
    r = float(traj.radii[0])
    goal = traj.goals[0, 0]
    out = [ax.plot(*goal, ls="none", zorder=7, **GOAL_STAR)[0]]
    end = goal if traj.status == "success" else xy[T]
    gap = r + 0.45
    obstacles = np.vstack([others, xy])
    for t in marks:
        if np.linalg.norm(xy[t] - end) < 1.2:  # the arrival label is there
            continue
        d = xy[min(t + 1, T)] - xy[max(t - 1, 0)]
        n = np.array([-d[1], d[0]]) / (np.linalg.norm(d) or 1.0)
        if not np.any(n):
            n = np.array([1.0, 0.0])
        off = _place(xy[t], [gap * n, -gap * n], obstacles, lim)
        out.append(ax.text(*(xy[t] + off), f"{t * traj.dt:g}", fontsize=fontsize, ha="center",
                           va="center", zorder=8, path_effects=_halo()))
    # above the star first (the margin outside the crossing circle is empty), else beside it;
    # a side label starts just past the star, the text running away from it
    candidates = [np.array([0.0, 0.62]), np.array([gap + 0.15, 0.0]),
                  np.array([-gap - 0.15, 0.0]), np.array([0.0, -0.62])]
    off = _place(end, candidates, obstacles, lim + 0.2)
    ha = "left" if off[0] > 0 else "right" if off[0] < 0 else "center"
    at = end + off * np.array([0.55, 1.0])
    text = f"{traj.time:g} s" + ("" if traj.status == "success" else f" ({traj.status})")
    out.append(ax.text(*at, text, fontsize=fontsize, fontweight="bold", ha=ha, va="center",
                       zorder=8, path_effects=_halo()))
    return out


def legend_handles(categories, label_every: float = 4.0) -> list:
    """Legend entries for a figure-level legend: the categories present, starts, goals and
    the time dots."""
    from matplotlib.lines import Line2D

    present = [c for c in (ROBOT, HUMAN, OTHER_ROBOT) if c in set(categories)]
    handles = [Line2D([], [], marker="o", ls="none", ms=6, color=_shades(c, 3)[1],
                      mec=_shades(c, 3)[2], label=CATEGORY_LABELS[c]) for c in present]
    handles += [Line2D([], [], ls="none", color="0.8", label="start", **START),
                Line2D([], [], ls="none", label="robot goal", **GOAL_STAR)]
    if OTHER_ROBOT in present:
        handles.append(Line2D([], [], ls="none", label="other robots' goals", **OTHER_GOAL))
    handles.append(Line2D([], [], ls="none", color="black", label=f"every {label_every:g} s",
                          **(TIME_DOT | {"ms": 2.5})))
    return handles


def plot_unavailable(ax, title: str, message: str, *, circle_radius: float | None = None,
                     margin: float = 1.0) -> None:
    """A panel that says why a method has no trajectory (e.g. a missing checkpoint)."""
    import textwrap

    lim = (EnvConfig().circle_radius if circle_radius is None else circle_radius) + margin
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title, fontsize=MIN_FONT + 1)
    ax.text(0, 0, "not available:\n" + textwrap.fill(message, 34), ha="center", va="center",
            fontsize=MIN_FONT, color="0.3", wrap=True)


# -- Figure 5 ---------------------------------------------------------------------------------

PAPER_METHODS = ("lstm-rl", "lm-sarl", "st2", "hor-drl", "hor-drl-nocate", "her-drl",
                 "her-drl-nocate")
MULTI_ONLY = frozenset({"hor-drl-nocate", "her-drl-nocate"})
NAMES = {"lstm-rl": "LSTM-RL", "lm-sarl": "LM-SARL", "st2": "ST2", "hor-drl": "HoR-DRL",
         "hor-drl-nocate": "HoR-DRL w/o category", "her-drl": "HeR-DRL",
         "her-drl-nocate": "HeR-DRL w/o category", "gat-drl": "GAT-DRL", "orca": "ORCA"}
TABLE_COLUMNS = ("scenario", "case", "method", "source", "label", "status", "nav_time", "steps",
                 "path_length", "min_separation", "min_other_robot_dist", "discomfort_steps",
                 "note")
INT_COLUMNS = ("case", "steps", "discomfort_steps")
NOT_AVAILABLE = "not available"


def figure5_panels(variant: str, *, case: int = 12, methods=PAPER_METHODS,
                   source: str = "authors", ours_methods=("her-drl",), **options) -> list[Panel]:
    """The panels of one figure: `methods` from `source` ('orca' has no weights), then ours
    for each of `ours_methods` that has a checkpoint or a cached rollout. options: `panel`'s."""
    panels = []
    for method in methods:
        if variant == "multi" or method not in MULTI_ONLY:
            panels.append(panel(method, variant, "none" if method == "orca" else source, case,
                                **options))
    for method in ours_methods:
        if (variant == "multi" or method not in MULTI_ONLY) and \
                not any(p.method == method and p.source == "ours" for p in panels):
            extra = panel(method, variant, "ours", case, **options)
            if extra.drawn:
                panels.append(extra)
    return panels


def figure5_table(panels: list[Panel], variant: str, case: int):
    """One row per panel, the same columns whatever was drawn (TABLE_COLUMNS)."""
    import pandas as pd

    from herdrl.policies import registry

    rows = []
    for p in panels:
        row = {"scenario": registry.TRAIN_SCENARIO[variant], "case": int(case),
               "method": p.method, "source": p.source, "label": p.label}
        if p.drawn:
            r = p.trajectory.record
            row.update(status=r.status, nav_time=r.nav_time, steps=r.steps,
                       path_length=r.path_length, min_separation=r.min_separation,
                       min_other_robot_dist=(r.min_other_robot_dist if variant == "multi"
                                             else None),
                       discomfort_steps=r.discomfort_steps, note="")
        else:
            row.update(status=NOT_AVAILABLE, note=p.note)
        rows.append(row)
    table = pd.DataFrame(rows, columns=list(TABLE_COLUMNS))
    for col in TABLE_COLUMNS:
        if col in INT_COLUMNS:
            table[col] = table[col].astype("Int64")
        elif col in ("nav_time", "path_length", "min_separation", "min_other_robot_dist"):
            table[col] = table[col].astype(float).round(6)
        else:
            table[col] = table[col].fillna("").astype(str)
    return table


def _short_label(p: Panel) -> str:
    if p.source == "ours":
        return f"ours, seed {p.seed}" if p.seed is not None else "ours"
    return {"authors": "authors'", "none": "no weights"}.get(p.source, p.label)


def panel_title(p: Panel) -> str:
    traj = p.trajectory
    return f"{NAMES.get(p.method, p.method)}\n{_short_label(p)}: {traj.status}, {traj.time:g} s"


def missing_notice(panels: list[Panel]) -> str | None:
    """One line naming every panel left out and what would produce it."""
    missing = [p for p in panels if not p.drawn]
    if not missing:
        return None
    names = ", ".join(f"{NAMES.get(p.method, p.method)} ({_short_label(p)})" for p in missing)
    notes = sorted({p.note for p in missing})
    return (f"Not drawn (no checkpoint and no cached rollout): {names}; "
            + "; ".join(notes))


def plot_figure5(panels: list[Panel], variant: str, *, case: int = 12, phase: str = "test",
                 humans_after_goal: str = "new-goal", every: int = 4, label_every: float = 4.0,
                 width: float | None = None, circle_radius: float | None = None):
    """The figure of the drawn panels, up to 4 a row, at the paper's double-column width
    (7.2 in; a lone panel: the column width, 3.5 in), every text >= MIN_FONT pt; a notice
    under the title names the panels left out. Returns the matplotlib Figure."""
    import textwrap

    import matplotlib.pyplot as plt

    from herdrl.policies import registry

    drawn = [p for p in panels if p.drawn]
    n = max(len(drawn), 1)
    nrows = math.ceil(n / 4)
    ncols = math.ceil(n / nrows)
    width = width or (DOUBLE_COLUMN_IN if ncols > 1 else SINGLE_COLUMN_IN)
    side = (width - 0.35) / ncols  # one square panel
    chars = int(width * 16)  # characters of 7-8 pt text a line of the figure's width holds
    notice = missing_notice(panels)
    notice_lines = textwrap.wrap(notice, chars) if notice else []
    title_lines = textwrap.wrap(
        f"Figure 5 (reproduction): {variant} robot, {registry.TRAIN_SCENARIO[variant]}, "
        f"{phase} case {case}, humans after goal: {humans_after_goal}", chars)
    legend_rows = math.ceil(9 / max(int(width / 0.9), 1)) + 1
    lines = len(title_lines) + len(notice_lines)
    height = (nrows * (side + 0.3) if drawn else 0.4) + 0.14 * lines + \
        (0.12 * legend_rows if drawn else 0) + 0.1
    fig, axes = plt.subplots(nrows, ncols, figsize=(width, height), squeeze=False,
                             layout="constrained")
    fig.get_layout_engine().set(w_pad=0.02, h_pad=0.02, wspace=0.02, hspace=0.02)
    categories = set()
    for k, (ax, p) in enumerate(zip(axes.ravel(), drawn)):
        row, col = divmod(k, ncols)
        last_row = row == nrows - 1 or k + ncols >= len(drawn)
        plot_trajectory(ax, p.trajectory, panel_title(p), every=every, label_every=label_every,
                        circle_radius=circle_radius, xlabel=last_row, ylabel=col == 0)
        if not last_row:
            ax.tick_params(labelbottom=False)
        if col:
            ax.tick_params(labelleft=False)
        categories |= set(p.trajectory.categories)
    for ax in axes.ravel()[len(drawn):]:
        ax.set_axis_off()
    fig.suptitle("\n".join(title_lines + notice_lines), fontsize=MIN_FONT + 1, linespacing=1.2)
    if drawn:
        fig.legend(handles=legend_handles(sorted(categories), label_every),
                   loc="outside lower center", ncol=max(int(width / 0.9), 1), fontsize=MIN_FONT,
                   frameon=False,
                   handletextpad=0.2, columnspacing=0.9, borderaxespad=0.1,
                   title=f"one circle per {every * drawn[0].trajectory.dt:g} s, light = early, "
                         "dark = late; numbers: the robot's time (s)",
                   title_fontsize=MIN_FONT)
    return fig


def smallest_font(fig) -> float:
    """The smallest font size (pt) of any visible text of `fig` (tests: >= MIN_FONT)."""
    from matplotlib.text import Text

    sizes = [t.get_fontsize() for t in fig.findobj(Text) if t.get_visible() and t.get_text()]
    return min(sizes) if sizes else float("inf")


def _drawn_keys(table) -> set[tuple[str, str]]:
    """(method, source) of the panels a figure5 table drew; reads the old layout too (no
    label column: the source was the label)."""
    if table is None:
        return set()
    out = set()
    for _, row in table.iterrows():
        if str(row.get("status")) == NOT_AVAILABLE:
            continue
        src = str(row.get("source", ""))
        if "label" not in table.columns:
            src = "ours" if src.startswith("ours") else "none" if src == "no weights" \
                else "authors"
        out.add((str(row["method"]), src))
    return out


def save_figure5(fig, table, out_dir, variant: str, *, dpi: int = 300,
                 force: bool = False) -> tuple[bool, str]:
    """`save_outputs` of figure5_<variant>, keeping an existing output that drew a panel this
    table could not."""
    stem = f"figure5_{variant}"
    missing = {(m, s) for m, s, st in zip(table["method"], table["source"], table["status"])
               if st == NOT_AVAILABLE}
    before = _drawn_keys(previous_table(Path(out_dir) / f"{stem}.csv"))
    lost = [f"{NAMES.get(m, m)} ({s})" for m, s in sorted(before & missing)]
    return save_outputs(fig, table, out_dir, stem, lost=lost, dpi=dpi, force=force)
