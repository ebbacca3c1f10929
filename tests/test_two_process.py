"""Two processes without kernel CAN (issue 12): ``wlctl sim`` and ``wlctl run`` on python-can's ``udp_multicast``
bus, in a private network namespace: three digs, no fault.

One scenario in real time, shared by the tests below (module fixture ``two``; about a minute, marked ``netns``)::

    python tools/netns_run.py -- python tools/two_process.py --digs 3 --out DIR

(``tools/two_process.py``: the machine starts, the controller starts once the machine's frames are on the
bus, both are stopped with SIGTERM after the third dig, each prints its status JSON.)  The machine runs
at SCHED_FIFO 60 and the controller at SCHED_FIFO 50, as in ``tests/test_hil.py``: the machine is other
hardware, which a CPU-bound process beside the test cannot delay; without the priorities such a process
made the controller fault on its inputs' 30 ms timeout.  So the test needs root (a network namespace
and SCHED_FIFO) and is skipped otherwise, with the reason; ``--require-netns`` (tests/conftest.py) makes
the skip a failure (CI).  The machine's command timeout is the 50 ms of ``configs/sim.toml``.

Asserted are outcomes, not timing: the digs done and recorded, the controller never in FAULT, both
processes stopped cleanly, the machine armed once and never stopped while the controller drove it (its
one stop: the command timeout after the controller's last command, Mode Off), and each bus discarding
its own sent frames, which udp_multicast hands back (``FilteredBus``).  The processes' overruns and the
machine's stops are printed (``two-process`` lines in the log).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NETNS_RUN = ROOT / "tools" / "netns_run.py"
DIGS = 3


def netns_missing() -> str | None:
    """Why the scenario cannot run here, or None: root, a network namespace and SCHED_FIFO in it."""
    if os.geteuid() != 0:
        return "needs root: a network namespace (unshare -n) and SCHED_FIFO priorities for the two processes"
    probe = subprocess.run([sys.executable, str(NETNS_RUN), "--", "chrt", "--fifo", "1", "true"],
                           capture_output=True, text=True)
    if probe.returncode != 0:
        return f"no network namespace with SCHED_FIFO here (exit {probe.returncode}): {probe.stderr.strip()}"
    return None


MISSING = netns_missing()
pytestmark = [
    pytest.mark.netns,
    pytest.mark.skipif(MISSING is not None, reason=f"two processes on udp_multicast in a network namespace: {MISSING}"),
]


@pytest.fixture(scope="module")
def two(tmp_path_factory, request):
    """The scenario's output: ``{"result": two_process.json, "run": controller status, "sim": machine status,
    "digs": digs.jsonl records}``."""
    out = tmp_path_factory.mktemp("two-process")
    done = subprocess.run([sys.executable, str(NETNS_RUN), "--", sys.executable, str(ROOT / "tools" / "two_process.py"),
                           "--digs", str(DIGS), "--out", str(out)], capture_output=True, text=True, timeout=900)
    docs = {"exit": done.returncode, "stderr": done.stderr}
    for name in ("two_process", "run", "sim"):
        try:
            docs[name] = json.loads((out / f"{name}.json").read_text())
        except (OSError, ValueError):
            docs[name] = None
    path = out / "run" / "digs.jsonl"
    docs["digs"] = [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []
    reporter = request.config.pluginmanager.get_plugin("terminalreporter")
    capture = request.config.pluginmanager.get_plugin("capturemanager")
    if reporter is not None and capture is not None:  # in the log when the tests pass too
        with capture.global_and_fixture_disabled():
            run, sim = docs["run"] or {}, docs["sim"] or {}
            reporter.write_line(f"\ntwo-process: {docs['two_process']}")
            reporter.write_line(f"two-process controller: digs {run.get('digs')}, faults "
                                f"{run.get('counters', {}).get('faults')}, loop {run.get('loop')}")
            reporter.write_line(f"two-process machine: counters {sim.get('counters')}, stops {sim.get('stop_times')}, "
                                f"tick_max_s {sim.get('tick_max_s')}, last overruns {sim.get('last_overruns')}")
    assert docs["two_process"] is not None, f"tools/two_process.py wrote no result (exit {done.returncode}):\n" \
                                            f"{done.stderr}"
    return docs


def test_three_digs_without_a_fault(two):
    result, run = two["two_process"], two["run"]
    assert result["error"] is None and result["exit"] == {"run": 0, "sim": 0} and two["exit"] == 0, result
    assert result["priorities"] is True
    assert [d["index"] for d in two["digs"][:DIGS]] == list(range(1, DIGS + 1))
    assert run["digs"] >= DIGS and run["stop_reason"] == "SIGTERM"
    assert run["counters"]["faults"] == 0 and run["last_fault"] == "NONE" and run["state"] != "FAULT", run["counters"]


def test_the_machine_was_armed_once_and_stopped_only_after_the_controller(two):
    """Never stopped while the controller drove it; its one stop the controller's last command (Mode Off: it ends on a
    clean stop, and the machine latches it), on the machine's clock after the controller's SIGTERM."""
    sim, stopped = two["sim"], two["two_process"]["controller_stopped"]
    assert sim["counters"]["rearm"] == 1 and sim["counters"]["auto_refused"] == 0, sim["counters"]
    assert sim["mode"] == "Off" and sim["fault"] == "mode_off"
    (t, reason), = sim["stop_times"]
    assert reason == "mode_off" and t >= stopped, (sim["stop_times"], stopped)


def test_each_process_discards_its_own_frames_and_rejects_none(two):
    """udp_multicast hands every bus its own sent frames: the FilteredBus discards them (counted; the controller's,
    which it receives by identifier to find another sender of them, as echoes), nothing reaches the decoders as a
    rejection, which would stop the machine or fault the controller (``own_id``: BUS_INTEGRITY)."""
    run, sim = two["run"], two["sim"]
    assert run["bus"]["filtered"] > 0 and sim["filtered"] > 0
    assert sim["stops"] == {"mode_off": 1} and run["decoder"]["unknown_id"] == sim["decoder"]["unknown_id"] == 0
    assert run["decoder"]["own_id"] == 0 and run["decoder"]["second_sender"] == 0 and run["second_sender"] is None
