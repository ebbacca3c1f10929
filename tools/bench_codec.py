#!/usr/bin/env python3
"""Benchmark: per-frame cost of the CAN codec, median and p99 in microseconds.

Decodes the three input frames of each 10 ms cycle (HydraulicPressures, JointAngles,
MachineMotion; consecutive alive counters, so every frame is accepted and fully checked), the
three together as one cycle, the encoding of ControlCommand (alive counter and CRC-8 included),
one cycle's ``drain`` (receive + decode of the three frames) on python-can's in-process
``virtual`` bus, and the authentication of a cycle (wlctl.canbus.secoc): the machine's seal of its three frames
and the controller's verification of them with their MachineAuth, the same drain behind the verifier, and the
controller's seal of one ControlCommand and the machine's verification of it.  Each call is timed on its own with ``perf_counter_ns``; the timer's own cost is
printed beside.

    python tools/bench_codec.py [--cycles 20000] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
import uuid

import can
import numpy as np

from wlctl.canbus import INPUT_MESSAGES, BusConfig, Decoder, Encoder, drain, open_bus
from wlctl.canbus.secoc import AuthenticatedRx, Signer, Verifier


def input_frames(enc: Encoder, rng: np.random.Generator) -> list[can.Message]:
    p = rng.uniform(0.0, 25e6, 4)
    a = rng.uniform(-1.0, 1.0, 2)
    r = rng.uniform(-0.5, 0.5, 2)
    return [
        enc.encode("HydraulicPressures", {"LiftHeadPressure": p[0], "LiftRodPressure": p[1],
                                          "TiltHeadPressure": p[2], "TiltRodPressure": p[3]}),
        enc.encode("JointAngles", {"BoomAngle": a[0], "BucketAngle": a[1], "BoomRate": r[0], "BucketRate": r[1]}),
        enc.encode("MachineMotion", {"TravelSpeed": rng.uniform(-1.0, 1.0), "TravelDistance": rng.uniform(0.0, 500.0),
                                     "Latched": 0}),
    ]


def stats_us(samples_ns: list[int]) -> dict[str, float]:
    a = np.asarray(samples_ns, dtype=float) / 1e3
    return {"median_us": float(np.median(a)), "p99_us": float(np.percentile(a, 99)), "max_us": float(a.max())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=20000)
    parser.add_argument("--json")
    args = parser.parse_args()
    rng = np.random.default_rng(1)
    clock = time.perf_counter_ns

    enc = Encoder()
    warm = 500
    cycles = [input_frames(enc, rng) for _ in range(args.cycles + warm)]
    for i, frames in enumerate(cycles):
        for msg in frames:
            msg.timestamp = 0.01 * i

    timer = []
    for _ in range(args.cycles):
        t0 = clock()
        t1 = clock()
        timer.append(t1 - t0)

    dec = Decoder()
    per_message = {name: [] for name in INPUT_MESSAGES}
    per_cycle = []
    for i, frames in enumerate(cycles):
        total = 0
        for name, msg in zip(INPUT_MESSAGES, frames):
            t0 = clock()
            dec.decode(msg)
            t1 = clock()
            total += t1 - t0
            if i >= warm:
                per_message[name].append(t1 - t0)
        if i >= warm:
            per_cycle.append(total)
    assert dec.rejected == 0, dec.counters

    encode = []
    command_enc = Encoder()
    for i in range(args.cycles + warm):
        values = {"TravelSpeedCmd": float(rng.uniform(-1, 1)), "BoomRateCmd": float(rng.uniform(-0.5, 0.5)),
                  "BucketRateCmd": float(rng.uniform(-0.5, 0.5)), "Mode": 2}
        t0 = clock()
        command_enc.encode("ControlCommand", values)
        t1 = clock()
        if i >= warm:
            encode.append(t1 - t0)

    channel = f"bench-{uuid.uuid4().hex}"
    machine = can.Bus(interface="virtual", channel=channel)
    controller = open_bus(BusConfig("virtual", channel), INPUT_MESSAGES)
    bus_dec, bus_enc = Decoder(), Encoder()
    drains = []
    n_drain = min(args.cycles, 5000)
    for i in range(n_drain + warm):
        for msg in input_frames(bus_enc, rng):
            machine.send(msg)
        t0 = clock()
        got = drain(controller, bus_dec)
        t1 = clock()
        assert len(got) == 3, bus_dec.counters
        if i >= warm:
            drains.append(t1 - t0)
    machine.shutdown()
    controller.shutdown()

    key = os.urandom(16)
    signer, verifier = Signer(key, "machine"), Verifier(key, "machine")
    seal, verify = [], []
    for i, frames in enumerate(cycles):
        t = 0.01 * i
        t0 = clock()
        for msg in frames:
            signer.add(msg)
        auth = signer.seal(t)
        t1 = clock()
        released = []
        for msg in (*frames, auth):
            released += verifier.offer(msg, t)
        t2 = clock()
        assert len(released) == 3, verifier.counters
        if i >= warm:
            seal.append(t1 - t0)
            verify.append(t2 - t1)
    command_signer, command_verifier = Signer(key, "controller"), Verifier(key, "controller")
    seal_cmd, verify_cmd = [], []
    for i in range(args.cycles + warm):
        msg = command_enc.encode("ControlCommand", {"TravelSpeedCmd": 0.1, "BoomRateCmd": 0.0, "BucketRateCmd": 0.0,
                                                    "Mode": 2})
        t0 = clock()
        command_signer.add(msg)
        auth = command_signer.seal(0.01 * i)
        t1 = clock()
        got = command_verifier.offer(msg, 0.01 * i) + command_verifier.offer(auth, 0.01 * i)
        t2 = clock()
        assert len(got) == 1
        if i >= warm:
            seal_cmd.append(t1 - t0)
            verify_cmd.append(t2 - t1)

    channel = f"bench-{uuid.uuid4().hex}"
    machine = can.Bus(interface="virtual", channel=channel)
    controller = open_bus(BusConfig("virtual", channel), (*INPUT_MESSAGES, "MachineAuth"))
    sim_clock = [0.0]
    rx = AuthenticatedRx(controller, Verifier(key, "machine"), lambda: sim_clock[0])
    machine_signer, auth_dec, auth_enc = Signer(key, "machine"), Decoder(), Encoder()
    auth_drains = []
    for i in range(n_drain + warm):
        sim_clock[0] = 0.01 * i
        for msg in input_frames(auth_enc, rng):
            machine.send(msg)
            machine_signer.add(msg)
        machine.send(machine_signer.seal(sim_clock[0]))
        t0 = clock()
        got = drain(rx, auth_dec)
        t1 = clock()
        assert len(got) == 3, (auth_dec.counters, rx.verifier.counters)
        if i >= warm:
            auth_drains.append(t1 - t0)
    machine.shutdown()
    controller.shutdown()

    rows = {f"decode {name}": stats_us(per_message[name]) for name in INPUT_MESSAGES}
    rows["decode cycle (3 frames)"] = stats_us(per_cycle)
    rows["encode ControlCommand"] = stats_us(encode)
    rows["drain cycle, virtual bus"] = stats_us(drains)
    rows["machine seal (3 frames)"] = stats_us(seal)
    rows["verify machine cycle"] = stats_us(verify)
    rows["drain cycle, authenticated"] = stats_us(auth_drains)
    rows["controller seal (command)"] = stats_us(seal_cmd)
    rows["verify command"] = stats_us(verify_cmd)
    rows["timer overhead"] = stats_us(timer)

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}, python-can {can.__version__}")
    print(f"{args.cycles} cycles ({n_drain} for drain), each call timed alone; budget: 10 ms cycle, "
          f"target < 1 ms for decode + filter + statics")
    print(f"{'operation':<28} {'median [us]':>12} {'p99 [us]':>10} {'max [us]':>10}")
    for name, r in rows.items():
        print(f"{name:<28} {r['median_us']:12.2f} {r['p99_us']:10.2f} {r['max_us']:10.1f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"cycles": args.cycles, "rows": rows}, fh, indent=2)


if __name__ == "__main__":
    main()
