"""Fault reactions of the control loop on the simulated loader, in virtual time (the ``Rig`` of tests/rigs.py).

Every fault has a defined reaction and a counter:

* a move over ``move_timeout`` → FAULT MOTION (``moves_timed_out``), safe stop, operator re-arm;
* the estimator raising → FAULT ESTIMATOR outside IDLE, counted every cycle (``estimator_errors``);
* rejected HydraulicPressures frames → counted by the decoder per reason, dropped, FAULT PRESSURES_MISSING
  after ``input_timeout_cycles`` periods;
* a failing transmit → counted (``tx_failed``), the loop keeps cycling, the machine ECU stops on its command timeout;
* the machine reporting its latch set (MachineMotion ``Latched``) while driven, or after ``rearm_timeout_cycles`` of
  Rearm → FAULT MACHINE_LATCHED (``machine_latched``, ``rearms_unanswered``); a lost Rearm is sent again;
* an overrun → counted with the missed deadlines, skipped (the next cycle on the period grid);
* the worker refusing, failing or returning an unusable plan → counted, the next dig on the previous plan.

A safe stop: the commands ramp to zero within the configured ramp and never grow, then Mode Off, FAULT until
:meth:`ControlLoop.rearm`, and the fault code is on the bus (ControllerStatus).
"""

import math
from dataclasses import replace

import can
import numpy as np
import pytest
from ruckig import RuckigError
from canframes import forged
from rigs import LOOP, PERIOD, PLAN, SOIL, DroppingBus, Rig, assert_within_limits

from wlctl import config
from wlctl.canbus import Decoder, frame_id, load_database
from wlctl.control.states import Fault, State
from wlctl.control.worker import Result
from wlctl.sim.actuators import ZERO

ZERO3 = (0.0, 0.0, 0.0)
STATUS_ID = frame_id("ControllerStatus")
COMMAND_ID = frame_id("ControlCommand")
MACHINE_IDS = {frame_id(name) for name in ("HydraulicPressures", "JointAngles", "MachineMotion", "MachineAuth")}
PRESSURES_ID = frame_id("HydraulicPressures")
PRESSURES = load_database().get_message_by_name("HydraulicPressures")
RAMP_CYCLES = math.ceil(LOOP.ramp_time / PERIOD) + 2  # enough cycles for the ramp to reach zero, with margin
EPS = 1e-9
#: Pa, one pressure transducer's noise (1 σ) as the estimator assumes it (configs/estimation.toml; the simulator's too)
PRESSURE_NOISE_PA = config.load_toml(config.config_dir() / "estimation.toml")["pressures"]["noise_Pa"]


class CorruptingBus(DroppingBus):
    """The node's bus with some outgoing messages dropped or replaced: ``corrupt[id](msg, last)`` → the frame sent,
    ``last`` the previous frame sent with that identifier (fault injection)."""

    def __init__(self, bus):
        super().__init__(bus)
        self.corrupt: dict = {}
        self.corrupted = 0
        self._last: dict[int, can.Message] = {}

    def send(self, msg, timeout=None):
        change = self.corrupt.get(msg.arbitration_id)
        if change is not None:
            msg = change(msg, self._last.get(msg.arbitration_id))
            self.corrupted += 1
        self._last[msg.arbitration_id] = msg
        return super().send(msg, timeout)


