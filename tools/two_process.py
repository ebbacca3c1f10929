"""The machine and the controller as two processes on python-can's ``udp_multicast`` bus, where the kernel has no CAN.

    python tools/netns_run.py -- .venv/bin/python tools/two_process.py --out DIR [--digs 3] [--channel GROUP]
                                 [--soil sand] [--seed 1] [--command-timeout S] [--timeout S]

Only in a private network namespace (``tools/netns_run.py``; refused elsewhere, exit 2):

1. ``wlctl sim --interface udp_multicast --channel GROUP`` starts (the machine; ``--command-timeout``
   passed on if given), its stdout (the status JSON it prints at exit) in ``DIR/sim.json``, stderr
   in ``DIR/sim.err``;
2. a listener here waits for its JointAngles (at most ``READY_S``): the controller must find the
   machine on the bus, or it faults on missing inputs at its start;
3. ``wlctl run --interface udp_multicast --channel GROUP --run-dir DIR/run`` starts (the controller,
   with its planning worker): ``DIR/run.json``, ``DIR/run.err``;
4. it runs until ``DIR/run/digs.jsonl`` holds ``--digs`` digs, the controller exits, or ``--timeout``
   s (default 600) pass;
5. SIGTERM to the controller (it ramps its commands to zero, sends Mode Off and prints its
   status), then to the machine (it prints its status).

Priorities, where this process may set them (root; ``"priorities": true`` in the result), as in
``tests/test_hil.py``: the machine at SCHED_FIFO 60 (it is other hardware with a CPU of its own:
it sends on time whatever else this machine runs, and its command timeout measures the
controller alone), the controller at SCHED_FIFO 50 as ``drivers/wlctl.service`` runs it, both with
reset-on-fork (the planning worker and the recorder thread run at normal priority).  Without them a
CPU-bound process beside the two took the machine's process off the CPU for more than the
controller's input timeout (3 cycles), a fault that no real machine would cause.

``DIR/two_process.json`` says what happened: ``digs`` recorded, ``controller_stopped`` (the
``time.monotonic()`` of the SIGTERM to the controller: the machine's clock, so its ``stop_times``
compare), ``exit`` (each process's exit status), ``priorities`` and ``error`` (None, or why the
run did not finish).  Exit status 0 when both processes exited 0 after ``--digs`` digs, else 1.
"""

from __future__ import annotations

import argparse
import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

GROUP = "239.74.163.2"  # python-can's default IPv4 group (administratively scoped)
READY_S = 60.0  # s, at most until the machine is on the bus (its start-up: imports, configs)
STOP_S = 60.0  # s, at most for each process to exit after SIGTERM


#: SCHED_FIFO priority of each process (module docstring).
PRIORITY = {"sim": 60, "run": 50}


def _fifo_permitted() -> bool:
    chrt = shutil.which("chrt")
    return chrt is not None and subprocess.run([chrt, "--fifo", "1", "true"], capture_output=True).returncode == 0


def _start(out: Path, name: str, args: list[str], fifo: bool) -> subprocess.Popen:
    prefix = ["chrt", "--fifo", "--reset-on-fork", str(PRIORITY[name])] if fifo else []
    return subprocess.Popen([*prefix, sys.executable, "-m", "wlctl.cli", name, *args],
                            stdout=(out / f"{name}.json").open("w"), stderr=(out / f"{name}.err").open("w"),
                            stdin=subprocess.DEVNULL)


def _stop(proc: subprocess.Popen) -> int:
    """SIGTERM (a clean stop), then its exit status (killed after ``STOP_S``: -9)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(STOP_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


def _digs(run_dir: Path) -> int:
    path = run_dir / "digs.jsonl"
    return len(path.read_text().splitlines()) if path.exists() else 0


def _machine_on_bus(channel: str, sim: subprocess.Popen) -> bool:
    """True once the machine's JointAngles arrive (False if it exited first or after ``READY_S``)."""
    from wlctl.canbus import BusConfig, open_bus

    bus = open_bus(BusConfig("udp_multicast", channel), ["JointAngles"])
    try:
        deadline = time.monotonic() + READY_S
        while sim.poll() is None and time.monotonic() < deadline:
            if bus.recv(0.2) is not None:
                return True
        return False
    finally:
        bus.shutdown()


def run(out: Path, channel: str, digs: int, soil: str, seed: int, command_timeout: float | None,
        timeout: float) -> dict:
    """Steps 1–5 of the module docstring; the ``two_process.json`` document."""
    bus_args = ["--interface", "udp_multicast", "--channel", channel]
    sim_args = [*bus_args, "--soil", soil, "--seed", str(seed)]
    if command_timeout is not None:
        sim_args += ["--command-timeout", str(command_timeout)]
    fifo = _fifo_permitted()
    doc = {"channel": channel, "digs_wanted": digs, "digs": 0, "controller_stopped": None, "exit": {},
           "priorities": fifo, "error": None}
    sim = _start(out, "sim", sim_args, fifo)
    ctl = None
    try:
        if not _machine_on_bus(channel, sim):
            doc["error"] = f"the machine was not on the bus within {READY_S:g} s"
            return doc
        ctl = _start(out, "run", [*bus_args, "--soil", soil, "--run-dir", str(out / "run")], fifo)
        deadline = time.monotonic() + timeout
        while _digs(out / "run") < digs and ctl.poll() is None and sim.poll() is None:
            if time.monotonic() > deadline:
                doc["error"] = f"{digs} digs not done within {timeout:g} s"
                break
            time.sleep(0.2)
        if ctl.poll() is not None or sim.poll() is not None:
            doc["error"] = "a process exited before the digs were done"
    finally:
        if ctl is not None:
            doc["controller_stopped"] = time.monotonic()
            doc["exit"]["run"] = _stop(ctl)
        doc["exit"]["sim"] = _stop(sim)
        doc["digs"] = _digs(out / "run")
    return doc


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python tools/two_process.py", description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path, help="directory for the processes' output and the run")
    ap.add_argument("--digs", type=int, default=3)
    ap.add_argument("--channel", default=GROUP, help=f"multicast group (default {GROUP})")
    ap.add_argument("--soil", default="sand")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--command-timeout", type=float, metavar="S", help="the machine's (default: configs/sim.toml)")
    ap.add_argument("--timeout", type=float, default=600.0, metavar="S", help="for the digs (default 600)")
    a = ap.parse_args(argv)

    import can

    from wlctl.canbus import require_private_network

    try:
        require_private_network()
    except can.CanInitializationError as exc:
        print(f"two_process: {exc}", file=sys.stderr)
        return 2
    a.out.mkdir(parents=True, exist_ok=True)
    doc = run(a.out, a.channel, a.digs, a.soil, a.seed, a.command_timeout, a.timeout)
    (a.out / "two_process.json").write_text(json.dumps(doc, indent=1))
    print(json.dumps(doc))
    ok = doc["error"] is None and doc["digs"] >= a.digs and set(doc["exit"].values()) == {0}
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
