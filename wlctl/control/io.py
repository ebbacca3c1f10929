"""The control process's hardware interface (ros2_control's): the machine's frames in, commands and status out.

:class:`MachineIO` owns the bus side of one cycle:

* :meth:`~MachineIO.read` drains and decodes the input frames stamped up to the cycle's deadline (``until``: a frame
  stamped later is the next cycle's, held back, so what a cycle reads is fixed by the frames' timestamps, not by when
  the process woke: docs/control.md "Input sampling"; :func:`wlctl.canbus.drain`, strict
  :class:`~wlctl.canbus.Decoder`), keeps the newest values per message and, for the two watched inputs
  (HydraulicPressures, JointAngles: :data:`~wlctl.control.states.WATCHED_INPUTS`), counts the periods
  without one (the watchdog: :meth:`~MachineIO.input_fault`), and the decoder finds a second sender of an input message
  (:attr:`~MachineIO.second_sender`: interleaved alive counters, FAULT BUS_INTEGRITY);
* :meth:`~MachineIO.write_command` and :meth:`~MachineIO.write_status` encode and send ``ControlCommand``
  and ``ControllerStatus``; a ControlCommand that cannot be sent is counted, and a run of them is the
  COMMAND_NOT_SENT fault (:attr:`~MachineIO.commands_unsent`);
* a cycle that read machine frames stamped at or before the previous cycle's deadline (the kernel stamped them in
  time and queued them to the socket late) counts them (``inputs_late``) and names the first in an ``InputsLate``
  frame after its command (``late_reports``), with the cycle's deadline; so does the process's first cycle, whose
  deadline its command's time does not tell if it overran: a bus recording then tells a replay what each cycle read
  (docs/control.md "Input sampling");
* the recorder (if any: a python-can ``Listener``, :class:`~wlctl.control.recorder.Recorder`) gets every
  received frame as it is drained from the bus (``on_message_received``; a frame held for the next cycle is logged
  before this cycle's command) and every sent frame with its cycle's time in the
  received frames' time base (``on_message_sent``, :func:`~wlctl.timing.bus_time_base`);
* with a key (``auth``, :class:`~wlctl.canbus.secoc.Authentication`) the machine's frames reach the decoder only
  once its cycle's MachineAuth proves them (each dropped frame counted ``unverified`` and evidence of a second
  sender), and every ControlCommand is followed by ControllerAuth, which covers it and any ControllerStatus sent
  since the previous one.  The freshness clock is the loop's clock in the received frames' time base.

Nothing here raises into the cycle: bus errors are counted by :func:`~wlctl.canbus.drain` and
:func:`~wlctl.canbus.send`.
"""

from __future__ import annotations

import can

from ..canbus import CONTROLLER_SENDS, Decoder, Encoder, drain, send
from ..canbus.secoc import Authentication, AuthenticatedRx
from ..canbus.messages import (COMMAND, LATE, LATE_IDS, STATUS, MachineInputs, command_values, late_values,
                               machine_inputs, status_values)
from ..timing import bus_time_base
from .states import WATCHED_INPUTS, Fault, LoopSettings

COUNTERS = ("tx_failed", "status_sent", "stale_flushed", "inputs_late", "late_reports")


class _BusRx:
    """``recv()`` of ``bus``: a frame put back (:meth:`unread`) first; every frame it returns is handed to the recorder
    (if any: a python-can ``Listener``, ``on_message_received``) as it is read, so the log holds every frame the
    process received, what the authentication drops included.  A machine frame read from ``bus`` stamped at or before
    ``late_before`` (s, the previous cycle's deadline; None: no check) is late: counted in ``late``, the first kept as
    ``first_late``."""

    def __init__(self, bus, recorder):
        self.bus, self.recorder = bus, recorder
        self.back: can.Message | None = None
        self.late_before: float | None = None
        self.late = 0
        self.first_late: can.Message | None = None

    def unread(self, msg: can.Message) -> None:
        self.back = msg

    def recv(self, timeout=None):
        msg, self.back = self.back, None
        if msg is None:
            msg = self.bus.recv(timeout)
            if (msg is not None and self.late_before is not None and msg.timestamp <= self.late_before
                    and msg.arbitration_id in LATE_IDS):
                self.late += 1
                self.first_late = self.first_late or msg
        if msg is not None and self.recorder is not None:
            self.recorder.on_message_received(msg)
        return msg


class _SampledRx:
    """``recv()`` of ``rx`` up to a sampling instant ``until`` (s, the frames' time base; None: everything queued): a
    frame whose sampling time (``stamp_of(frame)``: its timestamp, or with keys its authenticator's, which released it)
    is after ``until`` is held, and handed out first once ``until`` has passed it.  A frame at or before ``since`` (the
    process's start) is dropped and counted (:meth:`take_stale`)."""

    def __init__(self, rx, stamp_of):
        self.rx, self.stamp_of = rx, stamp_of
        self.until: float | None = None
        self.since: float | None = None
        self._held: tuple[can.Message, float] | None = None
        self._stale = 0

    def recv(self, timeout=None):
        while True:
            if self._held is not None:
                (msg, at), self._held = self._held, None
            else:
                msg = self.rx.recv(timeout)
                if msg is None:
                    return None
                at = self.stamp_of(msg)
            if self.since is None or at > self.since:
                break
            self._stale += 1
        if self.until is not None and at > self.until:
            self._held = (msg, at)
            return None
        return msg

    def take_stale(self) -> int:
        """The frames dropped as stale since the last call."""
        stale, self._stale = self._stale, 0
        return stale


