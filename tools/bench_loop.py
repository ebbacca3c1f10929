"""Benchmark: the control loop in real time against the simulated loader, the worker identifying and planning.

    python tools/bench_loop.py [--seconds 60] [--node thread|process] [--switch-interval S] [--soil sand]
                               [--seed 1] [--no-worker] [--replan-period S] [--json OUT.json]

:meth:`ControlLoop.run` runs in the main thread on a ``MonotonicClock`` for ``--seconds``, with the
:class:`~wlctl.control.worker.PlanningWorker` identifying and planning each finished dig in its own
process.  The simulated loader (:class:`~wlctl.sim.node.LoaderNode`, ``run_realtime``) runs

* ``--node thread`` (default): in a background thread of the same interpreter, on python-can's
  in-process ``virtual`` bus.  It shares the loop's GIL, which a real gateway's machine does not:
  pessimistic for the loop;
* ``--node process``: as ``wlctl sim`` in a process of its own, on python-can's ``udp_multicast``
  bus (a fresh group per run): the machine outside the controller's interpreter, as on a real bus.
  Only in a private network namespace, where no datagram can leave the machine; elsewhere it is
  refused (exit 2)::

      python tools/netns_run.py -- .venv/bin/python tools/bench_loop.py --node process

Printed: the period error |period − target| p50/p99/max over every cycle, overruns and missed
cycles (``CycleSchedule.stats()``), compute time, digs and worker counters.  Issue #6's target:
p99 period error under 1 ms and zero overruns on the 2-core gateway.  ``--switch-interval``
overrides ``LoopSettings.switch_interval`` (the GIL switch interval while the loop runs); ``--fifo P``
runs the loop's thread under SCHED_FIFO priority P, as drivers/wlctl.service runs ``wlctl run``.
``--replan-period S`` re-plans inside every dig every S seconds (``LoopSettings.replan_period``; issue 14's 5 Hz is
0.2): then the re-plans' latency (submit → result back, p50/p99/max) and what became of them are printed too, to set
beside the same run without (``--replan-period 0``; default: the config's, off).  Imports
are inside ``main`` so that the spawned worker starts from a ``__main__`` that has not loaded numpy
(its BLAS thread limit applies).
"""

from __future__ import annotations

