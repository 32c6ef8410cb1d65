"""Training campaigns: every run of a plan file, trained and evaluated through submitit.

    python -m herdrl campaign campaign/plan.toml [--workers 2] [--cluster auto|local|slurm|debug]
    make campaign [PLAN=campaign/plan.toml] [WORKERS=2]

A plan (TOML, read with tomllib) lists groups of runs, each group methods x scenarios x seeds
under one observation profile, expanded seeds first (seed 0 of every method of the group, then
seed 1, ...); groups run in file order:

    runs_dir = "data/runs"        # optional; relative paths are relative to the plan's folder
    [defaults]                    # optional: train settings of every group
    humans_after_goal = "new-goal"
    [evaluate]                    # optional: what each finished run is evaluated on
    cases = 1000                  # test cases (ST2: st2_cases, default 100: it acts ~100x slower)
    settings = ["new-goal", "stop"]
    table2 = true                 # multi-robot runs also on 5H3O 5H4O 5H5O 6H2O 7H2O 8H2O
    [[group]]
    profile = "paper"             # or "authors"
    scenario = "5H2O"             # or scenarios = [...]
    methods = ["her-drl", "hor-drl"]
    seeds = [0, 1, 2]
    # train settings (any group or [defaults]): episodes, num_envs, humans_after_goal,
    # val_every, val_cases, log_every, backward; process options: threads, val_workers,
    # checkpoint_every

Run folders: `<runs_dir>/<scenario>/<method>/seed<k>/` for the paper profile (the trainer's
default, where herdrl.policies.registry finds "ours"), `<runs_dir>/<scenario>/<method>/authors-profile/
seed<k>/` for the authors' profile (out of the registry's and the learning curves' sight: the
tables read every `data/runs/<scenario>/<method>/seed*/best.pt` as a paper-profile run). Runs
whose settings differ from the trainer's defaults must name a runs_dir of their own.

Each pending run is one submitit job (`RunJob`): it takes the run folder's lock, trains in the
job's process through the command line `python -m herdrl train ... --out FOLDER --resume` (a
killed run continues from its last.pt, a finished one is not trained again; a run not
started here whose snapshot is in data/in_progress, from `python -m herdrl pack-run` on another
machine, is first copied from there and continues from it: herdrl/learn/snapshot.py), then
evaluates best.pt into the results cache
(herdrl.evaluation.results_cache.lookup: the trained scenario, and Table II's for multi-robot runs, under
each humans-after-goal setting). submitit's local executor runs at most --workers jobs at a
time here; on SLURM the jobs form one array with `%workers` parallelism, and a job that hits
its time limit or is preempted is requeued (submitit's checkpointing) and resumes from last.pt.
"""
from __future__ import annotations

import contextlib
import csv
import json
import os
import signal
import sys
import time
import tomllib
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from herdrl.learn.snapshot import PORTABLE, in_progress_folder, unpack
from herdrl.policies import registry
from herdrl.policies.profiles import PROFILES
from herdrl.sim.config import HUMANS_AFTER_GOAL_CHOICES, Scenario
from herdrl.sim.settings import EvalSettings
from herdrl.util.atomic import FolderBusy, folder_locked, lock_folder
from herdrl.util.cores import available_cores
from herdrl.util.provenance import machine_label

ROOT = registry.ROOT
TABLE2_SCENARIOS = ("5H3O", "5H4O", "5H5O", "6H2O", "7H2O", "8H2O")
AUTHORS_PROFILE_FOLDER = registry.AUTHORS_PROFILE_FOLDER
CLUSTERS = ("auto", "local", "slurm", "debug")
LOCAL_TIMEOUT_MIN = 60 * 24 * 365  # the local executor's job time limit: none in practice

# train settings that define a run (python -m herdrl train flags), with their types and the
# trainer's defaults (None: the schedule's episode count)
SETTINGS = {"episodes": (int, None), "num_envs": (int, 16), "humans_after_goal": (str, "new-goal"),
            "val_every": (int, 500), "val_cases": (int, 100), "log_every": (int, 100),
            "backward": (str, "auto")}
# process options: they change no result, only speed and resume points
OPTIONS = {"threads": int, "val_workers": int, "checkpoint_every": int}
GROUP_KEYS = ("profile", "scenario", "scenarios", "methods", "seeds")
PLAN_KEYS = ("runs_dir", "defaults", "evaluate", "group")
EVALUATE_KEYS = {"enabled": bool, "cases": int, "st2_cases": int, "settings": list,
                 "table2": bool}


class PlanError(ValueError):
    """A plan file that cannot be run: the message names the file, the group and the key."""


@dataclass(frozen=True)
class Run:
    method: str
    scenario: str
    seed: int
    profile: str
    folder: Path
    settings: tuple[tuple[str, object], ...] = ()  # run-defining train settings off the default
    options: tuple[tuple[str, object], ...] = ()  # process options
    registered: bool = False  # the folder is herdrl.policies.registry's "ours" of (method, seed)

    @property
    def variant(self) -> str:
        return "multi" if Scenario.parse(self.scenario).multi_robot else "single"

    @property
    def name(self) -> str:
        text = f"{self.scenario} {self.method} seed{self.seed}"
        return text + (" (authors profile)" if self.profile == "authors" else "")

    @property
    def episodes(self) -> int:
        given = dict(self.settings).get("episodes")
        return given or (15_000 if self.variant == "multi" else 10_000)

    def train_args(self) -> list[str]:
        """The `python -m herdrl` arguments that train this run (resuming its last.pt)."""
        args = ["train", "--policy", self.method, "--scenario", self.scenario, "--seed",
                str(self.seed), "--profile", self.profile]
        for name, value in (*self.settings, *self.options):
            args += [f"--{name.replace('_', '-')}", str(value)]
        return args + ["--out", str(self.folder), "--resume", "--no-progress"]


