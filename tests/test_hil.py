"""Hardware-in-the-loop on real SocketCAN (issue 7): ``wlctl sim`` and ``wlctl run`` as separate processes on vcan0.

Needs AF_CAN and a ``vcan0`` interface; skipped otherwise (the ordinary suite on a kernel without
CAN).  Run them where vcan0 exists, or in a User-Mode Linux guest that has it::

    python tools/vcan_run.py -- .venv/bin/python -m pytest -m hil -p no:cacheprovider --require-hil -rs

(``--require-hil``, tests/conftest.py: a skipped HIL test fails instead; CI uses it.)

One scenario, in real time, shared by the tests below (module fixture ``hil``; about a minute):

1. the simulated loader starts and is on the bus (its JointAngles seen), then the controller
   (``--run-dir``, the planning worker on, ``--config``: the packaged controller.toml with its own
   ``plan_wait_s``, PLAN_WAIT_S) starts: it arms the machine (Mode Rearm, then Auto) and digs.
   Meanwhile this process injects replayed JointAngles frames (a repeated alive counter; one
   per 1.2 s, too few for a second sender) and JointAngles frames 7 bytes long, which the controller
   must drop and count, and sends the controller SIGUSR1 (the operator's re-arm), which it must
   refuse outside FAULT;
2. after two digs (``digs.jsonl`` has two lines with a soil estimate ``theta``) the simulator is
   stopped (SIGTERM: it prints its counters);
3. the controller must reach FAULT (ControllerStatus State 6, an input fault code) and send zero
   commands with Mode Off; with a restarted simulator on the bus it must stay so until SIGUSR1,
   then re-arm the machine (Rearm, then Auto) and start the next dig.  It is then stopped
   (SIGTERM: it prints its status JSON, with the decoder's counters);
4. the operator confirms at the machine (SIGUSR1 to the simulator: its Mode Off latch needs it), and
   a new controller on the same run directory (a service restart) re-arms the machine and digs on;
5. a third node (this process) attacks (issue 17, no keys): forged ControlCommands in Auto (valid
   CRC, alive counters interleaved with the controller's) while the machine is driven, then forged
   Rearms; after an operator re-arm (SIGUSR1 to both), ControlCommands with a corrupted CRC; after
   another, forged JointAngles (the boom 0.1 rad higher).  Each time the controller must fault
   BUS_INTEGRITY (code 7) and the machine stop and stay stopped; no forged Rearm re-arms it.

An operator re-arm after a FAULT is SIGUSR1 to both processes: the machine latched the controller's Mode
Off and re-arms only within 30 s of its operator's confirmation (``rearm_confirm_s``).  The controller sends Rearm
until the machine reports Armed (MachineMotion ``Latched``), then Auto, or Off after 100 reports of Latched
(FAULT MACHINE_LATCHED): the bus shows the outcome of every re-arm (``Scenario._handshake``), and the machine's count
of re-arms must equal the answered ones (a forged Rearm would add one).  In a stalled guest a Rearm frame can reach
the machine stale and be dropped (ciB5, ciF2: the controller drove a latched machine before the handshake); the
controller repeats it, and an unanswered re-arm is made again by the operator, the first controller's start-up
re-arm too (hil35: MACHINE_LATCHED 1.9 s after its start, before its first Auto).

Priorities (``_scheduling``): the simulator at SCHED_FIFO 60 (the machine is other hardware: its
command timeout then measures the controller alone), the controller at SCHED_FIFO 50 as
``drivers/wlctl.service`` runs it (with reset-on-fork), this process at nice 10.  A UML guest has
one CPU, and its system calls cost ~8 µs (no vDSO), so the loop takes several times its CPU share
on the 2-core gateway.

The machine's command timeout here is ``COMMAND_TIMEOUT_S`` (0.25 s; ``wlctl sim
--command-timeout``), not the 50 ms of ``configs/sim.toml``.  The Debian UML kernel is built
without kernel preemption (``CONFIG_PREEMPT_NONE``, ``HZ=100``): while any guest process is in the
kernel (page-ins through hostfs, process start-up, large page-fault runs), even a SCHED_FIFO task
waits.  The controller's overrun log measured such wake-ups up to 45 ms late when the worker
started, 40–160 ms late after a dig, and 1.4–2 s late while a new simulator process started (the
controller was in FAULT then). These are the emulator's stalls, not the controller's compute (its
longest cycle: 5–21 ms in the guest).  With a 50 ms timeout the machine timed out in 3 of 7 runs;
the tests report the overruns of both processes (``HIL scenario``
line in the log).  On a gateway with its own CPU and a preemptible kernel the 50 ms holds.

A third python-can socket in this
process listens to ControlCommand, ControllerStatus (and ControllerAuth's stamps) and decodes them with
:class:`wlctl.canbus.Decoder`.  ``WLCTL_HIL_KEEP=DIR`` copies the controller's run directory (CAN
logs, dig CSVs, digs.jsonl: a HIL run to replay) and the processes' status JSON into DIR afterwards.
"""

from __future__ import annotations

import bisect
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

CHANNEL = "vcan0"


def vcan_missing() -> str | None:
    """Why the HIL tests cannot run here, or None: an AF_CAN raw socket bound to vcan0."""
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (AttributeError, OSError) as exc:
        return f"no AF_CAN sockets on this kernel ({exc})"
    try:
        s.bind((CHANNEL,))
    except OSError as exc:
        return f"no {CHANNEL} interface ({exc}; sudo drivers/vcan-setup.sh)"
    finally:
        s.close()
    return None


MISSING = vcan_missing()
pytestmark = [
    pytest.mark.hil,
    pytest.mark.skipif(MISSING is not None, reason=f"HIL on SocketCAN: {MISSING}; run in the UML guest: "
                       "python tools/vcan_run.py -- .venv/bin/python -m pytest -m hil -p no:cacheprovider"),
]

import can  # noqa: E402
from canframes import forged  # noqa: E402
from wlctl.canbus import BusConfig, Decoder, Encoder, frame_id, load_database, open_bus  # noqa: E402  (after the marks)
from wlctl.canbus.codec import SECOND_SENDER_WINDOW_CYCLES  # noqa: E402
from wlctl.canbus.secoc import write_key  # noqa: E402
from wlctl.config import config_dir  # noqa: E402
from wlctl.control.loop import IDENTIFICATION  # noqa: E402
from wlctl.timing import MonotonicClock, wall_offset  # noqa: E402

REPLAYS = 5  # JointAngles frames replayed (repeated alive counter) ...
REPLAY_SPACING_S = 1.2 * SECOND_SENDER_WINDOW_CYCLES * 0.01  # ... this far apart: never three in the second-sender window
REPLAY_FRESH_S = 0.05  # s: a JointAngles frame is replayed only this soon after the kernel received it (< 100 ms)
FORGE_S = 2.0  # s each attack of the third node lasts
#: the machine's frames (10 ms cycles, configs/sim.toml [node]) from its stop to a still boom: 1 s of its own time, in
#: which the boom's rate (0.4 rad/s at most, 2 rad/s² and a 0.12 s lag: configs/sim.toml [actuators.boom]) runs down
#: to 1e-4 rad/s, a twentieth of its sensor noise
SETTLE_FRAMES = 100
AUTH_ID = frame_id("ControllerAuth")
BUS_INTEGRITY = 7  # FaultCode: a second sender on the bus
SHORT = 5  # JointAngles frames with DLC 7
BAD_CRC = 5  # ControlCommand frames with a corrupted checksum (to the machine)
DIGS = 2
RECOVERIES = 2  # operator re-arms (SIGUSR1) the digging phase may use after a FAULT (counted, flagged by a test)
STATE_FAULT, STATE_IDLE, STATE_DIG = 6, 0, 2
MODE = {"Off": 0, "Manual": 1, "Auto": 2, "Rearm": 3}
INPUT_FAULTS = {1, 2, 3}  # PRESSURES_MISSING, JOINTS_MISSING, BOTH_MISSING
JOINTS_MISSING = 2
RAMP_S = 1.0  # s, commands at zero after a fault within this (the ramp takes ≤ 0.4 s at 3 m/s², 10 ms cycles)
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
COMMAND_TIMEOUT_S = 0.25  # the machine's command timeout in the guest (module docstring)
#: the machine's frames (10 ms cycles) from a third node's first forged ControlCommands to its stop, at most, without
#: keys: it obeys them until the controller's next genuine frame (the counters interleaved: a second sender), 1-3 of
#: its cycles, or, if the controller stalls, until its command timeout; 3 more for the frames in flight
STOP_FRAMES = round(COMMAND_TIMEOUT_S / 0.01) + 3
#: s the first controller waits in IDLE for the worker's result of the previous dig (``[loop] plan_wait_s``, 60 s
#: by default): the guest has one CPU and no RT throttling (tools/vcan_run.py), so while the SCHED_FIFO loop and
#: machine overrun the worker (nice 10) gets no CPU, and a job of seconds can take minutes.  The second dig must be
#: dug on the first's plan and both identified, however long that takes; how long it took is in each dig's line
#: (identify_s, plan_s) and in the scenario's report line (``worker_s``).  The second controller (phases 4-5: the
#: bus, not the planner) waits for no plan: after each operator re-arm it must drive again at once.
PLAN_WAIT_S = {"ctl1": 400.0, "ctl2": 0.0}
#: s, the hang guard of the digging phase: two digs of ~25 s, each followed by the worker's job (its start-up in the
#: guest included), up to PLAN_WAIT_S["ctl1"] for the first.
DIGGING_S = 600.0


