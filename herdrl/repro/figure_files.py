"""Writing a figure's files (PNG, PDF and its CSV) without ever replacing a better one.

`save_outputs` writes `<stem>.png/.pdf/.csv` atomically (PDFs without a creation date, so the
same figure gives the same bytes), unless the caller found that the files already there show
something this run cannot (`lost`, e.g. a Figure 5 panel whose checkpoint and cached rollout
are both missing here): then it keeps them and says so in one line. Messages name paths
relative to the checkout, never absolute ones.
"""
from __future__ import annotations

from pathlib import Path

from herdrl.util.atomic import atomic_path, atomic_write_text


def relative(path) -> str:
    """`path` as committed files and messages name it (herdrl.util.paths.portable_path: relative
    to the checkout, else from a known folder on, else its name)."""
    from herdrl.util.paths import portable_path

    return portable_path(Path(path).absolute())


def previous_table(path):
    """The CSV a previous run wrote at `path` (strings kept as written), or None."""
    import pandas as pd

    try:
        return pd.read_csv(path, keep_default_na=False) if Path(path).is_file() else None
    except (OSError, ValueError):
        return None


def save_outputs(fig, table, out_dir, stem: str, *, lost: list[str], dpi: int = 300,
                 force: bool = False) -> tuple[bool, str]:
    """Write `<stem>.png/.pdf/.csv` into out_dir, unless the files there draw something this
    figure lacks (`lost`) and not force. Returns (written, a one-line message)."""
    out_dir = Path(out_dir)
    where = relative(out_dir / stem)
    if lost and not force:
        return False, (f"kept {where}.png/.pdf/.csv: they draw {', '.join(lost)}, which this "
                       "run could not; rerun with force=True to overwrite them anyway")
    out_dir.mkdir(parents=True, exist_ok=True)
    for ext in ("png", "pdf"):
        with atomic_path(out_dir / f"{stem}.{ext}") as tmp:
            fig.savefig(tmp, format=ext, dpi=dpi,
                        metadata={"CreationDate": None} if ext == "pdf" else None)
    atomic_write_text(out_dir / f"{stem}.csv", table.to_csv(index=False))
    note = f" (force=True: without {', '.join(lost)})" if lost else ""
    return True, f"wrote {where}.png/.pdf/.csv{note}"