class FaultRig(Rig):
    """The Rig with a CorruptingBus on the node's send side, an estimator that can be made to raise
    (``estimator_fails`` cycles) and logs what it is fed, and a listener for the ControllerStatus frames."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.dropper = CorruptingBus(self.node_bus)
        self.node.bus = self.dropper
        self.listener = can.Bus(interface="virtual", channel=self.channel, preserve_timestamps=True)
        self.estimator_fails = 0
        self.estimator_inputs: list = []  # the MachineInputs handed to the estimator, per cycle
        real_update = self.loop.estimator.update

        def update(inputs, payload=0.0):
            self.estimator_inputs.append(inputs)
            if self.estimator_fails > 0:
                self.estimator_fails -= 1
                raise ValueError("injected estimator failure")
            return real_update(inputs, payload=payload)

        self.loop.estimator.update = update
        self._status: list[dict] = []

    def status_frames(self) -> list[dict]:
        """Every ControllerStatus the loop has sent so far, decoded, in order."""
        while (msg := self.listener.recv(0.0)) is not None:
            if msg.arbitration_id == STATUS_ID:
                decoded = Decoder().decode(msg)  # one decoder per frame: the values only
                assert decoded is not None, msg
                self._status.append(decoded[1])
        return self._status

    def run_to(self, state: State, max_cycles: int = 3000, moving: bool = False):
        """Run until the loop is in ``state`` (and commanding more than 0.2 in some axis if ``moving``)."""
        def there():
            return self.loop.state == state and (not moving or max(abs(v) for v in self.loop.command) > 0.2)

        assert self.run_until(there, max_cycles), self.loop.status()

    def close(self):
        self.listener.shutdown()
        super().close()


@pytest.fixture
def frig():
    r = FaultRig()
    yield r
    r.close()


def assert_safe_stop(r: FaultRig, fault: Fault):
    """FAULT ``fault`` has been entered: run the ramp out and check the commands from the last cycle before it:
    never growing, zero within the ramp time, Mode Off exactly once at zero; the fault code on the bus."""
    loop = r.loop
    assert loop.state == State.FAULT and loop.fault == fault and loop.last_fault == fault
    r.step(RAMP_CYCLES)
    first = next(i for i, (t, _, _) in enumerate(r.commands) if t >= loop.fault_time - EPS)
    assert first > 0
    after = r.commands[first - 1:]
    assert max(abs(v) for v in after[0][1]) > 0.0  # it was moving: the ramp is tested
    cmds = np.abs(np.array([c for _, c, _ in after]))
    assert np.all(np.diff(cmds, axis=0) <= 1e-12)  # never grows, in any axis
    zero_at = next(t for t, c, _ in after if c == ZERO3)
    assert zero_at - loop.fault_time <= LOOP.ramp_time + PERIOD + EPS
    assert all((m == "Off") == (c == ZERO3) for _, c, m in after[1:])  # Auto while ramping, Off once at zero
    assert loop.state == State.FAULT and loop.command == ZERO3 and loop.mode == "Off"
    assert r.node.applied == ZERO
    assert_within_limits(r.commands)
    status = r.status_frames()
    assert any(s["FaultCode"] == int(fault) and s["State"] == int(State.FAULT) for s in status), status[-3:]


def assert_rearms_and_digs(r: FaultRig):
    """The operator re-arm works: confirmed at the machine, then Rearm for rearm_cycles, Auto, IDLE → APPROACH → DIG,
    with no new fault."""
    faults, rearms = r.loop.counters["faults"], r.loop.counters["rearms"]
    assert r.node.fault is not None  # the machine is stopped (its timeout, or the controller's Off)
    r.node.confirm_rearm()
    assert r.loop.rearm()
    assert r.loop.state == State.IDLE and r.loop.fault == Fault.NONE and r.loop.counters["rearms"] == rearms + 1
    r.step(LOOP.rearm_cycles)
    assert [m for _, _, m in r.commands[-LOOP.rearm_cycles:]] == ["Rearm"] * LOOP.rearm_cycles
    r.run_to(State.DIG, 1000)
    assert r.loop.counters["faults"] == faults and r.loop.fault == Fault.NONE
    assert r.node.fault is None and r.node.mode == "Auto"
    assert_within_limits(r.commands)


# ---------------------------------------------------------------------------------- MOTION


@pytest.mark.parametrize("state", [State.APPROACH, State.EXIT, State.CARRY, State.DUMP], ids=lambda s: s.name)
def test_a_move_over_its_time_limit_faults_motion_stops_safely_and_rearms(frig, state):
    r, loop = frig, frig.loop
    r.run_to(state, 2000)
    timeout = 0.2  # s; every move streams for at least 0.5 s, so this one cannot finish in time
    loop.dig.settings = replace(LOOP, move_timeout=timeout)  # the dig controller times its moves
    t0 = loop.dig._move_t0
    assert r.run_until(lambda: loop.state == State.FAULT, 100), loop.status()
    assert timeout - EPS <= loop.fault_time - t0 <= timeout + PERIOD + EPS
    assert loop.counters["moves_timed_out"] == 1 and loop.counters["faults"] == 1
    assert not loop.rearm()  # not while the commands are still ramping down
    assert_safe_stop(r, Fault.MOTION)
    assert loop.counters["moves_timed_out"] == 1  # counted once, not every cycle in FAULT
    if state == State.EXIT:  # the unfinished dig is dropped, not counted nor recorded
        assert loop.dig_count == 0 and loop.dig.records == [] and loop.dig.sampler.rows == 0
    loop.dig.settings = LOOP
    assert_rearms_and_digs(r)
    assert loop.counters["moves_timed_out"] == 1


@pytest.mark.parametrize("state", [State.APPROACH, State.DIG], ids=lambda s: s.name)
def test_a_setpoint_ruckig_cannot_compute_faults_motion_stops_safely_and_rearms(frig, state):
    r, loop = frig, frig.loop
    r.run_to(state, 2000, moving=True)
    otg = loop.dig.streamer._otg

    def failing(inp, out):
        raise RuckigError("injected")

    loop.dig.streamer._otg = type("FailingRuckig", (), {"update": staticmethod(failing)})()
    r.step()
    assert loop.state == State.FAULT and loop.fault == Fault.MOTION
    assert loop.counters["setpoint_failed"] == 1 and loop.dig.streamer.errors == 1 and loop.counters["faults"] == 1
    assert loop.dig_count == 0 and loop.dig.sampler.rows == 0
    loop.dig.streamer._otg = otg
    assert_safe_stop(r, Fault.MOTION)
    assert loop.counters["setpoint_failed"] == 1  # no setpoint is computed in FAULT
    assert_rearms_and_digs(r)


def test_a_machine_that_does_not_move_faults_motion_before_digging(frig):
    real_step = frig.plant.step
    frig.plant.step = lambda dt, command: real_step(dt, ZERO)  # actuators frozen: the machine ignores the commands
    assert frig.run_until(lambda: frig.loop.state in (State.DIG, State.FAULT), 2000), frig.loop.status()
    assert frig.loop.state == State.FAULT and frig.loop.fault == Fault.MOTION
    assert frig.loop.counters["moves_off_target"] == 1 and frig.loop.dig_count == 0


# ---------------------------------------------------------------------------------- ESTIMATOR


@pytest.mark.parametrize("state", [State.APPROACH, State.DIG], ids=lambda s: s.name)
def test_estimator_errors_outside_idle_fault_estimator_counted_every_cycle(frig, state):
    r, loop = frig, frig.loop
    r.run_to(state, 1000, moving=True)
    fails = 5
    r.estimator_fails = fails
    r.step()
    assert loop.state == State.FAULT and loop.fault == Fault.ESTIMATOR and loop.estimate is None
    assert loop.counters["estimator_errors"] == 1 and loop.counters["faults"] == 1
    assert loop.dig.sampler.rows == 0 and loop.dig_count == 0  # a dig in progress is dropped
    r.step(fails - 1)
    assert loop.counters["estimator_errors"] == fails and loop.counters["faults"] == 1  # one fault, every cycle counted
    assert_safe_stop(r, Fault.ESTIMATOR)
    assert loop.counters["estimator_errors"] == fails and loop.estimate is not None  # recovered: counting stopped
    assert_rearms_and_digs(r)


def test_estimator_errors_in_idle_are_counted_but_do_not_fault(frig):
    r, loop = frig, frig.loop
    fails = 20
    r.estimator_fails = fails
    r.step(fails)
    assert loop.counters["estimator_errors"] == fails
    assert loop.state == State.IDLE and loop.fault == Fault.NONE and loop.counters["faults"] == 0
    assert all(c == ZERO3 for _, c, _ in r.commands) and loop.mode == "Auto"  # armed, standing still
    assert [s for _, s in loop.dig.state_log] == [State.IDLE]
    r.run_to(State.APPROACH, 10)  # the estimator is back: the dig cycle starts
    assert loop.counters["estimator_errors"] == fails and loop.counters["faults"] == 0


# ---------------------------------------------------------------------------------- invalid input frames


def _raw(**fields):
    """A corruption of HydraulicPressures: the frame re-encoded with these raw field values."""
    def change(msg, last):
        raw = PRESSURES.decode(bytes(msg.data), decode_choices=False, scaling=False)
        raw.update({k: (v(last) if callable(v) else v) for k, v in fields.items()})
        data = PRESSURES.encode(raw, scaling=False, strict=False)
        return can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=True, timestamp=msg.timestamp)

    return change


def _short(msg, last):
    return can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data)[:7], is_extended_id=True,
                       timestamp=msg.timestamp)


def _last_alive(last):
    return PRESSURES.decode(bytes(last.data), decode_choices=False, scaling=False)["AliveCounter"]


CORRUPTIONS = {  # decoder reason -> corruption of every HydraulicPressures frame
    "wrong_dlc": _short,
    "not_available": _raw(LiftHeadPressure=0x7FFF),  # 15 bits all ones
    "error_indicator": _raw(TiltRodPressure=0x7F00),  # top 8 bits 0xFE
    "out_of_range": _raw(TiltHeadPressure=31000),  # 62 MPa > the DBC's 60 MPa
    "alive_repeated": _raw(AliveCounter=_last_alive),  # the machine's counter stuck
}


@pytest.mark.parametrize("reason", list(CORRUPTIONS))
def test_rejected_pressure_frames_are_counted_dropped_and_fault_after_three_periods(frig, reason):
    r, loop = frig, frig.loop
    r.run_to(State.APPROACH, 300, moving=True)
    before, rejected = loop.decoder.counters, loop.decoder.rejected
    good = loop.estimate.pressures
    r.dropper.corrupt[PRESSURES_ID] = CORRUPTIONS[reason]
    fed = len(r.estimator_inputs)
    t_first = r.clock.now()
    r.step(LOOP.input_timeout_cycles - 1)
    assert loop.state == State.APPROACH
    r.step()
    assert loop.state == State.FAULT and loop.fault == Fault.PRESSURES_MISSING
    assert loop.fault_time - t_first <= (LOOP.input_timeout_cycles - 1) * PERIOD + EPS
    # predicted on, not taken from the bad frames: within 5 % of the machine's truth pressures plus 3 σ of a
    # transducer's noise (the filter's rates, estimated from noisy samples, extrapolate over the periods without one)
    truth = np.array(r.plant.truth.hydraulics.pressures)
    assert np.all(np.abs(np.array(loop.estimate.pressures) - truth) <= 0.05 * truth + 3 * PRESSURE_NOISE_PA), (
        loop.estimate.pressures, truth, good)
    r.step(20)
    assert_safe_stop(r, Fault.PRESSURES_MISSING)
    # counted under its reason, one per frame, and nothing else rejected
    after = loop.decoder.counters
    sent = r.dropper.corrupted
    assert sent == LOOP.input_timeout_cycles + 20 + RAMP_CYCLES
    assert after[reason] - before[reason] == sent
    assert loop.decoder.rejected - rejected == sent
    # dropped: no pressure values reached the estimator, the estimate holds plausible pressures
    assert all(inputs.pressures is None for inputs in r.estimator_inputs[fed:])
    assert all(inputs.joints[1] is not None and inputs.joints[2] is not None for inputs in r.estimator_inputs[fed:])
    assert max(loop.estimate.pressures) < 30e6  # far below the corrupted values (≥ 62 MPa)
    assert not loop.rearm()  # the input is still missing
    r.dropper.corrupt.clear()
    r.step(3)
    assert loop.inputs_ok and loop.state == State.FAULT  # valid frames again, but FAULT until re-armed
    assert r.estimator_inputs[-1].pressures is not None
    assert_rearms_and_digs(r)


# ---------------------------------------------------------------------------------- a third node on the bus


class ThirdNode:
    """A third node on the rig's channel: while ``active``, after each of the machine's JointAngles frames it sends
    two forged ones with the next alive counters and the boom 0.1 rad higher (the attack of issue 17).  It listens to
    the machine's sends (the node's bus is wrapped), as a node on a real bus listens to the frames it forges."""

    JOINTS_ID = frame_id("JointAngles")

    def __init__(self, r: FaultRig):
        self.bus = can.Bus(interface="virtual", channel=r.channel, preserve_timestamps=True)
        self.active = True
        self.sent = 0
        self._machine_send = r.dropper.send
        r.dropper.send = self._send

    def _send(self, msg, timeout=None):
        out = self._machine_send(msg, timeout)
        if self.active and msg.arbitration_id == self.JOINTS_ID:
            boom = load_database().get_message_by_name("JointAngles").decode(bytes(msg.data))["BoomAngle"]
            for step in (1, 2):
                self.bus.send(forged(msg, step, BoomAngle=boom + 0.1))
                self.sent += 1
        return out

    def close(self):
        self.bus.shutdown()


def test_forged_joint_angles_fault_bus_integrity_within_three_periods_and_the_machine_stops(frig):
    """Forged JointAngles interleaved with the machine's: FAULT BUS_INTEGRITY within 3 periods of the first forged
    frame, a safe stop, the machine latched by the controller's Off; a re-arm while the third node is still sending
    faults again within 3 periods; once it has gone the operator's re-arm brings the machine back."""
    r, loop = frig, frig.loop
    r.run_to(State.APPROACH, 300, moving=True)
    third = ThirdNode(r)
    try:
        t_first = r.clock.now()  # the first forged frames go out in the node's part of the next step
        r.run_until(lambda: loop.state == State.FAULT, 10)
        assert loop.fault == Fault.BUS_INTEGRITY and loop.fault_time - t_first <= 3 * PERIOD + EPS
        assert loop.status()["second_sender"] == "JointAngles"
        counters = loop.decoder.counters
        assert counters["second_sender"] == 1 and counters["alive_implausible"] == 3 and counters["alive_skipped"] == 3
        assert_safe_stop(r, Fault.BUS_INTEGRITY)
        assert r.node.fault == "mode_off"  # the controller's Off: no forged or genuine stream moves it without a Rearm
        r.node.confirm_rearm()
        assert loop.rearm()  # the operator re-arms while the third node is still on the bus
        t_rearm = r.clock.now()
        assert r.run_until(lambda: loop.state == State.FAULT, 10)
        assert loop.fault == Fault.BUS_INTEGRITY and loop.fault_time - t_rearm <= 3 * PERIOD + EPS
        assert loop.counters["faults"] == 2
        third.active = False
        r.step(RAMP_CYCLES)
        assert loop.inputs_ok
        assert_rearms_and_digs(r)
        assert third.sent > 0 and loop.status()["second_sender"] is None
    finally:
        third.close()


