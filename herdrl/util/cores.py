"""How many cores this process may use."""
from __future__ import annotations

import functools
import numbers
import os
from concurrent.futures import ThreadPoolExecutor


def available_cores() -> int:
    """The cores this process may run on: its CPU affinity (a SLURM job's allocation), else
    the machine's count."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def check_threads(threads) -> int:
    """`threads` as an int >= 1, or ValueError."""
    if isinstance(threads, bool) or not isinstance(threads, numbers.Integral) or threads < 1:
        raise ValueError(f"threads must be an integer >= 1, got {threads!r}")
    return int(threads)


@functools.cache
def _thread_pool(threads: int, pid: int) -> ThreadPoolExecutor:
    """One shared pool per thread count and process (a forked child has none of its
    parent's threads, so it must not reuse its parent's pool)."""
    return ThreadPoolExecutor(check_threads(threads), thread_name_prefix="herdrl-forward")


def run_parts(part, parts, threads: int) -> None:
    """part(p) for every p of `parts`: in order on one thread, else shared out among
    `threads` threads (part must release the GIL to gain, and write where no other part does)."""
    if threads == 1 or len(parts) <= 1:
        for p in parts:
            part(p)
    else:
        list(_thread_pool(threads, os.getpid()).map(part, parts))
