"""Bus supervision (wlctl.canbus.supervisor): errors counted, bus closed and re-opened with back-off, never raised.

Time is a fake clock stepped in 1/64 s (exact in binary, so the back-off instants compare exactly);
nothing here measures wall time.
"""

from __future__ import annotations

import errno
import logging
import uuid

import can
import pytest

from wlctl.canbus import (
    INPUT_MESSAGES,
    BusConfig,
    BusSupervisor,
    Decoder,
    Encoder,
    SupervisorSettings,
    drain,
    load_supervisor_settings,
    open_bus,
    send,
)
from wlctl.config import ConfigError

from canframes import cycle_frames

STEP = 1 / 64  # s, fake-clock step (exact)
FAST = SupervisorSettings(errors_before_down=3, reopen_backoff=1.0, reopen_backoff_factor=2.0, reopen_backoff_max=8.0)
COMMAND = {"TravelSpeedCmd": 0.5, "BoomRateCmd": 0.0, "BucketRateCmd": 0.1, "Mode": "Auto"}
BUS_OFF = can.CanOperationError("Transmit buffer full")  # no errno: counts towards errors_before_down
NET_DOWN = can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN)


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class FakeBus:
    """A python-can-like bus: ``fail`` (an exception) makes send (and recv, if ``recv_fails``) raise it; counts shutdowns."""

    def __init__(self, fail=None, recv_fails=True):
        self.fail, self.recv_fails, self.sent, self.shutdowns = fail, recv_fails, [], 0

    def send(self, msg, timeout=None):
        assert self.shutdowns == 0, "send on a closed bus"
        if self.fail is not None:
            raise self.fail
        self.sent.append(msg)

    def recv(self, timeout=None):
        assert self.shutdowns == 0, "recv on a closed bus"
        if self.fail is not None and self.recv_fails:
            raise self.fail
        return None

    def shutdown(self):
        self.shutdowns += 1


class Factory:
    """Opens buses with ``make()``; raises ``fail`` instead while it is set; records the clock at every call."""

    def __init__(self, clock, make=FakeBus, fail=None):
        self.clock, self.make, self.fail = clock, make, fail
        self.calls, self.buses = [], []

    def __call__(self):
        self.calls.append(self.clock())
        if self.fail is not None:
            raise self.fail
        self.buses.append(self.make())
        return self.buses[-1]


@pytest.fixture
def clock():
    return FakeClock()


@pytest.fixture
def factory(clock):
    return Factory(clock)


@pytest.fixture
def sup(factory, clock):
    s = BusSupervisor(factory, FAST, clock=clock)
    yield s
    s.shutdown()


def msg():
    return Encoder().encode("ControlCommand", COMMAND)


def cycles(sup, clock, until, dec=None):
    """The loop's bus calls (drain, send) every STEP until the clock reaches ``until``."""
    dec = dec if dec is not None else Decoder()
    while clock.t < until:
        assert drain(sup, dec) == []
        assert send(sup, msg()) is False
        clock.t += STEP


def cycles_until_up(sup, clock):
    """Step the clock and drain until a re-open brings the bus up."""
    while not sup.is_up:
        clock.t += STEP
        drain(sup, Decoder())


def break_bus(sup, error=BUS_OFF, direction="send"):
    """Make the open bus fail and call it until the supervisor takes it down; the number of failed calls."""
    sup.bus.fail = error
    n = 0
    while sup.is_up:
        n += 1
        if direction == "send":
            assert send(sup, msg()) is False
        else:
            assert drain(sup, Decoder()) == []
    return n


# ------------------------------------------------------------------------------------------ going down


@pytest.mark.parametrize("direction", ["send", "recv"])
def test_goes_down_after_the_configured_number_of_errors(sup, factory, direction):
    bus = sup.bus
    assert sup.state == "up" and sup.counters["reopen_attempts"] == 0
    assert break_bus(sup, direction=direction) == FAST.errors_before_down
    assert sup.state == "down" and sup.bus is None and bus.shutdowns == 1
    c = sup.counters
    assert c[f"{direction}_errors"] == FAST.errors_before_down and c["went_down"] == 1
    assert sup.state_changes == 1 and "Transmit buffer full" in sup.last_error
    assert sup.next_attempt == FAST.reopen_backoff  # went down at t = 0
    assert len(factory.calls) == 1  # only the initial open