def test_forged_commands_from_a_third_node_fault_bus_integrity_at_once_and_the_machine_stops(frig):
    """A third node sends two Auto commands (boom 0.4 rad/s, valid CRC, the next alive counters) after each of the
    controller's: the controller receives a frame with its own identifier (``own_id``), which only another node can
    have sent, and faults BUS_INTEGRITY in its next cycle; the machine stops on the alive-counter jump of the
    controller's next frame (``bus_integrity``) and the forged stream never moves it again."""
    r, loop = frig, frig.loop
    r.run_to(State.APPROACH, 300, moving=True)
    third = can.Bus(interface="virtual", channel=r.channel, preserve_timestamps=True)  # hears every frame
    try:
        while third.recv(0.0) is not None:
            pass
        t_first = None
        applied = []
        for _ in range(RAMP_CYCLES + 50):
            r.step()
            applied.append(r.node.applied)
            while (msg := third.recv(0.0)) is not None:
                if msg.arbitration_id == COMMAND_ID:
                    for step in (1, 2):
                        third.send(forged(msg, step, BoomRateCmd=0.4, Mode=2))  # Mode 2: Auto
                    t_first = r.clock.now() if t_first is None else t_first
    finally:
        third.shutdown()
    assert loop.state == State.FAULT and loop.fault == Fault.BUS_INTEGRITY
    assert loop.fault_time - t_first <= EPS  # the cycle that read the first forged frames
    assert loop.status()["second_sender"] == "ControlCommand" and loop.decoder.counters["own_id"] >= 2
    (t_stop, why), = r.node.stop_times
    assert why == "bus_integrity" and t_stop - t_first <= PERIOD + EPS
    forged_boom = [a.boom_rate for a in applied if a.boom_rate > 0.39]
    assert len(forged_boom) <= 1  # at most the one cycle before the controller's next frame told the two apart
    assert r.node.fault == "bus_integrity" and r.node.applied == ZERO
    assert loop.command == ZERO3 and loop.mode == "Off"