def _scheduling(role: str) -> list[str]:
    """The command prefix that gives ``role`` ("machine", "controller") its priority, when this process may set it
    (root; else nothing: the tests run, with less margin).

    The machine is other hardware on a real bus: the simulator runs at SCHED_FIFO 60, above everything, so that it
    sends on time and its command timeout measures the controller alone.  The controller runs at
    SCHED_FIFO 50 as drivers/wlctl.service runs it, with reset-on-fork: without it the planning worker would
    run its start-up (imports, seconds in a guest) at the loop's priority, and FIFO does not time-slice.
    Reset-on-fork also gives the recorder thread SCHED_OTHER, so this process (listener, injector, polling)
    runs at nice 10 (``_lower_this_process``) and the controller at nice 0: the recorder thread, which may
    hold the GIL the loop waits for, wins the CPU from this process and from the worker (nice 10)."""
    chrt = shutil.which("chrt")
    if os.geteuid() != 0 or chrt is None:
        return []
    if role == "machine":
        return [chrt, "--fifo", "--reset-on-fork", "60"]
    return ["nice", "-n", str(-os.nice(0)), chrt, "--fifo", "--reset-on-fork", "50"]


def _lower_this_process() -> None:
    """This thread (and the threads and processes it starts later) to nice 10 (``_scheduling``)."""
    if os.geteuid() == 0 and os.nice(0) < 10:
        os.nice(10 - os.nice(0))


def _wlctl_local(*args: str) -> list[str]:
    return [sys.executable, "-m", "wlctl.cli", *args]


def _wlctl(*args: str) -> list[str]:
    return [*_wlctl_local(*args), "--interface", "socketcan", "--channel", CHANNEL]


def _sim() -> list[str]:
    return _wlctl("sim", "--duration", "1800", "--command-timeout", str(COMMAND_TIMEOUT_S))


@dataclass
class Proc:
    """A wlctl process of the scenario, its output in files."""

    name: str
    popen: subprocess.Popen
    out: Path
    err: Path
    code: int | None = None
    doc: dict | None = None

    def stop(self, timeout: float = 20.0) -> dict | None:
        """SIGTERM (a clean stop), wait, parse the JSON it prints at exit."""
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
        try:
            self.code = self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            self.code = self.popen.wait()
        try:
            self.doc = json.loads(self.out.read_text())
        except ValueError:
            self.doc = None
        return self.doc

    def tail(self, lines: int = 30) -> str:
        text = self.err.read_text(errors="replace").splitlines() if self.err.exists() else []
        return f"--- {self.name} stderr (last {lines} lines) ---\n" + "\n".join(text[-lines:])


@dataclass
class Frame:
    t: float  # s, when it was on the bus on the scenario's clock: its kernel stamp on time.monotonic()'s base
    name: str
    values: dict
    stamp: float  # s, the kernel's receive timestamp (SocketCAN, wall clock): frame gaps, whatever this thread's lag
    received: float  # time.monotonic() when this thread read it (seconds after ``t`` in a loaded guest)


