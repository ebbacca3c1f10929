"""Bus supervision: bus errors and bus-off are counted, the bus is closed and re-opened with back-off, never raised.

:class:`BusSupervisor` stands in for the python-can bus the control loop drains and sends on
(``recv(timeout)``, ``send(msg, timeout)``, ``shutdown()``), wrapping a factory that opens the
real one::

    bus = BusSupervisor(lambda: open_bus(BusConfig("socketcan", "can0"), INPUT_MESSAGES),
                        load_supervisor_settings())
    drain(bus, decoder); send(bus, msg)   # as with a plain bus

* **Up**: calls go to the bus.  A python-can or OS error is counted (``send_errors``,
  ``recv_errors``) and swallowed: ``send`` returns ``False``, ``recv`` ``None``.
  ``errors_before_down`` consecutive errors in one direction (a successful send, or a
  ``recv`` that did not raise, ends that direction's run), or one *fatal* error (errno in
  :data:`FATAL_ERRNOS`: interface down, device gone, socket closed), close the bus: **down**.
* **Down**: ``send`` returns ``False`` and ``recv`` ``None`` at once; nothing blocks.  A call made
  at or after the next re-open instant calls the factory once, inline (``reopen_attempts``; a
  failure of any kind is ``reopen_failed``, a success ``reopened`` and up again).  The instants are
  backed off: ``reopen_backoff_s`` after going down, then each wait ``reopen_backoff_factor``
  times the previous one, at most ``reopen_backoff_max_s``.
* The back-off restarts from ``reopen_backoff_s`` once a re-opened bus has carried a frame (a send
  succeeded or a frame arrived), not at the re-open itself: SocketCAN binds a socket to a downed
  interface without error and fails only its first use (``ENETDOWN``), and a re-open every base
  interval for as long as ``can0`` stays down would flap (and log) without end.

State changes are logged (warning down, info up), single errors and failed re-opens only at
debug.  Error frames (SocketCAN bus-off notifications) are frames like any other: ``recv`` hands
them to the :class:`~wlctl.canbus.Decoder`, which counts them as ``error_frame``.  Bus-off itself
is recovered by the kernel (``restart-ms``); re-opening helps when the socket is dead (the
interface was removed and re-created, e.g. a USB adapter re-plugged).  One thread only.
"""

from __future__ import annotations

import errno
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, fields

import can

from .. import config

log = logging.getLogger(__name__)

UP, DOWN = "up", "down"
#: errnos after which the socket is of no further use: close at once, without waiting for more errors.
FATAL_ERRNOS: frozenset[int] = frozenset({errno.ENETDOWN, errno.ENODEV, errno.ENXIO, errno.EBADF})
#: Counter names of :attr:`BusSupervisor.counters`.
COUNTERS: tuple[str, ...] = ("send_errors", "recv_errors", "went_down", "reopen_attempts", "reopen_failed", "reopened")

#: Config key (the ``[bus]`` table of controller.toml, units in the names) of each SupervisorSettings field.
BUS_KEYS: dict[str, str] = {
    "errors_before_down": "errors_before_down",
    "reopen_backoff": "reopen_backoff_s",
    "reopen_backoff_factor": "reopen_backoff_factor",
    "reopen_backoff_max": "reopen_backoff_max_s",
}

@dataclass(frozen=True)
class SupervisorSettings:
    """When the bus is closed and re-opened (the ``[bus]`` table of ``configs/controller.toml``)."""

    errors_before_down: int = 5  # consecutive send (or receive) errors that close the bus (50 ms at 10 ms cycles)
    reopen_backoff: float = 0.25  # s from going down to the first re-open attempt
    reopen_backoff_factor: float = 2.0  # each further wait is this many times the previous one
    reopen_backoff_max: float = 8.0  # s, longest wait between re-open attempts

    def __post_init__(self) -> None:
        if isinstance(self.errors_before_down, bool) or not isinstance(self.errors_before_down, int) \
                or self.errors_before_down < 1:
            raise ValueError(f"errors_before_down must be a whole number >= 1, got {self.errors_before_down!r}")
        if not (math.isfinite(self.reopen_backoff) and self.reopen_backoff > 0):
            raise ValueError(f"reopen_backoff must be > 0 s, got {self.reopen_backoff!r}")
        if not (math.isfinite(self.reopen_backoff_factor) and self.reopen_backoff_factor >= 1):
            raise ValueError(f"reopen_backoff_factor must be >= 1, got {self.reopen_backoff_factor!r}")
        if not (math.isfinite(self.reopen_backoff_max) and self.reopen_backoff_max >= self.reopen_backoff):
            raise ValueError(f"reopen_backoff_max must be >= reopen_backoff, got {self.reopen_backoff_max!r}")