def test_with_keys_forged_joint_angles_never_reach_the_estimate_and_fault_bus_integrity_within_three_periods():
    """Authenticated frames (wlctl.canbus.secoc): the third node's JointAngles fail their cycle's MAC and are dropped
    (counted ``unverified``), the genuine ones pass; three dropped within the window are a second sender."""
    r = FaultRig(key=bytes(range(16)))
    loop = r.loop
    try:
        r.run_to(State.APPROACH, 300, moving=True)
        third = ThirdNode(r)
        boom = [loop.estimate.joints[1]]
        t_first = r.clock.now()
        assert r.run_until(lambda: boom.append(loop.estimate.joints[1]) or loop.state == State.FAULT, 10)
        assert loop.fault == Fault.BUS_INTEGRITY and loop.fault_time - t_first <= 2 * PERIOD + EPS
        counters = loop.decoder.counters
        assert counters["unverified"] == 4 and counters["alive_implausible"] == 0 and counters["second_sender"] == 1
        assert max(abs(b - a) for a, b in zip(boom, boom[1:])) < 0.01  # never the forged +0.1 rad
        assert loop.io.auth.verifier.counters["mac_failed"] == 0  # every cycle's genuine frames were verified
        third.close()
    finally:
        r.close()


def test_with_keys_forged_commands_never_drive_the_machine_which_stops_on_them():
    """The third node's Auto commands (boom 0.4 rad/s, valid CRC and counters, no key) are dropped by the machine
    ECU, never applied: three of them are a second sender and the machine stops (``bus_integrity``); the controller,
    receiving its own identifier from another node, faults BUS_INTEGRITY at once; forged Rearms re-arm nothing."""
    r = FaultRig(key=bytes(range(16)))
    loop = r.loop
    third = can.Bus(interface="virtual", channel=r.channel, preserve_timestamps=True)
    try:
        r.run_to(State.APPROACH, 300, moving=True)
        while third.recv(0.0) is not None:
            pass
        applied = []
        for k in range(RAMP_CYCLES + 50):
            r.step()
            applied.append(r.node.applied.boom_rate)
            while (msg := third.recv(0.0)) is not None:
                if msg.arbitration_id == COMMAND_ID:
                    mode = 3 if k > RAMP_CYCLES else 2  # Rearm, after Auto
                    for step in (1, 2):
                        third.send(forged(msg, step, BoomRateCmd=0.4, Mode=mode))
    finally:
        third.shutdown()
    try:
        assert max(applied) < 0.39  # no forged rate ever applied
        assert loop.state == State.FAULT and loop.fault == Fault.BUS_INTEGRITY
        (t_stop, why), = r.node.stop_times
        assert why == "bus_integrity" and r.node.fault == "bus_integrity" and r.node.counters["rearm"] == 1
        assert r.node.decoder.counters["unverified"] >= 3 and r.node.counters["rearm_unconfirmed"] == 0
        assert r.node.status()["auth"]["mac_failed"] == 0 and r.node.status()["auth"]["verified"] > 0
    finally:
        r.close()


