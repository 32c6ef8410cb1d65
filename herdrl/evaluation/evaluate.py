"""Per-case result files of an evaluation (CSV + JSON with config, provenance and summary) and
the summary printed by `python -m herdrl evaluate`. The episodes come from the one episode loop,
`herdrl.sim.rollout.run_episodes`."""
from __future__ import annotations

import csv
import io
import json
from dataclasses import asdict
from pathlib import Path

from herdrl.sim.config import EnvConfig
from herdrl.sim.metrics import EpisodeRecord, summarize
from herdrl.util.atomic import atomic_write_text
from herdrl.util.paths import scrub
from herdrl.util.provenance import git_revision, package_versions


def write_results(records: list[EpisodeRecord], path: Path | str, metadata: dict,
                  config: EnvConfig | None = None) -> dict:
    """Write `path` (one CSV row per case) and `path` with suffix .json (metadata, the full
    config, git hash, package versions and the summary), each atomically (herdrl.util.atomic), the
    CSV first. Paths in `metadata` are recorded without the machine's part (herdrl.util.paths.scrub:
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
