#!/usr/bin/env python3
"""Benchmark: the input side of one 10 ms control cycle, median and p99 in microseconds.

Per cycle: decode the three input frames (HydraulicPressures, JointAngles, MachineMotion; fresh
alive counters, full checks), run the joint and pressure Kalman filters, the kinematics and the
statics (``InputEstimator.update``).  The frames are pre-encoded from a digging pose with noisy
pressures, so only the cycle's own work is timed, under the interpreter set-up of the control loop
(:func:`wlctl.realtime.realtime_process`: the start-up heap frozen out of the garbage collector).  With
``--compensated`` the estimator takes off a friction law of each cylinder (wlctl.machine.friction, the values the
closed loop identified on the simulator); without, the cylinders' forces are taken as measured, as before the loop has
a fit.  Target (issue 18): the whole input side ≤ 100 µs p99.

    python tools/bench_cycle.py [--cycles 5000] [--compensated]
"""

from __future__ import annotations

import argparse
import os
import platform
import signal
import time

import numpy as np

from wlctl.canbus import Decoder, Encoder
from wlctl.machine import load_loader, statics
from wlctl.canbus.messages import PRESSURE_SIGNALS, machine_inputs
from wlctl.machine.estimator import InputEstimator
from wlctl.machine.filters import load_settings
from wlctl.machine.friction import CylinderFriction
from wlctl.realtime import realtime_process


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=5000)
    parser.add_argument("--compensated", action="store_true", help="take off a friction law of each cylinder")
    args = parser.parse_args()
    model, settings = load_loader(), load_settings()
    rng = np.random.default_rng(0)
    s, th1, th2 = 3.2, -0.5, 0.25
    clean = statics.pressures_for_tip_force(model, th1, th2, 3000.0, 2000.0, payload=100.0)
    enc = Encoder()
    cycles = []
    for _ in range(args.cycles):
        p = np.asarray(clean) + rng.normal(0.0, settings.pressure_noise, 4)
        cycles.append([
            enc.encode("HydraulicPressures", dict(zip(PRESSURE_SIGNALS, p))),
            enc.encode("JointAngles", {"BoomAngle": th1, "BucketAngle": th2, "BoomRate": 0.0, "BucketRate": 0.0}),
            enc.encode("MachineMotion", {"TravelSpeed": 0.0, "TravelDistance": s, "Latched": 0}),
        ])
    decoder, estimator = Decoder(), InputEstimator(model, settings)
    if args.compensated:
        estimator.friction = (CylinderFriction(464.0, 2400.0, 7930.0, 0.01), CylinderFriction(-234.0, 1320.0, 2700.0, 0.01))
    decode_us, total_us = [], []
    with realtime_process(None, on_stop=signal.default_int_handler):
        _timed_cycles(cycles, decoder, estimator, decode_us, total_us)
    assert decoder.rejected == 0
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}; {args.cycles} cycles"
          f"{', friction compensated' if args.compensated else ''}")
    for label, values in (("decode 3 frames", decode_us), ("filters + kinematics + statics",
                                                            np.subtract(total_us, decode_us)), ("whole input side", total_us)):
        print(f"{label:<32} median {np.median(values):8.1f} µs   p99 {np.percentile(values, 99):8.1f} µs")


def _timed_cycles(cycles, decoder, estimator, decode_us: list, total_us: list) -> None:
    """Run the input side on each cycle's frames, appending the decode time and the whole time (µs)."""
    for msgs in cycles:
        t0 = time.perf_counter_ns()
        frames = {}
        for msg in msgs:
            decoded = decoder.decode(msg)
            if decoded is not None:
                frames[decoded[0]] = decoded[1]
        t1 = time.perf_counter_ns()
        estimator.update(machine_inputs(frames), payload=100.0)
        t2 = time.perf_counter_ns()
        decode_us.append((t1 - t0) / 1e3)
        total_us.append((t2 - t0) / 1e3)


if __name__ == "__main__":
    main()
