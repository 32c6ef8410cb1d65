"""Rerun replays: run several policies on the same case and log them into one .rrd file.

Every policy runs in its own single-environment `VecCrowdEnv`, one after the other, through
`herdrl.sim.rollout.run_episodes` (whose hooks do the logging), so a replay is the episode an
evaluation scores; checkpoints load through herdrl.policies.loader.load_policy (a positional
multi-robot model is rebuilt for the scenario's agent counts where its weights fit). Each
policy logs under its own entity root `/<name>`:

- `robot`, `humans`, `other_robots`: circles (Points2D with the agents' radii) in fixed category
  colours; `heading`: an arrow along the robot's heading;
- `goals/robot`, `goals/humans`, `goals/other_robots`: small points (human goals change in the
  non-stop mode); `trails`: one line strip of past positions per agent;
- `action` (TextLog), `action_index`, `action_speed`, `action_rotation` (Scalars): the choice
  made in the state of that step (index -1 for a velocity command such as ORCA's; its rotation
  is then the heading change it causes); `action_values` (BarChart): the 81 Q values of a value
  policy (`ValuePolicy.last_values`);
- `reward`, `return` (cumulative, undiscounted env reward; without the 0.25 that evaluation
  takes off a test timeout's last reward), `min_human_dist` and, with other robots,
  `min_other_robot_dist` (clearances during the step, from `StepResult`);
- `status` (TextLog): the outcome, logged once at the last step.

Timelines: `step` (sequence) and `sim_time` (duration, s). Step t holds the state after t env
steps, so an episode of T steps has states at 0..T, actions at 0..T-1 and rewards at 1..T.
No wall-clock data is written: `set_log_time_enabled(False)` drops the automatic `log_time`
timeline (`log_tick` is off by default in rerun 0.41) and `send_properties=False` drops the
recording's wall-clock start time. The logged data is thus the same on every run; the file's
bytes are not (rerun's row and chunk ids are time-based).

Orientation: rerun draws 2D views with y pointing down and, in 0.41, ignores ViewCoordinates
there (it only orients 3D views; rerun issue #1387). The 2D scene (robot, humans, other robots,
goals, trails, heading) is therefore logged in screen coordinates (x, -y) (`to_screen`), so env +y
points up on screen as in the paper's figures: the robot starts at the bottom, (0, -4) in the env,
logged as (0, 4). Values shown on hover are these screen coordinates; the time series and the
action text (a velocity command's (vx, vy)) stay in env coordinates.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from herdrl.sim.config import EnvConfig, Scenario
from herdrl.sim.env import StepResult, VecCrowdEnv
from herdrl.sim.metrics import EpisodeRecord, wrap_angle
from herdrl.sim.rollout import Policy, Step, run_episodes
from herdrl.sim.scenarios import case_seed
from herdrl.util.atomic import atomic_path

ROBOT_COLOR = (31, 119, 180)
HUMAN_COLOR = (255, 127, 14)
OTHER_ROBOT_COLOR = (44, 160, 44)
# one colour per policy in the time-series views (matplotlib's tab10 without the three above)
SERIES_COLORS = ((214, 39, 40), (148, 103, 189), (140, 86, 75), (227, 119, 194),
                 (127, 127, 127), (188, 189, 34), (23, 190, 207))
STATUS_LEVEL = {"success": rr.TextLogLevel.INFO, "timeout": rr.TextLogLevel.WARN,
                "collision": rr.TextLogLevel.ERROR}
ARENA = 6.0  # half width of the 2D views' initial visible area, m
SCREEN_FROM_ENV = np.array([1.0, -1.0], dtype=np.float32)  # y negated: env +y up on screen


@dataclass(frozen=True)
class RecordedEpisode:
    """One policy's replayed episode: its entity root, its record and the final env state."""

    name: str
    record: EpisodeRecord
    final_pos: np.ndarray  # (N, 2) env positions after the last step (robot, humans, others)


def to_screen(xy) -> np.ndarray:
    """Env positions or vectors (..., 2) in the 2D views' coordinates (x, -y), as float32."""
    xy = np.asarray(xy, dtype=np.float32)
    if xy.shape[-1:] != (2,):
        raise ValueError(f"to_screen needs (..., 2) x/y values, got shape {xy.shape}")
    return xy * SCREEN_FROM_ENV


def unique_names(names: Sequence[str]) -> list[str]:
    """Entity roots: the names, with '_2', '_3', ... on repeats."""
    seen: dict[str, int] = {}
    out = []
    for name in names:
        seen[name] = seen.get(name, 0) + 1
        out.append(name if seen[name] == 1 else f"{name}_{seen[name]}")
    return out


