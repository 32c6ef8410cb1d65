"""Atomic file writes: a reader, or a run killed at any moment, sees the old file or the new one.

Every file a herdrl command produces goes through here: `atomic_write` (a callback writes the
bytes) or `atomic_path` (a library writes a file by name, e.g. rerun's .rrd). The new content
goes to a temp file `.NAME.XXXXXXXX.tmp` beside the target, is fsynced, and is renamed over the
target only once complete; on any exception (KeyboardInterrupt included) the temp file is
removed and the previous file, if any, is untouched.
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import BinaryIO

# mkstemp adds 8 random characters and our ".tmp": keep the temp name within NAME_MAX (255)
_PREFIX_CHARS = 200


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _temp_beside(path: Path) -> tuple[int, str]:
    path.parent.mkdir(parents=True, exist_ok=True)
    return tempfile.mkstemp(prefix=f".{path.name[:_PREFIX_CHARS]}.", suffix=".tmp",
                            dir=path.parent)


def _publish(tmp: str, path: Path) -> None:
    os.chmod(tmp, 0o666 & ~_umask())  # the usual permissions (mkstemp makes 0600)
    os.replace(tmp, path)


def _discard(tmp: str) -> None:
    with contextlib.suppress(OSError):
        os.unlink(tmp)


def atomic_write(path: Path | str, write: Callable[[BinaryIO], object]) -> Path:
    """Write through `write(binary file)` into a temp file beside `path`, fsync it, give it the
    usual permissions (0666 minus the umask; mkstemp makes 0600), then rename it over `path`."""
    path = Path(path)
    fd, tmp = _temp_beside(path)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        _publish(tmp, path)
    except BaseException:
        _discard(tmp)
        raise
    return path


def atomic_write_text(path: Path | str, text: str) -> Path:
    """`atomic_write` of a UTF-8 text."""
    data = text.encode()
    return atomic_write(path, lambda fh: fh.write(data))


@contextlib.contextmanager
def atomic_path(path: Path | str) -> Iterator[Path]:
    """A temp path beside `path` for a writer that wants a file name; when the block ends
    normally the file is fsynced and renamed over `path`, else it is removed."""
    path = Path(path)
    fd, tmp = _temp_beside(path)
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        _publish(tmp, path)
    except BaseException:
        _discard(tmp)
        raise
