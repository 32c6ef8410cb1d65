"""Run a policy on fixed cases with many environments at once; write per-case results.

A policy is any object with `name`, `needs_lookahead`, `reset(env_ids)` and
`act(state: JointState, lookahead: Lookahead | None) -> actions` (integer ids (E,) or
velocities (E, 2)). Policies never call the environment.
"""
from __future__ import annotations

import csv
import functools
import io
import json
import subprocess
from dataclasses import asdict
from pathlib import Path
from typing import Protocol

import numpy as np
from tqdm import tqdm

from herdrl import __version__
from herdrl.atomic import atomic_write_text
from herdrl.config import EnvConfig, Scenario
from herdrl.env import JointState, Lookahead, VecCrowdEnv
from herdrl.metrics import EpisodeRecord, EpisodeRecorder, summarize
from herdrl.scenarios import case_seed


class Policy(Protocol):
    name: str
    needs_lookahead: bool

    def reset(self, env_ids) -> None: ...

    def act(self, state: JointState, lookahead: Lookahead | None) -> np.ndarray: ...


def run_episodes(policy: Policy, scenario: Scenario | str, case_ids, *, phase: str = "test",
                 num_envs: int = 64, config: EnvConfig | None = None,
                 orca_backend: str = "numba", progress: bool = True) -> list[EpisodeRecord]:
    """Run one episode per case id; returns records in case-id order."""
    cfg = config or EnvConfig()
    case_ids = [int(c) for c in case_ids]
    if not case_ids:
        raise ValueError("run_episodes needs at least one case")
    if len(set(case_ids)) != len(case_ids):
        raise ValueError("case ids must be unique")
    seeds = [case_seed(phase, c) for c in case_ids]  # validates the range up front
    num_envs = max(1, min(int(num_envs), len(case_ids)))
    env = VecCrowdEnv(num_envs, scenario, cfg, orca_backend=orca_backend)
    recorder = EpisodeRecorder(num_envs, cfg, test_phase=(phase == "test"))
    first = np.arange(num_envs)
    env.reset(seeds=seeds[:num_envs])
    recorder.start(first, case_ids[:num_envs], seeds[:num_envs], env.pos[:, 0], env.theta)
    policy.reset(first)
    pending = list(range(num_envs, len(case_ids)))[::-1]
    records: list[EpisodeRecord] = []
    bar = tqdm(total=len(case_ids), desc=f"{policy.name} {env.scenario}", unit="case",
               disable=not progress, leave=False)
    while len(records) < len(case_ids):
        lookahead = env.lookahead() if policy.needs_lookahead else None
        actions = policy.act(env.observe(), lookahead)
        result = env.step(actions)
        finished = recorder.record(result)
        bar.update(len(finished))
        for e, rec in finished:
            records.append(rec)
            if pending:
                k = pending.pop()
                env.reset(seeds=[seeds[k]], env_ids=[e])
                recorder.start([e], [case_ids[k]], [seeds[k]], env.pos[:, 0], env.theta)
                policy.reset([e])
    bar.close()
    order = {c: i for i, c in enumerate(case_ids)}
    return sorted(records, key=lambda r: order[r.case])


@functools.lru_cache(maxsize=1)
def git_revision() -> str:
    """Commit hash of the herdrl checkout (+ '-dirty' with uncommitted changes), or 'unknown'.

    Read once per process (call it early: result files then name the code that was loaded,
    even if the checkout changes while a long evaluation runs)."""
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True,
                             text=True, check=True).stdout.strip()
        # result files under data/ do not make the code dirty (they are what runs write)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--",
                                ":/", ":(exclude,top)data"],
                               cwd=here, capture_output=True, text=True, check=True).stdout
        return rev + ("-dirty" if dirty.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def package_versions() -> dict:
    import numba

    versions = {"herdrl": __version__, "numpy": np.__version__, "numba": numba.__version__}
    try:
        from importlib.metadata import version

        import pyrvo  # noqa: F401

        versions["pyrvo"] = version("pyrvo")
    except ImportError:
        pass
    return versions


def write_results(records: list[EpisodeRecord], path: Path | str, metadata: dict,
                  config: EnvConfig | None = None) -> dict:
    """Write `path` (one CSV row per case) and `path` with suffix .json (metadata, the full
    config, git hash, package versions and the summary), each atomically (herdrl.atomic), the
    CSV first. Paths in `metadata` are recorded without the machine's part (herdrl.paths.scrub:
    relative to the project, or from a known folder such as authors_release/ on). Returns the
    summary."""
    path = Path(path)
    if path.suffix.lower() == ".json":
        raise ValueError(f"{path}: the per-case results path must not end in .json (the .json "
                         "with config and summary is written beside it)")
    cfg = config or EnvConfig()
    summary = summarize(records, cfg)
    rows = io.StringIO(newline="")
    writer = csv.DictWriter(rows, fieldnames=EpisodeRecord.columns())
    writer.writeheader()
    for rec in records:
        writer.writerow(rec.as_row())
    from herdrl.paths import scrub

    meta = scrub(dict(metadata))
    meta.update(config=asdict(cfg), git=git_revision(), versions=package_versions(),
                summary=summary, results_csv=path.name)
    text = json.dumps(meta, indent=2, default=float) + "\n"
    atomic_write_text(path, rows.getvalue())
    atomic_write_text(path.with_suffix(".json"), text)
    return summary


def format_summary(summary: dict) -> str:
    """The paper's columns first (SR, CR, TO, nav time, danger frequency, min dist), then ours."""
    head = [("SR", "success_rate", "{:.3f}"), ("CR", "collision_rate", "{:.3f}"),
            ("TO", "timeout_rate", "{:.3f}"), ("time", "nav_time", "{:.3f}"),
            ("danger", "danger_frequency", "{:.3f}"), ("min dist", "min_dist_in_danger", "{:.3f}"),
            ("avg return", "average_return", "{:.4f}"), ("reward", "total_reward", "{:.2f}")]
    extra = [("path", "path_length_success", "{:.2f}"),
             ("heading", "heading_change_success", "{:.2f}"),
             ("|acc|", "mean_abs_accel", "{:.3f}"), ("|jerk|", "mean_abs_jerk", "{:.2f}"),
             ("min sep", "min_separation", "{:.3f}"),
             ("min other", "min_other_robot_dist", "{:.3f}")]
    lines = []
    for row in (head, extra):
        names = " | ".join(f"{n:>10}" for n, _, _ in row)
        vals = " | ".join(f"{fmt.format(summary[k]):>10}" for _, k, fmt in row)
        lines += [names, vals]
    return f"{summary['episodes']} episodes\n" + "\n".join(lines)
