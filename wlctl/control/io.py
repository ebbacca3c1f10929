"""The control process's hardware interface (ros2_control's): the machine's frames in, commands and status out.

:class:`MachineIO` owns the bus side of one cycle:

* :meth:`~MachineIO.read` drains and decodes the queued input frames (:func:`wlctl.canbus.drain`, strict
  :class:`~wlctl.canbus.Decoder`), keeps the newest values per message and, for the two watched inputs
  (HydraulicPressures, JointAngles: :data:`~wlctl.control.states.WATCHED_INPUTS`), counts the periods
  without one (the watchdog: :meth:`~MachineIO.input_fault`), and the decoder finds a second sender of an input message
  (:attr:`~MachineIO.second_sender`: interleaved alive counters, FAULT BUS_INTEGRITY);
* :meth:`~MachineIO.write_command` and :meth:`~MachineIO.write_status` encode and send ``ControlCommand``
  and ``ControllerStatus``; a ControlCommand that cannot be sent is counted, and a run of them is the
  COMMAND_NOT_SENT fault (:attr:`~MachineIO.commands_unsent`);
* the recorder (if any: a python-can ``Listener``, :class:`~wlctl.control.recorder.Recorder`) gets every
  received frame as it is read (``on_message_received``) and every sent frame with its cycle's time in the
  received frames' time base (``on_message_sent``, :func:`log_offset`);
* with a key (``auth``, :class:`~wlctl.canbus.secoc.Authentication`) the machine's frames reach the decoder only
  once its cycle's MachineAuth proves them (each dropped frame counted ``unverified`` and evidence of a second
  sender), and every ControlCommand is followed by ControllerAuth, which covers it and any ControllerStatus sent
  since the previous one.  The freshness clock is the loop's clock in the received frames' time base.

Nothing here raises into the cycle: bus errors are counted by :func:`~wlctl.canbus.drain` and
:func:`~wlctl.canbus.send`.
"""

from __future__ import annotations

import time

import can

from ..canbus import OUTPUT_MESSAGES, Decoder, Encoder, drain, send
from ..canbus.secoc import Authentication, AuthenticatedRx
from ..canbus.messages import COMMAND, STATUS, MachineInputs, command_values, machine_inputs, status_values
from .states import WATCHED_INPUTS, Fault, LoopSettings

COUNTERS = ("tx_failed", "status_sent", "stale_flushed")


def log_offset(clock) -> float:
    """s to add to ``clock`` times to stamp sent frames in the CAN log in the received frames' time base: a real
    bus (SocketCAN) stamps frames with the wall clock, a virtual-time run's node with the virtual clock."""
    return 0.0 if getattr(clock, "virtual", False) else time.time() - clock.now()


class _RecordingRx:
    """``recv()`` of ``bus`` handing every received frame to the recorder (a python-can ``Listener``:
    ``on_message_received``); the drains read through it."""

    def __init__(self, bus, recorder):
        self.bus, self.recorder = bus, recorder

    def recv(self, timeout=None):
        msg = self.bus.recv(timeout)
        if msg is not None:
            self.recorder.on_message_received(msg)
        return msg


class MachineIO:
    """The bus side of the control process (module docstring)."""

    def __init__(self, bus, settings: LoopSettings, decoder: Decoder | None = None, encoder: Encoder | None = None,
                 recorder=None, clock=None, auth: Authentication | None = None):
        self.bus = bus
        self.settings = settings
        self.decoder = decoder if decoder is not None else Decoder(own=OUTPUT_MESSAGES)
        self.encoder = encoder if encoder is not None else Encoder()
        self.recorder = recorder
        self.log_offset = log_offset(clock) if clock is not None else 0.0
        self.auth = auth
        if auth is not None:
            if clock is None:
                raise ValueError("authenticated frames need the loop's clock (their freshness)")
            auth.verifier.on_dropped = self.decoder.unverified
        self._clock = clock
        self.counters = dict.fromkeys(COUNTERS, 0)
        self.latest: dict[str, dict[str, float]] = {}
        self._seen = dict.fromkeys((name for name, _ in WATCHED_INPUTS), False)
        self._missing = dict.fromkeys((name for name, _ in WATCHED_INPUTS), 0)
        self._unsent_run = 0  # consecutive ControlCommand frames not sent
        self._rx = None
        self._rx_of = None

    # ---- read

    def _rx_bus(self):
        """The bus to drain: ``bus`` itself, or with a recorder a tap giving it every received frame (as received:
        the log keeps what the authentication drops), and with a key behind the verifier."""
        if self._rx is None or self._rx_of != (self.bus, self.recorder):
            rx = self.bus if self.recorder is None else _RecordingRx(self.bus, self.recorder)
            self._rx = rx if self.auth is None else AuthenticatedRx(rx, self.auth.verifier, self._freshness_clock)
            self._rx_of = (self.bus, self.recorder)
        return self._rx

    def _freshness_clock(self) -> float:
        return self._clock.now() + self.log_offset

    def read(self) -> MachineInputs:
        """This cycle's input: the newest machine values (absent: none arrived); the watchdog counts a period
        without each watched input."""
        latest = self.latest
        latest.clear()
        for name, values, _ in drain(self._rx_bus(), self.decoder):
            latest[name] = values
        for name in self._missing:
            if name in latest:
                self._seen[name] = True
                self._missing[name] = 0
            else:
                self._missing[name] += 1
        return machine_inputs(latest)

    def discard(self) -> None:
        """Read and drop what is queued (recorded; the wind-down after a stop request)."""
        for _ in drain(self._rx_bus(), self.decoder):
            pass

    def flush_stale(self, limit: int = 100_000) -> None:
        """Discard the frames queued on the bus before the loop starts, unrecorded and counted (``stale_flushed``):
        what the machine sent while the process started up (seconds in a slow start) is no input of the first cycle.
        The first cycle then starts on fresh frames, and so does a replay of the recorded log."""
        for _ in range(limit):
            try:
                msg = self.bus.recv(0.0)
            except (can.CanError, OSError):
                break
            if msg is None:
                break
            self.counters["stale_flushed"] += 1

    @property
    def inputs_ok(self) -> bool:
        """Every watched input seen, and none missing in the last period."""
        return all(self._seen.values()) and all(v == 0 for v in self._missing.values())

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

    def _send_authenticator(self, now: float) -> None:
        """ControllerAuth over the frames sent since the last one (their freshness: ``now`` in the log's time base)."""
        msg = self.auth.signer.seal(now + self.log_offset)
        if send(self.bus, msg):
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