@dataclass(frozen=True)
class Evaluation:
    """What a finished run is evaluated on (herdrl.evaluation.results_cache.lookup, test phase)."""

    enabled: bool = True
    cases: int = 1000
    st2_cases: int = 100
    settings: tuple[str, ...] = HUMANS_AFTER_GOAL_CHOICES
    table2: bool = True

    def targets(self, run: Run) -> list[EvalSettings]:
        """Every evaluation of `run` (test cases 0 .. cases-1): its scenario, then Table II's
        for a multi-robot run, each under every humans-after-goal setting."""
        if not self.enabled:
            return []
        scenarios = [run.scenario]
        if self.table2 and run.variant == "multi":
            scenarios += [s for s in TABLE2_SCENARIOS if s != run.scenario]
        cases = self.st2_cases if run.method == "st2" else self.cases
        return [EvalSettings.of(s, humans_after_goal=h, cases=cases)
                for s in scenarios for h in self.settings]


@dataclass(frozen=True)
class Plan:
    path: Path
    runs: tuple[Run, ...]
    evaluation: Evaluation = field(default_factory=Evaluation)


# -- the plan file --------------------------------------------------------------------------

def _check_type(where: str, key: str, value, kind) -> None:
    ok = isinstance(value, kind) and not (kind is int and isinstance(value, bool))
    if not ok:
        raise PlanError(f"{where}: {key} must be {'an integer' if kind is int else kind.__name__}"
                        f", got {value!r}")


def _train_settings(where: str, table: dict) -> tuple[dict, dict]:
    settings, options = {}, {}
    for key, value in table.items():
        if key in SETTINGS:
            _check_type(where, key, value, SETTINGS[key][0])
            settings[key] = value
        elif key in OPTIONS:
            _check_type(where, key, value, OPTIONS[key])
            options[key] = value
    if settings.get("humans_after_goal", "new-goal") not in HUMANS_AFTER_GOAL_CHOICES:
        raise PlanError(f"{where}: humans_after_goal must be one of "
                        f"{', '.join(HUMANS_AFTER_GOAL_CHOICES)}, got "
                        f"{settings['humans_after_goal']!r}")
    for key in ("episodes", "num_envs", "val_every", "log_every", "threads", "checkpoint_every"):
        value = settings.get(key, options.get(key))
        if value is not None and value < 1:
            raise PlanError(f"{where}: {key} must be >= 1, got {value}")
    if "val_cases" in settings and not 1 <= settings["val_cases"] <= 1000:
        raise PlanError(f"{where}: val_cases must be in 1..1000, got {settings['val_cases']}")
    if options.get("val_workers", 0) not in (0, 1):
        raise PlanError(f"{where}: val_workers must be 0 or 1, got {options['val_workers']}")
    return settings, options


def _unknown_keys(where: str, table: dict, known) -> None:
    extra = sorted(set(table) - set(known))
    if extra:
        raise PlanError(f"{where}: unknown key {extra[0]!r} (expected one of "
                        f"{', '.join(sorted(known))})")


def _evaluation(where: str, table) -> Evaluation:
    if not isinstance(table, dict):
        raise PlanError(f"{where}: [evaluate] must be a table")
    _unknown_keys(f"{where} [evaluate]", table, EVALUATE_KEYS)
    for key, kind in EVALUATE_KEYS.items():
        if key in table:
            _check_type(f"{where} [evaluate]", key, table[key], kind)
    settings = tuple(table.get("settings", HUMANS_AFTER_GOAL_CHOICES))
    bad = [s for s in settings if s not in HUMANS_AFTER_GOAL_CHOICES]
    if bad or not settings:
        raise PlanError(f"{where} [evaluate]: settings must list some of "
                        f"{', '.join(HUMANS_AFTER_GOAL_CHOICES)}, got {list(settings)!r}")
    ev = Evaluation(enabled=table.get("enabled", True), cases=table.get("cases", 1000),
                    st2_cases=table.get("st2_cases", 100), settings=settings,
                    table2=table.get("table2", True))
    for key in ("cases", "st2_cases"):
        if not 1 <= getattr(ev, key) <= 1000:
            raise PlanError(f"{where} [evaluate]: {key} must be in 1..1000, "
                            f"got {getattr(ev, key)}")
    return ev


def run_folder(runs_dir: Path, method: str, scenario: str, seed: int, profile: str) -> Path:
    """Where a run of the plan trains (see the module docstring)."""
    base = Path(runs_dir) / scenario / method
    if profile == "authors":
        base = base / AUTHORS_PROFILE_FOLDER
    return base / f"seed{seed}"


