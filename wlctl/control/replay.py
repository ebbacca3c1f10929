"""Log replay: a recorded CAN log fed through the controller in virtual time (``wlctl replay``).

    summary = replay(["run/can/can-000001.log", "run/can/can.log"], soil, env, commands_path="cmds.log")

**Reading**: :func:`wlctl.control.logread.read_log` (every frame in order; bad, truncated and reordered
ones skipped and reported).  Frames that are not controller inputs (``INPUT_MESSAGES``) are not fed (a
live controller's socket filter drops them), except as cycle marks (below) and a third node's frames with the
controller's identifiers in a controller's own log (the live controller received them: a second sender).

**Cycles.**  The controller runs one :meth:`ControlLoop.cycle` per group of input frames:

* a log holding the controller's ``ControlCommand`` frames (recorded by ``wlctl run`` or ``wlctl demo --run-dir``,
  or ``candump -L`` on the bus of a live run: no direction flags, the frames as they arrived) is cut at the recorded
  cycles' deadlines by the frames' timestamps: the live controller read the frames stamped up to its cycle's
  deadline (with keys: whose authenticator was), and the deadlines follow from the commands' times
  (docs/control.md "Input sampling"), so each group is exactly what the live controller read in that cycle; its
  own log also shows a frame it read a cycle late (logged after that cycle's command, stamped before its deadline), and
  a bus recording the controller's InputsLate frames (the first frame a cycle read late: it and every later frame were
  read by that cycle or a later one; :func:`_late_reads`, counted in ``log.late_reports``).
  The controller's frames are told by their CAN identifiers, not by the log's R/T flag (:func:`_recorded_cycles`);
* any other log (a machine recorded by candump) is cut on a grid of the loop period from its first
  input frame: each group is the input frames with a timestamp in [t_k, t_k + period) (to 1 ns).

The loop runs on a :class:`~wlctl.timing.VirtualClock` stepping one period per group, a recorded
cycle at its recorded deadline (so the deadlines the live loop skipped after an overrun are skipped
here too and every timeout sees the recorded time), on
:class:`ReplayBus`: ``recv`` hands out the group's frames, ``send`` writes what the controller
sends to the commands log (python-can :class:`can.Logger`, format by suffix) with the virtual
time as timestamp.  Decoding, estimation, the dig state machine, the pile map, the dig records,
the prediction errors, the worker's identification and planning are those of ``wlctl run``.  The
worker runs in wall time: after the cycle that submits a job, the replay waits for its result
(:meth:`PlanningWorker.settle`) before the next cycle, so the result is handed to the loop in the
same cycle in every replay.  The commands log and the summary are therefore byte-identical between
two replays of the same log (the summary holds no wall-clock times).

A recorded ``wlctl run`` also holds its ControllerStatus frames, sent in every cycle its state
changed.  The replayed loop then *follows* them (:class:`RecordedTransitions`, the dig controller's
transition policy): each transition of the
dig cycle (IDLE → APPROACH → DIG → EXIT → CARRY → DUMP → IDLE) is taken, with its entry actions, in
the cycle the recorded controller took it, not on the loop's own conditions, so one lost or
corrupted frame cannot put the replay a cycle out of step with the machine in the log.  Faults are
the replayed loop's own; it is re-armed before the cycle in which the recorded controller left
FAULT (an operator's re-arm is not on the bus, its effect is).  ``recorded_dig_starts``,
``rearms_replayed`` count them.  A log without them (grid cycles) runs the state machine freely.

A run directory can hold the traffic of several controller processes (a service restart on the same
``--run-dir``).  A restart is recognised in the log (:func:`recorded_restarts`): a gap of more than
``RESTART_GAP_S`` in the recorded ControlCommand frames, ended by a command with Mode = Rearm (a live
loop sends one every period, in every state; a new process starts by re-arming the machine).  From
there a new loop is replayed, as ``wlctl run`` starts one: from the last soil estimate, its digs
numbered on from the last recorded one, a new decoder, the start template plan and the pile map the
previous process left (a live restart rebuilds it from ``pile.jsonl``: :mod:`wlctl.control.rundir`),
on a period grid of its own (``controller.restarts``).  The worker is the same one (a live restart
starts a new one, whose planner's first solve is cold: plan iterations may differ, the optimum not).

Limits: the replayed controller commands nothing; it follows the machine the log recorded.  Its
state machine reproduces a recorded ``wlctl run`` (same inputs per cycle, same decisions) up to
the worker's timing; for a log of a machine dug by an operator it sees the digs only if the machine
moved as the controller would have moved it.
"""