def test_a_success_ends_a_run_of_errors(sup):
    bus = sup.bus
    for _ in range(5):
        bus.fail = BUS_OFF
        for _ in range(FAST.errors_before_down - 1):
            assert send(sup, msg()) is False
        bus.fail = None
        assert send(sup, msg()) is True
    assert sup.is_up and sup.counters["send_errors"] == 5 * (FAST.errors_before_down - 1)
    assert sup.counters["went_down"] == 0


def test_receive_without_errors_does_not_hide_failing_sends(sup):
    """A downed SocketCAN interface fails every send while recv just finds nothing: sends alone take it down."""
    sup.bus.fail, sup.bus.recv_fails = BUS_OFF, False
    for _ in range(FAST.errors_before_down):
        assert drain(sup, Decoder()) == []
        assert send(sup, msg()) is False
    assert sup.state == "down" and sup.counters["send_errors"] == FAST.errors_before_down


@pytest.mark.parametrize("error", [NET_DOWN, OSError(errno.ENODEV, "No such device"),
                                   can.CanOperationError("Failed to receive: Bad file descriptor", errno.EBADF)])
def test_a_fatal_error_takes_it_down_at_once(sup, error):
    assert break_bus(sup, error) == 1
    assert sup.state == "down" and sup.counters["went_down"] == 1


def test_while_down_nothing_blocks_and_nothing_raises(sup, factory, clock):
    break_bus(sup)
    clock.t = FAST.reopen_backoff - STEP
    for timeout in (None, 0.0, 5.0):
        assert sup.recv(timeout) is None
        assert sup.send(msg(), timeout) is False
        assert send(sup, msg()) is False
        assert drain(sup, Decoder(), timeout=0.5) == []
    assert sup.bus is None and len(factory.calls) == 1  # no bus to wait on, no re-open before its time
    assert sup.counters["send_errors"] == FAST.errors_before_down and sup.counters["recv_errors"] == 0


def test_state_changes_are_logged_not_every_error(sup, factory, clock, caplog):
    caplog.set_level(logging.DEBUG, logger="wlctl.canbus")
    break_bus(sup)
    factory.fail = can.CanInitializationError("no such device")
    cycles(sup, clock, until=8.0)
    factory.fail = None
    cycles_until_up(sup, clock)
    loud = [r for r in caplog.records if r.levelno >= logging.INFO]
    assert [r.levelname for r in loud] == ["WARNING", "INFO"]
    assert "CAN bus down" in loud[0].getMessage() and "up again" in loud[1].getMessage()


# ------------------------------------------------------------------------------------------ re-opening


def test_reopen_attempts_follow_the_backoff(sup, factory, clock):
    factory.fail = can.CanInitializationError("Could not access SocketCAN device can0")
    break_bus(sup)
    cycles(sup, clock, until=60.0)
    attempts = factory.calls[1:]
    assert [b - a for a, b in zip([0.0, *attempts], attempts)] == [1.0, 2.0, 4.0, 8.0, 8.0, 8.0, 8.0, 8.0, 8.0]
    c = sup.counters
    assert c["reopen_attempts"] == c["reopen_failed"] == 9 and c["reopened"] == 0
    assert sup.state == "down" and sup.state_changes == 1 and "re-open" in sup.last_error


@pytest.mark.parametrize("error", [OSError(errno.ENODEV, "No such device"), ImportError("no module"),
                                   ValueError("bad channel"), RuntimeError("anything")])
def test_a_failing_factory_keeps_it_down_and_counts(sup, factory, clock, error):
    factory.fail = error
    break_bus(sup)
    cycles(sup, clock, until=4.0)
    assert sup.state == "down" and sup.counters["reopen_failed"] == 2  # at t = 1 and 3


def test_a_reopen_that_carries_nothing_keeps_backing_off(factory, clock):
    """SocketCAN binds to a downed interface without error and fails the first send: no reset of the back-off."""
    factory.make = lambda: FakeBus(fail=NET_DOWN)
    sup = BusSupervisor(factory, FAST, clock=clock)
    cycles(sup, clock, until=40.0)
    attempts = factory.calls[1:]
    assert [b - a for a, b in zip([0.0, *attempts], attempts)] == [1.0, 2.0, 4.0, 8.0, 8.0, 8.0, 8.0]
    assert sup.counters["reopened"] == 7 and sup.counters["went_down"] == 8 and sup.state_changes == 15
    assert all(bus.shutdowns == 1 for bus in factory.buses)
    sup.shutdown()