def parse_plan(text: str, path: Path | str = "plan.toml") -> Plan:
    """The runs of a plan file's text (PlanError naming the group and key of any mistake)."""
    from herdrl.models import METHODS, check_names

    path = Path(path)
    where = path.name
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise PlanError(f"{where}: not valid TOML: {err}") from None
    _unknown_keys(where, data, PLAN_KEYS)
    runs_dir = data.get("runs_dir")
    if runs_dir is None:
        runs_dir = registry.RUNS_DIR
    else:
        _check_type(where, "runs_dir", runs_dir, str)
        runs_dir = Path(runs_dir) if Path(runs_dir).is_absolute() else \
            path.resolve().parent / runs_dir
    default_dir = Path(runs_dir).resolve() == registry.RUNS_DIR.resolve()
    defaults = data.get("defaults", {})
    if not isinstance(defaults, dict):
        raise PlanError(f"{where}: [defaults] must be a table")
    _unknown_keys(f"{where} [defaults]", defaults, (*SETTINGS, *OPTIONS))
    base_settings, base_options = _train_settings(f"{where} [defaults]", defaults)
    evaluation = _evaluation(where, data.get("evaluate", {}))
    groups = data.get("group", [])
    if not isinstance(groups, list) or not groups:
        raise PlanError(f"{where}: no [[group]] of runs")
    runs: list[Run] = []
    seen: dict[Path, str] = {}
    for number, group in enumerate(groups, 1):
        at = f"{where} group {number}"
        if not isinstance(group, dict):
            raise PlanError(f"{at}: must be a table")
        _unknown_keys(at, group, (*GROUP_KEYS, *SETTINGS, *OPTIONS))
        settings, options = _train_settings(at, group)
        settings, options = {**base_settings, **settings}, {**base_options, **options}
        profile = group.get("profile", "paper")
        if profile not in PROFILES:
            raise PlanError(f"{at}: unknown profile {profile!r} (expected one of "
                            f"{', '.join(PROFILES)})")
        if "scenario" in group and "scenarios" in group:
            raise PlanError(f"{at}: give scenario or scenarios, not both")
        scenarios = group.get("scenarios", [group["scenario"]] if "scenario" in group else None)
        methods, seeds = group.get("methods"), group.get("seeds")
        for key, value, kind in (("scenario(s)", scenarios, str), ("methods", methods, str),
                                 ("seeds", seeds, int)):
            if not isinstance(value, list) or not value:
                raise PlanError(f"{at}: {key} must be a non-empty list, got {value!r}")
            for item in value:
                _check_type(at, key, item, kind)
        parsed = []
        for text_sc in scenarios:
            try:
                parsed.append(Scenario.parse(text_sc))
            except ValueError as err:
                raise PlanError(f"{at}: bad scenario {text_sc!r}: {err}") from None
        for method in methods:
            if method not in METHODS:
                raise PlanError(f"{at}: unknown method {method!r} (expected one of "
                                f"{', '.join(METHODS)})")
        for seed in seeds:
            if seed < 0:
                raise PlanError(f"{at}: seeds must be integers >= 0, got {seed}")
        off_default = {k: v for k, v in settings.items() if v != SETTINGS[k][1]}
        if off_default and default_dir:
            names = ", ".join(f"{k} = {v!r}" for k, v in off_default.items())
            raise PlanError(f"{at}: {names} differ from the trainer's defaults; such runs "
                            f"would land in {registry.RUNS_DIR} where the tables read every "
                            "run as a full paper-schedule one: set runs_dir in the plan")
        for seed in seeds:
            for parsed_scenario in parsed:
                scenario = str(parsed_scenario)
                variant = "multi" if parsed_scenario.multi_robot else "single"
                for method in methods:
                    try:
                        check_names(method, variant)
                    except ValueError as err:
                        raise PlanError(f"{at}: {method} on {scenario}: {err}") from None
                    folder = run_folder(runs_dir, method, scenario, seed, profile)
                    run = Run(method, scenario, seed, profile, folder,
                              tuple(sorted(off_default.items())), tuple(sorted(options.items())),
                              registered=(default_dir and profile == "paper"))
                    key = folder.resolve()
                    if key in seen:
                        raise PlanError(f"{at}: duplicate run {run.name} (already in "
                                        f"{seen[key]})")
                    seen[key] = f"group {number}"
                    runs.append(run)
    return Plan(path, tuple(runs), evaluation)


def read_plan(path: Path | str) -> Plan:
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise PlanError(f"no plan file {path}") from None
    except (OSError, UnicodeDecodeError) as err:
        raise PlanError(f"cannot read plan file {path}: {err}") from None
    return parse_plan(text, path)


# -- where a run stands ---------------------------------------------------------------------

@dataclass(frozen=True)
class Status:
    state: str  # finished | partial | not started
    episode: int  # episodes in train_log.csv (a partial run resumes from its last.pt)
    total: int
    wall_s: float | None = None  # training wall time at `episode` (train_log.csv)
    resumable: bool = False  # a last.pt is there
    locked: bool = False  # a process holds the run folder (a job training or evaluating it)

    @property
    def seconds_per_episode(self) -> float | None:
        return self.wall_s / self.episode if self.wall_s and self.episode else None

    def eta_s(self) -> float | None:
        rate = self.seconds_per_episode
        return None if rate is None else rate * max(self.total - self.episode, 0)

    def describe(self) -> str:
        if self.state == "finished":
            return "finished"
        if self.state == "not started":
            return "not started"
        text = f"episode {self.episode} of {self.total}"
        return text + ("" if self.resumable else " (no last.pt yet: starts again)")


def _last_log_row(path: Path) -> dict | None:
    if not path.is_file():
        return None
    try:
        with path.open(newline="") as fh:
            rows = [r for r in csv.DictReader(fh) if r.get("episode")]
    except (OSError, csv.Error):
        return None
    return rows[-1] if rows else None


def run_status(run: Run, check_lock: bool = True) -> Status:
    """finished (best.pt and the final validation in val_log.csv), partial or not started;
    check_lock: whether another process holds the folder (it is briefly locked to find out)."""
    folder = run.folder
    locked = check_lock and folder_locked(folder)
    try:
        done, total = registry.run_progress(folder)
    except (OSError, ValueError, KeyError):
        done, total = 0, None
    total = total or run.episodes
    if (folder / "best.pt").is_file() and total and done >= total:
        return Status("finished", total, total, _wall(folder), locked=locked)
    row = _last_log_row(folder / "train_log.csv")
    last = (folder / "last.pt").is_file() or (folder / PORTABLE).is_file()
    if row is None and not last and not (folder / "config.json").is_file():
        return Status("not started", 0, total, locked=locked)
    episode = int(float(row["episode"])) if row else 0
    wall = float(row["wall_time_s"]) if row and row.get("wall_time_s") else None
    return Status("partial", episode, total, wall, resumable=last, locked=locked)


def committed_snapshot(run: Run) -> Path | None:
    """The folder of the run's snapshot in data/in_progress (python -m herdrl pack-run), if
    one is there: a run started on another machine, to continue where this has none."""
    try:
        folder = in_progress_folder(run.folder)
    except ValueError:  # a runs_dir of the plan's own
        return None
    return folder if (folder / PORTABLE).is_file() else None