from __future__ import annotations

import bisect
import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import can

from ..canbus import INPUT_MESSAGES, Decoder, checksum, frame_id, load_database
from ..canbus.secoc import SENDERS, sealed_at
from ..canbus.messages import (COMMAND, LATE, LATE_COUNT_MAX, LATE_IDS, LATE_SLOTS, LATE_STAMP_CODES,
                               LATE_STAMP_MODULUS_S, STATUS, command_of, late_of, late_stamp_code, status_state)
from ..timing import VirtualClock
from .dig import own_conditions
from .loop import ControlLoop
from .logread import log_paths, read_log
from .states import LoopSettings, State

log = logging.getLogger(__name__)

#: s: a gap in the recorded controller's ControlCommand frames longer than this, ended by a command with
#: Mode = Rearm, is a restart of the controller process (a live loop sends one every period, in every state).
RESTART_GAP_S = 0.5
#: s: a frame stamped within this of a deadline is at it (a virtual-time run stamps on the deadline; float grid).
SAME_TIME_S = 1e-9
#: s: candump writes stamps to the microsecond; the controller compared the kernel's (nanoseconds) with its deadline, so
#: a recorded frame within this of a deadline may have been on either side of it (InputsLate's count allows for it).
LOG_STAMP_RESOLUTION_S = 1e-6

@dataclass
class Cycle:
    """One controller cycle of the replay: the input frames it reads and, for a recorded ``wlctl run``, the
    State values the recorded controller reported in it (ControllerStatus, sent on every change)."""

    frames: list[can.Message] = field(default_factory=list)
    recorded_states: list[int] = field(default_factory=list)
    sent: float | None = None  # s, timestamp of the recorded ControlCommand that closed it
    due: float | None = None  # s, its deadline (the frames' time base: docs/control.md "Input sampling")
    first: bool = False  # the first cycle of a controller process (the log's first, or a restart's)
    mode: str | None = None  # that command's Mode (the DBC's name: "Off", "Manual", "Auto", "Rearm")
    late_report: str | None = None  # its InputsLate in a bus recording: "used", "unmatched" or "inconsistent"


def cycle_groups(frames: list[can.Message], period: float) -> tuple[list[Cycle], str]:
    """The controller cycles of the log (module docstring) and how they were cut: "recorded" or "grid"."""
    inputs = {frame_id(name) for name in INPUT_MESSAGES}
    if any(m.arbitration_id == frame_id(COMMAND) for m in frames):
        cycles = _recorded_cycles(frames, period, inputs)
        if cycles:
            return cycles, "recorded"
    fed = [m for m in frames if m.arbitration_id in inputs]
    if not fed:
        return [], "grid"
    t0 = fed[0].timestamp
    cycles = [Cycle() for _ in range(int(math.floor((fed[-1].timestamp - t0) / period + 1e-7)) + 1)]
    for m in fed:
        cycles[int(math.floor((m.timestamp - t0) / period + 1e-7))].frames.append(m)  # 1e-7 periods: float grid
    return cycles, "grid"


def _slot(stamp: float, period: float) -> int:
    """The number of the last deadline at or before ``stamp`` (s; 1e-7 periods: a virtual-time log stamps on it)."""
    return math.floor(stamp / period + 1e-7)