def test_with_keys_a_recorded_cycle_played_back_is_stale():
    """A recording of the machine's frames and authenticator, played back a second later by a third node: the
    freshness value is older than the last one accepted, so the cycle is dropped (``freshness_failed``); not as
    evidence of a second sender (a receiver that stalled reads its backlog so too), and nothing else changes."""
    r = FaultRig(key=bytes(range(16)))
    recorder = can.Bus(interface="virtual", channel=r.channel, preserve_timestamps=True)
    try:
        r.run_to(State.APPROACH, 300, moving=True)
        while recorder.recv(0.0) is not None:
            pass
        r.step()
        recorded = []
        while (msg := recorder.recv(0.0)) is not None:
            if msg.arbitration_id in MACHINE_IDS:
                recorded.append(msg)
        r.step(100)
        before = r.loop.io.auth.verifier.counters["freshness_failed"]
        for msg in recorded:  # played back, 1 s later
            recorder.send(msg)
        r.step()
        counters = r.loop.status()["auth"]  # the process's status document reports them (JSON-ready)
        assert len(recorded) == 4 and counters["freshness_failed"] == before + 1 and counters["stale_frames"] == 3
        assert r.loop.fault == Fault.NONE and r.loop.decoder.counters["unverified"] == 0
    finally:
        recorder.shutdown()
        r.close()


# ---------------------------------------------------------------------------------- transmit failures


def _raise_can(msg, timeout=None):
    raise can.CanOperationError("transmit buffer full")


def _raise_os(msg, timeout=None):
    raise OSError(105, "No buffer space available")


def _refuse(msg, timeout=None):
    return False  # what a BusSupervisor that is down returns


def _tx_outage(r: FaultRig, monkeypatch, send, cycles: int):
    """Make every send of the controller fail for ``cycles`` cycles; returns the outage's start time."""
    monkeypatch.setattr(r.ctl_bus, "send", send)
    t0 = r.clock.now()
    r.step(cycles)
    monkeypatch.undo()
    return t0


@pytest.mark.parametrize("send", [_raise_can, _raise_os, _refuse])
def test_failed_transmits_are_counted_the_loop_cycles_on_and_the_machine_stops_on_its_timeout(frig, monkeypatch, send):
    r, loop, node = frig, frig.loop, frig.node
    r.run_to(State.APPROACH, 300, moving=True)
    cycles0, status0, rx0 = loop.counters["cycles"], loop.counters["status_sent"], node.counters["rx_valid"]
    speed = []
    real_tick = node.tick

    def tick():
        out = real_tick()
        speed.append(r.plant.truth.speed)
        return out

    node.tick = tick
    n = 30
    t0 = _tx_outage(r, monkeypatch, send, n)
    assert loop.counters["cycles"] == cycles0 + n  # no exception, every cycle ran
    statuses = sum(1 for k in range(cycles0 + 1, cycles0 + n + 1) if k % LOOP.status_every == 1)
    # every ControlCommand, and every ControllerStatus due: periodic, and each cycle after a state change until sent
    failed = loop.counters["tx_failed"]
    assert n + statuses <= failed <= 2 * n
    # after input_timeout_cycles unsent commands the loop knows the machine has lost it: FAULT, commands to zero
    assert loop.counters["status_sent"] == status0 and loop.counters["faults"] == 1
    assert loop.state == State.FAULT and loop.fault == Fault.COMMAND_NOT_SENT and loop.fault_time == pytest.approx(
        t0 + LOOP.input_timeout_cycles * PERIOD)  # seen at the start of the cycle after the third failure
    # the machine ECU saw no command for command_timeout: it stopped the machine (latched)
    assert node.counters["rx_valid"] == rx0 + 1  # only the frame sent before the outage
    assert node.stops["timeout"] == 1 and sum(node.stops.values()) == 1 and node.fault == "timeout"
    (t_stop, why), = node.stop_times
    assert why == "timeout" and t_stop - t0 <= node.settings.command_timeout + PERIOD + EPS
    assert node.applied == ZERO
    k = round((t_stop - t0) / PERIOD)
    assert np.all(np.diff(speed[k + 1:]) < 0) and speed[-1] < 0.5 * speed[k]  # the machine slows down
    r.step(5)
    assert loop.counters["tx_failed"] == failed  # sending works again
    assert node.counters["rx_valid"] == rx0 + 1 + 4  # the node reads the cycle's frame at its next tick


def test_after_a_transmit_outage_the_loop_faults_and_an_operator_rearm_brings_the_machine_back(frig, monkeypatch):
    r = frig
    r.run_to(State.APPROACH, 300, moving=True)
    _tx_outage(r, monkeypatch, _refuse, 2 * round(r.node.settings.command_timeout / PERIOD))
    assert r.node.fault == "timeout"
    assert r.loop.state == State.FAULT and r.loop.fault == Fault.COMMAND_NOT_SENT
    assert_safe_stop(r, Fault.COMMAND_NOT_SENT)
    assert_rearms_and_digs(r)  # the operator's re-arm sends Rearm: the ECU releases its stop, the loop digs again
    assert r.node.fault is None and r.node.counters["rearm"] == 2


# ---------------------------------------------------------------------------------- the machine's latch


class LosingBus(DroppingBus):
    """The controller's bus losing its next ``lose`` ControlCommand frames on the wire (sent, never received)."""

    def __init__(self, bus, lose: int):
        super().__init__(bus)
        self.lose = lose

    def send(self, msg, timeout=None):
        if msg.arbitration_id == COMMAND_ID and self.lose > 0:
            self.lose -= 1
            return None
        return super().send(msg, timeout)


def test_lost_rearm_frames_are_sent_again_until_the_machine_reports_armed(frig):
    """The first 5 Rearm frames are lost on the wire: the loop goes on with Rearm, the 6th (cycle 6) arms the machine
    at its tick 7, whose frames of tick 8 report Armed, so cycle 8 sends Auto: 7 Rearm commands, then Auto, and the
    machine never refuses an Auto (before the handshake the loop sent Auto after 3 and drove a latched machine)."""
    r = frig
    r.loop.io.bus = LosingBus(r.loop.io.bus, 5)
    r.step(8)
    assert [m for _, _, m in r.commands] == ["Rearm"] * 7 + ["Auto"]
    assert r.node.fault is None and r.node.counters["rearm"] == 1 and r.node.counters["auto_refused"] == 0
    r.run_to(State.DIG, 1000)
    assert r.loop.counters["faults"] == 0 and r.loop.counters["rearms_unanswered"] == 0
    assert r.node.counters["auto_refused"] == 0 and sum(r.node.stops.values()) == 0