def test_recovery_on_the_virtual_bus(clock):
    """Real open_bus on the virtual interface, real Decoder/Encoder: down, failed re-opens, up, frames flow."""
    channel = f"wlctl-test-{uuid.uuid4().hex}"
    factory = Factory(clock, make=lambda: open_bus(BusConfig("virtual", channel), INPUT_MESSAGES))
    machine = can.Bus(interface="virtual", channel=channel)  # unfiltered: receives only the controller's frames
    machine_enc, enc, dec, machine_dec = Encoder(), Encoder(), Decoder(), Decoder()
    sup = BusSupervisor(factory, FAST, clock=clock)
    try:
        def exchange():
            for frame in cycle_frames(machine_enc):
                machine.send(frame)
            got = drain(sup, dec)
            sent = send(sup, enc.encode("ControlCommand", COMMAND))
            return [name for name, _, _ in got], sent, [name for name, _, _ in drain(machine, machine_dec)]

        assert exchange() == (list(INPUT_MESSAGES), True, ["ControlCommand"])
        first = sup.bus

        def broken(*args, **kwargs):
            raise can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)

        first.send = first.recv = broken  # bus-off: the transmit queue is full, reading fails
        for _ in range(FAST.errors_before_down):
            clock.t += STEP
            names, sent, machine_got = exchange()
            assert names == [] and sent is False and machine_got == []
        assert sup.state == "down" and first._is_shutdown
        assert sup.counters["recv_errors"] == FAST.errors_before_down  # each drain ends at its first error
        assert sup.counters["send_errors"] == FAST.errors_before_down - 1  # the last cycle's send found it down
        factory.fail = can.CanInitializationError("interface not up")
        cycles(sup, clock, until=5.0, dec=dec)  # attempts at about 1 and 3 fail
        assert sup.counters["reopen_failed"] == 2
        factory.fail = None
        cycles_until_up(sup, clock)
        assert sup.counters["reopened"] == 1 and sup.bus is not first and len(factory.buses) == 2
        # lost frames on both sides; the virtual bus stamps frames with wall time and this test is faster
        # than the 100 ms silence after which the decoders re-synchronise by themselves
        dec.resync()
        machine_dec.resync()
        clock.t += STEP
        assert exchange() == (list(INPUT_MESSAGES), True, ["ControlCommand"])
        assert exchange() == (list(INPUT_MESSAGES), True, ["ControlCommand"])
        assert dec.counters["bus_error"] == 0 and dec.rejected == 0  # errors are the supervisor's counters now

        # the re-opened bus carried frames: the back-off starts again from reopen_backoff_s
        sup.bus.send = sup.bus.recv = broken
        t_down = None
        while sup.is_up:
            clock.t += STEP
            t_down = clock.t
            exchange()
        assert sup.next_attempt == t_down + FAST.reopen_backoff
    finally:
        sup.shutdown()
        machine.shutdown()


def test_foreign_frames_filtered_are_counted_across_reopens(clock):
    """open_bus wraps the virtual bus in a FilteredBus: its discarded foreign frames add up over the buses opened."""
    channel = f"wlctl-test-{uuid.uuid4().hex}"
    factory = Factory(clock, make=lambda: open_bus(BusConfig("virtual", channel), INPUT_MESSAGES))
    machine = can.Bus(interface="virtual", channel=channel)
    foreign = can.Message(arbitration_id=0x0CFF3080, is_extended_id=True, dlc=8, data=bytes(8))
    sup = BusSupervisor(factory, FAST, clock=clock)
    def down(timeout=None):
        raise NET_DOWN

    try:
        for _ in range(2):
            machine.send(foreign)
            machine.send(cycle_frames(Encoder())[0])
            assert [name for name, _, _ in drain(sup, Decoder())] == ["HydraulicPressures"]
            sup.bus.recv = down
            assert sup.recv(0.0) is None and sup.state == "down"  # fatal: closed at once
            clock.t += FAST.reopen_backoff
            assert sup.recv(0.0) is None and sup.state == "up"  # re-opened
        assert sup.filtered == 2 and sup.status()["filtered"] == 2 and len(factory.buses) == 3
    finally:
        sup.shutdown()
        machine.shutdown()


