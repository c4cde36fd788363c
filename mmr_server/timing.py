"""Timing records of the control loop: per-tick times in ns, and their distributions for summaries.

Real-time ticks are driven by the robots' States (`core.py`); these records say how long each tick
took and how long after its trigger State it ran. They are written on the tick into preallocated
arrays; summaries and traces read them afterwards.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["TimingLog", "distribution"]


@dataclass(eq=False)
class TimingLog:
    """Per-tick timing in ns, preallocated for the whole run (row k = tick k; NaN = no such tick)."""

    n_ticks: int
    n_robots: int = 1
    start: np.ndarray = field(init=False)  # tick start on the core's clock (real time: monotonic ns)
    lateness: np.ndarray = field(init=False)  # tick start - its trigger (the period's first State)
    interval: np.ndarray = field(init=False)  # tick start - previous tick start
    slack: np.ndarray = field(init=False)  # trigger + one period - commands written
    decode: np.ndarray = field(init=False)  # decoding the States this tick used
    reference: np.ndarray = field(init=False)
    control: np.ndarray = field(init=False)
    encode: np.ndarray = field(init=False)  # building, encoding and writing the Commands
    round_trip: np.ndarray = field(init=False)  # per robot: the State used received -> its Command written
    late_ticks: int = 0  # ticks whose commands went out more than a period after their trigger

    def __post_init__(self) -> None:
        for name in ("start", "lateness", "interval", "slack", "decode", "reference", "control", "encode"):
            setattr(self, name, np.full(self.n_ticks, np.nan))
        self.round_trip = np.full((self.n_ticks, self.n_robots), np.nan)

    def row(self, k: int) -> tuple[float, ...]:
        """(period_s, slack_s, decode_s, reference_s, control_s, encode_s) of tick k, for traces."""
        return tuple(
            float(a[k]) * 1e-9
            for a in (self.interval, self.slack, self.decode, self.reference, self.control, self.encode)
        )


def distribution(values_ns: np.ndarray) -> dict[str, float | int] | None:
    """p50/p99/p99.9/max/mean in microseconds of the finite entries (None if there are none)."""
    v = values_ns[np.isfinite(values_ns)]
    if v.size == 0:
        return None
    us = v / 1e3
    p50, p99, p999 = np.percentile(us, [50, 99, 99.9])
    return {
        "n": int(v.size),
        "p50_us": float(p50),
        "p99_us": float(p99),
        "p99_9_us": float(p999),
        "max_us": float(us.max()),
        "mean_us": float(us.mean()),
    }