def _wall(folder: Path) -> float | None:
    row = _last_log_row(folder / "train_log.csv")
    return float(row["wall_time_s"]) if row and row.get("wall_time_s") else None


def _checkpoint(run: Run):
    """What results_cache.lookup gets: the registry's CheckpointRef for a paper-profile run in
    data/runs (so the cache's index records it as ours, seed k), else the file (no index key:
    an authors-profile run or a run elsewhere must not pass for ours)."""
    best = run.folder / "best.pt"
    if run.registered:
        return registry.CheckpointRef(run.method, run.variant, "ours", best, run.seed)
    return best


def missing_evaluations(run: Run, evaluation: Evaluation) -> list[EvalSettings]:
    """The evaluations of a finished run not in the results cache yet."""
    from herdrl.evaluation import results_cache as rc

    missing = []
    for target in evaluation.targets(run):
        try:
            rc.lookup(_checkpoint(run), target, compute=False)
        except rc.NotComputed:
            missing.append(target)
        except ValueError:
            pass  # this model cannot run that scenario: nothing to evaluate
    return missing


def evaluate_run(run: Run, evaluation: Evaluation, log=print, threads: int | None = None) -> int:
    """Evaluate a finished run's best.pt into the results cache, the compiled forward on
    `threads` threads (None: every core this process may use); returns how many evaluations
    were computed now (the others were cached)."""
    from herdrl.evaluation import results_cache as rc

    computed = 0
    for target in evaluation.targets(run):
        scenario, setting, cases = target.scenario, target.humans_after_goal, target.cases
        try:
            res = rc.lookup(_checkpoint(run), target, threads=threads)
        except ValueError as err:
            log(f"{run.name} on {scenario} ({setting}): not evaluated: {err}")
            continue
        computed += res.origin == "computed"
        wall = res.meta.get("wall_time_s")
        log(f"{run.name} on {scenario} ({setting}, {cases} cases): {res.label}"
            + (f" in {wall:.0f} s" if res.origin == "computed" and wall else "")
            + f", SR {100 * res.summary['success_rate']:.1f} %")
    return computed


def evaluate_finished(plan: Plan, evaluation: Evaluation, log=print) -> int:
    """Evaluate every finished run of the plan whose evaluations are not all cached, in this
    process, one after the other; train nothing (`--evaluate-only`). Returns the exit status."""
    if not evaluation.enabled:
        raise ValueError("--evaluate-only and --no-eval contradict each other")
    finished = [run for run in plan.runs if run_status(run).state == "finished"]
    todo = [run for run in finished if missing_evaluations(run, evaluation)]
    log(f"{len(finished)} of {len(plan.runs)} runs finished, {len(todo)} with evaluations to run")
    for run in todo:
        computed = evaluate_run(run, evaluation, log)
        log(f"{run.name}: {computed} evaluation(s) computed")
    return 0


# -- one job --------------------------------------------------------------------------------

def execute(run: Run, evaluation: Evaluation, log=print, eval_threads: int = 1) -> dict:
    """Train `run` to the end (resuming its last.pt) and evaluate it (on `eval_threads`
    threads), holding its folder's lock throughout. Another process holding it: outcome
    "busy". Training runs in this process, through the command line (`python -m herdrl train
    ... --resume`): a job is one process (and the trainer's validation child), which dies
    whole when it is killed."""
    from herdrl.cli import main as herdrl_main

    for attempt in range(10):  # the campaign peeks at the lock for a moment now and then
        try:
            fd = lock_folder(run.folder, blocking=False)
            break
        except FolderBusy:
            time.sleep(0.2)
    else:
        return {"run": run.name, "outcome": "busy"}
    try:
        status = run_status(run, check_lock=False)
        outcome = "already trained"
        snapshot = committed_snapshot(run)
        if status.state == "not started" and snapshot is not None:
            state = unpack(snapshot, run.folder)
            log(f"{run.name}: continuing from the snapshot in {snapshot} (episode "
                f"{state.finished}; its replay buffer refills first)")
        if status.state != "finished":
            args = run.train_args()
            log(f"{run.name}: python -m herdrl {' '.join(args)}")
            tee = _Tee(sys.stderr)
            with contextlib.redirect_stderr(tee):
                code = herdrl_main(args)
            sys.stdout.flush()
            if code != 0:
                why = next((line for line in reversed(tee.lines) if line.startswith("herdrl:")),
                           f"exit status {code}")
                raise RuntimeError(f"{run.name}: training failed: {why}")
            outcome = "trained"
        computed = evaluate_run(run, evaluation, log, threads=eval_threads)
    finally:
        if fd is not None:
            os.close(fd)
    return {"run": run.name, "outcome": outcome, "evaluations_computed": computed}


class _Tee:
    """A stderr that also keeps the lines written to it (the trainer's one-line errors)."""

    def __init__(self, stream):
        self.stream, self.lines, self._part = stream, [], ""

    def write(self, text: str) -> int:
        self._part += text
        *done, self._part = self._part.split("\n")
        self.lines = (self.lines + [d.strip() for d in done])[-20:]
        return self.stream.write(text)

    def flush(self) -> None:
        self.stream.flush()


try:  # submitit requeues a Checkpointable job that times out or is preempted on SLURM
    from submitit.helpers import Checkpointable as _JobBase
except ImportError:  # pragma: no cover - submitit is in environment.lock
    _JobBase = object


class RunJob(_JobBase):
    """The submitit job of one run: `execute` (requeued on SLURM after a timeout or a
    preemption; the requeued job resumes the run from last.pt)."""

    def __call__(self, run: Run, evaluation: Evaluation, eval_threads: int = 1) -> dict:
        return execute(run, evaluation, log=lambda text: print(text, flush=True),
                       eval_threads=eval_threads)