# ------------------------------------------------------------------------------------------ open and shut


def test_shutdown_is_idempotent(sup, factory, clock):
    bus = sup.bus
    sup.shutdown()
    sup.shutdown()
    assert bus.shutdowns == 1 and sup.state == "down" and sup.state_changes == 1
    clock.t = 100.0
    assert sup.send(msg()) is False and sup.recv(0.0) is None and drain(sup, Decoder()) == []
    assert len(factory.calls) == 1 and sup.next_attempt is None  # never re-opened after shutdown


def test_shutdown_while_down(sup, factory, clock):
    break_bus(sup)
    sup.shutdown()
    sup.shutdown()
    clock.t = 100.0
    assert sup.send(msg()) is False and len(factory.calls) == 1
    assert factory.buses[0].shutdowns == 1


def test_context_manager_shuts_down(factory, clock):
    with BusSupervisor(factory, FAST, clock=clock) as s:
        assert send(s, msg()) is True
    assert factory.buses[0].shutdowns == 1 and s.state == "down"


def test_start_down_opens_at_the_first_call(factory, clock):
    s = BusSupervisor(factory, FAST, clock=clock, open_now=False)
    assert s.state == "down" and factory.calls == []
    assert send(s, msg()) is True and s.is_up and factory.calls == [0.0]
    s.shutdown()


def test_start_down_with_a_failing_factory_backs_off(factory, clock):
    factory.fail = OSError(errno.ENODEV, "No such device")
    s = BusSupervisor(factory, FAST, clock=clock, open_now=False)
    cycles(s, clock, until=4.0)
    assert factory.calls == [0.0, 1.0, 3.0] and s.state == "down"


def test_an_initial_open_error_propagates(factory, clock):
    factory.fail = can.CanInitializationError("no such interface")
    with pytest.raises(can.CanInitializationError):
        BusSupervisor(factory, FAST, clock=clock)


def test_status_has_state_and_counters(sup):
    status = sup.status()
    assert status["state"] == "up" and status["state_changes"] == 0
    assert set(sup.counters) <= set(status)
    assert set(sup.counters) == {"send_errors", "recv_errors", "went_down", "reopen_attempts", "reopen_failed",
                                 "reopened"}


# ------------------------------------------------------------------------------------------ settings


def test_settings_from_controller_toml():
    s = load_supervisor_settings()
    assert s == SupervisorSettings()  # the [bus] table holds the code's defaults
    assert isinstance(s.errors_before_down, int)


def test_settings_from_a_file(tmp_path):
    path = tmp_path / "controller.toml"
    path.write_text("[bus]\nerrors_before_down = 2\nreopen_backoff_s = 0.5\nreopen_backoff_factor = 3\n"
                    "reopen_backoff_max_s = 4.5\n")
    assert load_supervisor_settings(path) == SupervisorSettings(2, 0.5, 3.0, 4.5)


GOOD_TABLE = {"errors_before_down": "5", "reopen_backoff_s": "0.25", "reopen_backoff_factor": "2.0",
              "reopen_backoff_max_s": "8.0"}


@pytest.mark.parametrize("change", [{"reopen_backoff_s": None}, {"reopen_backoff": "1.0"}, {"errors_before_down": "0"},
                                    {"errors_before_down": "2.5"}, {"errors_before_down": "inf"},
                                    {"errors_before_down": "true"}, {"reopen_backoff_s": "-1"},
                                    {"reopen_backoff_s": "\"1\""}, {"reopen_backoff_max_s": "0.1"},
                                    {"reopen_backoff_factor": "0.5"}, {"reopen_backoff_factor": "nan"}])
def test_bad_settings_are_config_errors(tmp_path, change):
    table = {k: v for k, v in {**GOOD_TABLE, **change}.items() if v is not None}
    path = tmp_path / "controller.toml"
    path.write_text("[bus]\n" + "".join(f"{k} = {v}\n" for k, v in table.items()))
    with pytest.raises(ConfigError, match=r"\[bus\]"):
        load_supervisor_settings(path)


def test_a_missing_bus_table_is_a_config_error(tmp_path):
    path = tmp_path / "controller.toml"
    path.write_text("[motion]\n")
    with pytest.raises(ConfigError, match=r"missing \[bus\]"):
        load_supervisor_settings(path)
