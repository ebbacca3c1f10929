"""The controller's cyclic process: inputs → estimate → state machine → Ruckig → commands, every period.

One :meth:`ControlLoop.cycle`:

1. ``schedule.begin()`` (:class:`~wlctl.timing.CycleSchedule`: absolute deadlines, overruns counted
   and skipped);
2. **drain and decode** the queued input frames (:func:`wlctl.canbus.drain`, strict
   :class:`~wlctl.canbus.Decoder`), keep the newest values per message and count, per watched
   message (HydraulicPressures, JointAngles), the periods without one;
3. **estimate** (:class:`~wlctl.machine.estimator.InputEstimator`): joints, tip pose, rates, F^T, F^N;
4. **safety**: a watched message missing for ``input_timeout_cycles`` periods (or never seen in
   the first ``startup_timeout_cycles``) → FAULT (fault code in ControllerStatus), commands ramp to zero at the configured ramp, and FAULT stays until the
   inputs are back and an operator calls :meth:`ControlLoop.rearm`;
5. **state machine** IDLE → APPROACH (to the plan's start x0, pile frame) → DIG (the plan streamed
   through :class:`~wlctl.motion.streamer.TipStreamer` → :func:`joint_rate_command`) → EXIT (lift
   and curl out of the pile) → CARRY (back out; the dig's record goes to the
   :class:`~wlctl.control.worker.PlanningWorker` for IDENTIFY + PLAN) → DUMP → IDLE.  A worker
   result is taken only between digs (IDLE); a failed or missing result keeps the previous plan
   (counted);
6. **commands**: limited and rate-limited (:class:`~wlctl.control.states.CommandRamp`), encoded and
   sent as ``ControlCommand`` every cycle (``Mode`` Rearm for the first cycles, then Auto), and
   ``ControllerStatus`` every ``status_period`` and in every cycle the state changed (State,
   CycleTimeMax, FaultCode, DigCount, OverrunCount);
7. ``schedule.end()`` waits for the next deadline.

The pile map.  The controller keeps its own height map of the pile surface
(:class:`wlctl.soil.surface.Pile`, the same implementation as the simulator's truth surface): it
starts as the linear pile of the soil config (slope α, toe at x = 0) and is cut along the
*estimated* tip path at the end of every dig, so it holds the floor and the face each dig leaves.
The dig record (t, d, L_t, ρ, α, W_load, F_T, F_N) is built from the estimate against the map the dig
started on: d = (h(x_b) − z_b)⁺ and L_t marched on the map (bucket constants of
``configs/planner.toml`` [bucket] rho0, blade_length; ρ = ρ₀ − Φ clipped to the FEE's
[RHO_MIN, π − RHO_MIN]: a bucket curled past its chord angle while still in the soil), α the map's local slope at x_b (secant over
``slope_span``, clipped to [0, ``slope_max``]: the FEE needs 0 ≤ α < π/2, and a cut wall is steep),
and W_load = g·m_p with m_p = γ·w·(area the estimated tip path swept below the map), the
removed-area form of eq. 17.

The planner plans on the linear pile with its toe at 0.  Each plan is streamed shifted by
``pile_x0`` (:func:`plan_offset`): the shift at which its tip path sweeps as much soil on the map as
on the planner's pile, moved back if needed so the plan's start and the final, horizontal leg of
the approach lie clear of the map's soil.

In virtual time (tests, demo) the loop and a :class:`~wlctl.sim.node.LoaderNode` share one
:class:`~wlctl.timing.VirtualClock` and a python-can ``virtual`` channel, and are stepped
alternately: ``node.tick(); loop.cycle()`` (``schedule.end()`` advances the clock by one period).
"""

from __future__ import annotations

import gc
import logging
import math
import signal
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass

import can
import numpy as np

from ..canbus import Decoder, Encoder, drain, send
from ..machine import kinematics
from ..machine.estimator import InputEstimator
from ..machine.filters import load_settings as load_filter_settings
from ..machine.model import load_loader
from ..motion.streamer import TipStreamer, joint_rate_command, load_limits
from ..planning import settings as planner_settings_mod
from ..planning.dynamics import tip_velocity
from ..soil import geometry
from ..soil.identify import predict  # here, not in the cycle: its first import loads scipy (~100 ms)
from ..soil.params import G
from ..soil.surface import Pile
from ..timing import CycleSchedule, MonotonicClock, VirtualClock
from .states import WATCHED_INPUTS, CommandRamp, DigSampler, Fault, LoopSettings, State

log = logging.getLogger(__name__)

_ZERO3 = (0.0, 0.0, 0.0)
#: The dig cycle: the state each state leads to.
_NEXT = {State.IDLE: State.APPROACH, State.APPROACH: State.DIG, State.DIG: State.EXIT, State.EXIT: State.CARRY,
         State.CARRY: State.DUMP, State.DUMP: State.IDLE}