# -- executors ------------------------------------------------------------------------------

@dataclass(frozen=True)
class Slurm:
    """SLURM settings (sbatch parameters, submitit's names)."""

    partition: str | None = None
    time_min: int = 24 * 60
    cpus: int = 2  # the trainer and its validation process
    mem_gb: float = 8.0
    setup: tuple[str, ...] = ()  # shell lines run before the job (module load ..., source ...)
    extra: tuple[tuple[str, str], ...] = ()  # any other sbatch option (account, qos, ...)
    max_requeues: int = 30  # time-outs / preemptions one job may be requeued after

    def parameters(self, workers: int) -> dict:
        params = {"time": int(self.time_min), "cpus_per_task": int(self.cpus),
                  "mem": f"{self.mem_gb:g}GB", "array_parallelism": int(workers),
                  "job_name": "herdrl-campaign"}
        if self.partition:
            params["partition"] = self.partition
        if self.setup:
            params["setup"] = list(self.setup)
        if self.extra:
            params["additional_parameters"] = dict(self.extra)
        return params


def jobs_folder(plan: Plan, jobs_dir: Path | str | None = None) -> Path:
    """Where submitit keeps the jobs' pickles and logs (git-ignored results/ by default)."""
    return Path(jobs_dir) if jobs_dir else ROOT / "results" / "campaign" / plan.path.stem


def sbatch_preview(folder: Path, slurm: Slurm, workers: int, count: int) -> str:
    """The sbatch script submitit would submit for an array of `count` runs."""
    from submitit.slurm.slurm import _make_sbatch_string

    command = " ".join([sys.executable, "-u -m submitit.core._submit",
                        str(Path(folder) / "%j")])
    return _make_sbatch_string(command=command, folder=str(Path(folder) / "%j"),
                               map_count=count if count > 1 else None,
                               **slurm.parameters(workers))


def make_executor(cluster: str, folder: Path, workers: int, slurm: Slurm | None = None):
    """submitit.AutoExecutor for `cluster` ("auto": SLURM where srun exists, else local)."""
    import submitit

    slurm = slurm or Slurm()
    try:
        executor = submitit.AutoExecutor(folder=Path(folder) / "%j",
                                         cluster=None if cluster == "auto" else cluster,
                                         slurm_max_num_timeout=slurm.max_requeues)
    except RuntimeError as err:  # e.g. --cluster slurm without srun
        raise ValueError(f"argument --cluster: {err}") from None
    if executor.cluster == "slurm":
        executor.update_parameters(**{f"slurm_{k}": v
                                      for k, v in slurm.parameters(workers).items()})
    elif executor.cluster == "local":
        executor.update_parameters(timeout_min=LOCAL_TIMEOUT_MIN)
    return executor


# -- the campaign ---------------------------------------------------------------------------

def _duration(seconds: float) -> str:
    seconds = round(seconds)
    if seconds < 60:
        return f"{seconds}s"
    minutes, s = divmod(seconds, 60)
    if minutes < 60:
        return f"{minutes}m{s:02d}s"
    hours, m = divmod(minutes, 60)
    if hours < 48:
        return f"{hours}h{m:02d}m"
    days, h = divmod(hours, 24)
    return f"{days}d{h:02d}h"


def _running_text(run: Run) -> str:
    status = run_status(run, check_lock=False)
    if status.state == "finished":
        return f"{run.name}: evaluating"
    if status.state == "not started" or not status.episode:
        return f"{run.name}: starting"
    eta = status.eta_s()
    return (f"{run.name}: episode {status.episode}/{status.total}"
            + (f", ETA {_duration(eta)}" if eta is not None else ""))


def describe(plan: Plan, evaluation: Evaluation) -> tuple[list[str], list[Run]]:
    """One line per run (its folder and where it stands; finished runs: what is evaluated),
    and the runs left to train or evaluate."""
    lines, todo = [], []
    for run in plan.runs:
        status = run_status(run)
        text = status.describe()
        missing = 0
        if status.state == "finished" and evaluation.enabled:
            missing = len(missing_evaluations(run, evaluation))
            total = len(evaluation.targets(run))
            text += (", evaluated" if not missing else
                     f", {missing} of {total} evaluations to run")
        if status.state != "finished" or missing:
            todo.append(run)
        if status.locked:
            text += " [running now]"
        if status.state == "not started" and committed_snapshot(run) is not None:
            text += " (continues a snapshot in data/in_progress)"
        rel = run.folder.resolve()
        try:
            rel = rel.relative_to(Path.cwd().resolve())
        except ValueError:
            pass
        lines.append(f"{run.name:<38} {text:<44} {rel}")
    return lines, todo


def _best_validation(folder: Path) -> tuple[int | None, float | None]:
    """(episode, validation average return) of the checkpoint best.pt holds (val_log.csv)."""
    try:
        with (folder / "val_log.csv").open(newline="") as fh:
            best = [r for r in csv.DictReader(fh) if r.get("best") == "1"]
    except (OSError, csv.Error):
        return None, None
    if not best:
        return None, None
    return int(float(best[-1]["episode"])), float(best[-1]["average_return"])


def _machines(folder: Path) -> str:
    """The machines that trained the run in `folder` (config.json: the start, then each
    resume), in order, repeats of the one before left out; "–" before the run started."""
    try:
        info = json.loads((folder / "config.json").read_text())
    except (OSError, ValueError):
        return "–"
    records = [info.get("machine")] + [r.get("machine") for r in info.get("resumed", [])]
    labels: list[str] = []
    for record in records:
        label = machine_label(record)
        if not labels or labels[-1] != label:
            labels.append(label)
    return " → ".join(labels)


