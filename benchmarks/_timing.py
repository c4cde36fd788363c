"""Helpers shared by the benchmark scripts: the median of repeated batches, the bare sleeping thread
real-time loops are measured against, and the /proc walk to a process's children."""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable


def time_per_call_us(fn: Callable[[], object], *, batch: int = 2000, repeats: int = 7) -> float:
    """Median over `repeats` batches of the mean time per call, in microseconds."""
    fn()  # warm up
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        for _ in range(batch):
            fn()
        samples.append((time.perf_counter_ns() - t0) / batch / 1e3)
    return statistics.median(samples)


def bare_sleeper(seconds: float, out_q, period_ns: int = 2_800_000) -> None:
    """The baseline real-time loops are measured against: a bare thread (run it in its own process)
    sleeping to absolute period deadlines; puts the list of each wake-up's lateness (ns) on out_q."""
    late = []
    deadline = time.monotonic_ns()
    end = deadline + int(seconds * 1e9)
    while deadline < end:
        deadline += period_ns
        now = time.monotonic_ns()
        if now < deadline:
            time.sleep((deadline - now) * 1e-9)
        late.append(time.monotonic_ns() - deadline)
    out_q.put(late)


def child_pids(pid: int) -> list[int]:
    """The direct children of process `pid`, from /proc (every thread's list); [] once it is gone."""
    out = []
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                out += [int(c) for c in f.read().split()]
    except OSError:
        pass
    return out