import argparse
import json
import sys


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python tools/bench_loop.py", description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--node", choices=("thread", "process"), default="thread")
    ap.add_argument("--switch-interval", type=float, help="s (default: LoopSettings.switch_interval)")
    ap.add_argument("--fifo", type=int, default=0, help="SCHED_FIFO priority of the loop's thread (0: normal; needs root)")
    ap.add_argument("--soil", default="sand")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--no-worker", action="store_true")
    ap.add_argument("--replan-period", type=float, metavar="S",
                    help="s between re-plans inside the dig, joined min(S, replan_delay_s) after asking (0: none; "
                         "default: configs/controller.toml's)")
    ap.add_argument("--json", help="write the figures here")
    a = ap.parse_args(argv)
    if a.node == "process":
        import can

        from wlctl.canbus import require_private_network

        try:
            require_private_network()
        except can.CanInitializationError as exc:
            print(f"bench_loop: --node process: {exc}", file=sys.stderr)
            return 2

    import dataclasses
    import os
    import random
    import subprocess
    import threading
    import time

    import numpy as np

    from wlctl import config
    from wlctl.canbus import INPUT_MESSAGES, BusConfig, open_bus
    from wlctl.control.loop import ControlLoop
    from wlctl.control.states import load_loop_settings
    from wlctl.machine import load_loader
    from wlctl.rig import machine, virtual_channel
    from wlctl.sim.plant import SimulatedLoader, load_settings
    from wlctl.timing import CycleSchedule, MonotonicClock, bus_time_base

    soil, env = config.load_soil(a.soil)
    settings = load_loop_settings()
    if a.switch_interval is not None:
        settings = dataclasses.replace(settings, switch_interval=a.switch_interval)
    if a.replan_period is not None:
        settings = dataclasses.replace(settings, replan_period=a.replan_period,
                                       replan_delay=min(settings.replan_delay, a.replan_period or settings.replan_delay))
    node = node_bus = node_proc = None
    if a.node == "thread":  # the rig's machine in a thread of its own, on a real clock
        plant = SimulatedLoader(load_loader(), load_settings(), soil=a.soil, seed=a.seed)
        _, node_bus, ctl_bus = virtual_channel("bench")
        node = machine(plant, node_bus, MonotonicClock())
    else:
        group = f"239.{random.randrange(1, 255)}.{random.randrange(1, 255)}.{random.randrange(1, 255)}"
        ctl_bus = open_bus(BusConfig("udp_multicast", group), INPUT_MESSAGES)
        node_proc = subprocess.Popen([sys.executable, "-m", "wlctl.cli", "sim", "--interface", "udp_multicast",
                                      "--channel", group, "--soil", a.soil, "--seed", str(a.seed),
                                      "--duration", str(a.seconds + 60.0)], stdout=subprocess.DEVNULL)
        received, deadline = 0, time.monotonic() + 30.0  # the machine must be up before the controller starts
        while received < 300 and time.monotonic() < deadline:
            received += ctl_bus.recv(0.1) is not None
        if received < 300:
            print(f"the simulated loader sent only {received} frames in 30 s", file=sys.stderr)
            return 1

    worker = None
    if not a.no_worker:
        from wlctl.control.worker import PlanningWorker, WorkerConfig

        worker = PlanningWorker(WorkerConfig.for_environment(env)).start()
        if not worker.wait_ready(60.0):
            print(f"worker not ready: {worker.last_error}", file=sys.stderr)
    clock = MonotonicClock()
    loop = ControlLoop(ctl_bus, soil, env, clock=clock, settings=settings, worker=worker)
    target = settings.period
    loop.schedule = CycleSchedule(target, clock, window=int(a.seconds / target) + 1000,  # every cycle in the stats
                                  time_base=lambda: bus_time_base(clock, loop.io.bus))  # the loop's own: sampling at the deadline

    if node is not None:
        node_thread = threading.Thread(target=node.run_realtime, name="bench-node", daemon=True)
        node_thread.start()
    if a.fifo:  # the loop's thread only (as drivers/wlctl.service does for the process; the worker resets itself)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(a.fifo))
    try:
        summary = loop.run(clock, duration=a.seconds)  # stops (and stops the worker) at the end or on Ctrl-C
    finally:
        if node is not None:
            node.request_stop()
            node_thread.join(2.0)
            node_bus.shutdown()
        else:
            node_proc.terminate()
            node_proc.wait(10.0)
        ctl_bus.shutdown()

    st = loop.schedule.stats()
    periods = np.array(loop.schedule._periods)
    err = np.abs(periods - target)
    wc = summary["worker"] or {}
    figures = {
        "seconds": a.seconds, "target_period_s": target, "cycles": st.cycles,
        "period_error_p50_ms": 1e3 * float(np.percentile(err, 50)), "period_error_p99_ms": 1e3 * float(np.percentile(err, 99)),
        "period_error_max_ms": 1e3 * float(err.max()), "period_p50_ms": 1e3 * st.period_p50, "period_p99_ms": 1e3 * st.period_p99,
        "period_max_ms": 1e3 * st.period_max, "overruns": st.overruns, "missed": st.missed,
        "compute_p50_ms": 1e3 * st.compute_p50, "compute_p99_ms": 1e3 * st.compute_p99, "compute_max_ms": 1e3 * st.compute_max,
        "digs": loop.dig_count, "worker_results": len(loop.results), "plans_used": loop.counters["plans_used"],
        "worker": {k: v for k, v in wc.items() if v}, "faults": loop.counters["faults"], "state": summary["state"],
        "node_mode": a.node, "switch_interval_s": settings.switch_interval, "fifo": a.fifo,
        "node": ({"cycles": node.counters["cycles"], "overruns": node.counters["overruns"],
                  "stops": {k: v for k, v in node.stops.items() if v}} if node is not None else "process"),
        "stop_reason": summary["stop_reason"], "replan_period_s": settings.replan_period,
        "replans": {k: loop.counters[k] for k in ("replans_asked", "replans_used", "replans_late", "replans_failed",
                                                  "replans_refused", "replans_stale")},
    }
    latencies = np.array(loop.replanner.latencies_s)
    if latencies.size:
        figures.update({f"replan_latency_{name}_ms": 1e3 * float(np.percentile(latencies, q))
                        for name, q in (("p50", 50), ("p99", 99), ("max", 100))})
    print(f"loop {a.seconds:.0f} s real time, {st.cycles} cycles, target {1e3 * target:.1f} ms, node in a {a.node}, "
          f"switch interval {1e3 * settings.switch_interval:.2f} ms, SCHED_FIFO {a.fifo or 'off'}")
    print(f"period error  p50 {figures['period_error_p50_ms']:.3f} ms  p99 {figures['period_error_p99_ms']:.3f} ms  "
          f"max {figures['period_error_max_ms']:.3f} ms")
    print(f"overruns {st.overruns}  missed {st.missed}")
    print(f"compute       p50 {figures['compute_p50_ms']:.3f} ms  p99 {figures['compute_p99_ms']:.3f} ms  "
          f"max {figures['compute_max_ms']:.3f} ms")
    print(f"digs {loop.dig_count}  worker results {len(loop.results)}  plans used {loop.counters['plans_used']}  "
          f"faults {loop.counters['faults']}  worker {figures['worker']}  node {figures['node']}")
    if settings.replan_period > 0:
        lat = (f"latency p50 {figures['replan_latency_p50_ms']:.1f} ms  p99 {figures['replan_latency_p99_ms']:.1f} ms  "
               f"max {figures['replan_latency_max_ms']:.1f} ms" if latencies.size else "no re-plan came back")
        print(f"re-plans every {settings.replan_period:g} s (joined {settings.replan_delay:g} s after asking): {lat}; "
              f"{figures['replans']}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(figures, f, indent=1, default=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())