def runs_table(plan: Plan) -> str:
    """Markdown: every run of the plan with where it stands, its training wall time (from
    train_log.csv: this process's and every resumed one's) and its best validation; totals
    below. What `python -m herdrl campaign PLAN --table FILE` writes."""
    lines = ["| run | profile | state | episodes | training wall time | s / 1000 episodes "
             "| best validation (episode: average return) | machine |",
             "|---|---|---|---:|---:|---:|---|---|"]
    finished, wall_total = 0, 0.0
    for run in plan.runs:
        status = run_status(run, check_lock=False)
        wall = status.wall_s
        if status.state == "finished":
            finished += 1
            wall_total += wall or 0.0
        episode, ret = _best_validation(run.folder)
        rate = status.seconds_per_episode
        lines.append(
            f"| {run.scenario} {run.method} seed {run.seed} | {run.profile} | {status.state} "
            f"| {status.episode} / {status.total} "
            f"| {_duration(wall) if wall else '–'} | {f'{1000 * rate:.0f}' if rate else '–'} "
            f"| {f'{episode}: {ret:.4f}' if episode is not None else '–'} "
            f"| {_machines(run.folder)} |")
    lines += ["", f"{finished} of {len(plan.runs)} runs finished; their training took "
              f"{_duration(wall_total) if wall_total else '0s'} of wall time in all. Wall times "
              "are measured on the machine that trained the run, often with a second run or "
              "other work beside it; a resumed run adds up its processes, and its machine cell "
              "lists the machine of each process in turn (\"not recorded\": trained before "
              "config.json recorded machines)."]
    return "\n".join(lines) + "\n"


def wall_time_grid(plan: Plan) -> str:
    """Markdown: one row per (scenario, method, profile) of the plan, one column per seed, each
    cell the training wall time of a finished run (else "partial k / n" or "–" not started),
    then the mean over the finished seeds. The README's table (`--readme`)."""
    seeds = sorted({run.seed for run in plan.runs})
    rows: dict[tuple[str, str, str], dict[int, str]] = {}
    walls: dict[tuple[str, str, str], list[float]] = {}
    for run in plan.runs:
        key = (run.scenario, run.method, run.profile)
        status = run_status(run, check_lock=False)
        if status.state == "finished" and status.wall_s:
            cell = _duration(status.wall_s)
            walls.setdefault(key, []).append(status.wall_s)
        elif status.state == "finished":
            cell = "finished"
        elif status.episode:
            cell = f"partial {status.episode} / {status.total}"
        else:
            cell = "–"
        rows.setdefault(key, {})[run.seed] = cell
    lines = ["| scenario | method | profile | " + " | ".join(f"seed {s}" for s in seeds)
             + " | mean of finished |",
             "|---|---|---|" + "---:|" * (len(seeds) + 1)]
    for key, cells in rows.items():
        done = walls.get(key, [])
        mean = _duration(sum(done) / len(done)) if done else "–"
        lines.append(f"| {key[0]} | {key[1]} | {key[2]} | "
                     + " | ".join(cells.get(s, "") for s in seeds) + f" | {mean} |")
    return "\n".join(lines) + "\n"


BLOCK_MARK = "<!-- {name}:{end} -->"


def replace_block(text: str, name: str, content: str) -> str:
    """`text` with what lies between its `<!-- name:begin -->` and `<!-- name:end -->` lines
    replaced by `content` (a ValueError unless each marker is there exactly once, in order)."""
    begin, end = (BLOCK_MARK.format(name=name, end=e) for e in ("begin", "end"))
    lines = text.splitlines(keepends=True)
    starts = [i for i, line in enumerate(lines) if line.strip() == begin]
    stops = [i for i, line in enumerate(lines) if line.strip() == end]
    if len(starts) != 1 or len(stops) != 1 or stops[0] < starts[0]:
        raise ValueError(f"expected one line {begin!r} and, after it, one line {end!r}; found "
                         f"{len(starts)} and {len(stops)}")
    body = content if content.endswith("\n") or not content else content + "\n"
    return "".join(lines[:starts[0] + 1]) + body + "".join(lines[stops[0]:])


README_BLOCK = "campaign-wall-times"


def _needs_work(run: Run, evaluation: Evaluation) -> bool:
    if run_status(run, check_lock=False).state != "finished":
        return True
    return bool(evaluation.enabled and missing_evaluations(run, evaluation))


SUBMITTED = "submitted.json"  # SLURM: run folder -> job id, to find queued jobs again
SLURM_ACTIVE = ("PENDING", "RUNNING", "REQUEUED", "CONFIGURING", "COMPLETING", "SUSPENDED",
                "RESIZING", "REQUEUE_HOLD", "REQUEUE_FED")


def _read_submitted(folder: Path) -> dict[str, str]:
    try:
        return dict(json.loads((Path(folder) / SUBMITTED).read_text()))
    except (OSError, ValueError, TypeError):
        return {}


def _record_submitted(folder: Path, jobs: dict[Run, object]) -> None:
    from herdrl.util.atomic import atomic_write_text

    known = _read_submitted(folder)
    known.update({str(run.folder): str(job.job_id) for run, job in jobs.items()})
    atomic_write_text(Path(folder) / SUBMITTED, json.dumps(known, indent=1) + "\n")


def _slurm_job_still_there(folder: Path, run: Run):
    """The SLURM job this campaign's job folder submitted for `run`, if it is still queued or
    running (a rerun of the campaign watches it instead of submitting the run again)."""
    job_id = _read_submitted(folder).get(str(run.folder))
    if not job_id:
        return None
    import submitit

    job = submitit.SlurmJob(folder=Path(folder) / "%j", job_id=job_id)
    try:
        state = job.state
    except Exception:  # noqa: BLE001 - sacct unreachable: submit again (the lock guards)
        return None
    return job if str(state).split()[0] in SLURM_ACTIVE else None


