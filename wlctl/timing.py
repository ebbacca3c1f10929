"""Clocks and the absolute-deadline cyclic schedule with overrun accounting (ros2_control semantics).

Next deadline = previous deadline + period, never "sleep(period)".  A cycle that finishes after
its deadline is an overrun: the missed deadlines are counted and *skipped* (the schedule jumps to
the next future deadline), never queued to run back-to-back.  The deadlines are numbered: slot n is due at
n·period on the schedule's time base (``CycleSchedule.slot``, ``CycleSchedule.due``).  With a ``time_base`` (the
offset from the clock to the CAN frames' timestamps, :func:`bus_time_base`) they lie on whole periods of the bus's
clock, re-read every cycle so that a slewing wall clock is followed, and a bus recording tells each cycle's deadline
(docs/control.md "Input sampling").  Timing statistics — the period
actually seen between cycle starts and the compute time of each cycle, p50/p99/max over a
sliding window — feed ``ControllerStatus`` and the log.  The clock is injectable: the real
process uses ``time.monotonic``/``time.sleep``, tests and the virtual-time demo a
:class:`VirtualClock`.
"""

from __future__ import annotations

import math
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


#: Readings of the wall clock bracketed by ``clock`` that :func:`bus_time_base` takes at most, and the bracket (s)
#: that ends them early: a reading is as good as its bracket is narrow.
OFFSET_READINGS = 3
OFFSET_BRACKET_S = 50e-6


def bus_time_base(clock, bus=None) -> float:
    """s from ``clock``'s times to the timestamps of the frames received on ``bus``: a real bus (SocketCAN,
    udp_multicast) stamps them with the wall clock (:func:`wall_offset`); a python-can ``virtual`` bus with
    ``preserve_timestamps`` keeps the sender's stamp, in wlctl the time of the clock it shares with the receiver (0,
    as in a virtual-time run)."""
    if getattr(clock, "virtual", False) or getattr(bus, "preserve_timestamps", False):
        return 0.0
    return wall_offset(clock)


def wall_offset(clock) -> float:
    """s from ``clock``'s times to the wall clock's (``time.time``).  The wall clock is read between two readings of
    ``clock`` and set against their midpoint, up to ``OFFSET_READINGS`` times until the bracket is narrower than
    ``OFFSET_BRACKET_S``, the narrowest kept: a process preempted between a plain pair of readings (milliseconds in a
    loaded guest) would be off by the preemption."""
    best_bracket, offset = math.inf, 0.0
    for _ in range(OFFSET_READINGS):
        before = clock.now()
        wall = time.time()
        after = clock.now()
        if after - before < best_bracket:
            best_bracket, offset = after - before, wall - 0.5 * (before + after)
        if best_bracket < OFFSET_BRACKET_S:
            break
    return offset


class CycleSchedule:
    """``begin()`` at the top of a cycle, ``end()`` at the bottom; ``end`` waits for the next deadline.

    Slot n is due at ``n·period`` on the time base: the clock plus ``time_base()`` (s) if given, else the clock from
    :meth:`start` (slot 0 then).  ``slot`` and ``due`` (s, time base) are those of the cycle running
    (between ``begin`` and ``end``) or next to run."""

    def __init__(self, period: float, clock=None, window: int = 1000, time_base=None):
        if not period > 0:
            raise ValueError(f"period must be > 0 s, got {period}")
        self.period = float(period)
        self.clock = clock or MonotonicClock()
        self.time_base = time_base
        self.cycles = self.overruns = self.missed = 0
        self._start = None
        self._periods: deque[float] = deque(maxlen=window)
        self._computes: deque[float] = deque(maxlen=window)
        self.compute_max = 0.0
        self.compute = 0.0  # s, of the last cycle
        self.late = 0.0  # s, how late the last cycle began
        self.start(self.clock.now())

    def _base(self) -> float:
        return self.time_base() if self.time_base is not None else self._origin

    def start(self, now: float) -> None:
        """The first cycle, run at once at ``now`` (clock time): slot 0 at ``now``, or with a time base the last slot
        due at or before ``now``."""
        if self.time_base is None:
            self._origin, self.slot = -now, 0
        else:
            self.slot = math.floor((now + self.time_base()) / self.period)
        self.deadline = self.slot * self.period - self._base()

    @property
    def due(self) -> float:
        """s on the time base: the deadline of the current (or next) cycle, ``slot·period``."""
        return self.slot * self.period

    def begin(self) -> float:
        """Mark the start of a cycle; returns the current time.  ``late``: s after the deadline it was due at."""
        now = self.clock.now()
        if self._start is not None:
            self._periods.append(now - self._start)
        self._start = now
        self.late = now - self.deadline
        return now

    def end(self, now: float | None = None) -> int:
        """Mark the end of a cycle (``now``, clock time: when its output went out; default the clock's time) and wait
        for the next deadline; returns the deadlines missed (0 normally)."""
        now = self.clock.now() if now is None else now
        compute = self.compute = now - self._start if self._start is not None else 0.0
        self._computes.append(compute)
        self.compute_max = max(self.compute_max, compute)
        self.cycles += 1
        base = self._base()
        slot = self.slot + 1
        if slot * self.period - base > now + 1.5 * self.period:  # the time base stepped back: the next slot after now
            slot = math.floor((now + base) / self.period) + 1
        missed = 0
        if now > slot * self.period - base:  # overrun: every deadline already passed is a missed cycle
            self.overruns += 1
            missed = math.floor((now + base) / self.period) + 1 - slot
            self.missed += missed
            slot += missed  # skip them, never queue
        self.slot = slot
        self.deadline = slot * self.period - base
        self.clock.sleep_until(self.deadline)
        return missed

    def stats(self) -> TimingStats:
        def pct(values, q):
            return float(np.percentile(values, q)) if values else 0.0

        periods, computes = list(self._periods), list(self._computes)
        return TimingStats(self.cycles, self.overruns, self.missed, pct(periods, 50), pct(periods, 99),
                           max(periods, default=0.0), pct(computes, 50), pct(computes, 99), self.compute_max)