STATUS_MAX_COUNT = 64255
#: What became of a dig's identification, the ``identification`` key of its digs.jsonl line: ``identified``
#: (``theta`` identified from this dig), ``failed`` (the worker's job failed: ``worker_error``), ``no_worker``,
#: ``worker_refused`` (busy with an older dig, or stopped), ``pending_at_stop`` (the process stopped first).
IDENTIFICATION = ("identified", "failed", "no_worker", "worker_refused", "pending_at_stop")
#: Overruns kept in ``ControlLoop.overrun_log`` (and ``status()["loop"]["last_overruns"]``).
OVERRUN_LOG = 20


@dataclass(frozen=True)
class TipPlan:
    """A dig plan as tip waypoints in the pile frame: times t [K] (s, t[0] = 0), positions and velocities [K, 3]
    of (x_b m, z_b m, Φ rad); ``x`` the planner states [K, 6]; ``source`` where it came from."""

    t: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    x: np.ndarray
    source: str

    @property
    def start(self) -> tuple[float, float, float]:
        return tuple(float(v) for v in self.positions[0])

    @classmethod
    def from_states(cls, t, x, bucket, source: str) -> "TipPlan":
        t, x = np.asarray(t, dtype=float), np.asarray(x, dtype=float)
        if x.ndim != 2 or x.shape[1] != 6 or len(t) != len(x) or len(t) < 2:
            raise ValueError(f"a plan needs t [K] and states [K, 6], got {t.shape} and {x.shape}")
        x_dot, z_dot = tip_velocity(list(x.T), bucket)
        positions = np.column_stack([x[:, 4], x[:, 5], x[:, 3]])
        velocities = np.column_stack([x_dot, z_dot, x[:, 2]])
        if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(velocities))):
            raise ValueError("plan is not finite")
        return cls(t - t[0], positions, velocities, x, source)


class _RecordingRx:
    """``recv()`` of ``bus`` handing every received frame to ``recorder.on_frame`` (the loop's drains read through it)."""

    def __init__(self, bus, recorder):
        self.bus, self.recorder = bus, recorder

    def recv(self, timeout=None):
        msg = self.bus.recv(timeout)
        if msg is not None:
            self.recorder.on_frame(msg)
        return msg


def _within(pose, goal, tolerance) -> bool:
    return all(abs(p - g) <= tol for p, g, tol in zip(pose, goal, tolerance))


def _log_offset(clock) -> float:
    """s to add to ``clock`` times to stamp sent frames in the CAN log in the received frames' time base: a real
    bus (SocketCAN) stamps frames with the wall clock, a virtual-time run's node with the virtual clock."""
    return 0.0 if getattr(clock, "virtual", False) else time.time() - clock.now()


def template_plan(soil, env, settings=None) -> TipPlan:
    """The planner's feasible fallback template for ``soil`` on the pile of ``env`` (no NLP; ~0.3 s, start-up only)."""
    from ..planning import template
    from ..planning.trajectory import Scenario

    settings = settings or planner_settings_mod.load()
    x, _, _ = template.fallback(Scenario(soil.as_dict(), env.w, env.b, env.alpha), settings)
    t = settings.dt * np.arange(len(x))
    return TipPlan.from_states(t, x, settings.bucket, "template")