def _recorded_cycles(frames: list[can.Message], period: float, inputs: set[int]) -> list[Cycle]:
    """The cycles of a log holding the controller's commands (module docstring, "Cycles"): one per ControlCommand with
    a valid checksum, due at the deadline :class:`~wlctl.timing.CycleSchedule` gave it, each reading the input frames
    sampled after the previous cycle's deadline and up to its own (the timestamp of the frame that released each, :func:`releases`).

    In a controller's own log (direction flags) the received frames are logged in the order the process read them,
    between its commands: a frame logged after a cycle's command was read by a later cycle, whatever its stamp (the
    kernel stamps a frame on receipt, and a loaded system may queue it to the socket after the cycle read: the first
    cycle due at or after its sampling time whose command follows it reads it).

    The deadlines follow from the commands' times, in slots of one period on the frames' clock: the time the controller
    sent each (its own log's; in a bus recording with keys the freshness value of its ControllerAuth after it, which is
    the controller's clock to the ms, :func:`~wlctl.canbus.secoc.sealed_at`; else the frame's timestamp, which lags
    the controller's clock by its send: a command sent just before a deadline can be stamped after it).  A process's first
    cycle (the log's first; after a gap of more than ``RESTART_GAP_S`` a command with Mode = Rearm) is due at the last
    deadline before its command; a later one at the next deadline after the previous cycle's, or, if the previous
    command went out after that (an overrun: the passed deadlines are skipped), at the first after it.  A command due
    after its own time is none of the controller's cycles (a third node's, or the process's last Mode Off, sent
    outside a cycle).  A process's first cycle read only the frames of its own period (the older ones it flushed as
    stale).  In a controller's own log the frames with its identifiers marked received are a third node's: inputs,
    as they were live.

    A bus recording lists the frames in stamp order, which is the order the controller's socket queued them, and
    cannot show that one was queued late.  A cycle that read frames stamped before the previous cycle's deadline sent
    InputsLate after its command, naming the first of them: that frame and every later one were read by that cycle or
    a later one (:func:`_late_reads`).  InputsLate also gives its cycle's deadline, the one a process's first cycle
    needs when it overran (:func:`_reported_deadline`; in the controller's own log too)."""
    command, status, late = frame_id(COMMAND), frame_id(STATUS), frame_id(LATE)
    flagged = any(not m.is_rx for m in frames if m.arbitration_id == command)
    sent = {} if flagged else _sealed(frames)
    db, decoder = load_database(), Decoder()
    cycles: list[Cycle] = []
    slot = 0
    fed = []
    read_in: dict[int, int] = {}  # id(frame): the cycle whose command follows it in the log (its read, in an own log)
    reports: list[tuple[int, int, tuple]] = []  # InputsLate: (its position in frames, the cycle it followed, late_of)
    for at_pos, m in enumerate(frames):
        read_in[id(m)] = len(cycles)
        foreign = flagged and m.is_rx and m.arbitration_id in (command, status, late)
        if m.arbitration_id == late and not foreign and cycles:  # the controller's: after its cycle's command
            decoded = decoder.decode(m)
            if decoded is not None:
                report = late_of(decoded[1])
                slot = _reported_deadline(cycles, report[0], period, slot)
                if not flagged:  # in its own log the read order shows the late frames already
                    reports.append((at_pos, len(cycles) - 1, report))
        elif m.arbitration_id in inputs or foreign:
            fed.append(m)
        elif m.arbitration_id == command and len(m.data) == 8 and checksum(command, m.data) == m.data[7]:
            mode = command_of(db.decode_message(command, m.data, decode_choices=False))[1]
            previous, at = (cycles[-1] if cycles else None), sent.get(id(m), m.timestamp)
            first = previous is None or (at - previous.sent > RESTART_GAP_S and mode == "Rearm")
            due_slot = _slot(at, period) if first else max(slot + 1, _slot(previous.sent, period) + 1)
            if due_slot > _slot(at, period) > slot:  # the previous command, sent before this slot, was stamped in it
                due_slot = _slot(at, period)
            elif due_slot > _slot(at, period):
                continue
            slot = due_slot
            cycles.append(Cycle(sent=at, mode=mode, due=slot * period, first=first))  # as CycleSchedule.due
        elif m.arbitration_id == status and cycles:
            decoded = decoder.decode(m)
            if decoded is not None:
                cycles[-1].recorded_states.append(status_state(decoded[1]))
    if not cycles:
        return []
    deadlines = [cycle.due for cycle in cycles]
    if reports:
        read_in = _late_reads(frames, reports, cycles)
    late = Cycle()
    released = releases(frames)
    for m in fed:
        by = released.get(id(m))
        if by is None:
            continue
        at = by.timestamp
        k = bisect.bisect_left(deadlines, at - SAME_TIME_S)  # the first cycle due at or after the frame's time
        if flagged or reports:  # a frame logged after a cycle's command, or reported late, was read by a later cycle
            k = max(k, read_in[id(by)])
        if k < len(cycles) and cycles[k].first and at <= deadlines[k] - period:
            continue
        (cycles[k] if k < len(cycles) else late).frames.append(m)
    return cycles + ([late] if late.frames else [])