class _EpisodeLogger:
    """Logs one environment (env 0 of `env`) under the entity root `/<root>`."""

    def __init__(self, rec: rr.RecordingStream, root: str, env: VecCrowdEnv, color):
        self.rec, self.env = rec, env
        self.root = "/" + rr.escape_entity_path_part(root)
        sc = env.scenario
        self.humans = slice(1, 1 + sc.humans)
        self.others = slice(1 + sc.humans, 1 + sc.humans + sc.other_robots)
        self.has_others = sc.other_robots > 0
        category = np.full((env.num_agents, 3), OTHER_ROBOT_COLOR, dtype=np.uint8)
        category[0] = ROBOT_COLOR
        category[env.is_human] = HUMAN_COLOR
        self.trail_colors = np.concatenate([category, np.full((env.num_agents, 1), 160,
                                                              dtype=np.uint8)], axis=1)
        # past positions in screen coordinates
        self.trail = np.zeros((env.config.max_steps + 2, env.num_agents, 2), dtype=np.float32)
        self.total = 0.0
        series = {"reward": "reward", "return": "return", "min_human_dist": "min human dist",
                  "action_speed": "speed", "action_rotation": "rotation", "action_index": "index"}
        if self.has_others:
            series["min_other_robot_dist"] = "min other-robot dist"
        for path, label in series.items():
            rec.log(f"{self.root}/{path}", rr.SeriesLines(names=f"{root} {label}", colors=color),
                    static=True)

    def _path(self, name: str) -> str:
        return f"{self.root}/{name}"

    def state(self, t: int) -> None:
        """Positions, goals, heading and trails of the current state (after t steps), in screen
        coordinates (`to_screen`)."""
        env, log = self.env, self.rec.log
        pos, goal, radius = to_screen(env.pos[0]), to_screen(env.goal[0]), env.radius
        self.trail[t] = pos
        self.theta = float(env.theta[0])  # the heading the next action starts from
        log(self._path("robot"), rr.Points2D(pos[:1], radii=radius[:1], colors=ROBOT_COLOR))
        log(self._path("humans"), rr.Points2D(pos[self.humans], radii=radius[self.humans],
                                              colors=HUMAN_COLOR))
        heading = to_screen(radius[0] * np.array([np.cos(env.theta[0]), np.sin(env.theta[0])]))
        log(self._path("heading"), rr.Arrows2D(origins=pos[:1], vectors=heading[None],
                                               colors=(0, 0, 0)))
        log(self._path("goals/robot"), rr.Points2D(goal[:1], radii=0.1, colors=ROBOT_COLOR))
        log(self._path("goals/humans"), rr.Points2D(goal[self.humans], radii=0.06,
                                                    colors=HUMAN_COLOR))
        if self.has_others:
            log(self._path("other_robots"), rr.Points2D(pos[self.others],
                                                        radii=radius[self.others],
                                                        colors=OTHER_ROBOT_COLOR))
            log(self._path("goals/other_robots"), rr.Points2D(goal[self.others], radii=0.06,
                                                              colors=OTHER_ROBOT_COLOR))
        if t > 0:
            log(self._path("trails"), rr.LineStrips2D(np.swapaxes(self.trail[:t + 1], 0, 1),
                                                      radii=0.02, colors=self.trail_colors))

    def action(self, action: np.ndarray, values, theta_before: float, theta_after: float) -> None:
        """The action taken in this step's state (id or velocity command) and its Q values;
        theta_before / theta_after: the robot's heading before and after the step."""
        log, acts = self.rec.log, self.env.action_set
        if np.issubdtype(action.dtype, np.integer):
            index = int(action[0])
            speed, rotation = float(acts.speed[index]), float(acts.rotation[index])
            kind = "heading" if acts.holonomic else "rotation"
            text = f"action {index}: speed {speed:.3f} m/s, {kind} {rotation:+.3f} rad"
        else:
            index = -1
            vx, vy = (float(v) for v in action[0])
            speed, rotation = float(np.hypot(vx, vy)), float(wrap_angle(theta_after - theta_before))
            text = f"velocity ({vx:+.3f}, {vy:+.3f}) m/s: speed {speed:.3f} m/s, " \
                   f"heading change {rotation:+.3f} rad"
        log(self._path("action"), rr.TextLog(text, level=rr.TextLogLevel.DEBUG))
        log(self._path("action_index"), rr.Scalars(index))
        log(self._path("action_speed"), rr.Scalars(speed))
        log(self._path("action_rotation"), rr.Scalars(rotation))
        if values is not None:
            log(self._path("action_values"),
                rr.BarChart(np.asarray(values[0], dtype=np.float32), color=ROBOT_COLOR))

    def outcome(self, res: StepResult) -> None:
        """Reward, cumulative reward and clearances of the step just taken."""
        log = self.rec.log
        reward = float(res.reward[0])
        self.total += reward
        log(self._path("reward"), rr.Scalars(reward))
        log(self._path("return"), rr.Scalars(self.total))
        log(self._path("min_human_dist"), rr.Scalars(float(res.min_human_dist[0])))
        if self.has_others:
            log(self._path("min_other_robot_dist"), rr.Scalars(float(res.min_other_dist[0])))

    def status(self, record: EpisodeRecord) -> None:
        text = (f"{record.status} after {record.steps} steps ({record.nav_time:.2f} s), "
                f"reward {record.total_reward:+.4f}, min separation {record.min_separation:.3f} m")
        self.rec.log(self._path("status"), rr.TextLog(text, level=STATUS_LEVEL[record.status]))