class LaggingBus(DroppingBus):
    """The node's bus handing its frames on ``lag`` s after their stamps (kept): a kernel that queued them to the
    controller's socket that late (hil3, stop 31: a controller starting in the HIL guest read them 1-2.1 s late for
    its first 2 s); from ``until`` s on, at once, the backlog first."""

    def __init__(self, bus, lag: float, until: float):
        super().__init__(bus)
        self.lag, self.until, self.queue = lag, until, []

    def send(self, msg, timeout=None):
        self.queue.append(msg)
        while self.queue and (msg.timestamp >= self.until or self.queue[0].timestamp <= msg.timestamp - self.lag + 1e-9):
            super().send(self.queue.pop(0), timeout)


def test_a_rearm_answered_behind_a_backlog_of_older_reports_is_not_taken_for_unanswered(frig):
    """The machine ran 1.5 s before the controller started, and its frames reach the controller 1.5 s late for 2 s:
    for 150 cycles the controller reads the machine's reports of Latched from before its first Rearm.  They are no
    answer, so the handshake does not time out after rearm_timeout_cycles (100) of them (it did: MACHINE_LATCHED, while
    the machine had taken the Rearm).  The machine arms at its tick 2 (the first Rearm went out in cycle 1) and
    reports Armed from its tick 3, which the controller reads 1.5 s (150 cycles) later, in cycle 153: 152 Rearm
    commands, then Auto, no fault, one re-arm at the machine."""
    r = frig
    r.node.bus = LaggingBus(r.node.bus, 1.5, r.clock.now() + 3.5)
    for _ in range(150):  # the machine alone
        r.node.tick()
        r.clock.sleep_until(r.clock.now() + PERIOD)
    r.loop.schedule.start(r.clock.now())  # the controller starts (wlctl run: its first cycle at the next deadline)
    r.step(200)
    modes = [m for _, _, m in r.commands]
    assert modes[:153] == ["Rearm"] * 152 + ["Auto"], (modes.count("Rearm"), modes[:3])
    assert r.loop.counters["rearms_unanswered"] == 0 and r.loop.counters["faults"] == 0
    assert r.node.counters["rearm"] == 1 and r.node.counters["auto_refused"] == 0


def test_a_rearm_the_machine_does_not_take_faults_machine_latched_then_a_confirmed_one_digs(frig):
    """The operator re-arms the controller but not at the machine: the machine refuses every Rearm (counted
    ``rearm_unconfirmed``) and keeps reporting Latched, so after ``rearm_timeout_cycles`` Rearm commands the loop faults
    MACHINE_LATCHED (Mode Off) instead of driving a machine that does not move."""
    r, loop = frig, frig.loop
    r.run_to(State.APPROACH, 300, moving=True)
    r.dropper.drop.add(PRESSURES_ID)
    r.run_until(lambda: loop.state == State.FAULT and loop.ramp.at_zero, 200)
    r.dropper.drop.clear()
    r.step(3)
    assert r.node.fault == "mode_off" and loop.fault == Fault.PRESSURES_MISSING
    n0 = len(r.commands)
    assert loop.rearm()  # no confirm_rearm() at the machine
    assert r.run_until(lambda: loop.state == State.FAULT, 2 * LOOP.rearm_timeout_cycles)
    modes = [m for _, _, m in r.commands[n0:]]
    assert modes == ["Rearm"] * LOOP.rearm_timeout_cycles + ["Off"]
    assert loop.fault == Fault.MACHINE_LATCHED and loop.counters["rearms_unanswered"] == 1
    r.step(2)
    assert r.node.counters["rearm_unconfirmed"] == LOOP.rearm_timeout_cycles and r.node.counters["rearm"] == 1
    assert r.node.counters["auto_refused"] == 0  # no Auto was sent to the latched machine
    status = r.status_frames()
    assert status[-1]["FaultCode"] == int(Fault.MACHINE_LATCHED) and status[-1]["State"] == int(State.FAULT)
    assert_rearms_and_digs(r)


def test_a_machine_that_stops_on_its_own_rule_faults_the_controller_in_the_next_cycle(frig):
    """Six ControlCommands lost on the wire while the loop approaches: the machine stops on its command timeout
    (50 ms) and its next frames report Latched, so the loop faults MACHINE_LATCHED one period after the machine's stop
    (it read them in its next cycle), not when a move times out or the tip leaves the tracking limit seconds later."""
    r, loop = frig, frig.loop
    r.run_to(State.APPROACH, 300, moving=True)
    loop.io.bus = LosingBus(loop.io.bus, 6)
    assert r.run_until(lambda: loop.state == State.FAULT, 20)
    (t_stop, why), = r.node.stop_times
    assert why == "timeout" and loop.fault == Fault.MACHINE_LATCHED and loop.counters["machine_latched"] == 1
    assert loop.fault_time - t_stop == pytest.approx(PERIOD, abs=EPS)
    assert_safe_stop(r, Fault.MACHINE_LATCHED)
    assert_rearms_and_digs(r)
    assert r.node.counters["rearm"] == 2 and loop.counters["faults"] == 1


# ---------------------------------------------------------------------------------- overruns


