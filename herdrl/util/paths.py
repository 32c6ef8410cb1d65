"""Paths as committed files record them: relative to the project, never the machine's.

A result JSON, a checkpoint's meta or an executed notebook that names a file names it relative
to the repository root (`data/runs/5H/her-drl/seed0`) when it lies inside it. A file outside
the repository is named from a folder whose name identifies it: the authors' release
`/x/y/authors_release/multi/HeR_DRL/best_val.pth` becomes `authors_release/multi/HeR_DRL/
best_val.pth`; anything else keeps only its last part(s). `scrub` rewrites the absolute paths
inside a text or a JSON-like value the same way (for files written before this rule).
"""
from __future__ import annotations

import os
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
# folders that name what lies under them wherever they are: a path through one is recorded
# from there on (the first match counts)
ANCHORS = ("authors_release", "data/runs", "data/checkpoints", "data/results", "paper_figures",
           "notebooks")
# an absolute POSIX path inside a text: '/' + at least two components, not part of a URL or
# of a relative path (nothing path-like right before the slash)
ABSOLUTE = re.compile(r"(?<![\w.~:/\\+}-])/(?:[\w.+@-]+/)+[\w.+@-]*")


def _inside(path: Path, base: Path) -> str | None:
    try:
        rel = path.relative_to(base)
    except ValueError:
        return None
    return rel.as_posix() or "."


def _anchored(parts: tuple[str, ...]) -> str | None:
    for anchor in ANCHORS:
        head = tuple(anchor.split("/"))
        for i in range(len(parts) - len(head) + 1):
            if parts[i:i + len(head)] == head:
                return "/".join(parts[i:])
    return None


def portable_path(path, *, base=None, tail: int = 1, root=None) -> str:
    """`path` as a committed file records it: relative to the project root when inside it;
    else, when inside `base`, from base's own name on (base=/x/authors_release ->
    'authors_release/multi/...'); else from a known folder on (authors_release, data/runs,
    ...); else relative to the working directory when inside it; else its last `tail` parts.
    A relative path is returned as given (POSIX separators)."""
    path = Path(path)
    if not path.is_absolute():
        return path.as_posix()
    path = Path(os.path.normpath(path))
    root = Path(root) if root is not None else ROOT
    for candidate in (root, root.resolve()):
        rel = _inside(path, candidate)
        if rel is not None:
            return rel
    if base is not None:
        base = Path(os.path.normpath(Path(base).absolute()))
        rel = _inside(path, base)
        if rel is not None:
            return base.name if rel == "." else f"{base.name}/{rel}"
    anchored = _anchored(path.parts[1:])
    if anchored is not None:
        return anchored
    rel = _inside(path, Path.cwd())
    if rel is not None:
        return rel
    return "/".join(path.parts[1:][-max(1, tail):])


def absolute_paths(text: str) -> list[str]:
    """The absolute paths inside `text` (see ABSOLUTE)."""
    return ABSOLUTE.findall(text)


def scrub(value, *, root=None):
    """`value` (a str, or lists / dicts of them, as json.load gives) with every absolute path
    inside its strings rewritten by portable_path; other values unchanged."""
    if isinstance(value, str):
        return ABSOLUTE.sub(lambda m: _scrub_one(m.group(0), root), value)
    if isinstance(value, list):
        return [scrub(v, root=root) for v in value]
    if isinstance(value, tuple):
        return tuple(scrub(v, root=root) for v in value)
    if isinstance(value, dict):
        return {k: scrub(v, root=root) for k, v in value.items()}
    return value


def _scrub_one(text: str, root) -> str:
    trailing = "/" if text.endswith("/") and len(text) > 1 else ""
    return portable_path(text.rstrip("/") or "/", root=root) + trailing