def load_supervisor_settings(path=None) -> SupervisorSettings:
    """SupervisorSettings from the ``[bus]`` table of ``configs/controller.toml`` (every key of :data:`BUS_KEYS`)."""
    path = path or config.config_dir() / "controller.toml"
    schema = {key: config.Key.like(getattr(SupervisorSettings, name)) for name, key in BUS_KEYS.items()}
    values = config.read_table(config.load_toml(path), path, "bus", schema)
    with config.checked(path, "bus"):
        return SupervisorSettings(**{name: values[key] for name, key in BUS_KEYS.items()})


assert set(BUS_KEYS) == {f.name for f in fields(SupervisorSettings)}


def _errno(exc: BaseException) -> int | None:
    """The errno of a python-can or OS error (python-can keeps it in ``error_code``), if any."""
    code = getattr(exc, "error_code", None) or getattr(exc, "errno", None)
    if code is None and exc.__cause__ is not None:
        code = getattr(exc.__cause__, "errno", None)
    return code if isinstance(code, int) else None


def _describe(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


class BusSupervisor:
    """A python-can-like bus that survives bus errors by closing and re-opening the bus of ``factory``.

    ``factory()`` opens the bus (e.g. ``lambda: open_bus(cfg, INPUT_MESSAGES)``); it is called once
    here unless ``open_now`` is false (start down, first attempt at the first call), and its errors
    then propagate: a bus that cannot be opened at start-up is a configuration error.  ``settings``
    default to :class:`SupervisorSettings` (the code defaults; :func:`load_supervisor_settings` reads
    the config); ``clock`` is a callable returning seconds (default ``time.monotonic``; a
    :class:`~wlctl.timing.VirtualClock`'s ``now`` in virtual time).  Module docstring for the rules.
    """

    def __init__(self, factory: Callable[[], can.BusABC], settings: SupervisorSettings | None = None, *,
                 clock: Callable[[], float] = time.monotonic, open_now: bool = True,
                 fatal_errnos: frozenset[int] = FATAL_ERRNOS):
        self.factory = factory
        self.settings = settings if settings is not None else SupervisorSettings()
        self.clock = clock
        self.fatal_errnos = frozenset(fatal_errnos)
        self._counters = dict.fromkeys(COUNTERS, 0)
        self._run = {"send": 0, "recv": 0}  # consecutive errors per direction
        self._wait: float | None = None  # the last back-off wait (s); None: start from reopen_backoff
        self._next_attempt = -math.inf
        self._proven = True  # the open bus has carried a frame (or is the first one)
        self._closed = False
        self.state_changes = 0  # transitions up → down and down → up
        self.last_error: str | None = None  # the last bus error or failed re-open, for status and logs
        self.last_reopen_s: float | None = None  # s, how long the last factory call took
        self._filtered = 0  # foreign frames the closed buses discarded (FilteredBus.filtered)
        self.bus: can.BusABC | None = factory() if open_now else None
        self.state = UP if self.bus is not None else DOWN

    # ------------------------------------------------------------------ python-can bus interface

    def send(self, msg: can.Message, timeout: float | None = None) -> bool:
        """Transmit ``msg`` (``timeout`` as python-can's); ``False`` if the bus is down or the send failed. Never raises."""
        bus = self._bus()
        if bus is None:
            return False
        try:
            bus.send(msg, timeout)
        except (can.CanError, OSError) as exc:
            self._error("send", exc)
            return False
        self._run["send"] = 0
        self._carried()
        return True

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next received frame (waiting as python-can's ``recv``), ``None`` if none, on an error or while down.
        Never raises."""
        bus = self._bus()
        if bus is None:
            return None
        try:
            msg = bus.recv(timeout)
        except (can.CanError, OSError) as exc:
            self._error("recv", exc)
            return None
        self._run["recv"] = 0
        if msg is not None:
            self._carried()
        return msg

    def shutdown(self) -> None:
        """Close the bus for good (idempotent); afterwards ``send`` returns ``False``, ``recv`` ``None``, no re-opens."""
        if self._closed:
            return
        self._closed = True
        self._close()
        if self.state == UP:
            self.state = DOWN
            self.state_changes += 1
        log.info("CAN bus supervisor shut down: %s", self.counters)

    def __enter__(self) -> BusSupervisor:
        return self

    def __exit__(self, *exc_info) -> None:
        self.shutdown()

    # ------------------------------------------------------------------ status

    @property
    def counters(self) -> dict[str, int]:
        """Copy of the counters (:data:`COUNTERS`)."""
        return dict(self._counters)

    @property
    def is_up(self) -> bool:
        return self.state == UP

    @property
    def next_attempt(self) -> float | None:
        """Clock time of the next re-open attempt (``None`` while up or after shutdown)."""
        return None if self.state == UP or self._closed else self._next_attempt

    @property
    def filtered(self) -> int:
        """Foreign frames discarded in software by the buses opened so far (:class:`~wlctl.canbus.bus.FilteredBus`;
        0 where the kernel filters)."""
        return self._filtered + getattr(self.bus, "filtered", 0)

    def status(self) -> dict:
        """State, state changes, counters, foreign frames filtered and the last error, for the loop's status and logs."""
        return {"state": self.state, "state_changes": self.state_changes, **self._counters, "filtered": self.filtered,
                "last_error": self.last_error, "last_reopen_s": self.last_reopen_s}

    # ------------------------------------------------------------------ internals

    def _bus(self) -> can.BusABC | None:
        """The open bus; while down, re-open it first if an attempt is due (else ``None`` at once)."""
        if self.bus is None and not self._closed and self.clock() >= self._next_attempt:
            self._reopen()
        return self.bus

    def _carried(self) -> None:
        if not self._proven:
            self._proven = True
            self._wait = None

    def _error(self, direction: str, exc: BaseException) -> None:
        self._counters[f"{direction}_errors"] += 1
        self._run[direction] += 1
        self.last_error = f"{direction}: {_describe(exc)}"
        code = _errno(exc)
        fatal = code in self.fatal_errnos
        log.debug("CAN %s failed (%d in a row): %s", direction, self._run[direction], self.last_error)
        if fatal or self._run[direction] >= self.settings.errors_before_down:
            why = f"errno {errno.errorcode.get(code, code)}" if fatal else f"{self._run[direction]} {direction} errors in a row"
            self._go_down(why)

    def _back_off(self, now: float) -> None:
        s = self.settings
        self._wait = s.reopen_backoff if self._wait is None else min(self._wait * s.reopen_backoff_factor,
                                                                      s.reopen_backoff_max)
        self._next_attempt = now + self._wait

    def _go_down(self, why: str) -> None:
        self._close()
        self.state = DOWN
        self.state_changes += 1
        self._counters["went_down"] += 1
        self._back_off(self.clock())
        log.warning("CAN bus down (%s; last: %s); re-open in %.3g s", why, self.last_error, self._wait)

    def _close(self) -> None:
        bus, self.bus = self.bus, None
        self._run = dict.fromkeys(self._run, 0)
        self._filtered += getattr(bus, "filtered", 0)
        if bus is not None:
            try:
                bus.shutdown()
            except Exception as exc:  # noqa: BLE001 - a broken bus may fail to close; it is dropped anyway
                log.debug("closing the CAN bus failed: %s", _describe(exc))

    def _reopen(self) -> None:
        now = self.clock()
        self._counters["reopen_attempts"] += 1
        t0 = time.perf_counter()
        try:
            bus = self.factory()
        except Exception as exc:  # noqa: BLE001 - any failure to open keeps the bus down; never raise into the cycle
            self.last_reopen_s = time.perf_counter() - t0
            self._counters["reopen_failed"] += 1
            self.last_error = f"re-open: {_describe(exc)}"
            self._back_off(now)
            log.debug("CAN bus re-open %d failed: %s; next in %.3g s", self._counters["reopen_attempts"],
                      self.last_error, self._wait)
            return
        self.last_reopen_s = time.perf_counter() - t0
        self.bus = bus
        self.state = UP
        self.state_changes += 1
        self._counters["reopened"] += 1
        self._proven = False
        log.info("CAN bus up again (re-open attempt %d took %.2f ms)", self._counters["reopen_attempts"],
                 1e3 * self.last_reopen_s)
