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


def write_texts_if_changed(files: dict) -> bool:
    """Write each {path: text} atomically, in order, unless every file already holds exactly
    its text (then nothing is touched, so timestamps and git stay quiet). True if written."""
    files = {Path(path): text for path, text in files.items()}
    if all(path.is_file() and path.read_text() == text for path, text in files.items()):
        return False
    for path, text in files.items():
        atomic_write_text(path, text)
    return True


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


class FolderBusy(RuntimeError):
    """Another process holds the folder's lock (folder_lock with blocking=False)."""


def lock_folder(path: Path | str, *, blocking: bool = True) -> int | None:
    """An exclusive flock on the folder itself (no lock file is left behind): the open file
    descriptor holding it, None where the file system cannot lock folders (some network
    mounts: the caller goes on unlocked). A child process that inherits the descriptor
    (subprocess pass_fds) keeps the lock while it lives; it ends when every copy is closed,
    a killed process's included. Raises FolderBusy if blocking=False and another holds it."""
    import errno
    import fcntl

    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
    except OSError as err:
        os.close(fd)
        if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
            raise FolderBusy(f"{path} is locked by another process") from None
        return None  # ENOLCK / EBADF (NFS): folders cannot be locked there
    return fd


@contextlib.contextmanager
def folder_lock(path: Path | str, *, blocking: bool = True) -> Iterator[int | None]:
    """`lock_folder` for the duration of a block (the descriptor, or None where unlockable)."""
    fd = lock_folder(path, blocking=blocking)
    try:
        yield fd
    finally:
        if fd is not None:
            os.close(fd)


def folder_locked(path: Path | str) -> bool:
    """Whether another process holds `path`'s folder lock now (False for a missing folder)."""
    if not Path(path).is_dir():
        return False
    try:
        with folder_lock(path, blocking=False):
            return False
    except FolderBusy:
        return True