class MachineIO:
    """The bus side of the control process (module docstring)."""

    def __init__(self, bus, settings: LoopSettings, decoder: Decoder | None = None, encoder: Encoder | None = None,
                 recorder=None, clock=None, auth: Authentication | None = None):
        self.bus = bus
        self.settings = settings
        self.decoder = decoder if decoder is not None else Decoder(own=CONTROLLER_SENDS)
        self.encoder = encoder if encoder is not None else Encoder()
        self.recorder = recorder
        self.auth = auth
        if auth is not None:
            if clock is None:
                raise ValueError("authenticated frames need the loop's clock (their freshness)")
            auth.verifier.on_dropped = self.decoder.unverified
        self.clock = clock  # the loop's
        self.counters = dict.fromkeys(COUNTERS, 0)
        self.latest: dict[str, dict[str, float]] = {}
        self.stamps: dict[str, float] = {}  # s: the timestamp of each message's frame in latest (the kernel's)
        self._seen = dict.fromkeys((name for name, _ in WATCHED_INPUTS), False)
        self._missing = dict.fromkeys((name for name, _ in WATCHED_INPUTS), 0)
        self._unsent_run = 0  # consecutive ControlCommand frames not sent
        self._bus_rx: _BusRx | None = None
        self._rx: _SampledRx | None = None
        self._rx_of = None
        self._offset: float | None = None  # s, log_offset (sync_time_base)
        self._until: float | None = None  # s, the previous read's sampling instant
        self._late: tuple[int, int, can.Message | None] | None = None  # InputsLate to send: (slot, count, first)

    def sync_time_base(self) -> float:
        """Read the offset from the loop's clock to the frames' time base (:func:`~wlctl.timing.bus_time_base`) and keep
        it as :attr:`log_offset`; the loop reads it once a cycle, when it sends, so a slewing wall clock is followed
        and the cycle's frames, freshness values and the schedule's decision on its end all use the one reading."""
        self._offset = bus_time_base(self.clock, self.bus) if self.clock is not None else 0.0
        return self._offset

    @property
    def log_offset(self) -> float:
        """s from the loop's clock to the frames' time base: the last :meth:`sync_time_base` (read now if none yet)."""
        return self._offset if self._offset is not None else self.sync_time_base()

    # ---- read

    def _rx_bus(self) -> _SampledRx:
        """The bus to drain: ``bus``, each frame recorded as read, with a key behind the verifier, up to the sampling
        instant (``until``; the verifier's frames at their authenticator's time)."""
        if self._rx is None or self._rx_of != (self.bus, self.recorder):
            self._bus_rx = _BusRx(self.bus, self.recorder)
            if self.auth is None:
                self._rx = _SampledRx(self._bus_rx, lambda msg: msg.timestamp)
            else:
                verified = AuthenticatedRx(self._bus_rx, self.auth.verifier, self._freshness_clock)
                self._rx = _SampledRx(verified, lambda msg: verified.released_at)
            self._rx_of = (self.bus, self.recorder)
        return self._rx

    def _freshness_clock(self) -> float:
        return self.clock.now() + self.log_offset

    def read(self, until: float | None = None) -> MachineInputs:
        """This cycle's input: the newest machine values of the frames sampled up to ``until`` (s, the frames' time
        base; None: all queued; absent: none arrived), their timestamps in :attr:`stamps`; the watchdog counts a period
        without each watched input."""
        latest, stamps = self.latest, self.stamps
        latest.clear()
        stamps.clear()
        rx = self._rx_bus()
        rx.until = until
        bus_rx = self._bus_rx
        bus_rx.late_before, bus_rx.late, bus_rx.first_late = self._until, 0, None
        for name, values, stamp in drain(rx, self.decoder):
            latest[name], stamps[name] = values, stamp
        # this cycle's InputsLate (a first cycle, or one that read late), sent after its command: one left unsent with
        # an unsent command is dropped, as it would be another cycle's
        reports = until is not None and (self._until is None or bus_rx.late)
        self._late = (round(until / self.settings.period), bus_rx.late, bus_rx.first_late) if reports else None
        self._until = until
        self.counters["stale_flushed"] += rx.take_stale()
        self.counters["inputs_late"] += bus_rx.late
        for name in self._missing:
            if name in latest:
                self._seen[name] = True
                self._missing[name] = 0
            else:
                self._missing[name] += 1
        return machine_inputs(latest)

    def discard(self, until: float | None = None) -> None:
        """Read and drop what is queued up to ``until`` (recorded; the wind-down after a stop request)."""
        rx = self._rx_bus()
        rx.until = until
        self._bus_rx.late_before, self._late = None, None
        for _ in drain(rx, self.decoder):
            pass

    def flush_stale(self, before: float, limit: int = 100_000) -> None:
        """Discard the frames stamped at or before ``before`` (s, the frames' time base), unrecorded and counted
        (``stale_flushed``): what the machine sent while the process started up (seconds in a slow start) is no input
        of the first cycle, which reads the frames of its own period only, and so does a replay of the recorded log.
        The first later frame is put back for the first cycle (a second flush starts from it: it is dropped too if
        stamped at or before its ``before``, else kept); one at or before ``before`` read later is dropped (counted the
        same)."""
        rx = self._rx_bus()
        rx.since = before
        back = self._bus_rx.back
        if back is not None:
            if back.timestamp > before:
                return
            self._bus_rx.back = None
            self.counters["stale_flushed"] += 1
        for _ in range(limit):
            try:
                msg = self.bus.recv(0.0)
            except (can.CanError, OSError):
                return
            if msg is None:
                return
            if msg.timestamp > before:
                self._bus_rx.unread(msg)
                return
            self.counters["stale_flushed"] += 1

    @property
    def inputs_ok(self) -> bool:
        """Every watched input seen, and none missing for more than one period: sampled at the deadline, a frame the
        machine sends at about the deadline falls into one cycle or the next by its jitter, so one cycle without it,
        then two frames, is the machine's timing, not a lost input (docs/control.md "Input sampling")."""
        return all(self._seen.values()) and all(v <= 1 for v in self._missing.values())

    def input_fault(self) -> Fault:
        """A watched input missing for ``input_timeout_cycles`` periods, or never seen in ``startup_timeout_cycles``."""
        s = self.settings
        limit = {True: s.input_timeout_cycles, False: s.startup_timeout_cycles}
        lost = [code for name, code in WATCHED_INPUTS if self._missing[name] >= limit[self._seen[name]]]
        if not lost:
            return Fault.NONE
        return lost[0] if len(lost) == 1 else Fault.BOTH_MISSING

    @property
    def second_sender(self) -> str | None:
        """The input message a second node on the bus also sends (the decoder's rule; latched), or None."""
        return self.decoder.second_sender

    @property
    def commands_unsent(self) -> bool:
        """``input_timeout_cycles`` ControlCommands in a row not sent: the machine's ECU has stopped on its command
        timeout meanwhile (FAULT COMMAND_NOT_SENT)."""
        return self._unsent_run >= self.settings.input_timeout_cycles

    # ---- write

    def _record_sent(self, msg, now: float) -> None:
        if self.recorder is not None:
            self.recorder.on_message_sent(msg, timestamp=now + self.log_offset)

    def write_command(self, cmd, mode: str, now: float) -> None:
        """Send ``ControlCommand`` (travel m/s, boom rad/s, bucket rad/s; ``mode`` a Mode name) stamped ``now``."""
        msg = self.encoder.encode(COMMAND, command_values(cmd, mode))
        msg.timestamp = now
        if not send(self.bus, msg):
            self.counters["tx_failed"] += 1
            self._unsent_run += 1
            return
        self._unsent_run = 0
        self._record_sent(msg, now)
        if self.auth is not None:
            self.auth.signer.add(msg)
            self._send_authenticator(now)
        if self._late is not None:
            self._report_late(now)

    def _send_authenticator(self, now: float) -> None:
        """ControllerAuth over the frames sent since the last one (their freshness: ``now`` in the log's time base)."""
        msg = self.auth.signer.seal(now + self.log_offset)
        if send(self.bus, msg):
            self._record_sent(msg, now)
        else:
            self.counters["tx_failed"] += 1

    def _report_late(self, now: float) -> None:
        """InputsLate for this cycle (once, after its command): its deadline, how many frames it read late, the first
        one's message and timestamp (module docstring)."""
        (slot, count, first), self._late = self._late, None
        values = late_values(slot, count, LATE_IDS[first.arbitration_id], first.timestamp) if count else \
            late_values(slot)
        msg = self.encoder.encode(LATE, values)
        msg.timestamp = now
        if send(self.bus, msg):
            self.counters["late_reports"] += 1
            self._record_sent(msg, now)
        else:
            self.counters["tx_failed"] += 1

    def write_status(self, state: int, cycle_time_max: float, fault: int, digs: int, overruns: int, now: float) -> bool:
        """Send ``ControllerStatus`` (state and fault codes, longest cycle s, dig and overrun counts) stamped ``now``;
        True if it went out."""
        msg = self.encoder.encode(STATUS, status_values(state, cycle_time_max, fault, digs, overruns))
        msg.timestamp = now
        if not send(self.bus, msg):
            self.counters["tx_failed"] += 1
            return False
        self.counters["status_sent"] += 1
        self._record_sent(msg, now)
        if self.auth is not None:
            self.auth.signer.add(msg)  # covered by the next ControllerAuth
        return True
