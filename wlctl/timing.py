"""Clocks and the absolute-deadline cyclic schedule with overrun accounting (ros2_control semantics).

Next deadline = previous deadline + period, never "sleep(period)".  A cycle that finishes after
its deadline is an overrun: the missed deadlines are counted and *skipped* (the schedule jumps to
the next future deadline), never queued to run back-to-back.  Timing statistics — the period
actually seen between cycle starts and the compute time of each cycle, p50/p99/max over a
sliding window — feed ``ControllerStatus`` and the log.  The clock is injectable: the real
process uses ``time.monotonic``/``time.sleep``, tests and the virtual-time demo a
:class:`VirtualClock`.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass

import numpy as np


class MonotonicClock:
    """Wall time: ``time.monotonic`` and ``time.sleep``."""

    virtual = False

    @staticmethod
    def now() -> float:
        return time.monotonic()

    @staticmethod
    def sleep_until(deadline: float) -> None:
        remaining = deadline - time.monotonic()
        if remaining > 0:
            time.sleep(remaining)


class VirtualClock:
    """Simulated time: ``sleep_until`` jumps to the deadline; ``advance`` models compute time."""

    virtual = True

    def __init__(self, start: float = 0.0):
        self.t = float(start)

    def now(self) -> float:
        return self.t

    def sleep_until(self, deadline: float) -> None:
        self.t = max(self.t, deadline)

    def advance(self, seconds: float) -> None:
        self.t += seconds


@dataclass(frozen=True)
class TimingStats:
    cycles: int
    overruns: int  # cycles that ended after their deadline
    missed: int  # deadlines skipped because of overruns
    period_p50: float  # s, between cycle starts
    period_p99: float
    period_max: float
    compute_p50: float  # s, start of cycle to end of cycle
    compute_p99: float
    compute_max: float


class CycleSchedule:
    """``begin()`` at the top of a cycle, ``end()`` at the bottom; ``end`` waits for the next deadline."""

    def __init__(self, period: float, clock=None, window: int = 1000):
        if not period > 0:
            raise ValueError(f"period must be > 0 s, got {period}")
        self.period = float(period)
        self.clock = clock or MonotonicClock()
        self.deadline = self.clock.now() + self.period
        self.cycles = self.overruns = self.missed = 0
        self._start = None
        self._periods: deque[float] = deque(maxlen=window)
        self._computes: deque[float] = deque(maxlen=window)
        self.compute_max = 0.0
        self.compute = 0.0  # s, of the last cycle
        self.late = 0.0  # s, how late the last cycle began

    def begin(self) -> float:
        """Mark the start of a cycle; returns the current time.  ``late``: s after the deadline it was due at."""
        now = self.clock.now()
        if self._start is not None:
            self._periods.append(now - self._start)
        self._start = now
        self.late = now - (self.deadline - self.period)
        return now

    def end(self) -> int:
        """Mark the end of a cycle and wait for the next deadline; returns the deadlines missed (0 normally)."""
        now = self.clock.now()
        compute = self.compute = now - self._start if self._start is not None else 0.0
        self._computes.append(compute)
        self.compute_max = max(self.compute_max, compute)
        self.cycles += 1
        missed = 0
        if now > self.deadline:  # overrun: every deadline already passed is a missed cycle
            self.overruns += 1
            missed = int((now - self.deadline) // self.period) + 1
            self.missed += missed
            self.deadline += missed * self.period  # skip them, never queue
        self.clock.sleep_until(self.deadline)
        self.deadline += self.period
        return missed

    def stats(self) -> TimingStats:
        def pct(values, q):
            return float(np.percentile(values, q)) if values else 0.0

        periods, computes = list(self._periods), list(self._computes)
        return TimingStats(self.cycles, self.overruns, self.missed, pct(periods, 50), pct(periods, 99),
                           max(periods, default=0.0), pct(computes, 50), pct(computes, 99), self.compute_max)