def run_campaign(plan: Plan, *, workers: int = 2, cluster: str = "auto",
                 slurm: Slurm | None = None, jobs_dir: Path | str | None = None,
                 evaluate: bool = True, poll_s: float = 10.0, wait: bool = True,
                 out=None) -> int:
    """Train and evaluate every run of `plan` that is not done: at most `workers` jobs at a
    time. Returns 0 when every run is done, 1 if a job failed (the others go on).
    wait=False (SLURM only): submit the job array and return; a later call finds the jobs
    still queued or running (`submitted.json` in the job folder) and does not resubmit them."""
    out = out or sys.stdout

    def say(text: str) -> None:
        out.write(f"[{time.strftime('%H:%M:%S')}] {text}\n")
        out.flush()

    evaluation = plan.evaluation if evaluate else Evaluation(enabled=False)
    folder = jobs_folder(plan, jobs_dir)
    for name, value in (("OMP_NUM_THREADS", "1"), ("OMP_WAIT_POLICY", "PASSIVE")):
        os.environ.setdefault(name, value)  # the jobs inherit it (sbatch exports it too)
    todo = [r for r in plan.runs if _needs_work(r, evaluation)]
    done = len(plan.runs) - len(todo)
    say(f"{plan.path}: {len(plan.runs)} runs, {done} done, {len(todo)} to train or evaluate")
    if not todo:
        return 0
    executor = make_executor(cluster, folder, workers, slurm)
    if not wait and executor.cluster != "slurm":
        raise ValueError(f"argument --no-wait: only with SLURM (the {executor.cluster} "
                         "executor's jobs need the campaign running)")
    say(f"submitit {executor.cluster} executor, at most {workers} at a time; job logs in "
        f"{folder}")
    # a finished run's evaluation shares out its forward among the cores left to its job
    eval_threads = max(1, available_cores() // workers)
    slurm_cpus = int((slurm or Slurm()).cpus)
    queue, active, elsewhere, failed = deque(todo), {}, [], []
    if executor.cluster == "slurm":
        for run in list(queue):
            job = _slurm_job_still_there(folder, run)
            if job is not None:
                queue.remove(run)
                active[run] = job
                say(f"{run.name}: job {job.job_id} is still queued or running; watching it")
    last_line = None
    previous = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)

    def on_term(signum, frame):
        raise KeyboardInterrupt("SIGTERM")

    signal.signal(signal.SIGTERM, on_term)
    # Before any job starts (they inherit it): SIGINT must raise KeyboardInterrupt here and in
    # the jobs. A process started in the background by a non-interactive shell (`nohup python
    # -m herdrl campaign ... &` in a script) has SIGINT ignored, and exec keeps it ignored:
    # then neither `kill -INT` nor submitit's cancel (a SIGINT to a job's controller) stops
    # anything.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        while queue or active or elsewhere:
            if executor.cluster == "slurm" and queue:
                batch = list(queue)
                queue.clear()
                with executor.batch():
                    jobs = [executor.submit(RunJob(), r, evaluation, slurm_cpus)
                            for r in batch]
                for run, job in zip(batch, jobs):
                    active[run] = job
                    say(f"submitted {run.name}: job {job.job_id}")
                _record_submitted(folder, dict(zip(batch, jobs)))
            if not wait:
                say(f"{len(active)} SLURM jobs queued or running; run the campaign again to "
                    "watch them (or with --dry-run to see where the runs stand)")
                return 0
            while executor.cluster != "slurm" and queue and \
                    len(active) + len(elsewhere) < workers:
                run = queue.popleft()
                if folder_locked(run.folder):  # another process (campaign) works on it
                    elsewhere.append(run)
                    say(f"{run.name}: held by another process; waiting for it")
                    continue
                where = run_status(run, check_lock=False).describe()
                job = active[run] = _submit(executor, folder, run, evaluation, eval_threads)
                say(f"started {run.name} ({where}): job {job.job_id}, log {job.paths.stdout}")
            for run, job in list(active.items()):
                if not job.done():
                    continue
                del active[run]
                try:
                    result = job.result()
                except Exception as err:  # noqa: BLE001 - a failed job, reported; others go on
                    failed.append(run)
                    say(f"FAILED {run.name}: {_job_error(err)} (log {job.paths.stderr})")
                    continue
                if result.get("outcome") == "busy":
                    elsewhere.append(run)
                    say(f"{run.name}: held by another process; waiting for it")
                    continue
                done += 1
                say(f"done {run.name} ({result['outcome']}, "
                    f"{result.get('evaluations_computed', 0)} evaluations computed)")
            for run in list(elsewhere):
                if not folder_locked(run.folder):
                    elsewhere.remove(run)
                    if _needs_work(run, evaluation):
                        queue.appendleft(run)
                    else:
                        done += 1
                        say(f"done {run.name} (by another process)")
            running = [r for r, job in active.items() if _running(job)] + elsewhere
            line = (f"{done} done, {len(running)} running, "
                    f"{len(plan.runs) - done - len(running) - len(failed)} left"
                    + (f", {len(failed)} failed" if failed else "")
                    + "".join(f" | {_running_text(r)}" for r in running))
            if line != last_line:
                say(line)
                last_line = line
            if queue or active or elsewhere:
                time.sleep(poll_s)
    except KeyboardInterrupt:
        if executor.cluster == "local":
            # Ctrl-C reached the jobs too (one process group): give them a moment to end on
            # their own, then stop the others (a SIGTERM or a kill -INT of this process only)
            try:
                deadline = time.monotonic() + 5
                while time.monotonic() < deadline and \
                        not all(job.done() for job in active.values()):
                    time.sleep(0.1)
            except KeyboardInterrupt:
                pass
            left = _stop_local_jobs(list(active.values()))
            where = ("the running jobs were stopped" if not left else
                     "these jobs did not stop, kill them: " + ", ".join(
                         f"job {job.job_id} (kill -9 {' '.join(map(str, pids))})"
                         for job, pids in left))
        elif executor.cluster == "slurm":
            where = "the SLURM jobs go on (scancel them to stop)"
        else:
            where = "the run was stopped"
        raise KeyboardInterrupt(f"{where}; run the campaign again to resume from last.pt")
    finally:
        signal.signal(signal.SIGTERM, previous[0])
        signal.signal(signal.SIGINT, previous[1])
    say(f"campaign finished: {done} of {len(plan.runs)} runs done"
        + (f", {len(failed)} failed: {', '.join(r.name for r in failed)}" if failed else ""))
    return 1 if failed else 0


