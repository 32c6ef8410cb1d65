"""Bring the evaluations of another checkout's results cache into this one.

A campaign run in another checkout (a second machine, a git worktree, a cluster's scratch
copy) evaluates its finished runs into that checkout's `data/results/cache/`. Copy the run
folders over first, then

    python -m herdrl merge-results ../other/data/results/cache [--dry-run]

adds every entry (per-case CSV and its JSON) this cache lacks and the index records that go
with them. Nothing is overwritten. The command stops before it changes anything when the two
caches disagree:
- an entry of the same key (checkpoint, scenario, profile, backend, setting, cases) has other
  per-case rows (another machine's floating point can do that: keep one, not both silently);
- an index record names another checkpoint for the same (method, variant, source, seed).
  A checkpoint file at the record's path here decides which one is right (the one whose
  content hash it has); without the file the conflict stands.
`--keep-existing` keeps this cache's side of each conflict and merges the rest.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from herdrl.evaluation import results_cache as rc
from herdrl.policies import registry
from herdrl.util.atomic import atomic_write, folder_lock
from herdrl.util.paths import portable_path


class MergeConflict(ValueError):
    """The two caches disagree (see the module's docstring); nothing was changed."""


@dataclass
class MergeReport:
    copied: list[str] = field(default_factory=list)  # entry stems added here
    same: list[str] = field(default_factory=list)  # already here with the same rows
    conflicts: list[str] = field(default_factory=list)  # kept here (with keep_existing)
    checkpoints: list[str] = field(default_factory=list)  # index records added or replaced

    def lines(self) -> list[str]:
        out = [f"{len(self.copied)} entries copied, {len(self.same)} already here, "
               f"{len(self.conflicts)} conflicts kept as they were here, "
               f"{len(self.checkpoints)} checkpoint records added or replaced"]
        out += [f"  copied {stem}" for stem in self.copied]
        out += [f"  kept {text}" for text in self.conflicts]
        out += [f"  indexed {text}" for text in self.checkpoints]
        return out


def _source_entries(source: Path) -> dict[str, Path]:
    """stem -> the JSON of each complete entry of `source` (JSON with a CSV beside it)."""
    found = {}
    for path in sorted(source.glob("*.json")):
        if path.name == rc.INDEX_NAME or not path.with_suffix(".csv").is_file():
            continue
        try:
            key = rc.CacheKey(**json.loads(path.read_text())["cache_key"])
        except (ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"{portable_path(path)} is not a results-cache entry "
                             f"({type(exc).__name__}: {exc})") from exc
        if key.stem != path.stem:
            raise ValueError(f"{portable_path(path)}: its cache_key names {key.stem}")
        found[path.stem] = path
    return found


def _here(recorded: str) -> Path:
    """Where a checkpoint an index records as `recorded` would be in this checkout (the
    registry's homes, which HERDRL_RUNS_DIR / HERDRL_AUTHORS_DIR move)."""
    for prefix, home in (("data/runs/", registry.runs_dir()),
                         ("data/checkpoints/authors/", registry.authors_dir())):
        if recorded.startswith(prefix):
            return home / recorded[len(prefix):]
    return rc.ROOT / recorded


def _file_decides(info_here: dict, info_there: dict) -> dict | None:
    """The record whose checkpoint is the file at the record's path in this project, if any."""
    for info in (info_here, info_there):
        path = _here(info["path"])
        if path.is_file() and rc.checkpoint_hash(path) == info["sha256_16"]:
            return info
    return None


def merge(source, into=None, *, keep_existing: bool = False,
          dry_run: bool = False) -> MergeReport:
    """Merge results cache `source` into `into` (default: this checkout's cache_dir())."""
    source = Path(source)
    into = Path(into) if into is not None else rc.cache_dir()
    if not (source / rc.INDEX_NAME).is_file():
        raise ValueError(f"{portable_path(source)} has no {rc.INDEX_NAME}: not a results cache")
    if source.resolve() == into.resolve():
        raise ValueError(f"{portable_path(source)} is the cache it would be merged into")
    into.mkdir(parents=True, exist_ok=True)
    rc._require_current([source, into])
    with folder_lock(into):
        return _merge_locked(source, into, keep_existing, dry_run)


def _merge_locked(source: Path, into: Path, keep_existing: bool, dry_run: bool) -> MergeReport:
    report, conflicts = MergeReport(), []
    theirs, ours = rc.read_index(source), rc.read_index(into)
    records = {}
    for ikey, info in sorted(theirs["checkpoints"].items()):
        here = ours["checkpoints"].get(ikey)
        if here is None or here["sha256_16"] == info["sha256_16"]:
            if here is None:
                records[ikey] = info
            continue
        winner = _file_decides(here, info)
        if winner is info:
            records[ikey] = info
        elif winner is None:
            conflicts.append(f"{ikey}: checkpoint {here['sha256_16']} here, "
                             f"{info['sha256_16']} there, and no file at {info['path']} "
                             "decides")
    entries = []
    for stem, path in _source_entries(source).items():
        target = into / path.name
        if not target.exists():
            entries.append((stem, path))
        elif target.with_suffix(".csv").read_bytes() == path.with_suffix(".csv").read_bytes():
            report.same.append(stem)
        else:
            conflicts.append(f"{stem}: other per-case rows here")
    if conflicts and not keep_existing:
        raise MergeConflict(
            f"{len(conflicts)} conflicts between {portable_path(source)} and "
            f"{portable_path(into)}; nothing was changed (--keep-existing keeps this "
            "cache's side): " + "; ".join(conflicts))
    report.conflicts = conflicts
    report.copied = [stem for stem, _ in entries]
    report.checkpoints = sorted(f"{k} -> {v['sha256_16']}" for k, v in records.items())
    if dry_run:
        return report
    for stem, path in entries:  # the CSV first: an entry is read only with both files
        for suffix in (".csv", ".json"):
            src = path.with_suffix(suffix)
            atomic_write(into / src.name, lambda fh, src=src: fh.write(src.read_bytes()))
        record = theirs["entries"].get(stem)  # else the key itself, as _register writes it
        ours["entries"][stem] = record or dict(json.loads(path.read_text())["cache_key"])
    ours["checkpoints"].update(records)
    if entries or records:
        ours["hash_scheme"] = rc.HASH_SCHEME
        rc._write_json_atomic(into / rc.INDEX_NAME, ours)
    return report


def merge_cli(args) -> int:
    report = merge(args.source, args.into, keep_existing=args.keep_existing,
                   dry_run=args.dry_run)
    for line in report.lines():
        print(line)
    if args.dry_run:
        print("(dry run: nothing was written)")
    return 0


__all__ = ["MergeConflict", "MergeReport", "merge", "merge_cli"]