def _reported_deadline(cycles: list[Cycle], reported: int, period: float, slot: int) -> int:
    """The slot of the last cycle's deadline from its InputsLate's Slot (``reported``, modulo LATE_SLOTS): the latest
    at or before its command with that residue.  The cycle is due then (``slot``, the running one, is returned as
    that) if that is after the previous cycle's deadline, else the report is ``inconsistent`` and ``slot`` stays."""
    cycle = cycles[-1]
    sent = _slot(cycle.sent, period)
    n = sent - (sent - reported) % LATE_SLOTS
    if len(cycles) > 1 and n <= round(cycles[-2].due / period):
        cycle.late_report = "inconsistent"
        return slot
    cycle.due = n * period
    return n


def _late_reads(frames: list[can.Message], reports: list[tuple[int, int, tuple]],
                cycles: list[Cycle]) -> dict[int, int]:
    """{id(frame): the earliest cycle that can have read it} from the InputsLate frames of a bus recording (``reports``:
    their positions in ``frames``, the cycles they followed, their :func:`~wlctl.canbus.messages.late_of`).  The frame
    one names is the newest before it of its message with its Stamp code (to one code: the two clocks' float
    rounding); that frame and every later one were read by that cycle or a later one (the socket's queue is first in,
    first out).  Each reporting cycle's ``late_report`` says how it went: "unmatched" (no such frame in the recording), "inconsistent" (the machine frames
    this gives it that were stamped at or before the previous cycle's deadline are not as many as it counted, those
    within ``LOG_STAMP_RESOLUTION_S`` of it counted either way; a saturated count is a lower bound) or "used"."""
    named_in = [0] * len(frames)  # the cycle an InputsLate says each position's frame was read in (0: none says)
    counted: dict[int, int] = {}
    for at, k, (_, count, source, code) in reports:
        if cycles[k].late_report == "inconsistent":  # its deadline cannot be
            continue
        if count == 0:  # nothing late (a process's first cycle): its deadline was all it said
            cycles[k].late_report = "used"
            continue
        named = _named_frame(frames, at, source, code) if k > 0 else None
        if named is None:
            cycles[k].late_report = "unmatched"
            continue
        named_in[named] = max(named_in[named], k)
        counted[k] = count
    deadlines = [cycle.due for cycle in cycles]
    read_in, k = {}, 0
    late = {cycle: [0, 0] for cycle in counted}  # per reporting cycle: frames surely late, within the resolution
    for i, m in enumerate(frames):
        k = max(k, named_in[i])
        read_in[id(m)] = k
        if m.arbitration_id in LATE_IDS:
            j = max(k, bisect.bisect_left(deadlines, m.timestamp - LOG_STAMP_RESOLUTION_S))
            if j in late and m.timestamp <= deadlines[j - 1] + LOG_STAMP_RESOLUTION_S:
                late[j][m.timestamp > deadlines[j - 1] - LOG_STAMP_RESOLUTION_S] += 1
    for k, count in counted.items():
        sure, maybe = late[k]
        cycles[k].late_report = "used" if sure <= count <= sure + maybe or sure >= count == LATE_COUNT_MAX \
            else "inconsistent"
    return read_in