def _job_error(err: Exception) -> str:
    """The exception line of a failed job's traceback (submitit's FailedJobError wraps it)."""
    text = str(err).split("You can check full logs", 1)[0]
    lines = [line.strip() for line in text.splitlines()
             if line.strip() and not set(line.strip()) <= {"-"}]
    return lines[-1] if lines else type(err).__name__


class _StderrInto:
    """fd 2 into a log file for a moment: the processes started meanwhile (submitit's local
    job controllers, which print a traceback when Ctrl-C reaches them) inherit it; this
    process's stderr is back afterwards."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def __enter__(self):
        sys.stderr.flush()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.saved = os.dup(2)
        with self.path.open("ab") as fh:
            os.dup2(fh.fileno(), 2)
        return self

    def __exit__(self, *exc):
        os.dup2(self.saved, 2)
        os.close(self.saved)
        return False


def _process_tree(pid: int) -> list[int]:
    """pid and its descendants (Linux /proc; just [pid] elsewhere)."""
    tree, todo = [], [pid]
    while todo:
        p = todo.pop()
        tree.append(p)
        with contextlib.suppress(OSError, ValueError):
            for task in Path(f"/proc/{p}/task").iterdir():
                todo += [int(c) for c in (task / "children").read_text().split()]
    return tree


def _stop_local_jobs(jobs: list, grace_s: float = 10.0) -> list[tuple[object, list[int]]]:
    """Stop the local executor's running jobs: submitit's cancel (SIGINT to each job's
    controller, which forwards it to the training and then kills it), then SIGKILL to the
    process tree of any job still running after grace_s. Returns (job, pids) of the jobs that
    are still running after that (none, normally)."""
    running = [job for job in jobs if not job.done()]
    for job in running:
        job.cancel(check=False)
    deadline = time.monotonic() + grace_s
    while time.monotonic() < deadline and not all(job.done() for job in running):
        time.sleep(0.1)
    left = []
    for job in (j for j in running if not j.done()):
        pids = _process_tree(int(job.job_id))
        for pid in reversed(pids):  # the training first, its controller last
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
        time.sleep(0.5)
        if not job.done():
            left.append((job, pids))
    return left


def _submit(executor, folder: Path, run: Run, evaluation: Evaluation, eval_threads: int = 1):
    if executor.cluster != "local":
        return executor.submit(RunJob(), run, evaluation, eval_threads)
    with _StderrInto(Path(folder) / "controllers.log"):
        return executor.submit(RunJob(), run, evaluation, eval_threads)


def _running(job) -> bool:
    """A submitted job that has started (a SLURM one may still wait in the queue)."""
    try:
        return job.state not in ("PENDING", "REQUEUED", "CONFIGURING")
    except Exception:  # noqa: BLE001 - sacct unreachable: count it as running
        return True


def campaign_cli(args) -> int:
    """`python -m herdrl campaign PLAN ...` (see herdrl/cli.py for the flags)."""
    from herdrl.evaluation.results_cache import LegacyCache

    try:
        return _campaign_cli(args)
    except LegacyCache as err:  # before any job: one error line
        raise ValueError(str(err)) from None


def _campaign_cli(args) -> int:
    if args.readme is not None and args.table is None:
        raise ValueError("--readme FILE goes with --table FILE (it writes the README's table "
                         "of wall times beside the runs table)")
    plan = read_plan(args.plan)
    evaluation = plan.evaluation if not args.no_eval else Evaluation(enabled=False)
    slurm = Slurm(partition=args.slurm_partition, time_min=args.slurm_time,
                  cpus=args.slurm_cpus, mem_gb=args.slurm_mem_gb,
                  setup=tuple(args.slurm_setup),
                  extra=tuple(_key_value(kv) for kv in args.slurm_param))
    if args.evaluate_only:
        return evaluate_finished(plan, evaluation)
    if args.table is not None:
        from herdrl.util.atomic import atomic_write_text

        readme = None
        if args.readme is not None:  # checked before anything is written
            path = Path(args.readme)
            readme = path, replace_block(path.read_text(), README_BLOCK, wall_time_grid(plan))
        atomic_write_text(args.table, f"### Runs of {Path(plan.path).as_posix()}\n\n"
                          + runs_table(plan))
        print(f"wrote {args.table}")
        if readme is not None:
            atomic_write_text(*readme)
            print(f"wrote the {README_BLOCK} block of {readme[0]}")
        return 0
    if args.dry_run:
        lines, todo = describe(plan, evaluation)
        print(f"{plan.path}: {len(plan.runs)} runs (dry run: nothing is submitted)")
        for line in lines:
            print("  " + line)
        print(f"{len(todo)} runs to train or evaluate, at most {args.workers} at a time")
        if args.cluster == "slurm":
            print("sbatch script of the job array:")
            print(sbatch_preview(jobs_folder(plan, args.jobs_dir), slurm, args.workers,
                                 len(todo)))
        return 0
    return run_campaign(plan, workers=args.workers, cluster=args.cluster, slurm=slurm,
                        jobs_dir=args.jobs_dir, evaluate=not args.no_eval, poll_s=args.poll,
                        wait=not args.no_wait)


def _key_value(text: str) -> tuple[str, str]:
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise ValueError(f"argument --slurm-param: expected KEY=VALUE, got {text!r}")
    return key.strip(), value.strip()