def _set_step(rec: rr.RecordingStream, t: int, dt: float) -> None:
    rec.set_time("step", sequence=t)
    rec.set_time("sim_time", duration=t * dt)


class _Replay:
    """run_episodes' hooks for one policy on one case (env 0): log every state, action and
    outcome under `/<root>`; `episode` is set once the episode has ended."""

    def __init__(self, rec: rr.RecordingStream, root: str, policy: Policy, dt: float, color):
        self.rec, self.root, self.policy, self.dt, self.color = rec, root, policy, dt, color
        self.logger: _EpisodeLogger | None = None
        self.t = 0
        self.episode: RecordedEpisode | None = None

    def start(self, env: VecCrowdEnv, env_ids) -> None:
        self.logger = _EpisodeLogger(self.rec, self.root, env, self.color)
        _set_step(self.rec, self.t, self.dt)
        self.logger.state(self.t)

    def step(self, step: Step) -> None:
        logger, policy = self.logger, self.policy
        values = getattr(policy, "last_values", None) if policy.needs_lookahead else None
        logger.action(step.actions, values, logger.theta, float(step.env.theta[0]))
        self.t += 1
        _set_step(self.rec, self.t, self.dt)
        logger.state(self.t)
        logger.outcome(step.result)
        if step.finished:
            record = step.finished[0][1]
            logger.status(record)
            self.episode = RecordedEpisode(self.root, record, step.env.pos[0].copy())


def _run_one(rec: rr.RecordingStream, root: str, policy: Policy, scenario: Scenario, case: int,
             cfg: EnvConfig, phase: str, backend: str, color) -> RecordedEpisode:
    replay = _Replay(rec, root, policy, cfg.dt, color)
    run_episodes(policy, scenario, [case], phase=phase, num_envs=1, config=cfg,
                 orca_backend=backend, progress=False, on_start=replay.start,
                 on_step=replay.step)
    return replay.episode


def blueprint(names: Sequence[str], value_names: Sequence[str],
              multi_robot: bool) -> rrb.Blueprint:
    """One 2D view per policy, time series comparing the policies, Q-value bar charts, logs."""
    roots = ["/" + rr.escape_entity_path_part(n) for n in names]
    spatial = [rrb.Spatial2DView(
        origin=root, name=name,
        contents=["$origin/robot", "$origin/humans", "$origin/other_robots", "$origin/heading",
                  "$origin/goals/**", "$origin/trails"],
        visual_bounds=rrb.VisualBounds2D(x_range=[-ARENA, ARENA], y_range=[-ARENA, ARENA]))
        for root, name in zip(roots, names)]
    metrics = ["reward", "return", "min_human_dist"] + (["min_other_robot_dist"]
                                                        if multi_robot else [])
    series = [rrb.TimeSeriesView(name=m, contents=[f"{r}/{m}" for r in roots]) for m in metrics]
    series.append(rrb.TimeSeriesView(name="action", contents=[
        f"{r}/action_{k}" for r in roots for k in ("speed", "rotation")]))
    side = [rrb.Tabs(*series)]
    if value_names:
        side.append(rrb.Tabs(*[rrb.BarChartView(
            origin="/" + rr.escape_entity_path_part(n) + "/action_values",
            name=f"{n} action values") for n in value_names]))
    side.append(rrb.TextLogView(name="log", contents=[
        f"{r}/{k}" for r in roots for k in ("status", "action")]))
    return rrb.Blueprint(rrb.Horizontal(rrb.Grid(*spatial), rrb.Vertical(*side),
                                        column_shares=[2, 1]),
                         rrb.TimePanel(timeline="step"))