@pytest.mark.parametrize("compute, missed", [(1.5, 1), (2.5, 2)])
def test_an_overrun_is_counted_its_deadlines_skipped_and_the_loop_goes_on(frig, compute, missed):
    """One cycle computes ``compute`` periods before its command goes out (the cycle ends then): the deadlines passed
    meanwhile are missed and skipped, and its successor starts at the next deadline after that command."""
    r, loop = frig, frig.loop
    r.run_to(State.APPROACH, 300, moving=True)
    real_write = loop._write
    slow = {"left": 1}

    def write():
        if slow["left"]:
            slow["left"] -= 1
            r.clock.advance(compute * PERIOD)  # this cycle computes for longer than a period
        real_write()

    loop._write = write
    n0 = len(r.commands)
    r.step(LOOP.status_every + 2)
    t = np.array([c[0] for c in r.commands[n0 - 1:]])
    gaps = np.diff(t) / PERIOD
    assert gaps[:2] == pytest.approx([1.0, 1.0 + missed])  # the slow cycle's successor: next deadline on the grid
    assert gaps[2:] == pytest.approx(np.ones(len(gaps) - 2))  # then the period again, not back-to-back catch-up
    assert loop.schedule.overruns == 1 and loop.schedule.missed == missed
    st = loop.status()["loop"]
    assert st["overruns"] == 1 and st["missed"] == missed and st["cycles"] == loop.counters["cycles"]
    [entry] = st["last_overruns"]  # when, in which state, why: its compute (it began on time)
    assert entry["state"] == "APPROACH" and entry["missed"] == missed and entry["late_ms"] == pytest.approx(0.0)
    assert entry["compute_ms"] == pytest.approx(compute * PERIOD * 1e3, abs=0.01)
    assert loop.schedule.compute_max == pytest.approx(compute * PERIOD)
    last = r.status_frames()[-1]
    assert last["OverrunCount"] == 1 and last["CycleTimeMax"] == pytest.approx(compute * PERIOD, abs=1e-6)
    assert loop.state == State.APPROACH and loop.counters["faults"] == 0
    r.run_to(State.DIG, 1000)  # the loop continues
    assert loop.schedule.overruns == 1 and loop.counters["faults"] == 0 and sum(r.node.stops.values()) == 0
    assert_within_limits(r.commands)


# ---------------------------------------------------------------------------------- worker


class FakeWorker:
    """A PlanningWorker stand-in: ``submit`` answers ``accept``; ``poll`` hands back ``result`` once after a submit."""

    def __init__(self, accept: bool, result=None):
        self.accept, self.result = accept, result
        self.submitted: list[tuple] = []
        self.counters = {}
        self._due = None

    def submit(self, job_id, record, prior, *, alpha=None, **kwargs):
        self.submitted.append((job_id, record, prior, alpha))
        if self.accept and self.result is not None:
            self._due = replace(self.result, job_id=job_id)
        return self.accept

    def poll(self):
        result, self._due = self._due, None
        return result

    def stop(self, timeout=None):
        return 0


def _result(**kwargs):
    base = dict(job_id=0, theta=None, identification=None, t=None, x=None, u=None, plan=None, plan_status=None,
                plan_success=False, identify_s=None, plan_s=None, total_s=0.1, late=False, error=None)
    return Result(**{**base, **kwargs})


THETA = replace(SOIL, C=1.1 * SOIL.C)
BAD_X = PLAN.x.copy()
BAD_X[5, 4] = np.nan

WORKERS = {  # case -> (worker, counters expected after the second dig starts, soil used for the second dig)
    "refused": (lambda: FakeWorker(False), {"worker_refused": 1, "digs_without_new_plan": 1, "plans_kept": 0}, SOIL),
    "failed": (lambda: FakeWorker(True, _result(error="worker died (exit -9)")),
               {"worker_failed": 1, "plans_kept": 1, "digs_without_new_plan": 0}, SOIL),
    "unusable plan": (lambda: FakeWorker(True, _result(theta=THETA, t=PLAN.t, x=BAD_X, plan_success=True,
                                                       plan_status="Solve_Succeeded")),
                      {"worker_failed": 0, "plans_kept": 1, "digs_without_new_plan": 0}, THETA),
}


@pytest.mark.parametrize("case", list(WORKERS))
def test_no_new_plan_from_the_worker_keeps_the_previous_plan_for_the_next_dig(case):
    make, expected, soil = WORKERS[case]
    worker = make()
    r = FaultRig(digs=1)
    r.loop.worker = worker
    try:
        plan = r.loop.dig.plan
        assert r.run_until(lambda: r.loop.dig_count == 1 and r.loop.state == State.IDLE, 3000), r.loop.status()
        (job_id, record, prior, alpha), = worker.submitted
        assert job_id == 1 and record is r.loop.dig.records[0] and prior == SOIL and alpha == r.loop.env.alpha
        r.step(5)
        r.loop.digs_wanted = 2
        r.run_to(State.DIG, 1000)
        counters = r.loop.counters
        assert {k: counters[k] for k in expected} == expected
        assert counters["plans_used"] == 0 and counters["no_worker"] == 0 and counters["faults"] == 0
        assert r.loop.dig.plan is plan and r.loop.dig.plan.source == "template"  # the second dig streams the previous plan
        assert r.loop.dig.soil == soil and len(r.loop.dig.pile_log) == 2
        assert len(r.loop.results) == (0 if case == "refused" else 1)
        assert_within_limits(r.commands)
    finally:
        r.close()


@pytest.mark.parametrize("identified", [True, False])
def test_the_next_job_carries_the_information_of_the_estimate_it_starts_from(identified):
    """The MAP fit's memory (wlctl.soil.identify, stage 5): the first dig's job has no information (the first
    estimate has none); the second dig's job carries the information the first job's identification returned, with
    the soil it identified as the prior.  A job without an estimate (identification failed) clears it: the next job
    is a data-only fit from the kept soil, so a prior the worker refused is not sent again."""
    information = np.diag(np.arange(1.0, 9.0)).tolist()
    result = (_result(theta=THETA, identification={"information": information}, t=PLAN.t, x=PLAN.x,
                      plan_success=True, plan_status="Solve_Succeeded") if identified
              else _result(error="identify: ValueError: a prior's information must be symmetric"))
    worker = FakeWorker(True, result)
    worker.informations = []
    submit = worker.submit

    def recording_submit(job_id, record, prior, *, alpha=None, **kwargs):
        worker.informations.append(kwargs.get("information"))
        return submit(job_id, record, prior, alpha=alpha, **kwargs)

    worker.submit = recording_submit
    r = FaultRig(digs=2)
    r.loop.worker = worker
    if not identified:
        r.loop.dig.information = information  # as if an earlier estimate had it
    try:
        assert r.run_until(lambda: r.loop.dig_count == 2 and r.loop.state == State.IDLE, 8000), r.loop.status()
        assert worker.informations == ([None, information] if identified else [information, None])
        assert [prior for _, _, prior, _ in worker.submitted] == ([SOIL, THETA] if identified else [SOIL, SOIL])
    finally:
        r.close()