def _named_frame(frames: list[can.Message], at: int, source: str, code: int) -> int | None:
    """The position of the newest frame of message ``source`` before position ``at`` whose InputsLate Stamp code is
    ``code`` (to one code), searched back over half the Stamp's period; None if there is none."""
    ident, since = frame_id(source), frames[at].timestamp - 0.5 * LATE_STAMP_MODULUS_S
    for i in range(at - 1, -1, -1):
        m = frames[i]
        if m.timestamp < since:
            return None
        if m.arbitration_id == ident:
            offset = (late_stamp_code(m.timestamp) - code) % LATE_STAMP_CODES
            if min(offset, LATE_STAMP_CODES - offset) <= 1:
                return i
    return None


def _sealed(frames: list[can.Message]) -> dict[int, float]:
    """{id(ControlCommand): when the controller sent it (s, its clock)}, from the freshness value of the first
    ControllerAuth covering a ControlCommand after it (:func:`~wlctl.canbus.secoc.sealed_at`: the ms it was sent in; a
    command with another command before that authenticator has none): the command's timestamp if that lies in this ms
    (to ``SAME_TIME_S``: a virtual-time run stamps on the deadline, which the float freshness may put in the ms before
    it), else the middle of the ms (the kernel stamped it later)."""
    auth_name, covered = SENDERS["controller"]
    command, auth_id, bit = frame_id(COMMAND), frame_id(auth_name), 1 << covered.index(COMMAND)
    sent, pending = {}, None
    for m in frames:
        if m.arbitration_id == command:
            pending = m
        elif m.arbitration_id == auth_id and pending is not None and m.data and m.data[0] & bit:
            ms = sealed_at(m)
            if ms is not None:
                inside = ms - SAME_TIME_S <= pending.timestamp <= ms + 1e-3 + SAME_TIME_S
                sent[id(pending)] = pending.timestamp if inside else ms + 0.5e-3
            pending = None
    return sent


def releases(frames: list[can.Message]) -> dict[int, can.Message]:
    """{id(frame): the frame that let the live controller read it}: itself; in a run with keys (the log holds
    MachineAuth frames) for a frame of a covered message the first MachineAuth after it that covers its message, which
    let the verifier release it.  Of the frames of one message waiting for one authenticator the newest is released
    (the verifier tries the newest first; the replay has no key to try them), the others, and frames no authenticator
    followed, are left out (never read); so are the frames of an authenticator that covers a message none of whose
    frames waited (its MAC cannot verify: the verifier drops the others, ``unverified``; e.g. a frame of the cycle
    flushed as stale at the process's start)."""
    auth_id = frame_id(SENDERS["machine"][0])
    covered = [frame_id(name) for name in SENDERS["machine"][1]]  # bit order of the Covered signal
    keyed = any(m.arbitration_id == auth_id for m in frames)
    released: dict[int, can.Message] = {}
    waiting: dict[int, can.Message] = {}
    for m in frames:
        if keyed and m.arbitration_id in covered:
            waiting[m.arbitration_id] = m
        elif keyed and m.arbitration_id == auth_id and len(m.data) == 8:
            idents = [ident for bit, ident in enumerate(covered) if m.data[0] >> bit & 1]
            held = [waiting.pop(ident) for ident in idents if ident in waiting]
            if len(held) == len(idents):  # its MAC covers a frame of each: with one missing none verifies
                released.update((id(frame), m) for frame in held)
        else:
            released[id(m)] = m
    return released