def record_episodes(policies: Sequence[tuple[str, Policy]], scenario: Scenario | str, case: int,
                    out_path: Path | str, *, phase: str = "test", config: EnvConfig | None = None,
                    backend: str = "numba") -> list[RecordedEpisode]:
    """Run each (name, policy) on case `case` of `phase` and write all of them to `out_path`."""
    if not policies:
        raise ValueError("record_episodes needs at least one (name, policy)")
    cfg = config or EnvConfig()
    scenario = Scenario.parse(scenario)
    case_seed(phase, case)  # validates the case id before anything is written
    names = unique_names([name for name, _ in policies])
    value_names = [n for n, (_, p) in zip(names, policies) if p.needs_lookahead]
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("herdrl", recording_id=f"{scenario}-{phase}-case{case}",
                             send_properties=False)
    if not rec.is_enabled():
        raise ValueError("rerun logging is disabled (RERUN=off in the environment?)")
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    with atomic_path(out_path) as tmp:  # out_path appears only once complete
        rec.save(tmp, default_blueprint=blueprint(names, value_names, scenario.multi_robot))
        try:
            return [_run_one(rec, name, policy, scenario, case, cfg, phase, backend,
                             SERIES_COLORS[k % len(SERIES_COLORS)])
                    for k, (name, (_, policy)) in enumerate(zip(names, policies))]
        finally:
            rec.flush()
            rec.disconnect()


# ---------------------------------------------------------------------------------- CLI
def build_policies(args, cfg: EnvConfig) -> tuple[list[tuple[str, Policy]], Scenario, list[str]]:
    """(name, policy) pairs from --checkpoint then --policy, the scenario, a source per policy."""
    import torch

    from herdrl.models import METHODS, MULTI_ONLY
    from herdrl.policies import registry
    from herdrl.policies.checkpoints import read_checkpoint
    from herdrl.policies.loader import load_policy
    from herdrl.policies.orca_robot import OrcaRobotPolicy

    if not args.checkpoint and not args.policy:
        raise ValueError("record needs at least one --checkpoint or --policy")
    for method in args.policy:
        if method != "orca" and method not in METHODS:
            raise ValueError(f"unknown policy '{method}': expected 'orca' or one of "
                             f"{', '.join(METHODS)}")
    scenario = args.scenario
    if scenario is None:
        if not args.checkpoint:
            raise ValueError("--policy needs --scenario (or a --checkpoint to take the "
                             "training scenario from)")
        meta = read_checkpoint(args.checkpoint[0])["meta"]
        scenario = Scenario(meta["humans"], meta["other_robots"])
    torch.set_num_threads(1)  # fastest on the 2-core project machines
    torch.manual_seed(0)  # only ST2 under the authors' profile draws (its dropout)
    variant = "multi" if scenario.multi_robot else "single"
    policies: list[tuple[str, Policy]] = []
    sources: list[str] = []
    for path in args.checkpoint:
        policy = load_policy(path, scenario, args.profile).policy
        policies.append((policy.name, policy))
        sources.append(str(path))
    for method in args.policy:
        if method == "orca":
            policies.append(("orca", OrcaRobotPolicy(cfg, backend=args.backend)))
            sources.append("ORCA, safety space 0.2 m")
            continue
        if method in MULTI_ONLY and variant == "single":
            raise ValueError(f"{method} is a multi-robot model only; scenario '{scenario}' "
                             "has no other robots")
        ref = registry.resolve(method, variant)
        policies.append((method, load_policy(ref.path, scenario, args.profile,
                                             what=f"{method} ({ref.label}, {ref.path})").policy))
        sources.append(f"{ref.label}, {ref.path}")
    return policies, scenario, sources


def record_cli(args) -> int:
    """`python -m herdrl record`: write args.out, print it and each policy's outcome."""
    cfg = replace(EnvConfig(), humans_after_goal=args.humans_after_goal)
    try:
        policies, scenario, sources = build_policies(args, cfg)
    except FileNotFoundError as exc:  # cli.main turns ValueErrors into one-line errors
        raise ValueError(str(exc)) from exc
    episodes = record_episodes(policies, scenario, args.case, args.out, phase=args.phase,
                               config=cfg, backend=args.backend)
    print(f"{args.out}: scenario {scenario}, {args.phase} case {args.case}, backend "
          f"{args.backend}, humans after goal: {args.humans_after_goal}")
    for ep, source in zip(episodes, sources):
        r = ep.record
        print(f"  /{ep.name} ({source}): {r.status}, {r.steps} steps, {r.nav_time:.2f} s, "
              f"reward {r.total_reward:+.4f}")
    return 0
