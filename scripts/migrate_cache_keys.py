"""Re-key the results cache by checkpoint content hash and drop machine paths from it.

    python scripts/migrate_cache_keys.py [--cache data/results/cache] [--root .] [--dry-run]

The cache used to be keyed by the sha256 of the checkpoint *file*, which changed whenever a
checkpoint was re-imported (its meta held the absolute path it was imported from). It is now
keyed by `herdrl.policies.checkpoints.content_hash` (weights + meta less `source`; index.json records
`hash_scheme`). For every checkpoint of the index this reads the file at its recorded path
(relative to --root; the authors' checkpoints are not committed: import them first with
`python -m herdrl import-authors ../shared/authors_release`), checks that its file hash is the
indexed one and computes its content hash; then it renames every entry `<old>_*.csv/.json` to
`<new>_*`, rewrites the hash inside the entry JSONs and index.json, replaces the absolute
paths in them with project-relative ones (herdrl.util.paths.scrub: `checkpoint_source`, the index's
`meta.source`) and marks the index. Nothing is changed unless every entry can be mapped.
Idempotent: a marked index is only scrubbed. The checkpoint files are left as they are;
`python scripts/scrub_paths.py` then rewrites their meta's source (their content hash, the
new key, does not change).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from herdrl.evaluation import results_cache as rc
from herdrl.policies.checkpoints import HASH_SCHEME
from herdrl.util.paths import scrub


class MigrationError(RuntimeError):
    pass


def plan(cache: Path, root: Path) -> dict[str, str]:
    """{old hash: new hash} of every checkpoint of the cache's index (already migrated ones
    map to themselves). Raises MigrationError naming every checkpoint that cannot be mapped."""
    index = rc.read_index(cache)
    migrated = index.get("hash_scheme") == HASH_SCHEME
    mapping, problems = {}, []
    for ikey, info in sorted(index["checkpoints"].items()):
        old = info["sha256_16"]
        if migrated:
            mapping[old] = old
            continue
        path = root / info["path"]
        if not path.is_file():
            problems.append(f"{ikey}: no checkpoint file at {info['path']} (under {root})")
            continue
        found = rc.file_hash(path)
        new = rc.checkpoint_hash(path)
        if found != old and new != old:
            problems.append(f"{ikey}: {info['path']} has file hash {found}, the index {old}: "
                            "the file changed since its results were cached")
            continue
        mapping[old] = new
    stray = sorted({p.name.split("_", 1)[0] for p in cache.glob("*_*.json")} - set(mapping)
                   - set(mapping.values()))
    for sha in stray:
        problems.append(f"entries {sha}_* belong to no checkpoint of the index")
    if problems:
        raise MigrationError("cannot migrate " + str(cache) + ":\n  " + "\n  ".join(problems))
    return mapping


def _rewrite(text: str, mapping: dict[str, str]) -> str:
    for old, new in mapping.items():
        text = text.replace(old, new)
    return scrub(text)


def migrate(cache, root=ROOT, dry_run: bool = False, log=print) -> dict[str, str]:
    """Migrate `cache` (see the module doc) under its folder lock; returns {old: new}."""
    from herdrl.util.atomic import folder_lock

    with folder_lock(cache):
        return _migrate(Path(cache), Path(root), dry_run, log)


def _migrate(cache: Path, root: Path, dry_run: bool, log) -> dict[str, str]:
    mapping = plan(cache, root)
    moved = 0
    for path in sorted(cache.glob("*_*.json")):
        sha, rest = path.name.split("_", 1)
        new = mapping[sha]
        text = path.read_text()
        new_text = _rewrite(text, {sha: new})
        target = cache / f"{new}_{rest}"
        csv_old, csv_new = path.with_suffix(".csv"), target.with_suffix(".csv")
        if target == path and new_text == text:
            continue
        moved += 1
        if dry_run:
            continue
        if csv_old.is_file() and csv_old != csv_new:
            csv_old.replace(csv_new)
        tmp = target.with_name(f".{target.name}.tmp")
        tmp.write_text(new_text)
        tmp.replace(target)
        if target != path:
            path.unlink()
    index = rc.read_index(cache)
    for info in index["checkpoints"].values():
        info["sha256_16"] = mapping[info["sha256_16"]]
        info["meta"] = scrub(info["meta"])
        info["path"] = scrub(info["path"])
    entries = {}
    for stem, entry in index["entries"].items():
        sha, rest = stem.split("_", 1)
        new = mapping.get(sha, sha)
        entry = scrub(dict(entry))
        if entry.get("checkpoint") == sha:
            entry["checkpoint"] = new
        entries[f"{new}_{rest}"] = entry
    index["entries"] = entries
    index["hash_scheme"] = HASH_SCHEME
    if not dry_run:
        rc._write_json_atomic(cache / rc.INDEX_NAME, index)
    changed = {o: n for o, n in mapping.items() if o != n}
    log(f"{cache}: {len(changed)} checkpoint hash(es) changed, {moved} entr(y/ies) rewritten"
        + (" (dry run: nothing written)" if dry_run else ""))
    for old, new in sorted(changed.items()):
        log(f"  {old} -> {new}")
    return mapping


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cache", type=Path, default=rc.DEFAULT_CACHE_DIR)
    parser.add_argument("--root", type=Path, default=ROOT,
                        help="the folder the index's checkpoint paths are relative to")
    parser.add_argument("--dry-run", action="store_true")
    args = parser.parse_args(argv)
    try:
        migrate(args.cache, args.root, args.dry_run)
    except MigrationError as err:
        print(f"migrate_cache_keys: error: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
