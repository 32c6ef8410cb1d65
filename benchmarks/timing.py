"""The timing rule the micro-benchmarks share (step_speed.py, bench_models.py)."""
from __future__ import annotations

import statistics
import time


def best_median_ms(fn, repeats: int, rounds: int = 3, warmup: int = 1) -> float:
    """Milliseconds per call of fn(): the lowest of `rounds` medians of `repeats` calls, after
    `warmup` untimed calls (this machine's timings are noisy; the lowest median is the least
    disturbed)."""
    for _ in range(warmup):
        fn()
    medians = []
    for _ in range(rounds):
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t)
        medians.append(statistics.median(times))
    return 1000 * min(medians)
