"""Replace the machine's absolute paths in committed files by project-relative ones.

    python scripts/scrub_paths.py [--root .] [--dry-run] [FILE ...]

Text files (.json, .csv, .ipynb, .html; any other named file is read as text too): every
absolute path inside them is rewritten by herdrl.util.paths.scrub (inside the project: relative to
it; through a known folder such as authors_release/ or data/runs/: from there on), the rest of
the file byte for byte as it was.
Checkpoints (.pt): the meta's `source` is rewritten the same way and the file saved again
(atomically); its content hash, the results cache's key, does not change. Refused while the
results cache is still keyed by file hashes: run scripts/migrate_cache_keys.py first.
Without FILE: every git-tracked file of those kinds, plus the imported authors' checkpoints
(data/checkpoints/authors/, not committed). Prints what it changed and every absolute path it
could not map (exit 1 if any is left).
"""
from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from herdrl.util.paths import absolute_paths, scrub

TEXT_SUFFIXES = (".json", ".csv", ".ipynb", ".html")  # the default set (not README.md & co)


def tracked(root: Path) -> list[Path]:
    out = subprocess.run(["git", "ls-files", "-z"], cwd=root, capture_output=True, check=True)
    return [root / name for name in out.stdout.decode().split("\0") if name]


def default_files(root: Path) -> list[Path]:
    files = [p for p in tracked(root) if p.suffix in TEXT_SUFFIXES + (".pt",) and p.is_file()]
    authors = root / "data" / "checkpoints" / "authors"
    files += sorted(p for p in authors.rglob("*.pt") if p not in files)
    return files


def scrub_text_file(path: Path, root: Path, dry_run: bool) -> tuple[bool, list[str]]:
    text = path.read_text(encoding="utf-8")
    new = scrub(text, root=root)
    if new != text and not dry_run:
        tmp = path.with_name(f".{path.name}.scrub.tmp")
        tmp.write_text(new, encoding="utf-8")
        tmp.replace(path)
    return new != text, absolute_paths(new)


def scrub_checkpoint(path: Path, root: Path, dry_run: bool) -> tuple[bool, list[str]]:
    import torch

    from herdrl.policies.checkpoints import content_hash, read_checkpoint
    from herdrl.util.atomic import atomic_write

    payload = read_checkpoint(path)
    meta = payload["meta"]
    new_meta = scrub(meta, root=root)
    left = [p for v in new_meta.values() if isinstance(v, str) for p in absolute_paths(v)]
    if new_meta == meta:
        return False, left
    before = content_hash(payload)
    payload["meta"] = new_meta
    assert content_hash(payload) == before, "a scrubbed field is part of the content hash"
    if not dry_run:
        atomic_write(path, lambda fh: torch.save(payload, fh))
    return True, left


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="*", type=Path)
    parser.add_argument("--root", type=Path, default=ROOT,
                        help="the project root paths are made relative to (default: this one)")
    parser.add_argument("--dry-run", action="store_true")
    args = parser.parse_args(argv)
    root = args.root.resolve()
    files = [f if f.is_absolute() else Path.cwd() / f for f in args.files] \
        or default_files(root)
    if any(f.suffix == ".pt" for f in files):
        from herdrl.evaluation import results_cache as rc

        cache = root / "data" / "results" / "cache"
        if rc.legacy(cache):
            print(f"scrub_paths: error: {cache} is keyed by checkpoint file hashes; run "
                  "scripts/migrate_cache_keys.py first (rewriting a checkpoint's meta changes "
                  "its file hash)", file=sys.stderr)
            return 1
    changed, left = 0, []
    for path in files:
        try:
            rel = path.relative_to(root)
        except ValueError:
            rel = path
        if path.suffix == ".pt":
            did, remaining = scrub_checkpoint(path, root, args.dry_run)
        else:
            did, remaining = scrub_text_file(path, root, args.dry_run)
        if did:
            changed += 1
            print(("would rewrite " if args.dry_run else "rewrote ") + str(rel))
        left += [f"{rel}: {p}" for p in remaining]
    print(f"{changed} of {len(files)} files {'to rewrite' if args.dry_run else 'rewritten'}")
    if left:
        print("absolute paths left (no rule maps them):\n  " + "\n  ".join(left[:50]),
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
