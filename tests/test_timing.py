"""Cyclic schedule: absolute deadlines, overruns detected, missed cycles counted and skipped, statistics; deadlines on
whole periods of the bus's clock (a time base)."""

import numpy as np
import pytest

from wlctl import timing
from wlctl.timing import CycleSchedule, VirtualClock, wall_offset

PERIOD = 0.01


def run(schedule, clock, compute_times):
    starts = []
    for compute in compute_times:
        starts.append(schedule.begin())
        clock.advance(compute)
        schedule.end()
    return starts


def test_cycles_start_on_absolute_deadlines_without_drift():
    clock = VirtualClock()
    schedule = CycleSchedule(PERIOD, clock)
    starts = run(schedule, clock, [0.003, 0.0071, 0.0005] * 100)
    # every start lies exactly on the grid k·period, whatever the compute times were
    for k, t in enumerate(starts):
        assert t == pytest.approx(k * PERIOD, abs=1e-9)
    assert schedule.overruns == 0 and schedule.missed == 0


def test_an_overrun_skips_the_missed_deadlines_instead_of_queueing_them():
    clock = VirtualClock()
    schedule = CycleSchedule(PERIOD, clock)
    starts = run(schedule, clock, [0.002, 0.035, 0.002, 0.002])  # cycle 2 takes 3.5 periods
    assert schedule.overruns == 1
    assert schedule.missed == 3  # deadlines at 0.02, 0.03, 0.04 passed while it ran
    # the next cycle starts on the next future grid point (0.05), not immediately three times in a row
    assert starts[2] == pytest.approx(0.05) and starts[3] == pytest.approx(0.06)


def test_timing_statistics():
    clock = VirtualClock()
    schedule = CycleSchedule(PERIOD, clock)
    run(schedule, clock, [0.001] * 50 + [0.004] + [0.001] * 49)
    stats = schedule.stats()
    assert stats.cycles == 100
    assert stats.period_p50 == pytest.approx(PERIOD)
    assert stats.compute_p50 == pytest.approx(0.001) and stats.compute_max == pytest.approx(0.004)


def test_bad_period():
    with pytest.raises(ValueError):
        CycleSchedule(0.0, VirtualClock())


def test_with_a_time_base_the_deadlines_lie_on_whole_periods_of_the_bus_clock_and_follow_its_slew():
    """Slot n is due at n·period on the bus's clock (the clock plus the time base): here the base is 3.7 ms and slews
    by +20 µs a cycle (a wall clock being corrected).  Started at 5.0012 s (5.0049 s on the bus clock) the first cycle
    runs at once as slot 500 (its deadline 5.000 s, before it), and every later one begins on its deadline there."""
    clock = VirtualClock(5.0012)
    base = [0.0037]
    schedule = CycleSchedule(PERIOD, clock, time_base=lambda: base[0])
    seen = []
    for _ in range(50):
        t = schedule.begin()
        seen.append((t + base[0], schedule.slot, schedule.due))
        clock.advance(0.002)
        base[0] += 20e-6
        schedule.end()
    assert [slot for _, slot, _ in seen] == list(range(500, 550))
    assert seen[0][0] == pytest.approx(5.0049) and seen[0][2] == pytest.approx(5.0)
    for bus_t, slot, due in seen[1:]:
        assert bus_t == pytest.approx(slot * PERIOD, abs=1e-9) and due == pytest.approx(slot * PERIOD, abs=1e-12)
    assert schedule.overruns == 0


def test_a_time_base_stepped_back_does_not_stall_the_schedule_and_one_stepped_on_skips_the_passed_deadlines():
    """The wall clock stepped back by 1 s: the next cycle is still one period on (not 1 s); stepped on by 1 s: the 100
    deadlines of that second have passed (counted as missed, skipped) and the cycles go on one period apart."""
    clock = VirtualClock(0.0)
    base = [100.0]
    schedule = CycleSchedule(PERIOD, clock, time_base=lambda: base[0])
    starts = run(schedule, clock, [0.001] * 3)
    base[0] -= 1.0
    starts += run(schedule, clock, [0.001] * 3)
    assert max(np.diff(starts)) == pytest.approx(PERIOD) and schedule.missed == 0
    base[0] += 1.0
    starts += run(schedule, clock, [0.001] * 3)
    assert max(np.diff(starts)) == pytest.approx(PERIOD) and schedule.missed == 100


def test_the_wall_clock_offset_is_not_aged_by_a_preemption_between_its_readings(monkeypatch):
    """The process is preempted for 5 ms right after it reads the wall clock: a plain pair of readings would put the
    offset 5 ms off (wall 1000.000 s against the clock's 10.005 s, where the truth is 990 s); the bracketed readings
    see the 5 ms bracket and keep the next one, 1 µs wide, at its midpoint."""
    class Clock:
        reads = iter([10.0, 10.005, 10.006, 10.006001])  # s: before, after the preemption; a tight pair

        def now(self):
            return next(self.reads)

    walls = iter([1000.0, 1000.0060005])  # s: the wall clock at the clock's 10.0 and 10.0060005 s (offset 990 s)
    monkeypatch.setattr(timing.time, "time", lambda: next(walls))
    assert wall_offset(Clock()) == pytest.approx(990.0, abs=1e-7)