class LateWorker(FakeWorker):
    """Accepts the first job and hands its result back only when ``release()`` is called; refuses every job while
    that one is out (busy), as PlanningWorker does."""

    def __init__(self, result):
        super().__init__(True, result)
        self.out = None

    def submit(self, job_id, record, prior, *, alpha=None, **kwargs):
        self.submitted.append((job_id, record, prior, alpha))
        if self.out is not None:
            return False
        self.out = job_id
        return True

    def release(self):
        self._due, self.out = replace(self.result, job_id=self.out), None


class ForeignWorker(FakeWorker):
    """A worker shared with another loop: before this loop submits anything it hands back that loop's result (job 2,
    a plan and a soil estimate), then answers this loop's own jobs as FakeWorker does."""

    def __init__(self, result):
        super().__init__(True, result)
        self._due = replace(result, job_id=2)


def test_a_result_of_a_job_the_loop_never_sent_is_dropped_and_counted():
    """The foreign result is neither dug (dig 1 runs on the start template, its soil on the loop's own estimate) nor
    recorded; dig 1's own job then comes back and is taken (docs/control.md, "Faults")."""
    worker = ForeignWorker(_result(theta=THETA, t=PLAN.t, x=PLAN.x, plan_success=True,
                                   plan_status="Solve_Succeeded"))
    r = FaultRig(digs=1)
    r.loop.worker = worker
    try:
        r.run_to(State.DIG, 3000)
        assert r.loop.counters["worker_results_foreign"] == 1 and r.loop.results == []
        assert r.loop.dig.plan.source == "template" and r.loop.dig.soil == SOIL
        assert r.run_until(lambda: r.loop.dig_count == 1 and r.loop.state == State.IDLE, 5000), r.loop.status()
        r.step(2)
        assert [res.job_id for res in r.loop.results] == [1]  # its own
        assert r.loop.counters["worker_results_foreign"] == 1
    finally:
        r.close()


class LineRecorder:
    """A Recorder stand-in keeping the dig lines in the order they were handed over."""

    def __init__(self):
        self.lines: list[tuple[int, str]] = []

    def submit_dig(self, index, record, result):
        self.lines.append((index, result["identification"]))

    def submit_pile_event(self, event):
        pass

    def close(self, timeout=None):
        pass


def test_the_next_dig_waits_in_idle_for_the_previous_digs_plan():
    """Dig 1's result is 20 s late (a slow worker): the machine stays in IDLE (zero commands) and dig 2 starts only
    once the result is in, dug with the plan made from dig 1 (docs/control.md, IDLE)."""
    worker = LateWorker(_result(theta=THETA, t=PLAN.t, x=PLAN.x, plan_success=True, plan_status="Solve_Succeeded"))
    r = FaultRig(digs=2)
    r.loop.worker = worker
    try:
        assert r.run_until(lambda: worker.out == 1 and r.loop.state == State.IDLE, 3000), r.loop.status()
        n0 = len(r.commands)
        r.step(round(20.0 / PERIOD))
        assert r.loop.state == State.IDLE and r.loop.dig_count == 1
        assert r.loop.status()["waiting_for"] == "plan"  # what an operator sees: the machine waits for the plan
        # at rest while it waits: DUMP's last command (the hold's position feedback) ramps down to zero, never up
        ramp = np.abs([c for _, c, _ in r.commands[n0 - 1:n0 + RAMP_CYCLES]])
        assert np.all(np.diff(ramp, axis=0) <= 0.0)
        assert all(c == (0.0, 0.0, 0.0) for _, c, _ in r.commands[n0 + RAMP_CYCLES:])
        worker.release()
        r.run_to(State.APPROACH, 5)
        assert r.loop.status()["waiting_for"] is None
        assert r.loop.dig.plan.source == "worker:1" and r.loop.dig.soil == THETA
        assert r.loop.counters["digs_without_new_plan"] == 0 and r.loop.counters["faults"] == 0
    finally:
        r.close()


def test_after_plan_wait_the_next_dig_starts_on_the_previous_plan():
    """A worker that never answers: dig 2 starts plan_wait (12 s) after dig 1's DIG ended (its job submitted; EXIT,
    CARRY and DUMP took 7.5 s of it), on the previous plan, counted."""
    worker = LateWorker(_result(theta=THETA))
    r = FaultRig(digs=2)
    r.loop.worker = worker
    r.loop.settings = replace(r.loop.settings, plan_wait=12.0)
    try:
        assert r.run_until(lambda: worker.out == 1 and r.loop.state == State.IDLE, 3000), r.loop.status()
        t_end = r.loop._job_t
        r.run_to(State.APPROACH, round(12.0 / PERIOD))
        assert r.loop.clock.now() - t_end == pytest.approx(12.0, abs=2 * PERIOD)
        assert r.loop.dig.plan.source == "template" and r.loop.counters["digs_without_new_plan"] == 1
    finally:
        r.close()


def test_a_dig_refused_while_an_older_one_is_identified_is_recorded_after_it():
    """Dig 2 finishes while dig 1's job is still out (the worker refuses dig 2; plan_wait 1 s): dig 2's line waits,
    then both lines are written in dig order, 1 (identified) then 2 (worker_refused)."""
    worker, recorder = LateWorker(_result(theta=THETA)), LineRecorder()
    r = FaultRig(digs=2)
    r.loop.worker, r.loop.recorder = worker, recorder
    r.loop.settings = replace(r.loop.settings, plan_wait=1.0)
    try:
        assert r.run_until(lambda: r.loop.dig_count == 2 and r.loop.state == State.IDLE, 6000), r.loop.status()
        assert [job for job, *_ in worker.submitted] == [1, 2] and r.loop.counters["worker_refused"] == 1
        assert recorder.lines == []  # dig 2's line is held behind dig 1's
        worker.release()
        r.step(2)
        assert recorder.lines == [(1, "identified"), (2, "worker_refused")]
    finally:
        r.close()