class ControlLoop:
    """The control process on one bus (module docstring).  ``cycle()`` once per period.

    ``soil`` (SoilParams) is the first soil estimate, ``env`` (Environment) the machine's w, b and
    the assumed pile slope α; ``plan`` the first dig plan (default: the template for ``soil``);
    ``worker`` an optional started :class:`~wlctl.control.worker.PlanningWorker`; ``digs`` how many
    digs to run (None = no limit); ``recorder`` an optional :class:`~wlctl.control.recorder.Recorder`;
    ``pile`` the first pile map (default: the linear pile of slope α with its toe at x = 0);
    ``digs_before`` the digs a previous process recorded in the same run directory (a restart): the next
    dig is number ``digs_before + 1``.
    """

    def __init__(self, bus, soil, env, *, clock=None, model=None, settings: LoopSettings | None = None,
                 limits=None, filter_settings=None, planner_settings=None, plan: TipPlan | None = None,
                 worker=None, recorder=None, digs: int | None = None, decoder: Decoder | None = None,
                 encoder: Encoder | None = None, pile: Pile | None = None, digs_before: int = 0):
        self.bus = bus
        self.soil = soil
        self.env = env
        self.alpha = float(env.alpha)
        self._dig_soil = soil
        self.clock = clock if clock is not None else VirtualClock()
        self.model = model if model is not None else load_loader()
        self.settings = settings if settings is not None else LoopSettings()
        self.limits = limits if limits is not None else load_limits()
        self.planner_settings = planner_settings if planner_settings is not None else planner_settings_mod.load()
        self.bucket = self.planner_settings.bucket
        self.decoder = decoder if decoder is not None else Decoder()
        self.encoder = encoder if encoder is not None else Encoder()
        self.estimator = InputEstimator(self.model, filter_settings or load_filter_settings())
        self.streamer = TipStreamer(self.limits, self.settings.period)
        self.ramp = CommandRamp(self.settings.command_limit, self.settings.command_ramp, self.settings.period)
        self.sampler = DigSampler(self.settings.max_dig_samples)
        self.plan = plan if plan is not None else template_plan(soil, env, self.planner_settings)
        self.worker = worker
        self.recorder = recorder
        self.digs_wanted = digs
        self.schedule = CycleSchedule(self.settings.period, self.clock)

        self.state = State.IDLE
        self.fault = Fault.NONE
        self.last_fault = Fault.NONE
        self.fault_time: float | None = None
        self.mode = "Rearm"
        self.command: tuple[float, float, float] = _ZERO3
        self.estimate = None
        self.dig_count = int(digs_before)
        self._digs_before = self.dig_count
        self.m_p = 0.0  # kg, estimated payload (∫ṁ_p along the estimated pose during the dig)
        self.records: list = []  # DigRecord of every finished dig
        self.results: list = []  # worker results handed back
        self.state_log: list[tuple[float, State]] = [(self.clock.now(), self.state)]
        self.counters = {"cycles": 0, "tx_failed": 0, "status_sent": 0, "faults": 0, "rearms": 0, "estimator_errors": 0,
                         "plans_used": 0, "plans_kept": 0, "worker_refused": 0, "worker_failed": 0, "no_worker": 0,
                         "digs_without_new_plan": 0,
                         "record_too_short": 0, "moves_timed_out": 0, "moves_off_target": 0, "dig_off_track": 0,
                         "setpoint_failed": 0,
                         "pile_cuts": 0, "prediction_failed": 0,
                         "rearms_refused": 0, "stale_flushed": 0}

        self.overrun_log: deque[dict] = deque(maxlen=OVERRUN_LOG)
        self._t_start = self.clock.now()
        self._rearm_left = self.settings.rearm_cycles
        self._latest: dict[str, dict[str, float]] = {}
        self._seen = dict.fromkeys((name for name, _ in WATCHED_INPUTS), False)
        self._missing = dict.fromkeys((name for name, _ in WATCHED_INPUTS), 0)
        self._pending = None  # a worker result waiting for the next IDLE
        self._job_dig: int | None = None  # dig whose job is in flight
        self._move_t0 = 0.0
        self._arrived_at: float | None = None
        self._move_goal = _ZERO3
        self._move_tol = self.settings.approach_tolerance
        self._dump_since: float | None = None
        self._sp = None  # last setpoint
        self._dig_end = _ZERO3
        # The pile map (module docstring), cut after every dig; plans (toe at 0) are streamed shifted by pile_x0.
        self.pile = pile if pile is not None else Pile(alpha=self.alpha)
        self.pile_x0 = plan_offset(self.pile, self.plan, self.alpha)
        self.pile_log: list[float] = [self.pile_x0]  # pile_x0 of dig 1, 2, ...
        self.dig_log: list[dict] = []  # per dig: soil used, plan, pile_x0, predicted-vs-measured nRMSE
        self._swept: Pile | None = None  # the map cut so far by the current dig (payload)
        self._path_x: list[float] = []  # the current dig's estimated tip path (m)
        self._path_z: list[float] = []
        self._stop_requested = False  # set by request_stop (signal handler) to end run()
        self._rearm_requested = False  # set by request_rearm (SIGUSR1): the operator re-arms
        self.stop_reason: str | None = None
        self._rx = None  # _RecordingRx of (bus, recorder), rebuilt if either changes
        self._log_offset = _log_offset(self.clock)
        self._tx_failed_run = 0  # consecutive ControlCommand frames not sent
        self._status_state: State | None = None  # State of the last ControllerStatus sent
        # Replay of a recorded run (wlctl.control.replay): the dig cycle's transitions are taken when the recorded
        # controller took them (recorded_next, set before each cycle), not on the loop's own conditions.
        self.follow = False
        self.recorded_next: State | None = None
        self._unrecorded: dict = {}  # dig index -> (record, result) waiting for its worker result before the recorder

    # ------------------------------------------------------------------ public

    @property
    def plan_start(self) -> tuple[float, float, float]:
        """The start of the current plan on the assumed pile (pile frame: shifted by ``pile_x0``)."""
        x, z, phi = self.plan.start
        return (x + self.pile_x0, z, phi)

    @property
    def inputs_ok(self) -> bool:
        return all(self._seen.values()) and all(v == 0 for v in self._missing.values())

    def rearm(self) -> bool:
        """Operator re-arm: leave FAULT (Mode = Rearm for ``rearm_cycles``, then Auto, IDLE) if the inputs are back."""
        if self.state != State.FAULT or not self.inputs_ok or not self.ramp.at_zero:
            return False
        self.counters["rearms"] += 1
        self._rearm_left = self.settings.rearm_cycles
        self.fault = Fault.NONE
        self._enter(State.IDLE, self.clock.now())
        return True

    def cycle(self) -> None:
        """One period (module docstring), ending with the wait for the next deadline."""
        now = self.schedule.begin()
        state = self.state
        self._step(now)
        missed = self.schedule.end()
        if missed:
            self._log_overrun(now, state, missed)

    def _log_overrun(self, now: float, state: State, missed: int) -> None:
        """Keep the overrun in ``overrun_log`` (the last OVERRUN_LOG), logged at the 1st, 2nd, 4th, 8th, …: when,
        in which state, its compute time and how late it began (a late start: the process was not scheduled)."""
        sch = self.schedule
        entry = {"t_s": round(now - self._t_start, 3), "state": state.name, "missed": missed,
                 "compute_ms": round(sch.compute * 1e3, 2), "late_ms": round(sch.late * 1e3, 2)}
        self.overrun_log.append(entry)
        if sch.overruns & (sch.overruns - 1) == 0:
            log.warning("cycle overrun %d: %s", sch.overruns, entry)

    def status(self) -> dict:
        st = self.schedule.stats()
        return {"state": self.state.name, "fault": self.fault.name, "last_fault": self.last_fault.name,
                "digs": self.dig_count, "plan": self.plan.source, "counters": dict(self.counters),
                "decoder": self.decoder.counters, "worker": self.worker.counters if self.worker is not None else None,
                "bus": self.bus.status() if hasattr(self.bus, "status") else None,
                "loop": {"cycles": st.cycles, "overruns": st.overruns, "missed": st.missed, "period_p50_s": st.period_p50,
                         "period_p99_s": st.period_p99, "compute_p99_s": st.compute_p99, "compute_max_s": st.compute_max,
                         "last_overruns": list(self.overrun_log)}}

    def request_stop(self, signum=None, frame=None) -> None:
        """End a running :meth:`run` after the current cycle: only sets a flag (the SIGINT/SIGTERM handler;
        safe from a signal handler or another thread)."""
        self.stop_reason = signal.Signals(signum).name if signum is not None else "requested"
        self._stop_requested = True

    def request_rearm(self, signum=None, frame=None) -> None:
        """Operator re-arm for a running :meth:`run` (the SIGUSR1 handler: ``systemctl kill -s USR1 wlctl``):
        only sets a flag; the next cycle calls :meth:`rearm`, which is refused (counted) unless the loop
        is in FAULT with its inputs back and the commands at zero."""
        self._rearm_requested = True

    def run(self, clock=None, duration: float | None = None) -> dict:
        """The real-time process: ``cycle()`` on the absolute schedule of ``clock`` (default a
        :class:`~wlctl.timing.MonotonicClock`) for ``duration`` s (None: until SIGINT/SIGTERM or
        :meth:`request_stop`), then a clean stop: the commands ramp to zero within the configured ramp
        (inputs still drained), a last zero ``ControlCommand`` (Mode Off) is sent, the worker is stopped
        and the recorder closed.  The signal handlers (only setting a flag) are installed when called from
        the main thread and restored on return, and SIGUSR1 is the operator's re-arm (:meth:`request_rearm`).
        While it runs, the interpreter's thread switch interval
        is ``settings.switch_interval`` (default 5 ms → 0.5 ms: a cycle that wakes while another thread
        of this process, e.g. the recorder's writer, holds the GIL waits at most that long), and the objects
        built before it are frozen out of the garbage collector (``gc.freeze``: a full collection of the
        start-up heap took 12 ms).  Returns :meth:`status` with ``stop_reason``.
        """
        clock = clock if clock is not None else MonotonicClock()
        if clock is not self.clock:
            self.clock = clock
            self.schedule = CycleSchedule(self.settings.period, clock)
        self._log_offset = _log_offset(clock)
        self._stop_requested = False
        self.stop_reason = None
        previous = {}
        switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(self.settings.switch_interval)
        gc.collect()
        gc.freeze()  # what start-up built (modules, configs, the plan) is never scanned again: short GC pauses
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                previous[sig] = signal.signal(sig, self.request_stop)
            previous[signal.SIGUSR1] = signal.signal(signal.SIGUSR1, self.request_rearm)
        try:
            self._flush_stale()
            self._t_start = clock.now()
            self.schedule.deadline = self._t_start + self.settings.period  # after the start-up work: no first overrun
            t_end = None if duration is None else clock.now() + float(duration)
            while not self._stop_requested:
                if t_end is not None and clock.now() >= t_end:
                    self.stop_reason = "duration"
                    break
                if self._rearm_requested:
                    self._rearm_requested = False
                    if not self.rearm():
                        self.counters["rearms_refused"] += 1
                        log.warning("operator re-arm refused in %s (inputs ok: %s)", self.state.name, self.inputs_ok)
                self.cycle()
            self._wind_down()
        finally:
            try:
                self.shutdown()
            finally:
                for sig, handler in previous.items():
                    signal.signal(sig, handler)
                sys.setswitchinterval(switch_interval)
                gc.unfreeze()
                self._close_helpers()
        log.info("control loop stopped (%s): %s", self.stop_reason, self.status()["loop"])
        return {**self.status(), "stop_reason": self.stop_reason}

    def _flush_stale(self, limit: int = 100_000) -> None:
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

    def _wind_down(self) -> None:
        """Ramp the commands to zero on the schedule (at most the ramp time and two periods more)."""
        cycles = math.ceil(self.settings.ramp_time / self.settings.period) + 2
        mode = "Auto" if self.mode == "Auto" else ("Off" if self.mode == "Rearm" else self.mode)
        for _ in range(cycles):
            if self.ramp.at_zero:
                break
            now = self.schedule.begin()
            for _name, _values, _ in drain(self._rx_bus(), self.decoder):
                pass
            self.command = self.ramp(_ZERO3)
            self._send_command(self.command, mode, now)
            self.schedule.end()

    def _close_helpers(self) -> None:
        if self.worker is not None:
            try:
                self.worker.stop()
            except Exception:  # noqa: BLE001 - shutting down: log, go on closing
                log.exception("stopping the planning worker failed")
        if self.recorder is not None:
            try:
                self.flush_records()
                self.recorder.close()
            except Exception:  # noqa: BLE001
                log.exception("closing the recorder failed")

    def shutdown(self) -> None:
        """Clean stop: a zero command with Mode = Off."""
        self.ramp.reset()
        self.command = _ZERO3
        self._send_command(_ZERO3, "Off", self.clock.now())

    # ------------------------------------------------------------------ recorder

    def _rx_bus(self):
        """The bus to drain: ``bus`` itself, or with a recorder a tap giving it every received frame."""
        if self.recorder is None:
            return self.bus
        if self._rx is None or self._rx.bus is not self.bus or self._rx.recorder is not self.recorder:
            self._rx = _RecordingRx(self.bus, self.recorder)
        return self._rx

    def _record_dig(self, index: int, worker_result=None, identification: str | None = None) -> None:
        """Hand dig ``index`` (record + result) to the recorder.  Its line says what became of the dig's
        identification (``identification``, one of :data:`IDENTIFICATION`): with a worker result,
        ``identified`` (``theta`` the soil estimate identified from this dig) or ``failed`` (no estimate,
        ``worker_error`` says why); without one, the given reason and ``theta`` null."""
        record, result = self._unrecorded.pop(index)
        if worker_result is not None:
            identification = "identified" if worker_result.theta is not None else "failed"
            result = {**result, "theta": worker_result.theta, "identify_s": worker_result.identify_s,
                      "plan_s": worker_result.plan_s, "plan_status": worker_result.plan_status,
                      "worker_error": worker_result.error}
        else:
            result = {**result, "theta": None}
        if self.recorder is not None:
            self.recorder.submit_dig(index, record, {**result, "identification": identification})

    def flush_records(self) -> None:
        """Hand every dig still waiting for its worker result to the recorder as it is (``pending_at_stop``)."""
        for index in sorted(self._unrecorded):
            self._record_dig(index, identification="pending_at_stop")

    # ------------------------------------------------------------------ one cycle

    def _step(self, now: float) -> None:
        self.counters["cycles"] += 1
        latest = self._latest
        latest.clear()
        for name, values, _ in drain(self._rx_bus(), self.decoder):
            latest[name] = values
        for name in self._missing:
            if name in latest:
                self._seen[name] = True
                self._missing[name] = 0
            else:
                self._missing[name] += 1

        try:
            est = self.estimator.update(latest, payload=self.m_p)
        except ValueError:
            self.counters["estimator_errors"] += 1
            est = None
        self.estimate = est

        fault = self._input_fault()
        if fault == Fault.NONE and self._tx_failed_run >= self.settings.input_timeout_cycles:
            fault = Fault.COMMAND_NOT_SENT  # the machine's ECU has stopped on the command timeout meanwhile
        if fault != Fault.NONE and self.state != State.FAULT:
            self._enter_fault(fault, now)
        elif est is None and self.state not in (State.IDLE, State.FAULT):
            self._enter_fault(Fault.ESTIMATOR, now)

        if self.worker is not None:
            result = self.worker.poll()
            if result is not None:
                if result.error is not None:  # died, hung, raised: the previous soil/plan stay (plans_kept at IDLE)
                    self.counters["worker_failed"] += 1
                    log.warning("planning job %r failed: %s", result.job_id, result.error)
                self.results.append(result)
                self._pending = result
                self._job_dig = None
                if result.job_id in self._unrecorded:
                    self._record_dig(result.job_id, result)

        target = self._state_machine(now, est)
        self.command = self.ramp(target)

        if self._rearm_left > 0:
            self._rearm_left -= 1
            mode = "Rearm"
        elif self.state == State.FAULT and self.ramp.at_zero:
            mode = "Off"
        else:
            mode = "Auto"
        self.mode = mode
        self._send_command(self.command, mode, now)
        periodic = self.counters["cycles"] % self.settings.status_every == 1 or self.settings.status_every == 1
        if periodic or self.state != self._status_state:
            self._send_status(now)

    def _input_fault(self) -> Fault:
        """A watched input missing for ``input_timeout_cycles`` periods, or never seen in ``startup_timeout_cycles``."""
        limit = {True: self.settings.input_timeout_cycles, False: self.settings.startup_timeout_cycles}
        lost = [code for name, code in WATCHED_INPUTS if self._missing[name] >= limit[self._seen[name]]]
        if not lost:
            return Fault.NONE
        return lost[0] if len(lost) == 1 else Fault.BOTH_MISSING

    def _send_command(self, cmd, mode: str, now: float) -> None:
        msg = self.encoder.encode("ControlCommand", {"TravelSpeedCmd": cmd[0], "BoomRateCmd": cmd[1],
                                                     "BucketRateCmd": cmd[2], "Mode": mode})
        msg.timestamp = now
        if not send(self.bus, msg):
            self.counters["tx_failed"] += 1
            self._tx_failed_run += 1
            return
        self._tx_failed_run = 0
        if self.recorder is not None:
            self.recorder.on_frame(msg, tx=True, timestamp=now + self._log_offset)

    def _send_status(self, now: float) -> None:
        msg = self.encoder.encode("ControllerStatus", {
            "State": int(self.state), "CycleTimeMax": min(round(self.schedule.compute_max, 6), 1.0),
            "FaultCode": int(self.fault), "DigCount": min(self.dig_count, STATUS_MAX_COUNT),
            "OverrunCount": min(self.schedule.overruns, STATUS_MAX_COUNT)})
        msg.timestamp = now
        if send(self.bus, msg):
            self._status_state = self.state
            self.counters["status_sent"] += 1
            if self.recorder is not None:
                self.recorder.on_frame(msg, tx=True, timestamp=now + self._log_offset)
        else:
            self.counters["tx_failed"] += 1

    # ------------------------------------------------------------------ state machine

    def _enter(self, state: State, now: float) -> None:
        if state != self.state:
            log.debug("%.3f s: %s -> %s", now, self.state.name, state.name)
        self.state = state
        self.state_log.append((now, state))

    def _enter_fault(self, fault: Fault, now: float) -> None:
        log.warning("%.3f s: FAULT %s in %s", now, fault.name, self.state.name)
        self.fault = self.last_fault = fault
        self.fault_time = now
        self.counters["faults"] += 1
        if self.state in (State.DIG, State.EXIT):  # a dig cut short: its record is dropped, the soil it moved is not
            self._cut_pile(complete=False)
        self.sampler.reset()
        self._enter(State.FAULT, now)

    def _state_machine(self, now: float, est) -> tuple[float, float, float]:
        state = self.state
        if state == State.FAULT or est is None:
            return _ZERO3
        if state == State.IDLE:
            wanted = self.digs_wanted is None or self.dig_count < self.digs_wanted
            if not self._advance(wanted and self._rearm_left == 0 and est.ready and self.inputs_ok, now, est):
                return _ZERO3
            state = State.APPROACH  # the approach starts in this cycle
        if state == State.DIG:
            sp = self._streamer_step(now)
            if sp is None:
                return _ZERO3
            if not _within(est.pose, sp.position, self.settings.tracking_limit):
                self.counters["dig_off_track"] += 1  # the machine does not follow the plan
                self._enter_fault(Fault.MOTION, now)
                return _ZERO3
            self._sample(now, est)
            cmd = joint_rate_command(self.model, est.joints, sp, est.pose, self.limits.position_gain)
            self._advance(sp.done, now, est)
            return cmd
        cmd, finished = self._move(now, est)  # APPROACH, EXIT, CARRY and DUMP are moves
        if self.state != state:  # the move faulted
            return cmd
        if state == State.EXIT and self.pile.depth(est.pose[0], est.pose[1]) > 0.0:
            self._sample(now, est)
        if state == State.DUMP:
            if finished and self._dump_since is None:
                self._dump_since = now
            finished = self._dump_since is not None and now - self._dump_since >= self.settings.dump_hold
        self._advance(finished, now, est)
        return cmd

    def _advance(self, ready: bool, now: float, est) -> bool:
        """Enter the next state of the dig cycle if ``ready`` (following a recorded run: if the recorded controller
        entered it in this cycle, ``recorded_next``), with that state's entry actions.  True if it did."""
        target = _NEXT[self.state]
        if self.follow:
            ready = self.recorded_next == target
        if not ready:
            return False
        sp = self._sp
        if target == State.APPROACH:
            self._take_pending()
            self._start_approach(est, now)
        elif target == State.DIG:
            self._start_dig(now)
        elif target == State.EXIT:
            x, z, phi = sp.position
            self._dig_end = sp.position
            self._start_move(sp.position, sp.velocity, (x, z + self.settings.exit_lift, max(phi, self.settings.exit_tilt)),
                             now, speed=0.4)
        elif target == State.CARRY:
            self._finish_dig(now)
            self._start_move(sp.position, sp.velocity, self.settings.carry_pose, now, speed=0.6)
        elif target == State.DUMP:
            self._start_move(sp.position, sp.velocity, self.settings.dump_pose, now, speed=0.6)
            self._dump_since = None
        else:  # IDLE: the bucket is empty
            self.m_p = 0.0
        self._enter(target, now)
        return True

    def _start_move(self, position, velocity, goal, now: float, speed: float, via=None) -> None:
        """Stream a jerk-limited move from ``position`` to ``goal`` (pile frame), at about ``speed`` m/s,
        through the pose ``via`` (stopping there) if given."""
        times, points, here = [], [], position
        for point in ((via, goal) if via is not None else (goal,)):
            leg = max(math.dist(here[:2], point[:2]) / speed, abs(point[2] - here[2]) / speed, 0.5)
            times.append((times[-1] if times else 0.0) + leg)
            points.append(point)
            here = point
        self.streamer.start(times, points, [_ZERO3] * len(points), position, velocity)
        self._move_goal = tuple(float(v) for v in goal)
        self._move_t0 = now
        self._arrived_at = None

    def _start_approach(self, est, now: float) -> None:
        """To the plan's start, the last ``approach_standoff`` m horizontally (clear of the map's soil: plan_offset)."""
        x, z, phi = self.plan_start
        self._start_move(est.pose, est.tip_rates, (x, z, phi), now, speed=0.4,
                         via=(x - self.settings.approach_standoff, z, phi))

    def _streamer_step(self, now: float):
        """The next setpoint, or None (and FAULT MOTION) if Ruckig could not compute one."""
        sp = self.streamer.step()
        if not sp.ok:
            self.counters["setpoint_failed"] += 1
            self._enter_fault(Fault.MOTION, now)
            return None
        self._sp = sp
        return sp

    def _move(self, now: float, est) -> tuple[tuple[float, float, float], bool]:
        sp = self._streamer_step(now)
        if sp is None:
            return _ZERO3, False
        cmd = joint_rate_command(self.model, est.joints, sp, est.pose, self.limits.position_gain)
        finished = False
        if sp.done:
            if self._arrived_at is None:
                self._arrived_at = now
            close = _within(est.pose, self._move_goal, self._move_tol)
            settled = now - self._arrived_at >= self.settings.settle_time
            if settled and not close and not _within(est.pose, self._move_goal, self.settings.tracking_limit):
                self.counters["moves_off_target"] += 1  # the machine did not follow (stopped, stuck, not in Auto)
                self._enter_fault(Fault.MOTION, now)
                return _ZERO3, False
            finished = close or settled
        if not finished and now - self._move_t0 > self.settings.move_timeout:
            self.counters["moves_timed_out"] += 1
            self._enter_fault(Fault.MOTION, now)
            return _ZERO3, False
        return cmd, finished

    def _start_dig(self, now: float) -> None:
        plan = self.plan
        sp = self._sp
        positions = plan.positions[1:].copy()
        positions[:, 0] += self.pile_x0
        self.streamer.start(plan.t[1:], positions, plan.velocities[1:], sp.position, sp.velocity)
        self.sampler.reset()
        self._swept = self.pile.copy()
        self._path_x, self._path_z = [sp.position[0]], [sp.position[1]]
        self._dig_soil = self.soil
        self.m_p = 0.0
        if self.recorder is not None:
            self.recorder.submit_pile_event({"event": "dig_started", "dig": self.dig_count + 1})

    def _sample(self, now: float, est) -> None:
        """One dig-record row against the map the dig started on (module docstring); the payload grows by
        γ·w·(area the tip swept since the last sample)."""
        x_b, z_b, phi = est.pose
        d, L_t, rho, slope = self.pile.record_geometry(x_b, z_b, phi, self.bucket.rho0, self.bucket.blade_length,
                                                        self.settings.slope_span)
        self._path_x.append(x_b)
        self._path_z.append(z_b)
        area = self._swept.cut(self._path_x[-2:], self._path_z[-2:])
        self.m_p += self.soil.gamma * self.env.w * area
        alpha = min(max(slope, 0.0), self.settings.slope_max)
        self.sampler.add(now, d, L_t, rho, alpha, G * self.m_p, est.F_T, est.F_N)

    def _finish_dig(self, now: float) -> None:
        self.dig_count += 1
        record = self.sampler.record()
        pile_x0 = self.pile_x0
        self._cut_pile(complete=True)
        if record is None:
            self.counters["record_too_short"] += 1
            return
        self.records.append(record)
        entry = {"index": self.dig_count, "soil": self._dig_soil, "plan": self.plan.source, "pile_x0_m": pile_x0,
                 "payload_estimate_kg": self.m_p}
        try:
            entry.update(prediction_error(record, self._dig_soil, self.env))
        except ValueError as exc:  # a record the FEE cannot evaluate: logged and counted, the dig goes on to the worker
            self.counters["prediction_failed"] += 1
            entry.update(nrmse_F_T=None, nrmse_F_N=None)
            log.warning("dig %d: no prediction error: %s", self.dig_count, exc)
        self.dig_log.append(entry)
        if self.recorder is not None:  # to disk once the worker's result (its soil estimate) is back, or now
            self._unrecorded[self.dig_count] = (record, {**entry, "soil": self._dig_soil.as_dict(), "t_end": now})
        if self.worker is None:
            self.counters["no_worker"] += 1
            why = "no_worker"
        elif self.worker.submit(self.dig_count, record, self.soil, alpha=self.alpha):
            self._job_dig = self.dig_count
            return
        else:
            self.counters["worker_refused"] += 1
            why = "worker_refused"
        if self.dig_count in self._unrecorded:
            self._record_dig(self.dig_count, identification=why)

    def _cut_pile(self, complete: bool) -> None:
        """Cut the pile map along the current dig's estimated tip path, and journal the cut (a restart rebuilds the
        map from it: :mod:`wlctl.control.rundir`); ``complete``: the dig finished (False: a fault cut it short)."""
        if self._swept is None:
            return
        if self.pile.cut(self._path_x, self._path_z) > 0.0:
            self.counters["pile_cuts"] += 1
        if self.recorder is not None:
            dig = self.dig_count if complete else self.dig_count + 1  # _finish_dig has counted a finished dig
            self.recorder.submit_pile_event({"event": "cut", "dig": dig, "complete": complete,
                                             "x_m": list(self._path_x), "z_m": list(self._path_z)})
        self._swept = None

    def _take_pending(self) -> None:
        """Between digs: use a worker result if one came back, else keep the previous soil estimate and plan."""
        result, self._pending = self._pending, None
        self._take_result(result)
        if self.dig_count > self._digs_before or self.counters["pile_cuts"] > 0:  # this process has cut its map
            self.pile_x0 = plan_offset(self.pile, self.plan, self.alpha)
            self.pile_log.append(self.pile_x0)

    def _take_result(self, result) -> None:
        if result is None:
            if self.dig_count > self._digs_before:  # a dig of this process ended without a new plan
                self.counters["digs_without_new_plan"] += 1
            return
        if result.theta is not None:
            self.soil = result.theta
        if result.ok and result.t is not None:
            try:
                self.plan = TipPlan.from_states(result.t, result.x, self.bucket, f"worker:{result.job_id}")
                self.counters["plans_used"] += 1
                return
            except ValueError as exc:
                log.warning("worker plan %r unusable: %s", result.job_id, exc)
        self.counters["plans_kept"] += 1