def recorded_events(cycles: list[Cycle]) -> tuple[dict[int, State], set[int]]:
    """From the recorded states: {cycle: the state the recorded controller entered in it} and the cycles in which it
    left FAULT (an operator re-arm before that cycle)."""
    entered, rearms, previous = {}, set(), None
    for k, cycle in enumerate(cycles):
        for state in cycle.recorded_states:
            if state != previous:
                if previous == State.FAULT:
                    rearms.add(k)
                elif state != State.FAULT:
                    entered[k] = State(state)
            previous = state
    return entered, rearms


def recorded_restarts(cycles: list[Cycle]) -> set[int]:
    """The cycles in which a new controller process started (module docstring): after a gap of more than
    ``RESTART_GAP_S`` in the recorded ControlCommand frames, a first command with Mode = Rearm
    (:func:`_recorded_cycles` marks them)."""
    return {k for k, cycle in enumerate(cycles) if cycle.first and k > 0}


class RecordedTransitions:
    """The dig cycle's transition policy in a replay of a recorded run: a state is entered when the recorded
    controller entered it (``next``: the state it entered in the cycle being replayed, set before each cycle)."""

    def __init__(self):
        self.next: State | None = None

    def __call__(self, target: State, ready: bool) -> bool:
        return self.next == target


class ReplayBus:
    """The loop's bus in a replay: ``recv`` hands out the current cycle's frames, ``send`` logs what is sent."""

    def __init__(self, writer: can.Listener | None, clock: VirtualClock):
        self.pending: list[can.Message] = []
        self.writer, self.clock = writer, clock
        self.sent = 0

    def recv(self, timeout=None) -> can.Message | None:
        return self.pending.pop(0) if self.pending else None

    def send(self, msg: can.Message, timeout=None) -> None:
        self.sent += 1
        if self.writer is not None:
            out = can.Message(timestamp=self.clock.now(), arbitration_id=msg.arbitration_id, is_extended_id=True,
                              data=msg.data, is_rx=False, channel="replay")
            self.writer.on_message_received(out)

    def shutdown(self) -> None:
        if self.writer is not None:
            self.writer.stop()
            self.writer = None