class Listener:
    """A listening node: ControlCommand and ControllerStatus on vcan0, decoded in a thread, and the stamps of the
    controller's authenticators (ControllerAuth: no signals of interest, ``values`` empty)."""

    def __init__(self):
        self.bus = open_bus(BusConfig("socketcan", CHANNEL), ["ControlCommand", "ControllerStatus", "ControllerAuth"])
        try:  # root: a larger receive buffer than the default ~280 frames (this thread may be held by the GIL)
            self.bus.socket.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, 1 << 20)
        except (AttributeError, OSError):
            pass
        self.decoder = Decoder()
        self._wall_minus_monotonic = time.time() - time.monotonic()  # the guest has no clock slewing
        self.frames: list[Frame] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="hil-listener", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is None:
                continue
            decoded = ("ControllerAuth", {}) if msg.arbitration_id == AUTH_ID else self.decoder.decode(msg)
            if decoded is not None:
                with self._lock:
                    self.frames.append(Frame(msg.timestamp - self._wall_minus_monotonic, *decoded, msg.timestamp,
                                             time.monotonic()))

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.bus.shutdown()

    def since(self, t0: float, name: str, t1: float = float("inf")) -> list[Frame]:
        with self._lock:
            return [f for f in self.frames if f.name == name and t0 <= f.t < t1]

    def caught_up(self, wall: float, timeout: float) -> float:
        """The bus time (``Frame.t``) of ``wall`` (``time.time()``), once this listener has every frame sent before it:
        that of its first frame the kernel stamped at or after ``wall`` (one socket queue, kernel order), waited for.
        A phase that ends on what another channel showed (a file in the run directory) ends here: the listener lags
        the bus by seconds in a loaded guest (ciB5: a status frame sent 4.2 s before the dig's record was still queued
        when the record appeared).  ``Frame.t`` is the frame's kernel stamp, not when this thread read it: a phase's
        start (``time.monotonic()`` at its action) is after every frame sent before the action, however late this
        thread reads them (ciG2: the restarted controller's phase took the stopped one's lagging "moving" statuses
        for its own, 15 s of lag, when ``t`` was the time of reading)."""
        hit = self.wait_for_frame(lambda f: f.stamp >= wall, timeout)
        if hit is None:
            raise RuntimeError(f"the listener received no frame sent after {wall:.3f} within {timeout:g} s")
        return hit.t

    def wait_for_frame(self, pred, timeout: float) -> Frame | None:
        """The first frame (any message) for which ``pred(frame)``, waiting up to ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while True:
            with self._lock:
                hit = next((f for f in self.frames if pred(f)), None)
            if hit is not None or time.monotonic() > deadline:
                return hit
            time.sleep(0.05)

    def wait_for(self, name: str, pred, t0: float, timeout: float) -> Frame | None:
        """The first ``name`` frame received at or after ``t0`` for which ``pred(values)``, waiting up to ``timeout`` s."""
        return self.wait_for_frame(lambda f: f.name == name and f.t >= t0 and pred(f.values), timeout)


def _wait_for_machine(timeout: float) -> float | None:
    """Seconds until a JointAngles frame (the simulator is on the bus), or None."""
    bus = open_bus(BusConfig("socketcan", CHANNEL), ["JointAngles"])
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < timeout:
            if bus.recv(0.2) is not None:
                return time.monotonic() - t0
        return None
    finally:
        bus.shutdown()


def _inject_input_faults(replays: int, short: int) -> dict:
    """Replay ``replays`` JointAngles frames as received (their alive counter repeated) and send ``short`` JointAngles
    frames 7 bytes long (built with the Encoder and truncated)."""
    bus = open_bus(BusConfig("socketcan", CHANNEL), ["JointAngles"])
    sent = {"replayed": 0, "short": 0}
    try:
        encoder = Encoder()
        for _ in range(short):
            msg = encoder.encode("JointAngles", {"BoomAngle": 0.0, "BucketAngle": 0.0, "BoomRate": 0.0, "BucketRate": 0.0})
            msg.data, msg.dlc = msg.data[:7], 7
            bus.send(msg)
            sent["short"] += 1
            time.sleep(0.05)
        while bus.recv(0) is not None:  # only fresh frames: a stale copy would be a jump, not a repeat
            pass
        while sent["replayed"] < replays:
            msg = bus.recv(1.0)
            if msg is None:
                break
            if time.time() - msg.timestamp > REPLAY_FRESH_S:  # this process was stalled: a copy this late would meet
                continue  # the decoder's silence rule (a resync accepts it), not its alive counter; take a fresh one
            bus.send(msg)  # at once, well before the machine's next frame 10 ms later
            sent["replayed"] += 1
            time.sleep(REPLAY_SPACING_S)
            while bus.recv(0) is not None:
                pass
    finally:
        bus.shutdown()
    return sent


def _inject_bad_checksums(count: int) -> dict:
    """``count`` ControlCommand frames (Encoder-built, Mode Off) with their CRC byte inverted, 10 ms apart."""
    bus = open_bus(BusConfig("socketcan", CHANNEL), ["ControlCommand"])
    try:
        encoder = Encoder()
        for _ in range(count):
            msg = encoder.encode("ControlCommand", {"TravelSpeedCmd": 0.0, "BoomRateCmd": 0.0, "BucketRateCmd": 0.0,
                                                    "Mode": "Off"})
            msg.data[7] ^= 0xFF
            bus.send(msg)
            time.sleep(0.01)
    finally:
        bus.shutdown()
    return {"forged": count}


def _third_node(message: str, seconds: float, change, copies: int = 2) -> dict:
    """A third node on vcan0: after each genuine frame of ``message`` it sends ``copies`` forged ones (the next alive
    counters, the signals ``change(genuine values)`` returns, a valid CRC: tests/canframes.py), until it has answered
    the genuine frames of ``seconds`` after its first forged ones were sent (kernel stamps: a guest that stalls this
    process, before its first forged frame or after, does not shorten the attack; at most 60 s of wall time).
    Returns how many it forged, the kernel stamps of the first and last genuine frames it answered (s), the wall-clock
    times just before its first forged frame, just after the first ones were sent (``first_sent``) and after its last
    (s; the genuine frames' stamps may be older by this process's lag in the guest: 1.36 s in ciH1; and the first
    forged frame may leave later than ``first_forged`` by as long again: stop 34's CI), ``time.time() -
    time.monotonic()`` (s, to place the node's monotonic times among the stamps), and (stamp s,
    BoomAngle rad, BoomRate rad/s) of the machine's JointAngles frames meanwhile (``boom``; read on after the attack
    until one stamped after its last forged frame, so a lagging reader has the whole attack)."""
    target, joints_id = frame_id(message), frame_id("JointAngles")
    db = load_database()
    spec, joints = db.get_message_by_frame_id(target), db.get_message_by_name("JointAngles")
    bus = open_bus(BusConfig("socketcan", CHANNEL), sorted({message, "JointAngles"}))
    seen = {"forged": 0, "first_stamp": None, "first_forged": None, "first_sent": None, "last_forged": None,
            "last_stamp": None, "boom": [], "wall_minus_monotonic": wall_offset(MonotonicClock())}
    try:
        while bus.recv(0) is not None:
            pass
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and (seen["first_sent"] is None
                                               or seen["last_stamp"] - seen["first_sent"] < seconds):
            msg = bus.recv(0.1)
            if msg is None:
                continue
            if msg.arbitration_id == joints_id:  # decoded afterwards: this process keeps up with the bus
                seen["boom"].append((msg.timestamp, bytes(msg.data)))
            if msg.arbitration_id == target:
                values = change(spec.decode(bytes(msg.data), decode_choices=False))
                if seen["first_forged"] is None:  # the wall clock, as the kernel's stamps: when the attack began
                    seen["first_forged"] = time.time()
                for step in range(1, copies + 1):
                    bus.send(forged(msg, step, **values))
                    seen["forged"] += 1
                seen["last_forged"] = time.time()
                if seen["first_sent"] is None:  # the first forged frames are on the bus by now
                    seen["first_sent"] = seen["last_forged"]
                if seen["first_stamp"] is None:
                    seen["first_stamp"] = msg.timestamp
                seen["last_stamp"] = msg.timestamp
        deadline = time.monotonic() + 30.0
        while seen["last_forged"] is not None and time.monotonic() < deadline:  # the backlog, to the attack's end
            msg = bus.recv(0.1)
            if msg is not None and msg.arbitration_id == joints_id:
                seen["boom"].append((msg.timestamp, bytes(msg.data)))
                if msg.timestamp > seen["last_forged"]:
                    break
    finally:
        bus.shutdown()
    seen["boom"] = [(stamp, *(joints.decode(data)[name] for name in ("BoomAngle", "BoomRate")))
                    for stamp, data in seen["boom"]]
    return seen


MARKER_ID = 0x1FFFFF00  # a 29-bit identifier no node of ours uses: the marks of a candump recording


def _mark(path: Path, n: int, timeout: float = 30.0) -> None:
    """Send marker frame ``n`` on vcan0 and wait until the candump recording ``path`` holds it: what was sent before
    the mark is recorded (candump writes each frame as it reads it; ``-L`` lines are flushed per frame)."""
    bus = can.Bus(interface="socketcan", channel=CHANNEL)
    try:
        bus.send(can.Message(arbitration_id=MARKER_ID, is_extended_id=True, data=bytes((n,))))
    finally:
        bus.shutdown()
    needle, deadline = f"{MARKER_ID:08X}#{n:02X}", time.monotonic() + timeout
    while needle not in path.read_text():
        if time.monotonic() > deadline:
            raise RuntimeError(f"candump did not record marker {n} within {timeout:g} s")
        time.sleep(0.05)


def _candump(path: Path) -> subprocess.Popen:
    """``candump -L vcan0`` (can-utils: another program's reading of the bus) writing to ``path``, recording from the
    moment this returns (a first marker frame seen in the file)."""
    candump = shutil.which("candump")
    if candump is None:
        raise RuntimeError("candump not found: apt-get install can-utils (.ci/run installs it)")
    # a bus monitor: a 4 MiB receive buffer (-r; root forces it past rmem_max) and, as root, SCHED_FIFO above the
    # controller (a monitor at this process's nice 10 dropped seconds of frames in the guest)
    prefix = [shutil.which("chrt"), "--fifo", "55"] if os.geteuid() == 0 and shutil.which("chrt") else []
    popen = subprocess.Popen([*prefix, candump, "-L", "-r", str(1 << 22), CHANNEL], stdout=path.open("w"),
                             stderr=subprocess.DEVNULL)
    for attempt in range(600):  # until candump's socket is bound: a marker sent before that is not seen
        try:
            _mark(path, attempt % 256, timeout=0.5)
            return popen
        except RuntimeError:
            if popen.poll() is not None:
                raise RuntimeError(f"candump exited with {popen.returncode}") from None
    popen.kill()
    raise RuntimeError("candump recorded none of its markers in 300 s")


def _digs(run_dir: Path) -> list[dict]:
    path = run_dir / "digs.jsonl"
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:
            pass
    return out


def _zero(values: dict) -> bool:
    return all(abs(values[k]) < 1e-6 for k in ("TravelSpeedCmd", "BoomRateCmd", "BucketRateCmd"))


@dataclass
class Scenario:
    """What the scenario saw, phase by phase (module docstring); ``errors[phase]`` if a phase could not finish."""

    tmp: Path
    run_dir: Path
    key_file: Path | None = None  # authenticated frames (both processes get the key), or none
    listener: Listener | None = None
    procs: list[Proc] = field(default_factory=list)
    t: dict[str, float] = field(default_factory=dict)
    injected: dict = field(default_factory=dict)
    attacks: dict[str, dict] = field(default_factory=dict)  # the third node's, by name (_third_node's record)
    third_node_rearms: list[str] = field(default_factory=list)  # the operator's re-arms in phase 5, why
    restart_recoveries: list[dict] = field(default_factory=list)  # operator re-arms of ctl2 as it started (phase 4)
    rearms_pressed_again: list[float] = field(default_factory=list)  # phase 3: s after sim2_up, a refused re-arm's
    # per simulator, the outcome of every re-arm handshake of a controller with it (_handshake): armed, unanswered
    handshakes: dict[str, list[str]] = field(default_factory=dict)
    recoveries: list[dict] = field(default_factory=list)  # operator re-arms of ctl1 (digging): when, after which FAULT
    digs: list[dict] = field(default_factory=list)
    replays: dict[str, list[dict]] = field(default_factory=dict)  # the replays' largest relative θ difference per dig
    summaries: dict[str, dict] = field(default_factory=dict)  # wlctl replay's summary of each recording (_replayed)
    late_reports: dict[str, int] = field(default_factory=dict)  # the candump replay's InputsLate outcomes
    errors: dict[str, str] = field(default_factory=dict)
    candump: subprocess.Popen | None = None
    _fault_since: float = 0.0  # s (monotonic): a FAULT of ctl1 after this one is not yet cleared
    sim1: Proc | None = None
    sim2: Proc | None = None
    ctl1: Proc | None = None
    ctl2: Proc | None = None

    def start(self, name: str, args: list[str], role: str) -> Proc:
        out, err = self.tmp / f"{name}.json", self.tmp / f"{name}.err"
        popen = subprocess.Popen([*_scheduling(role), *args], stdout=out.open("w"), stderr=err.open("w"),
                                 stdin=subprocess.DEVNULL, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        proc = Proc(name, popen, out, err)
        self.procs.append(proc)
        return proc

    def keyed(self, command: list[str]) -> list[str]:
        """``command`` with the scenario's key file, if it has one."""
        return command if self.key_file is None else [*command, "--key-file", str(self.key_file)]

    def controller(self, name: str) -> list[str]:
        """``wlctl run`` on the scenario's run directory, with the packaged controller.toml but ``name``'s
        PLAN_WAIT_S."""
        config = self.tmp / f"{name}.toml"
        config.write_text((config_dir() / "controller.toml").read_text() + f"\n[loop]\nplan_wait_s = {PLAN_WAIT_S[name]}\n")
        return self.keyed(_wlctl("run", "--run-dir", str(self.run_dir), "--duration", "1800", "--config", str(config)))

    def need(self, phase: str) -> None:
        """Fail (not skip) a test whose phase did not finish."""
        if phase in self.errors:
            logs = "\n".join(p.tail() for p in self.procs)
            pytest.fail(f"HIL phase {phase!r} did not finish: {self.errors[phase]}\n{logs}")

    # ---- the phases

    def run(self) -> None:
        _lower_this_process()
        self.listener = Listener()
        self.candump = _candump(self.tmp / "candump.log")  # an independent recording of the whole bus (can-utils)
        self.t["start"] = time.monotonic()
        for phase in (self.digging, self.machine_lost, self.machine_back, self.controller_restarted, self.third_node):
            try:
                phase()
            except (AssertionError, RuntimeError, OSError, ValueError) as exc:
                self.errors[phase.__name__] = f"{type(exc).__name__}: {exc}"
                break
        self.t["end"] = time.monotonic()
        if self.errors:  # a phase did not finish: its processes stop now, not at the module's end (a simulator left
            for proc in self.procs:  # sending on vcan0 put 6928 frames into the canplayer test's recording, ciA3)
                if proc.popen.poll() is None:
                    proc.stop()
        _mark(self.tmp / "candump.log", 255)  # everything until here is in the recording
        self.candump.send_signal(signal.SIGINT)
        self.candump.wait(10)

    def digging(self) -> None:
        self.sim1 = self.start("sim1", self.keyed(_sim()), "machine")
        up = _wait_for_machine(60.0)
        if up is None:
            raise RuntimeError("the simulator sent no JointAngles within 60 s")
        self.t["sim1_up"] = time.monotonic()
        self.ctl1 = self.start("ctl1", self.controller("ctl1"), "controller")
        self.t["ctl1_started"], started = time.monotonic(), time.time()
        self._handshake(self.sim1, started)  # its first, read from the bus's record once Auto is there
        auto, since, deadline = None, self.t["ctl1_started"], self.t["ctl1_started"] + 60.0
        while auto is None and time.monotonic() < deadline:
            auto = self.listener.wait_for("ControlCommand", lambda v: v["Mode"] == MODE["Auto"], since, 0.5)
            fault = self.listener.wait_for("ControllerStatus", lambda v: v["State"] == STATE_FAULT, since, 0)
            if auto is None and fault is not None and len(self.recoveries) < RECOVERIES:
                # A FAULT before the first Auto (hil35: MACHINE_LATCHED, the start-up re-arm went unanswered): the
                # operator re-arms, as after any FAULT while digging (counted, reported)
                since = self._clear_fault(fault, self.sim1, self.ctl1, self.recoveries, digs=0)
                deadline += 30.0
        if auto is None:
            raise RuntimeError(f"the controller sent no ControlCommand in Auto within 60 s (re-arms: {self.recoveries})")
        self.t["ctl1_auto"] = auto.t
        self.injected.update(_inject_input_faults(REPLAYS, SHORT))
        deadline, since = time.monotonic() + DIGGING_S, time.monotonic()
        while time.monotonic() < deadline:
            self.digs = _digs(self.run_dir)
            if len(self.digs) >= DIGS or self.ctl1.popen.poll() is not None:
                break
            recent = time.monotonic() - 0.15  # a DIG status this thread read just now (however late it was sent)
            if "ctl1_rearm_refused" not in self.t and self.listener.wait_for_frame(
                    lambda f: f.name == "ControllerStatus" and f.received >= recent and f.values["State"] == STATE_DIG, 0):
                self.ctl1.popen.send_signal(signal.SIGUSR1)  # operator re-arm while digging: refused, counted
                self.t["ctl1_rearm_refused"] = time.monotonic()
            fault = self.listener.wait_for("ControllerStatus", lambda v: v["State"] == STATE_FAULT, since, 0)
            if fault is not None and len(self.recoveries) < RECOVERIES:
                # The machine stopped driving (e.g. its command timeout): re-arm as an operator would, go on digging;
                # test_controller_keeps_the_machine_armed reports it.
                since = self._clear_fault(fault, self.sim1, self.ctl1, self.recoveries, digs=len(self.digs))
                deadline += 40.0
            time.sleep(0.25)
        if len(self.digs) < DIGS:
            faults = [f.values for f in self.listener.since(self.t["ctl1_started"], "ControllerStatus")
                      if f.values["State"] == STATE_FAULT][:1]
            raise RuntimeError(f"{len(self.digs)} of {DIGS} digs recorded in {DIGGING_S:g} s (first FAULT status: {faults})")
        self.t["digs_done"] = self.listener.caught_up(time.time(), 30.0)
        self._fault_since = since

    def _clear_fault(self, fault, sim: Proc, ctl: Proc, log: list[dict], **noted) -> float:
        """Re-arm ``ctl`` (and ``sim``) as an operator would after ``fault`` (its FAULT ControllerStatus), recorded in
        ``log`` with ``noted``; the time it left that FAULT (a new FAULT is one after it: a lagging listener still shows
        this one)."""
        time.sleep(RAMP_S)  # re-arm needs the commands at zero
        log.append({"t": round(fault.t - self.t[f"{ctl.name}_started"], 2), **noted,
                    "fault_code": int(fault.values["FaultCode"])})
        rearmed, rearmed_wall = time.monotonic(), time.time()
        self.operator_rearm(sim, ctl)
        log[-1]["handshake"] = self._handshake(sim, rearmed_wall)
        left = self.listener.wait_for("ControllerStatus", lambda v: v["State"] != STATE_FAULT, rearmed, 30)
        return left.t if left is not None else time.monotonic()

    def _handshake(self, sim: Proc, since: float) -> str:
        """The outcome of the controller's re-arm of ``sim`` begun after ``since`` (wall clock, ``time.time()``), as the
        bus shows it in the kernel's stamps (the listener keeps every frame: called after the fact, it reads the
        record): the controller's Rearm commands followed by Auto (the machine reported Armed: ``armed``) or by Off
        (``unanswered``: FAULT, MACHINE_LATCHED or another, before the machine reported Armed), or ``none`` (no Rearm
        within 30 s); kept in ``handshakes[sim.name]``."""
        outcome = "none"
        rearm = self.listener.wait_for_frame(lambda f: f.name == "ControlCommand" and f.stamp >= since
                                             and f.values["Mode"] == MODE["Rearm"], 30)
        if rearm is not None:
            after = self.listener.wait_for_frame(lambda f: f.name == "ControlCommand" and f.stamp > rearm.stamp
                                                 and f.values["Mode"] != MODE["Rearm"], 30)
            outcome = "armed" if after is not None and after.values["Mode"] == MODE["Auto"] else "unanswered"
        self.handshakes.setdefault(sim.name, []).append(outcome)
        return outcome

    def machine_lost(self) -> None:
        # A controller already in FAULT (a stall of the guest faulted it at the end of the digging phase, after the
        # re-arms that phase may use: ciY, stop 25) latches that fault's code: cleared first, so that what it faults
        # on next is the machine's loss.
        fault = self.listener.wait_for("ControllerStatus", lambda v: v["State"] == STATE_FAULT, self._fault_since, 0)
        if fault is not None:
            self._clear_fault(fault, self.sim1, self.ctl1, self.recoveries, digs=len(self.digs))
        killed = time.time()
        self.sim1.stop()
        self.t["sim1_killed"] = self.listener.caught_up(killed, 30.0)
        fault = self.listener.wait_for("ControllerStatus", lambda v: v["State"] == STATE_FAULT, self.t["sim1_killed"], 5)
        if fault is None:
            raise RuntimeError("no ControllerStatus with State FAULT within 5 s of the simulator's stop")
        self.t["ctl1_fault"] = fault.t
        time.sleep(RAMP_S + 0.5)

    def machine_back(self) -> None:
        self.t["sim2_started"] = time.monotonic()
        self.sim2 = self.start("sim2", self.keyed(_sim()), "machine")
        if _wait_for_machine(60.0) is None:
            raise RuntimeError("the restarted simulator sent no JointAngles within 60 s")
        self.t["sim2_up"] = time.monotonic()
        time.sleep(2.0)  # inputs back: the controller must stay in FAULT, Mode Off, until the operator re-arms
        self.t["ctl1_rearm"], rearmed = time.monotonic(), time.time()
        self.ctl1.popen.send_signal(signal.SIGUSR1)  # the operator's re-arm (systemctl kill -s USR1 wlctl)
        # A stall of the guest as the re-arm arrives leaves the controller's inputs missing, and it refuses the re-arm
        # (counted; hilD, stop 32: a 2.5 s stall): no Rearm on the bus, and the operator presses again (reported)
        for _ in range(2):
            if self.listener.wait_for_frame(lambda f: f.name == "ControlCommand" and f.stamp >= rearmed
                                            and f.values["Mode"] == MODE["Rearm"], 5) is not None:
                break
            self.rearms_pressed_again.append(round(time.monotonic() - self.t["sim2_up"], 1))
            self.ctl1.popen.send_signal(signal.SIGUSR1)
        self._handshake(self.sim2, rearmed)
        self._digs_on_then_stop(self.ctl1, self.t["ctl1_rearm"], 30, "the re-armed controller")

    def controller_restarted(self) -> None:
        # ctl1's clean stop ended in Mode Off: the machine is latched, and the operator confirms at the machine that
        # the new controller may re-arm it (again every 20 s while it starts: the confirmation lasts 30 s)
        self.sim2.popen.send_signal(signal.SIGUSR1)
        self.ctl2 = self.start("ctl2", self.controller("ctl2"), "controller")
        self.t["ctl2_started"], started = time.monotonic(), time.time()
        moving, since = None, self.t["ctl2_started"]
        for _ in range(3):
            moving = self.listener.wait_for("ControllerStatus", lambda v: v["State"] not in (STATE_IDLE, STATE_FAULT),
                                            self.t["ctl2_started"], 20)
            if moving is not None:
                break
            fault = self.listener.wait_for("ControllerStatus", lambda v: v["State"] == STATE_FAULT, since, 0)
            if fault is None:
                self.sim2.popen.send_signal(signal.SIGUSR1)
                continue
            # A stall of the guest faulted it while it started (ciA3: 3 s without a frame on the bus, then
            # BOTH_MISSING in IDLE): the operator re-arms both, as in the digging phase (counted, reported).
            since = self._clear_fault(fault, self.sim2, self.ctl2, self.restart_recoveries)
        if moving is None:
            raise RuntimeError("the restarted controller did not leave IDLE within 60 s")
        self.t["ctl2_moving"] = moving.t
        self._handshake(self.sim2, started)  # its first, from the bus's record (it took 10-35 s to start)
        time.sleep(1.5)  # it drives the machine

    def third_node(self) -> None:
        """Phase 5 (module docstring): each attack, then the controller's BUS_INTEGRITY fault it must cause."""
        self._attack("commands", lambda: _third_node("ControlCommand", FORGE_S,
                                                     lambda v: {"BoomRateCmd": 0.4, "Mode": MODE["Auto"]}))
        self._attack("rearms", lambda: _third_node("ControlCommand", FORGE_S, lambda v: {"Mode": MODE["Rearm"]}),
                     fault=False)
        self._recover("after_rearms")
        self._attack("bad_crc", lambda: {"first_stamp": time.time(), **_inject_bad_checksums(BAD_CRC)})
        self._recover("after_bad_crc")
        self._attack("joints", lambda: _third_node("JointAngles", FORGE_S,
                                                   lambda v: {"BoomAngle": v["BoomAngle"] + 0.1}))
        time.sleep(RAMP_S)
        self.t["ctl2_stopped"] = self.listener.caught_up(time.time(), 30.0)
        self.ctl2.stop()
        self.sim2.stop()

    def _attack(self, name: str, run, fault: bool = True) -> None:
        """Attack ``name`` (``run()``: its record, with the kernel-time stamp of its first frame) on a controller that
        drives the machine; with ``fault``, its FAULT BUS_INTEGRITY.  In the guest a stall may have faulted the
        controller first (a machine timeout, then MOTION): a FAULT keeps its code, so the operator re-arms and the
        attack is made again (once).  ``sent``: the frames it forged over every attempt (another node's frames the
        controller may count)."""
        sent = 0
        for attempt in range(2):
            self.t[name] = time.monotonic()
            attack = self.attacks[name] = run()
            sent = attack["sent"] = sent + attack["forged"]
            if attack["first_stamp"] is None:
                raise RuntimeError(f"the third node saw no frame to forge ({name})")
            if not fault:
                return
            if self._await_bus_integrity(name, attack):
                return
            if attempt == 0:
                self._recover(f"{name}_again")
        raise RuntimeError(f"no FAULT BUS_INTEGRITY within 30 s of the third node's attack {name!r}")

    def _await_bus_integrity(self, name: str, attack: dict) -> bool:
        """The controller's FAULT BUS_INTEGRITY after attack ``name`` began (in the timeline, ``fault_after_s``: its
        kernel stamp less ``first_sent``, the wall-clock time after the first forged frames were sent, an upper bound
        of their sending: negative if the third node paused after sending); False if the controller was in FAULT
        already when the attack began."""
        hit = self.listener.wait_for("ControllerStatus", lambda v: v["State"] == STATE_FAULT, self.t[name], 30)
        while hit is not None and hit.values["FaultCode"] != BUS_INTEGRITY:
            if hit.stamp <= attack["first_stamp"] + 0.05:  # a FAULT of its own before the attack reached it
                return False
            hit = self.listener.wait_for("ControllerStatus", lambda v: v["State"] == STATE_FAULT
                                         and v["FaultCode"] == BUS_INTEGRITY, hit.t, 30)
        if hit is None:
            return False
        self.t[f"{name}_fault"] = hit.t
        attack["fault_after_s"] = round(hit.stamp - attack.get("first_sent", attack["first_stamp"]), 4)
        return True

    def _recover(self, name: str) -> None:
        """The operator's re-arm once the third node has gone: both processes, then the controller drives again.  A
        re-arm the machine did not take (its Rearm frames dropped stale in a stalled guest: the controller's handshake
        went unanswered, FAULT MACHINE_LATCHED) is made again, once, as an operator would."""
        for _ in range(2):
            time.sleep(RAMP_S)  # re-arm needs the commands at zero
            self.t[name], rearmed = time.monotonic(), time.time()
            self.third_node_rearms.append(name)
            self.operator_rearm(self.sim2, self.ctl2)
            if self._handshake(self.sim2, rearmed) != "unanswered":
                break
            name = f"{name}_again"
        moving = self.listener.wait_for("ControllerStatus", lambda v: v["State"] not in (STATE_IDLE, STATE_FAULT),
                                        self.t[name], 30)
        if moving is None:
            raise RuntimeError(f"the controller did not drive again after the operator's re-arm ({name})")
        time.sleep(1.0)

    @staticmethod
    def operator_rearm(sim: Proc, ctl: Proc) -> None:
        """The operator re-arms: confirms at the machine, then re-arms the controller (``systemctl kill -s USR1``)."""
        sim.popen.send_signal(signal.SIGUSR1)
        time.sleep(0.2)  # the machine takes the confirmation in its next cycle
        ctl.popen.send_signal(signal.SIGUSR1)

    def _digs_on_then_stop(self, ctl: Proc, t0: float, timeout: float, what: str) -> None:
        """Wait until ``ctl`` leaves IDLE and FAULT after ``t0`` (the next dig), let it run 1 s more, stop it."""
        moving = self.listener.wait_for("ControllerStatus", lambda v: v["State"] not in (STATE_IDLE, STATE_FAULT),
                                        t0, timeout)
        if moving is None:
            seen = [f.values["State"] for f in self.listener.since(t0, "ControllerStatus")]
            doc = ctl.stop() or {}  # a clean stop: its status says what IDLE waited for
            at_stop = {k: doc.get(k) for k in ("state", "waiting_for", "fault", "last_fault", "digs", "counters", "worker")}
            raise RuntimeError(f"{what} did not leave IDLE within {timeout:g} s: states {sorted(set(seen))} in "
                               f"{len(seen)} ControllerStatus frames since, listener alive {self.listener.alive}; "
                               f"at stop {at_stop}")
        self.t[f"{ctl.name}_moving"] = moving.t
        time.sleep(1.0)
        self.t[f"{ctl.name}_stopped"] = self.listener.caught_up(time.time(), 30.0)
        ctl.stop()

    def close(self) -> None:
        for popen in [p.popen for p in self.procs] + ([self.candump] if self.candump is not None else []):
            if popen.poll() is None:
                popen.kill()
                popen.wait()
        if self.listener is not None:
            self.listener.close()


@pytest.fixture(scope="module")
def warm_file_cache(tmp_path_factory) -> float:
    """s to plan once (``wlctl plan``) and import the worker's job, in a process of its own, before the first scenario.

    The guest reads the virtualenv from the host through hostfs, and its kernel (UML, not preemptible) does that
    reading for a process's page faults with every other task waiting, the SCHED_FIFO controller and machine
    included.  The first planning worker's start-up (CasADi, fatrop, scipy: 390 MB of packages on disk) faulted
    them in while the first scenario's controller ran; every HIL failure on a stalled guest so far was in that
    scenario, the one with keys (ciP, ciS, ciW, ciY, stops 23–25), the second one finding them in the guest's page
    cache.  A real gateway has its files on local storage and a preemptible kernel; the cache is warmed here so both
    scenarios start alike."""
    t0 = time.monotonic()
    out = tmp_path_factory.mktemp("warm") / "plan.json"
    for command in (_wlctl_local("plan", "--json", str(out)),
                    [sys.executable, "-c", "import wlctl.control.worker.job, wlctl.canbus.secoc"]):
        subprocess.run(command, check=True, capture_output=True, timeout=600)
    return time.monotonic() - t0


@pytest.fixture(scope="module", params=["keys", "no_keys"])
def hil(tmp_path_factory, request, warm_file_cache):
    """The scenario twice: with authenticated frames (a key file, mode 0600, for both processes) and without."""
    tmp = tmp_path_factory.mktemp(f"hil-{request.param}")
    key_file = None
    if request.param == "keys":
        key_file = tmp / "can.key"
        write_key(key_file)
    scenario = Scenario(tmp, tmp / "run", key_file)
    try:
        scenario.run()
        yield scenario
    finally:
        scenario.close()
        keep = os.environ.get("WLCTL_HIL_KEEP")
        if keep and scenario.run_dir.exists():  # after the run: fsyncs to a UML guest's hostfs stall the whole guest
            keep = Path(keep) / request.param
            shutil.copytree(scenario.run_dir, keep / "run", dirs_exist_ok=True)
            for path in [*tmp.glob("*.json"), *tmp.glob("*.err"), *tmp.glob("candump.log")]:  # summaries, logs
                shutil.copy(path, keep)
        spent = {k: round(v - scenario.t["start"], 1) for k, v in scenario.t.items()} if "start" in scenario.t else {}
        spent["operator_rearms_while_digging"] = scenario.recoveries
        spent["operator_rearms_of_the_restarted_controller"] = scenario.restart_recoveries
        spent["operator_rearms_pressed_again_machine_back"] = scenario.rearms_pressed_again
        spent["rearm_handshakes"] = scenario.handshakes
        spent["third_node"] = {name: {k: v for k, v in a.items() if k != "boom"}
                               for name, a in scenario.attacks.items()}
        if "commands" in scenario.attacks and scenario.sim2 is not None and scenario.sim2.doc is not None:
            spent["third_node"]["commands"]["frames_to_stop"] = _frames_to_stop(scenario, "commands")
        if "sim1_killed" in scenario.t:
            spent["command_gaps_over_timeout"] = command_gaps_over_timeout(scenario)
            spent["command_gaps_over_timeout_received"] = command_gaps_over_timeout(scenario, received=True)
        spent["replay_theta_rel_diff"] = scenario.replays
        spent["candump_late_reports"] = scenario.late_reports
        spent["worker_s"] = [[d.get("identify_s"), d.get("plan_s")] for d in scenario.digs]  # per dig (wall)
        spent["warm_file_cache_s"] = round(warm_file_cache, 1)
        reporter = request.config.pluginmanager.get_plugin("terminalreporter")
        capture = request.config.pluginmanager.get_plugin("capturemanager")
        if reporter is not None and capture is not None:  # in the log when the tests pass too (CI: they ran, how long)
            with capture.global_and_fixture_disabled():
                reporter.write_line(f"\nHIL scenario ({request.param}) timeline (s since start): {spent}")
                for proc in scenario.procs:
                    doc = proc.doc or {}
                    timing = doc.get("loop") or {"tick_max_s": doc.get("tick_max_s")}
                    reporter.write_line(f"HIL {proc.name} timing: {timing}; last overruns: "
                                        f"{timing.get('last_overruns', doc.get('last_overruns'))}")


# --------------------------------------------------------------------------- the tests


def test_two_digs_identified_and_planned(hil):
    """Two complete digs on real SocketCAN, each recorded with the worker's soil estimate; the second dug a worker plan."""
    hil.need("digging")
    digs = hil.digs[:DIGS]
    assert [d["index"] for d in digs] == [1, 2]
    for d in digs:  # what every line promises (wlctl.control.loop.IDENTIFICATION) ...
        assert d["identification"] in IDENTIFICATION, d
        assert (d["identification"] == "identified") == isinstance(d["theta"], dict), d
    for d in digs:  # ... and what this scenario needs: a worker that takes each dig (held while it starts up)
        assert d["identification"] == "identified" and d["theta"]["gamma"] > 0 and d["worker_error"] is None, d
    assert digs[0]["plan"] == "template" and digs[1]["plan"].startswith("worker:"), [d["plan"] for d in digs]
    assert (hil.run_dir / digs[1]["csv"]).is_file()
    status = [f.values for f in hil.listener.since(hil.t["ctl1_started"], "ControllerStatus", hil.t["digs_done"])]
    assert max(s["DigCount"] for s in status) >= DIGS
    hil.need("machine_back")
    doc = hil.ctl1.doc
    assert doc is not None, hil.ctl1.tail()
    assert doc["counters"]["plans_used"] >= 1 and doc["digs"] >= DIGS, doc["counters"]
    assert doc["worker"]["completed"] >= DIGS, doc["worker"]


def test_controller_arms_the_machine_first(hil):
    """Mode Rearm before Auto: the machine cleared its start-up latch."""
    hil.need("digging")
    modes = [f.values["Mode"] for f in hil.listener.since(hil.t["ctl1_started"], "ControlCommand", hil.t["ctl1_auto"] + 0.01)]
    assert modes[0] == MODE["Rearm"] and modes[-1] == MODE["Auto"], modes[:10]
    hil.need("machine_lost")
    assert hil.sim1.doc is not None, hil.sim1.tail()
    assert hil.sim1.doc["counters"]["rearm"] >= 1, hil.sim1.doc["counters"]


def command_gaps_over_timeout(hil, received: bool = False) -> list[float]:
    """The gaps (s) between the controller's ControlCommand frames while it drove the first machine that reached
    the machine's command timeout (COMMAND_TIMEOUT_S), by the kernel's receive timestamps, or with ``received`` by
    when the listening node received them.  The two differ in the guest: the kernel stamps a frame on receipt but
    hands it to the sockets in the network softirq, which waits behind the real-time machine and controller, and the
    machine's socket and the listener's get it in the same pass (the listener's own lag can only add gaps).  With
    keys a command is valid for the machine once its authenticator arrived (the next ControllerAuth after it, sent in
    the same cycle): a gap runs from a command to the authenticator of the next one, which in a guest that preempts
    the controller between its two frames can be the longer by up to a period of the machine's."""
    t0, t1 = hil.t["ctl1_started"], hil.t["sim1_killed"]
    when = (lambda f: f.received) if received else (lambda f: f.stamp)
    times = [when(f) for f in hil.listener.since(t0, "ControlCommand", t1)]
    if hil.key_file is None:
        valid = times
    else:
        auths = [when(f) for f in hil.listener.since(t0, "ControllerAuth")]
        valid = [auths[i] for i in (bisect.bisect_left(auths, t) for t in times) if i < len(auths)]
    return [round(b - a, 3) for a, b in zip(times, valid[1:]) if b - a >= COMMAND_TIMEOUT_S]


def test_controller_keeps_the_machine_armed(hil):
    """The machine stopped only on its command timeout or on the controller's Mode Off after a FAULT (each one an
    operator re-arm), and each timeout is a real gap of at least COMMAND_TIMEOUT_S in the controller's commands as
    the nodes on the bus got them: by the kernel's stamps or, where the kernel handed them to the sockets late, by a
    listening node's receipt (with keys, to the next command's authenticator: :func:`command_gaps_over_timeout`):
    the machine's safety stop is right whatever the load.

    Whether the controller keeps every gap below the timeout is real-time behaviour of the guest on its host, not
    something a test can require of a shared machine: the gaps are in the log's HIL scenario line
    (``command_gaps_over_timeout``), and the operator re-arms they caused (``operator_rearms_while_digging``)."""
    hil.need("machine_lost")
    assert hil.sim1.doc is not None, hil.sim1.tail()
    stops = dict(hil.sim1.doc["stops"])
    assert set(stops) <= {"timeout", "mode_off"} and stops.get("mode_off", 0) <= len(hil.recoveries), stops
    gaps = max(command_gaps_over_timeout(hil), command_gaps_over_timeout(hil, received=True), key=len)
    assert stops.get("timeout", 0) <= len(gaps), (
        f"the machine stopped on its timeout {stops['timeout']} times, the bus shows {len(gaps)} command gaps "
        f"that long ({gaps}); machine: stop times {hil.sim1.doc['stop_times']}, verifier {hil.sim1.doc['auth']}, "
        f"last overruns {hil.sim1.doc['last_overruns']}\n" + "\n".join(p.tail(10) for p in (hil.sim1, hil.ctl1)))


def test_injected_input_frames_rejected_and_counted(hil):
    """Replayed JointAngles (repeated alive counter, one per 1.2 s) and 7-byte frames from a third node: dropped and
    counted by the controller's decoder, no fault (too few for a second sender)."""
    hil.need("digging")
    assert hil.injected == {"replayed": REPLAYS, "short": SHORT}
    faults = [f for f in hil.listener.since(hil.t["ctl1_started"], "ControllerStatus", hil.t["digs_done"])
              if f.values["State"] == STATE_FAULT and f.values["FaultCode"] in (JOINTS_MISSING, BUS_INTEGRITY)]
    assert not faults, faults[0].values  # the injected JointAngles never made the genuine ones count as missing
    hil.need("machine_back")
    decoder = hil.ctl1.doc["decoder"]
    assert decoder["wrong_dlc"] == SHORT, decoder  # with keys too: a frame that is not 8 bytes is the decoder's
    if hil.key_file is None:
        # Each replay is rejected for its alive counter: as a repeat when it arrives before the machine's next frame,
        # as a jump (alive_skipped) when the scheduler lets that frame in first.  How many land which way depends on
        # the load, so only the sum is asserted.
        assert decoder["alive_repeated"] + decoder["alive_skipped"] >= REPLAYS, decoder
    else:  # a copy of a genuine frame in its cycle: one of the two is verified, the other dropped (counted)
        assert decoder["unverified"] >= REPLAYS, decoder
    assert decoder["second_sender"] == 0 and hil.ctl1.doc["second_sender"] is None, decoder


def test_bad_checksum_rejected_and_stops_the_machine(hil):
    """ControlCommand frames with a corrupted CRC from a third node: rejected and counted by the machine, which stops
    (latched); the controller receives frames with its own identifier and faults BUS_INTEGRITY.  With keys the
    machine drops them unverified (their MAC fails first) and stops: on a second sender (three dropped within the
    window, tests/test_loop_faults.py) or on the controller's Mode Off after its fault, whichever comes first (a race
    of a few cycles between the two processes; both are right).  The frames counted are those of every attempt
    (``sent``: a guest stall that faulted the controller first makes the attack again, Scenario._attack; ciP3), the
    stop the one after the last attempt began."""
    hil.need("third_node")
    sim = hil.sim2.doc
    assert hil.sim2.code == 0 and sim is not None, hil.sim2.tail()
    sent = hil.attacks["bad_crc"]["sent"]
    stops = [reason for t, reason in sim["stop_times"] if hil.t["bad_crc"] <= t <= hil.t["after_bad_crc"]]
    if hil.key_file is None:
        assert sim["decoder"]["bad_checksum"] == sent, sim["decoder"]
        assert stops == ["bad_checksum"], sim["stop_times"]
    else:
        assert sim["decoder"]["bad_checksum"] == 0 and sim["decoder"]["unverified"] >= sent, sim["decoder"]
        assert stops in (["bus_integrity"], ["mode_off"]), sim["stop_times"]
    assert hil.listener.decoder.counters["bad_checksum"] == sent  # the listening node saw them as bad too
    assert "bad_crc_fault" in hil.t


def test_machine_lost_controller_faults_with_zero_commands(hil):
    """Simulator gone: FAULT with an input fault code, the commands ramp to zero, then Mode Off, and the controller
    keeps sending them.  How soon it faults is real-time behaviour of the guest (``sim1_killed`` → ``ctl1_fault`` in
    the scenario's timeline), not asserted; how many frames a loaded guest sends in a window is not either."""
    hil.need("machine_lost")
    t_kill, t_fault = hil.t["sim1_killed"], hil.t["ctl1_fault"]
    assert t_fault > t_kill
    status = [f.values for f in hil.listener.since(t_fault, "ControllerStatus", hil.t.get("sim2_started", t_fault + 2))]
    assert {s["State"] for s in status} == {STATE_FAULT}
    assert {s["FaultCode"] for s in status} <= INPUT_FAULTS, {s["FaultCode"] for s in status}
    later = hil.listener.since(t_fault + RAMP_S, "ControlCommand", hil.t.get("sim2_started", t_fault + 1.5))
    assert len(later) >= 2, f"{len(later)} ControlCommand frames after the fault: the controller must keep sending"
    assert all(_zero(f.values) and f.values["Mode"] == MODE["Off"] for f in later), later[0].values


def test_machine_back_no_silent_resume(hil):
    """The restarted simulator is back on the bus: until the operator re-arms, the controller stays in FAULT with
    zero commands, Mode Off."""
    hil.need("machine_back")
    window = (hil.t["sim2_up"], hil.t["ctl1_rearm"])
    status = hil.listener.since(window[0], "ControllerStatus", window[1])
    commands = hil.listener.since(window[0], "ControlCommand", window[1])
    assert status and {f.values["State"] for f in status} == {STATE_FAULT}
    assert len(commands) >= 2 and all(_zero(f.values) and f.values["Mode"] == MODE["Off"] for f in commands)


def test_operator_rearm_sigusr1(hil):
    """SIGUSR1 (the operator's re-arm): refused while digging (counted), accepted in FAULT with the machine back:
    Mode Rearm, then Auto, and the next dig starts."""
    hil.need("machine_back")
    commands = hil.listener.since(hil.t["ctl1_rearm"], "ControlCommand", hil.t["ctl1_stopped"])
    modes = [f.values["Mode"] for f in commands]
    assert MODE["Rearm"] in modes and MODE["Auto"] in modes, modes[:20]
    assert modes.index(MODE["Rearm"]) < modes.index(MODE["Auto"])
    assert any(not _zero(f.values) for f in commands if f.values["Mode"] == MODE["Auto"])
    doc = hil.ctl1.doc
    assert hil.ctl1.code == 0 and doc is not None, hil.ctl1.tail()
    assert "ctl1_rearm_refused" in hil.t, "the controller never reached DIG: no re-arm sent outside FAULT"
    # the one while digging, and any the operator pressed again after a stall made the controller refuse it
    assert doc["counters"]["rearms"] == 1 + len(hil.recoveries), (doc["counters"], hil.recoveries)
    assert doc["counters"]["rearms_refused"] == 1 + len(hil.rearms_pressed_again), (
        doc["counters"], hil.rearms_pressed_again)
    assert doc["last_fault"] in ("PRESSURES_MISSING", "JOINTS_MISSING", "BOTH_MISSING"), doc
    assert doc["stop_reason"] == "SIGTERM"


def test_restarted_controller_rearms_and_digs_on(hil):
    """A new ``wlctl run`` on the same run directory (a service restart) re-arms the machine (Rearm, then Auto) and
    starts the next dig."""
    hil.need("controller_restarted")
    window = (hil.t["ctl2_started"], hil.t["commands"])  # until the third node's first attack
    commands = hil.listener.since(window[0], "ControlCommand", window[1])
    modes = [f.values["Mode"] for f in commands]
    assert MODE["Rearm"] in modes and MODE["Auto"] in modes
    assert modes.index(MODE["Rearm"]) < modes.index(MODE["Auto"])
    assert any(not _zero(f.values) for f in commands if f.values["Mode"] == MODE["Auto"])
    hil.need("third_node")
    sim = hil.sim2.doc
    assert hil.sim2.code == 0 and sim is not None, hil.sim2.tail()
    # latched at start, cleared by ctl1's re-arm; latched again (Mode Off) when ctl1 stopped, cleared by ctl2 after
    # the operator's confirmation; then the operator's re-arms of ctl2 if a stall faulted it as it started, and of the
    # third node's phase: each re-arm the controllers' handshake saw answered (Rearm, then Auto) is one of the
    # machine's, and they are all there (ctl1's, ctl2's start, the recoveries)
    handshakes = hil.handshakes["sim2"]
    assert len(handshakes) == 2 + len(hil.restart_recoveries) + len(hil.third_node_rearms), (
        handshakes, hil.restart_recoveries, hil.third_node_rearms)
    assert sim["counters"]["rearm"] == handshakes.count("armed"), (sim["counters"], handshakes)
    assert hil.ctl2.code == 0 and hil.ctl2.doc is not None and hil.ctl2.doc["stop_reason"] == "SIGTERM", hil.ctl2.tail()


def _replayed_like_the_live_digs(hil, summary: dict, source: str, digs: int = DIGS) -> None:
    """The replay of ``source`` found the first ``digs`` (two) live digs, with the plans the live controller dug, and
    identified a soil from each; how far its estimates are from the live worker's (the largest relative difference per dig,
    over the parameters the live identification could identify from that dig, and over those it flagged
    ``not_identifiable``, which any value along a flat valley of the fit explains as well; and in units of the live
    estimate's σ, as relative differences mislead for a parameter at a bound near zero) is in the scenario's report
    line (``replay_theta_rel_diff``), not asserted: the guest stalls the live controller
    (its first cycle 20–40 ms, seconds at times), and a log does not show everything such a stall did (a first
    cycle sent after a later deadline, authenticators gone stale on a stall of more than their 1 s window), while in
    virtual time, and on a bus recording built with late frames, late commands and skipped deadlines, the replay
    reproduces its run exactly (tests/test_replay.py, tests/test_demo.py)."""
    assert len(summary["digs"]) >= digs and len(hil.digs) >= DIGS, (summary["controller"], summary["digs"])
    diffs = []
    for replayed, live in zip(summary["digs"][:digs], hil.digs[:digs]):
        assert replayed["index"] == live["index"] and replayed["plan"] == live["plan"], (replayed, live)
        assert live["identification"] == "identified", live  # test_two_digs_identified_and_planned says why not
        assert replayed["theta"] is not None and replayed["theta"].keys() == live["theta"].keys(), replayed
        flat = {k for k, flags in (live.get("flags") or {}).items() if "not_identifiable" in flags}
        rel = {k: abs(replayed["theta"][k] - v) / max(abs(v), 1e-9) for k, v in live["theta"].items()}
        largest = {"identifiable": 0.0, "not_identifiable": 0.0, "in_sigma": 0.0}
        for k, d in rel.items():
            kind = "not_identifiable" if k in flat else "identifiable"
            largest[kind] = max(largest[kind], float(f"{d:.2g}"))
            sigma = (live.get("stderr") or {}).get(k)
            if sigma:
                in_sigma = abs(replayed["theta"][k] - live["theta"][k]) / sigma
                largest["in_sigma"] = max(largest["in_sigma"], float(f"{in_sigma:.2g}"))
        diffs.append(largest)
    hil.replays[source] = diffs


def _replayed(hil, source: str) -> dict:
    """``wlctl replay``'s summary of the scenario's ``source``, "run directory" (as recorded) or "candump" (the bus
    recording, ``--soil sand``), run once per scenario."""
    if source not in hil.summaries:
        hil.need("third_node")  # every process stopped: the logs are closed
        out = hil.tmp / f"replay-{source.replace(' ', '-')}.json"
        args = [str(hil.run_dir)] if source == "run directory" else [str(hil.tmp / "candump.log"), "--soil", "sand"]
        done = subprocess.run([sys.executable, "-m", "wlctl.cli", "replay", *args, "--json", str(out)],
                              capture_output=True, text=True, timeout=600)
        assert out.exists(), done.stderr[-3000:]
        hil.summaries[source] = {"code": done.returncode, "summary": json.loads(out.read_text()),
                                 "stderr": done.stderr[-3000:]}
    return hil.summaries[source]


def test_the_hil_log_replays_to_the_live_digs(hil):
    """The run directory the HIL controllers recorded (CAN logs, digs.jsonl), fed to ``wlctl replay`` as it is: the
    first two digs are found again, with their plans, across the controller's restart (_replayed_like_the_live_digs)."""
    done = _replayed(hil, "run directory")
    assert done["code"] == 0, done["stderr"]
    summary = done["summary"]
    assert summary["digs_found"] >= DIGS, summary
    assert summary["controller"]["restarts"] == 1, summary["controller"]  # ctl1, then ctl2 on the same run directory
    _replayed_like_the_live_digs(hil, summary, "run directory")



def test_a_candump_recording_of_the_scenario_replays_to_the_live_digs(hil):
    """``candump -L vcan0`` recorded the whole scenario (no direction flags; the third node's frames and, with keys,
    the authenticators among them): ``wlctl replay`` of it finds the first two digs again, with the plans the live
    controller dug (_replayed_like_the_live_digs).  The live controller read the frames stamped up to each cycle's
    deadline, which the recording tells by its commands' times and the controllers' InputsLate frames (a frame the
    kernel stamped in time but queued to the socket late; a first cycle's deadline: docs/control.md "Input
    sampling"), so the replay cuts the recording where the controller did, frames that arrived while it computed
    included.

    What a bus recording cannot show: with keys, a stall longer than the authenticators' window makes the live
    controller drop a backlog the recording shows as fresh; and the operator's re-arm, a local input.  The digs the live controller made before
    the first FAULT an operator cleared in the digging phase (a stall of the guest: ``operator_rearms_while_digging``
    in the scenario's line) are compared, all of them when there was none; the run directory, which records the
    reads and the re-arms, is held to every dig (test_the_hil_log_replays_to_the_live_digs)."""
    summary = _replayed(hil, "candump")["summary"]
    assert summary["log"]["cycles_from"] == "recorded" and summary["controller"]["restarts"] >= 1, summary["log"]
    hil.late_reports = summary["log"]["late_reports"]
    _replayed_like_the_live_digs(hil, summary, "candump", min([DIGS] + [r["digs"] for r in hil.recoveries]))


def test_a_candump_recording_replays_to_the_soil_estimates_of_the_run_directory(hil):
    """The controllers' InputsLate frames (drivers/README.md "Late reads") tell the replay of the bus recording which
    frames each cycle read where the stamps cannot (frames the guest's softirq queued late, a first cycle that
    overran): every InputsLate names a frame the recording holds, and the soil estimates of the digs it compares
    (those before an operator's re-arm, which only the run directory records) are the live ones the run directory
    holds (digs.jsonl), to far below their precision: every parameter the live identification could identify within
    1e-3 of its standard error (those flagged ``not_identifiable`` lie anywhere along a flat valley of the fit).  The
    relative differences are in the HIL report line (replay_theta_rel_diff): 0 in most runs, at most 1.4e-6
    (7.5e-8 σ) in the others up to stop 32.  So is the replay's check of each report's count
    (candump_late_reports, "inconsistent"), reported, not asserted: in ciJ5 one report of 7 (keys) did not match
    while the estimates were exact, and it is not explained (stop 32's note)."""
    bus = _replayed(hil, "candump")["summary"]
    reports = bus["log"]["late_reports"]
    assert reports["used"] >= 2 and reports["unmatched"] == 0, reports  # 2: the processes' first cycles
    digs = min([DIGS] + [r["digs"] for r in hil.recoveries])
    assert len(bus["digs"]) >= digs and len(hil.digs) >= digs
    for replayed, live in zip(bus["digs"][:digs], hil.digs[:digs]):
        assert replayed["index"] == live["index"] and replayed["theta"] is not None, (replayed, live)
        flat = {k for k, flags in (live.get("flags") or {}).items() if "not_identifiable" in flags}
        sigma = live.get("stderr") or {}
        far = {k: (v, live["theta"][k], sigma.get(k)) for k, v in replayed["theta"].items()
               if k not in flat and sigma.get(k) and abs(v - live["theta"][k]) > 1e-3 * sigma[k]}
        assert not far, (replayed["index"], far)


def test_the_sample_log_plays_with_canplayer():
    """can-utils' canplayer plays tests/data/sand-1dig.log onto vcan0 (its interface name can0 mapped there), and
    candump records every frame of it, bytes unchanged."""
    sample = Path(__file__).parent / "data" / "sand-1dig.log"
    canplayer = shutil.which("canplayer")
    assert canplayer is not None, "canplayer not found: apt-get install can-utils (.ci/run installs it)"
    with tempfile.TemporaryDirectory() as tmp:
        captured = Path(tmp) / "captured.log"
        candump = _candump(captured)
        try:
            subprocess.run([canplayer, "vcan0=can0", "-I", str(sample)], check=True, timeout=120)
            _mark(captured, 255)  # every frame canplayer sent is recorded before this one
        finally:
            candump.send_signal(signal.SIGINT)
            candump.wait(10)
        frames = [line.split()[2] for line in captured.read_text().splitlines()]
        frames = [f for f in frames if not f.startswith(f"{MARKER_ID:08X}#")]
    expected = [line.split()[2] for line in sample.read_text().splitlines()]
    assert frames == expected, (len(frames), len(expected))


# --------------------------------------------------------------------------- a third node on the bus (issue 17)


def _boom_after(attack: dict) -> list[tuple[float, float, float]]:
    """(stamp s, BoomAngle rad, |BoomRate| rad/s) of the machine's JointAngles over the attack: from its last frame
    before the third node's first forged frames were sent (``first_sent``) to its last forged frame (wall-clock times:
    the genuine frames it answered may be older, ciH1, and the node may pause before it sends, stop 34's CI)."""
    before = [stamp for stamp, _, _ in attack["boom"] if stamp <= attack["first_sent"]]
    t0, t1 = (before[-1] if before else attack["first_sent"]), attack["last_forged"]
    return [(stamp, angle, abs(rate)) for stamp, angle, rate in attack["boom"] if t0 <= stamp <= t1]


def _machine_stop(hil, name: str) -> float | None:
    """The wall-clock time (s) of the machine's first stop since attack ``name`` began, from its own record
    (``stop_times``, node time = the guest's ``time.monotonic``, placed among the kernel stamps by the third node's
    bracketed wall-clock offset); None if it did not stop."""
    stops = [t for t, _ in hil.sim2.doc["stop_times"] if t >= hil.t[name]]
    return stops[0] + hil.attacks[name]["wall_minus_monotonic"] if stops else None


def _frames_to_stop(hil, name: str) -> int | None:
    """How many of the machine's JointAngles frames the third node saw stamped from its first forged frames' sending
    (``first_sent``) to the machine's stop (:func:`_machine_stop`): the cycles the machine may have obeyed the
    forgery; None if it did not stop or nothing was forged."""
    stop = _machine_stop(hil, name)
    if stop is None or hil.attacks[name]["first_sent"] is None:
        return None
    return sum(hil.attacks[name]["first_sent"] <= stamp < stop for stamp, _, _ in hil.attacks[name]["boom"])


def _boom_after_stop(attack: dict, stop: float) -> list[tuple[float, float, float]]:
    """:func:`_boom_after` from :data:`SETTLE_FRAMES` of the machine's frames after its ``stop`` (wall clock s) to the
    attack's last forged frame: the machine's time, not the third node's, so neither a third node paused before it
    sent nor a machine that stalled and caught up puts the boom's run-down in the span.  Too short (fewer than two
    frames) if the stop came within the attack's last SETTLE_FRAMES frames."""
    after = [(stamp, angle, abs(rate)) for stamp, angle, rate in attack["boom"] if stop <= stamp]
    return [frame for frame in after[SETTLE_FRAMES:] if frame[0] <= attack["last_forged"]]


def _assert_boom_still(boom: list[tuple[float, float, float]]) -> None:
    """The boom stood still over ``boom`` (:func:`_boom_after`, :func:`_boom_after_stop`): every rate below 0.01 rad/s,
    and the angle moved less than 0.01 rad between its first and last frames.  The angle is the evidence over the
    whole span however few of the machine's frames a loaded guest let the third node see (at the forged 0.4 rad/s,
    25 ms of motion would move it so far); at least two frames, so the span is not empty."""
    assert len(boom) >= 2, boom
    rates, angles = [rate for _, _, rate in boom], [angle for _, angle, _ in boom]
    span = (boom[0][0], boom[-1][0])
    assert max(rates) < 0.01 and max(angles) - min(angles) < 0.01, (span, max(rates), max(angles) - min(angles))


def test_forged_commands_fault_the_controller_and_stop_the_machine(hil):
    """Forged ControlCommands in Auto (boom 0.4 rad/s, valid CRC, alive counters interleaved with the controller's)
    while the controller drives the machine: the controller receives its own identifier from another node and faults
    BUS_INTEGRITY; the machine stops and its boom stays still while the forgery goes on.  Without keys the machine
    stops on the interleaved counters (at once: faster than the controller's Mode Off, which waits for its ramp); with
    keys it drops every forged frame and stops on its second-sender rule or on the controller's Mode Off, whichever
    comes first (a race between two processes, as in the bad-CRC attack).  The controller counts the frames with its
    identifier it received (``own_id``): in a guest that stalls it for longer than its socket buffer holds, the
    kernel drops some, so the count is at most what the third node sent.  The machine's stop is taken from its own
    record (:func:`_machine_stop`): without keys it obeyed the forged frames for at most STOP_FRAMES of its cycles
    after they were sent; from SETTLE_FRAMES of its cycles after its stop to the attack's end the boom stood still."""
    hil.need("third_node")
    attack = hil.attacks["commands"]
    assert attack["forged"] > 50 and "commands_fault" in hil.t, attack
    stop = _machine_stop(hil, "commands")
    window = {k: attack[k] for k in ("first_sent", "last_forged")}
    assert stop is not None and stop <= attack["last_forged"], (stop, window, hil.sim2.doc["stop_times"])
    _assert_boom_still(_boom_after_stop(attack, stop))
    sim, ctl = hil.sim2.doc, hil.ctl2.doc
    if hil.key_file is None:  # it obeyed the forged 0.4 rad/s until its stop
        obeyed = _frames_to_stop(hil, "commands")
        assert obeyed <= STOP_FRAMES, (obeyed, stop, window)
        assert sim["stops"].get("bus_integrity", 0) + sim["stops"].get("alive_repeated", 0) == 1, sim["stops"]
        assert sim["decoder"]["alive_implausible"] >= 1, sim["decoder"]
    else:  # every forged frame dropped unverified, none applied: the boom never sped up toward their 0.4 rad/s, not
        # even before the stop (the genuine commands' motion runs down; 0.05 rad/s: what the controller's own
        # acceleration can add in the few cycles before the machine stops)
        stops = [reason for t, reason in sim["stop_times"] if hil.t["commands"] <= t <= hil.t["rearms"]]
        assert stops in (["bus_integrity"], ["mode_off"]), sim["stop_times"]
        assert sim["decoder"]["unverified"] >= attack["forged"], sim["decoder"]
        moving = [rate for _, _, rate in _boom_after(attack)]
        assert moving and max(moving) <= moving[0] + 0.05, (moving[0], max(moving))
    sent = sum(hil.attacks[name]["sent"] for name in ("commands", "rearms", "bad_crc"))  # each attempt's frames
    assert 0 < ctl["decoder"]["own_id"] <= sent, (sent, ctl["decoder"])


def test_a_forged_rearm_does_not_rearm_the_machine(hil):
    """Forged Rearm frames after the machine stopped: refused without the operator's confirmation (counted); the boom
    stays still."""
    hil.need("third_node")
    attack = hil.attacks["rearms"]
    assert attack["forged"] > 50, attack
    sim = hil.sim2.doc
    if hil.key_file is None:
        assert sim["counters"]["rearm_unconfirmed"] >= 1, sim["counters"]  # forged Rearms that decoded: refused
    else:
        assert sim["counters"]["rearm_unconfirmed"] == 0, sim["counters"]  # none passed the MAC
    # only the operator's: one per re-arm handshake of a controller the machine answered (Rearm, then Auto on the bus)
    assert sim["counters"]["rearm"] == hil.handshakes["sim2"].count("armed"), (sim["counters"], hil.handshakes)
    _assert_boom_still(_boom_after(attack))


def test_forged_joint_angles_fault_the_controller(hil):
    """Forged JointAngles (the boom 0.1 rad higher, counters interleaved with the machine's): the controller finds the
    second sender and faults BUS_INTEGRITY; the machine is latched by its Mode Off."""
    hil.need("third_node")
    attack = hil.attacks["joints"]
    assert attack["forged"] > 50 and "joints_fault" in hil.t, attack
    ctl = hil.ctl2.doc
    evidence = "alive_implausible" if hil.key_file is None else "unverified"
    assert ctl["second_sender"] == "JointAngles" and ctl["decoder"][evidence] >= 3, ctl["decoder"]
    assert ctl["counters"]["faults"] >= 3 and ctl["last_fault"] == "BUS_INTEGRITY", ctl["counters"]
    assert hil.sim2.doc["fault"] is not None  # stopped, latched