def plan_offset(pile: Pile, plan: TipPlan, alpha: float, tolerance: float = 1e-3, floor: float = 0.02) -> float:
    """Where to put the toe of ``plan``'s linear pile (slope ``alpha``, toe at 0) on the map ``pile``: x0, m.

    The plan's tip path shifted by x0 sweeps on the map the area it sweeps on the linear pile (so it
    collects the payload it was planned for): bisection to ``tolerance`` m, the swept area growing
    as the path moves into the pile.  But no further in than a clear approach allows: the plan's start
    (x_s, z_s) no further than the first x where the map rises above z_s + ``floor`` (m; the floor a
    previous dig left at the start's height, to within its tracking error, may be scraped).  0 on the
    untouched pile.
    """
    px, pz = plan.positions[:, 0], plan.positions[:, 1]
    want = Pile.from_heights(pile.x, geometry.pile_height(pile.x, alpha)).swept_area(px, pz)
    x_s, z_s, _ = plan.start
    lo, hi = pile.x[0] - px.min(), min(pile.x[-1] - px.max(), pile.first_above(z_s + floor) - x_s)
    if hi <= lo or pile.swept_area(px + hi, pz) <= want:
        return float(hi)
    if lo <= 0.0 <= hi and abs(pile.swept_area(px, pz) - want) <= 1e-9 * want:
        return 0.0  # the map is the planner's pile where the plan digs
    while hi - lo > tolerance:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if pile.swept_area(px + mid, pz) < want else (lo, mid)
    return float(hi)


def prediction_error(record, soil, env) -> dict:
    """nRMSE of the forces ``soil`` predicts for ``record`` (before the dig) against those measured in it:
    RMSE over the channel's peak |measured|, keys ``nrmse_F_T``, ``nrmse_F_N`` (about 1 ms for 1000 samples)."""
    out = {}
    f_t, f_n = predict(record, soil, env.w, env.b)
    for key, pred, meas in (("nrmse_F_T", f_t, record.F_T), ("nrmse_F_N", f_n, record.F_N)):
        peak = float(np.max(np.abs(meas)))
        out[key] = float(np.sqrt(np.mean((pred - meas) ** 2)) / peak) if peak > 0 else None
    return out


def reachable(model, pose) -> bool:
    """True if the tip pose has a joint solution within the machine's limits (for checking move goals)."""
    try:
        kinematics.inverse(model, *pose)
        return True
    except ValueError:
        return False