def replay(source, soil, env, *, commands_path: str | Path | None = None, worker=None,
           settings: LoopSettings | None = None, worker_timeout_s: float = 60.0) -> dict:
    """Replay the log(s) of ``source`` (a file, a run directory, or a list of files) through a :class:`ControlLoop` from soil estimate
    ``soil`` on machine/pile ``env``, with ``worker`` (a started PlanningWorker, or None: no identification);
    the controller's sent frames go to ``commands_path``.  Returns the summary (module docstring)."""
    paths = [Path(p) for p in source] if isinstance(source, (list, tuple)) else log_paths(source)
    settings = settings or LoopSettings()
    frames, report = read_log(paths)
    cycles, cut = cycle_groups(frames, settings.period)
    entered, rearm_at = recorded_events(cycles)
    restarts = recorded_restarts(cycles)
    report.inputs = sum(len(c.frames) for c in cycles)
    t0 = cycles[0].due if cycles and cycles[0].due is not None else \
        next((c.frames[0].timestamp for c in cycles if c.frames), 0.0)
    clock = VirtualClock(t0)
    writer = can.Logger(str(commands_path)) if commands_path is not None else None
    bus = ReplayBus(writer, clock)

    # a recorded run: the dig cycle's transitions where the recorded controller took them
    policy = RecordedTransitions() if entered else own_conditions

    def start(estimate, digs_before: int = 0, pile=None, fill_factors=()) -> ControlLoop:
        return ControlLoop(bus, estimate, env, clock=clock, settings=settings, worker=worker, digs_before=digs_before,
                           pile=pile, fill_factors=fill_factors, policy=policy, sample_at_deadline=False)

    loops = [start(soil)]
    rearms = 0
    try:
        for k, cycle in enumerate(cycles):
            loop = loops[-1]
            if k in restarts:  # a restarted `wlctl run` (cli.cmd_run, wlctl.control.rundir): from the last soil
                loop.flush_records()  # estimate, digs numbered on, the pile map the previous process cut, its fill
                clock.t = max(cycle.due, clock.t)  # the new process's first deadline, before its schedule starts
                last = next((r.theta for r in reversed(loop.results) if r.theta is not None), loop.dig.soil)
                dig_log = loop.dig.dig_log
                loop = start(last, dig_log[-1]["index"] if dig_log else loop.dig_count, loop.dig.pile.copy(),
                             tuple(loop.dig.fill.factors))
                loops.append(loop)
            elif cycle.due is not None and cycle.due > clock.t + 0.5 * settings.period:
                clock.t = cycle.due  # deadlines the live loop skipped after an overrun are skipped here too
            bus.pending = list(cycle.frames)
            if policy is not own_conditions:
                policy.next = entered.get(k)
            if k in rearm_at and loop.state == State.FAULT and loop.rearm():
                rearms += 1
            loop.cycle()
            if worker is not None and worker.busy and not worker.settle(worker_timeout_s):
                log.warning("replay: worker result for dig %s not back in %.0f s", loop._job_dig, worker_timeout_s)
        loops[-1].flush_records()
    finally:
        bus.shutdown()
    last = loops[-1]
    counters, decoder = {}, {}
    for loop in loops:
        for total, part in ((counters, loop.counters), (decoder, loop.decoder.counters)):
            for name, value in part.items():
                total[name] = total.get(name, 0) + value
    return {
        "log": {"files": [Path(f).name for f in report.files], "frames": report.frames, "inputs_fed": report.inputs,
                "skipped": dict(sorted(report.skipped.items())), "skipped_detail": report.details,
                "cycles": len(cycles), "cycles_from": cut,
                "late_reports": {outcome: sum(1 for c in cycles if c.late_report == outcome)
                                 for outcome in ("used", "unmatched", "inconsistent")}},
        "digs_found": last.dig_count,
        "recorded_dig_starts": sum(1 for state in entered.values() if state == State.APPROACH),
        "digs": [dig for loop in loops for dig in _digs(loop, worker)],
        "rejected_frames": {k: v for k, v in decoder.items() if v},
        "controller": {"final_state": last.state.name, "last_fault": last.last_fault.name,
                       "faults": counters["faults"], "rearms_replayed": rearms, "restarts": len(restarts),
                       "overruns": sum(loop.schedule.overruns for loop in loops),
                       "missed_deadlines": sum(loop.schedule.missed for loop in loops),
                       "counters": {k: v for k, v in counters.items() if v}, "commands_sent": bus.sent},
        "commands_log": str(commands_path) if commands_path is not None else None,
    }


def _digs(loop: ControlLoop, worker) -> list[dict]:
    """The summary rows of the digs ``loop`` finished (its records and the worker's results)."""
    results = {r.job_id: r for r in loop.results}
    rows = []
    for entry, record in zip(loop.dig.dig_log, loop.dig.records):  # both appended for every dig with a record
        res = results.get(entry["index"])
        rows.append({"index": entry["index"], "plan": entry["plan"], "pile_x0_m": entry["pile_x0_m"],
                     "pile_z0_m": entry["pile_z0_m"], "nrmse_F_T": entry["nrmse_F_T"], "nrmse_F_N": entry["nrmse_F_N"],
                     "payload_estimate_kg": entry["payload_estimate_kg"], "samples": len(record),
                     "soil": entry["soil"].as_dict(),
                     "theta": res.theta.as_dict() if res is not None and res.theta is not None else None,
                     "plan_status": res.plan_status if res is not None else None,
                     "error": res.error if res is not None else ("no worker" if worker is None else "no result")})
    return rows


def write_summary(summary: dict, path: str | Path) -> None:
    """The summary as JSON (sorted keys, strict: no NaN), the same bytes for the same replay."""
    Path(path).write_text(json.dumps(summary, indent=1, sort_keys=True, allow_nan=False, default=str) + "\n")
