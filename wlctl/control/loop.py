"""The controller's cyclic process: read → update → write, every period (ros2_control's controller manager).

:class:`ControlLoop` ties the parts of one cycle together and owns what they share: the schedule, the
faults, the hand-off to the planning worker and the recorder, and the process's lifecycle.  One
:meth:`ControlLoop.cycle`:

1. ``schedule.begin()`` (:class:`~wlctl.timing.CycleSchedule`: absolute deadlines, overruns counted and
   skipped);
2. **read** (:class:`~wlctl.control.io.MachineIO`): drain and decode the input frames stamped up to the cycle's
   deadline (on whole periods of the bus's clock: docs/control.md "Input sampling"), the watchdog;
3. **estimate** (:class:`~wlctl.machine.estimator.InputEstimator`): joints, tip pose, rates, F^T, F^N;
4. **safety**: a watched input missing for ``input_timeout_cycles`` periods (or never seen in the first
   ``startup_timeout_cycles``), a second sender of an input message on the bus (BUS_INTEGRITY, first),
   ``input_timeout_cycles`` ControlCommands unsent, no estimate outside IDLE, or the machine reporting its command latch
   set (MachineMotion ``Latched``) while the loop would drive it or ``rearm_timeout_cycles`` times in answer to Rearm
   (MACHINE_LATCHED) → FAULT (the code in ControllerStatus): the commands ramp to zero at the configured ramp, and
   FAULT stays until the inputs are back and an operator calls :meth:`ControlLoop.rearm`;
5. the **worker**'s result, if one came back, is offered to the dig controller (taken at the next
   APPROACH) and completes its dig's line for the recorder;
6. **update** (:class:`~wlctl.control.dig.DigController`): the dig cycle's command; a dig finished in this
   cycle goes to the worker (IDENTIFY + PLAN) and, once its result is back, to the recorder; in DIG, with
   ``replan_period`` > 0, a re-plan due this cycle is joined first and one is asked for after
   (:class:`~wlctl.control.replanning.Replanner`);
7. **write**: the command limited and rate-limited (:class:`~wlctl.control.states.CommandRamp`), sent as
   ``ControlCommand`` every cycle (``Mode`` Rearm from the start and an operator's re-arm until the machine reports
   Armed, :class:`~wlctl.control.states.RearmHandshake`, then Auto; Off in FAULT at zero),
   and ``ControllerStatus`` every ``status_period`` and in every cycle the state changed;
8. ``schedule.end()`` waits for the next deadline.

Whoever creates the worker and the recorder closes them; :meth:`ControlLoop.run` (the real-time process)
stops both when it ends.  In virtual time (tests, demo) the loop and a :class:`~wlctl.sim.node.LoaderNode`
share one :class:`~wlctl.timing.VirtualClock` and a python-can ``virtual`` channel and are stepped
alternately (:class:`wlctl.rig.VirtualRig`): ``node.tick(); loop.cycle()`` (``schedule.end()`` advances the
clock by one period).
"""

from __future__ import annotations

import logging
import math
import signal
from collections import deque
from dataclasses import replace

from ..canbus.messages import MOTION
from ..machine.estimator import InputEstimator
from ..machine.filters import load_settings as load_filter_settings
from ..machine.friction import CYLINDERS, FrictionEstimator
from ..machine.friction import load_identification as load_friction_identification
from ..machine.model import load_loader
from ..motion.lag import LagEstimator
from ..motion.streamer import load_limits
from ..planning import settings as planner_settings_mod
from ..timing import CycleSchedule, MonotonicClock, VirtualClock
from .dig import ZERO3, DigController, FinishedDig, own_conditions
from .io import MachineIO
from .plans import TipPlan, template_plan
from .replanning import Replanner
from ..realtime import realtime_process
from ..soil.identify import unconverged
from .states import CommandRamp, Fault, LoopSettings, RearmHandshake, State

log = logging.getLogger(__name__)

STATUS_MAX_COUNT = 64255
#: Overruns kept in ``ControlLoop.overrun_log`` (and ``status()["loop"]["last_overruns"]``).
OVERRUN_LOG = 20
#: What became of a dig's identification, the ``identification`` key of its digs.jsonl line: ``identified``
#: (``theta`` identified from this dig), ``failed`` (the worker's job failed: ``worker_error``), ``no_worker``,
#: ``worker_refused`` (busy with an older dig, or stopped), ``pending_at_stop`` (the process stopped first).
IDENTIFICATION = ("identified", "failed", "no_worker", "worker_refused", "pending_at_stop")
#: What keeps the next dig from starting in IDLE (``status()["waiting_for"]``), in the order checked: the digs asked
#: for are done, the re-arm (Mode Rearm) is not yet answered by the machine, the estimate is not ready (an input never measured),
#: an input missing for more than one period, the previous dig's worker result is out (at most ``plan_wait``).
START_CONDITIONS = ("digs_done", "rearm", "estimate", "inputs", "plan")
COUNTERS = ("cycles", "faults", "rearms", "estimator_errors", "worker_refused", "worker_failed", "no_worker",
            "rearms_refused", "rearms_unanswered", "machine_latched", "worker_results_foreign")


class ControlLoop:
    """The control process on one bus (module docstring).  ``cycle()`` once per period.

    ``soil`` (SoilParams) is the first soil estimate, ``env`` (Environment) the machine's w, b and
    the assumed pile slope α; ``plan`` the first dig plan (default: the template for ``soil``);
    ``worker`` an optional started :class:`~wlctl.control.worker.PlanningWorker`; ``digs`` how many
    digs to run (None = no limit); ``recorder`` an optional :class:`~wlctl.control.recorder.Recorder`;
    ``pile`` the first pile map (default: the linear pile of slope α with its toe at x = 0);
    ``digs_before`` the digs a previous process recorded in the same run directory (a restart): the next
    dig is number ``digs_before + 1``; ``policy`` the dig cycle's transition policy (replay); ``auth`` the
    controller's :class:`~wlctl.canbus.secoc.Authentication` (a key: authenticated frames; None: none);
    ``sample_at_deadline`` False for a replay, whose cycles are the recorded ones (its frames are grouped already).
    How the cylinders' friction is identified is configs/estimation.toml's ``[friction]`` (wlctl.machine.friction).
    """

    def __init__(self, bus, soil, env, *, clock=None, model=None, settings: LoopSettings | None = None,
                 limits=None, filter_settings=None, planner_settings=None, plan: TipPlan | None = None,
                 worker=None, recorder=None, digs: int | None = None, decoder=None, encoder=None, pile=None,
                 digs_before: int = 0, fill_factors=(), policy=own_conditions, auth=None,
                 sample_at_deadline: bool = True):
        self.env = env
        self.clock = clock if clock is not None else VirtualClock()
        self.model = model if model is not None else load_loader()
        self.settings = settings if settings is not None else LoopSettings()
        self.planner_settings = planner_settings if planner_settings is not None else planner_settings_mod.load()
        self.io = MachineIO(bus, self.settings, decoder, encoder, recorder, self.clock, auth)
        self.estimator = InputEstimator(self.model, filter_settings or load_filter_settings())
        plan = plan if plan is not None else template_plan(soil, env, self.planner_settings)
        limits = limits if limits is not None else load_limits()
        self.rate_lag_prior = limits.rate_lag  # s, the configured lags; identified ones replace them (wlctl.motion.lag)
        self.lags = LagEstimator(self.settings.period, limits.rate_lag_memory) if limits.rate_lag_memory > 0 else None
        friction = load_friction_identification()
        # the cylinders' friction and offset, from the free-motion cycles of APPROACH (wlctl.machine.friction)
        self.friction = FrictionEstimator(friction, self.settings.period) if friction.memory_s > 0 else None
        self.friction_clearance = friction.clearance_m  # m, the tip this far above the mapped surface: free motion
        self._friction_added = False  # samples added since the compensation was last fitted
        # re-plans inside the dig need a worker planning the optimal path (a comparison path's digs are not re-planned)
        replans = self.settings.replan_period > 0 and worker is not None and worker.config.path == "optimal"
        dig_settings = self.settings if replans else replace(self.settings, replan_period=0.0)
        self.dig = DigController(self.model, soil, env, dig_settings, limits,
                                 self.planner_settings.bucket, plan, pile=pile, digs_before=digs_before,
                                 fill_factors=fill_factors, journal=self._journal,
                                 policy=policy, clock_now=self.clock.now())
        self.ramp = CommandRamp(self.settings.command_limit, self.settings.command_ramp, self.settings.period)
        self.worker = worker
        self.replanner = Replanner(env.alpha)
        self.recorder = recorder
        self.digs_wanted = digs
        self.sample_at_deadline = sample_at_deadline
        self.schedule = self._schedule(self.clock)
        self._counters = dict.fromkeys(COUNTERS, 0)
        self.fault = self.last_fault = Fault.NONE
        self.fault_time: float | None = None
        self.mode = "Rearm"
        self.command: tuple[float, float, float] = ZERO3
        self.estimate = None
        self.results: list = []  # worker results handed back
        self.overrun_log: deque[dict] = deque(maxlen=OVERRUN_LOG)
        self.stop_reason: str | None = None
        self._t_start = self.clock.now()
        self.rearming = RearmHandshake(self.settings.rearm_cycles, self.settings.rearm_timeout_cycles)
        self.rearming.start()
        self._job_dig: int | None = None  # dig whose job is in flight
        self._hand_off_waiting: FinishedDig | None = None  # a finished dig waiting for the worker's re-plan to end
        self._job_t = 0.0  # s on the loop's clock: when that dig ended (its job was submitted)
        self._unrecorded: dict = {}  # dig index -> (record, result) waiting for its worker result before the recorder
        self._held_lines: dict = {}  # dig index -> (record, line) complete, waiting for an older dig's line (dig order)
        self._stop_requested = False  # set by request_stop (signal handler) to end run()
        self._rearm_requested = False  # set by request_rearm (SIGUSR1): the operator re-arms
        self.waiting_for: str | None = None  # in IDLE: the first of START_CONDITIONS not met (None: a dig may start)
        self._status_state: State | None = None  # State of the last ControllerStatus sent
        self._sent_at: float | None = None  # s, the loop's clock: when this cycle's ControlCommand was sent

    # ------------------------------------------------------------------ public

    @property
    def state(self) -> State:
        return self.dig.state

    @property
    def dig_count(self) -> int:
        return self.dig.dig_count

    @property
    def decoder(self):
        return self.io.decoder

    @property
    def counters(self) -> dict[str, int]:
        """Every counter of the loop, its bus side and its dig controller."""
        return {**self._counters, **self.io.counters, **self.dig.counters}

    @property
    def inputs_ok(self) -> bool:
        return self.io.inputs_ok

    def rearm(self) -> bool:
        """Operator re-arm: leave FAULT (Mode = Rearm until the machine reports Armed, then Auto; IDLE) if the inputs
        are back.
        The second-sender rule starts afresh (a sender still on the bus is found again within 3 cycles)."""
        if self.state != State.FAULT or not self.io.inputs_ok or not self.ramp.at_zero:
            return False
        self.decoder.reset_second_sender()
        self._counters["rearms"] += 1
        self.rearming.start()
        self.fault = Fault.NONE
        self.dig.rearm(self.clock.now())
        return True

    def cycle(self) -> None:
        """One period (module docstring), ending with the wait for the next deadline."""
        now = self.schedule.begin()
        state = self.state
        self._step(now)
        missed = self.schedule.end(self._sent_at)  # the cycle ends when its command went out (a bus recording shows it)
        if missed:
            self._log_overrun(now, state, missed)

    def status(self) -> dict:
        st = self.schedule.stats()
        bus = self.io.bus
        return {"state": self.state.name, "waiting_for": self.waiting_for, "fault": self.fault.name,
                "last_fault": self.last_fault.name,
                "second_sender": self.io.second_sender, "digs": self.dig_count, "plan": self.dig.plan.source,
                "rate_lag_s": list(self.dig.limits.rate_lag),
                "friction": {name: None if law is None else law.as_json()
                             for name, law in zip(CYLINDERS, self.estimator.friction)},
                "counters": self.counters,
                "decoder": self.decoder.counters,
                "auth": dict(self.io.auth.verifier.counters) if self.io.auth is not None else None,
                "worker": self.worker.counters if self.worker is not None else None,
                "bus": bus.status() if hasattr(bus, "status") else None,
                "loop": {"cycles": st.cycles, "overruns": st.overruns, "missed": st.missed, "period_p50_s": st.period_p50,
                         "period_p99_s": st.period_p99, "compute_p99_s": st.compute_p99, "compute_max_s": st.compute_max,
                         "last_overruns": list(self.overrun_log)}}

    def request_stop(self, signum=None, frame=None) -> None:
        """End a running :meth:`run` after the current cycle: only sets a flag (the SIGINT/SIGTERM handler;
        safe from a signal handler or another thread)."""
        self.stop_reason = signal.Signals(signum).name if signum is not None else "requested"
        self._stop_requested = True

    def request_rearm(self, signum=None, frame=None) -> None:
        """Operator re-arm for a running :meth:`run` (the SIGUSR1 handler): only sets a flag; the next cycle calls
        :meth:`rearm`, which is refused (counted) unless the loop is in FAULT with its inputs back and the
        commands at zero."""
        self._rearm_requested = True

    def run(self, clock=None, duration: float | None = None) -> dict:
        """The real-time process: ``cycle()`` on the absolute schedule of ``clock`` (default a
        :class:`~wlctl.timing.MonotonicClock`) for ``duration`` s (None: until SIGINT/SIGTERM or
        :meth:`request_stop`), in :func:`~wlctl.realtime.realtime_process` (signals, switch interval
        ``settings.switch_interval``, GC freeze); then a clean stop: the commands ramp to zero within the
        configured ramp (inputs still drained), a last zero ``ControlCommand`` (Mode Off) is sent, the worker
        is stopped and the recorder closed.  Returns :meth:`status` with ``stop_reason``.
        """
        clock = clock if clock is not None else MonotonicClock()
        if clock is not self.clock:
            self.clock = clock
            self.schedule = self._schedule(clock)
        self.io.clock = clock
        self._stop_requested = False
        self.stop_reason = None
        try:
            with realtime_process(self.settings.switch_interval, self.request_stop, self.request_rearm):
                try:
                    self._start_schedule(clock)
                    self._run_cycles(clock, duration)
                    self._wind_down()
                finally:
                    self.shutdown()
        finally:
            self._close_helpers()
        log.info("control loop stopped (%s): %s", self.stop_reason, self.status()["loop"])
        return {**self.status(), "stop_reason": self.stop_reason}

    def _start_schedule(self, clock) -> None:
        """The first cycle at the next deadline after the start-up work (no first overrun), reading the frames of its
        own period only: the ones stamped before it were queued while the process started up
        (``MachineIO.flush_stale``; a slow flush moves the start on, and the second flush takes the frames of that)."""
        period = self.settings.period
        for _ in range(2):
            self.io.sync_time_base()
            self.schedule.start(clock.now() + period)  # the slot of the next deadline
            self.io.flush_stale(self.schedule.due - period)
        clock.sleep_until(self.schedule.deadline)
        self._t_start = clock.now()

    def _run_cycles(self, clock, duration: float | None) -> None:
        t_end = None if duration is None else clock.now() + float(duration)
        while not self._stop_requested:
            if t_end is not None and clock.now() >= t_end:
                self.stop_reason = "duration"
                return
            if self._rearm_requested:
                self._rearm_requested = False
                if not self.rearm():
                    self._counters["rearms_refused"] += 1
                    log.warning("operator re-arm refused in %s (inputs ok: %s)", self.state.name, self.inputs_ok)
            self.cycle()

    def shutdown(self) -> None:
        """Clean stop: a zero command with Mode = Off."""
        self.ramp.reset()
        self.command = ZERO3
        self.io.write_command(ZERO3, "Off", self.clock.now())

    def flush_records(self) -> None:
        """Hand every dig still waiting for its worker result to the recorder as it is (``pending_at_stop``)."""
        for index in sorted(self._unrecorded):
            self._record_dig(index, identification="pending_at_stop")

    # ------------------------------------------------------------------ one cycle

    def _schedule(self, clock) -> CycleSchedule:
        """The cycle schedule on ``clock``: sampling at the deadline, its slots on whole periods of the bus's clock."""
        base = (lambda: self.io.log_offset) if self.sample_at_deadline else None  # read at each send (_write)
        return CycleSchedule(self.settings.period, clock, time_base=base)

    def _sampling_instant(self) -> float | None:
        """s, the frames' time base: this cycle's deadline, the newest frame time it reads (None in a replay)."""
        return self.schedule.due if self.sample_at_deadline else None

    def _step(self, now: float) -> None:
        self._counters["cycles"] += 1
        latest = self.io.read(self._sampling_instant())
        try:
            est = self.estimator.update(latest, payload=self.dig.m_p)
        except ValueError:
            self._counters["estimator_errors"] += 1
            est = None
        self.estimate = est

        fault = Fault.BUS_INTEGRITY if self.io.second_sender is not None else self.io.input_fault()
        if fault == Fault.NONE and self.io.commands_unsent:
            fault = Fault.COMMAND_NOT_SENT  # the machine's ECU has stopped on the command timeout meanwhile
        if fault == Fault.NONE and self.state != State.FAULT:
            fault = self._machine_latched(latest.latched, self.io.stamps.get(MOTION))
        if fault != Fault.NONE and self.state != State.FAULT:
            self._enter_fault(fault, now)
        elif est is None and self.state not in (State.IDLE, State.FAULT):
            self._enter_fault(Fault.ESTIMATOR, now)
        self._poll_worker()
        waiting = self._hand_off_waiting
        if waiting is not None and (not self.replanner.in_worker or now - waiting.t_end >= self.settings.plan_wait):
            self._send_dig(waiting)
        self.replanner.join_due(now, self.dig)

        self._note_waiting(self._start_blocked(est, now) if self.state == State.IDLE else None, now)
        free_motion = est is not None and self._free_motion(est)
        target = self.dig.update(now, est, self.waiting_for is None)
        sample = self.estimator.friction_sample(self.dig.m_p) if free_motion else None
        if sample is not None:
            self.friction.add(*sample)
            self._friction_added = True
        if self._friction_added and (sample is None or self.state != State.APPROACH):
            # a stretch of free motion ended, or APPROACH did (the cycle that enters DIG records no row)
            self.estimator.friction = self.friction.compensation()
            self._friction_added = False
        if est is not None:
            self.replanner.ask(now, self.dig, self.worker)
        fault = self.dig.take_fault()
        if fault != Fault.NONE:
            self._book_fault(fault, now)
        finished = self.dig.take_finished()
        if finished is not None:
            self._hand_off(finished)
        self.command = self.ramp(target)
        if self.lags is not None:
            self.lags.update(self.schedule.slot, self.command, est.joint_rates if est is not None else None,
                             driving=self.state not in (State.IDLE, State.FAULT))
        self._write()

    def _free_motion(self, est) -> bool:
        """This cycle's estimate is a sample of the friction (wlctl.machine.friction, eq. 3): identifying, in APPROACH
        (no soil on the bucket, its payload taken as 0 since the dump), the tip ``friction_clearance`` above the
        mapped surface.  The compensation is fitted when such a stretch ends, at the latest in the cycle that leaves
        APPROACH (which records no row), so a dig's record and its weighing see one."""
        return (self.friction is not None and self.state == State.APPROACH and self.dig.m_p == 0.0
                and est.pose[1] - float(self.dig.pile.height(est.pose[0])) > self.friction_clearance)

    def _machine_latched(self, latched: bool | None, stamp: float | None) -> Fault:
        """MACHINE_LATCHED if the machine's report ``latched`` (this cycle's, stamped ``stamp``; None: none) says it
        holds a stop while the loop would drive it (not re-arming), or its re-arm went unanswered
        (:class:`RearmHandshake`); else NONE."""
        if self.rearming.active:
            due = self._sampling_instant()  # the cycle's deadline; a replay runs at it
            if not self.rearming.update(latched, stamp, self.clock.now() + self.io.log_offset if due is None else due):
                return Fault.NONE
            self._counters["rearms_unanswered"] += 1
            log.warning("the machine reported Latched %d times after %d Rearm commands, never Armed",
                        self.rearming.latched_reports, self.rearming.sent)
            return Fault.MACHINE_LATCHED
        if latched:
            self._counters["machine_latched"] += 1
            log.warning("the machine reports its command latch set while driven")
            return Fault.MACHINE_LATCHED
        return Fault.NONE

    def _write(self) -> None:
        self.io.sync_time_base()  # the one reading of the cycle: its frames' stamps and the schedule's end
        now = self._sent_at = self.clock.now()  # the frames are stamped when they are sent
        if self.rearming.active:
            mode = "Rearm"
        elif self.state == State.FAULT and self.ramp.at_zero:
            mode = "Off"
        else:
            mode = "Auto"
        self.mode = mode
        self.io.write_command(self.command, mode, now)
        periodic = self._counters["cycles"] % self.settings.status_every == 1 or self.settings.status_every == 1
        if periodic or self.state != self._status_state:
            self._write_status(now)

    def _write_status(self, now: float) -> None:
        if self.io.write_status(int(self.state), min(round(self.schedule.compute_max, 6), 1.0), int(self.fault),
                                min(self.dig_count, STATUS_MAX_COUNT), min(self.schedule.overruns, STATUS_MAX_COUNT), now):
            self._status_state = self.state

    def _book_fault(self, fault: Fault, now: float) -> None:
        self.fault = self.last_fault = fault
        self.fault_time = now
        self._counters["faults"] += 1
        self.rearming.cancel()
        if self.lags is not None:  # a machine that faulted may not have followed: no lag samples of it
            self.lags.discard()

    def _enter_fault(self, fault: Fault, now: float) -> None:
        self._book_fault(fault, now)
        self.dig.abort(fault, now)

    def _log_overrun(self, now: float, state: State, missed: int) -> None:
        """Keep the overrun in ``overrun_log`` (the last OVERRUN_LOG), logged at the 1st, 2nd, 4th, 8th, …: when,
        in which state, its compute time and how late it began (a late start: the process was not scheduled)."""
        sch = self.schedule
        entry = {"t_s": round(now - self._t_start, 3), "state": state.name, "missed": missed,
                 "compute_ms": round(sch.compute * 1e3, 2), "late_ms": round(sch.late * 1e3, 2)}
        self.overrun_log.append(entry)
        if sch.overruns & (sch.overruns - 1) == 0:
            log.warning("cycle overrun %d: %s", sch.overruns, entry)

    # ------------------------------------------------------------------ worker and recorder hand-off

    def _poll_worker(self) -> None:
        if self.worker is None:
            return
        result = self.worker.poll()
        if result is None:
            return
        if self.replanner.owns(result):
            self.replanner.take(result)
            return
        if result.job_id != self._job_dig:  # not this loop's job in flight: a worker shared with another loop's jobs
            self._counters["worker_results_foreign"] += 1
            log.warning("planning result of job %r dropped: this loop's job in flight is %r", result.job_id,
                        self._job_dig)
            return
        if result.error is not None:  # died, hung, raised: the previous soil/plan stay (plans_kept at the next dig)
            self._counters["worker_failed"] += 1
            log.warning("planning job %r failed: %s", result.job_id, result.error)
        self.results.append(result)
        self.dig.offer(result)
        self._job_dig = None
        if result.job_id in self._unrecorded:
            self._record_dig(result.job_id, result)

    def _start_blocked(self, est, now: float) -> str | None:
        """The first of :data:`START_CONDITIONS` that keeps the next dig from starting in IDLE, or None (it may)."""
        if self.digs_wanted is not None and self.dig_count >= self.digs_wanted:
            return "digs_done"
        if self.rearming.active:
            return "rearm"
        if est is None or not est.ready:
            return "estimate"
        if not self.io.inputs_ok:
            return "inputs"
        if not self._plan_waited(now):
            return "plan"
        return None

    def _note_waiting(self, reason: str | None, now: float) -> None:
        """Keep what IDLE waits for (``status()["waiting_for"]``), logged when it changes."""
        if reason != self.waiting_for and reason is not None:
            log.info("%.3f s: IDLE waits for %s", now - self._t_start, reason)
        self.waiting_for = reason

    def _plan_waited(self, now: float) -> bool:
        """The next dig may start: no worker job of the previous dig is out, or it has been out ``plan_wait`` (s)
        since that dig ended (the dig then starts on the previous plan, counted ``digs_without_new_plan``)."""
        if self._hand_off_waiting is not None:
            return False
        return self._job_dig is None or now - self._job_t >= self.settings.plan_wait

    def _hand_off(self, dig: FinishedDig) -> None:
        """A finished dig to the worker (IDENTIFY + PLAN from the soil estimate it was dug with, :meth:`_send_dig`)
        and, once its result is back (or it is known there will be none), to the recorder.  While the worker still
        runs a re-plan of the dig, the dig waits for it (:attr:`Replanner.in_worker`: a cycle or a few; at most
        ``plan_wait``, then it is sent, and refused if the worker is still busy), and so does the next dig; a stop
        meanwhile records it as ``pending_at_stop``."""
        if self.lags is not None:  # the next moves and dig invert the lags identified so far
            self.lags.commit()
            self.dig.retune(self.lags.time_constants(self.rate_lag_prior))
        if self.recorder is not None:
            self._unrecorded[dig.index] = (dig.record, {**dig.entry, "t_end": dig.t_end})
        if self.worker is not None and self.replanner.in_worker:
            self._hand_off_waiting = dig
            return
        self._send_dig(dig)

    def _send_dig(self, dig: FinishedDig) -> None:
        """Submit the finished ``dig``'s job to the worker; without a worker, or refused, its line is recorded so."""
        self._hand_off_waiting = None
        if self.worker is None:
            self._counters["no_worker"] += 1
            why = "no_worker"
        elif self.worker.submit(dig.index, dig.record, self.dig.soil, information=self.dig.information,
                                alpha=self.env.alpha, m_min=self.dig.fill.plan_payload(self.settings.payload_target)):
            self._job_dig, self._job_t = dig.index, dig.t_end
            return
        else:
            self._counters["worker_refused"] += 1
            why = "worker_refused"
        if dig.index in self._unrecorded:
            self._record_dig(dig.index, identification=why)

    def _journal(self, event: dict) -> None:
        """The pile map's journal (wlctl.control.rundir) goes to the recorder, if there is one."""
        if self.recorder is not None:
            self.recorder.submit_pile_event(event)

    def _record_dig(self, index: int, worker_result=None, identification: str | None = None) -> None:
        """Hand dig ``index`` (record + result) to the recorder.  Its line says what became of the dig's
        identification (``identification``, one of :data:`IDENTIFICATION`): with a worker result,
        ``identified`` (``theta`` the soil estimate identified from this dig) or ``failed`` (no estimate,
        ``worker_error`` says why); without one, the given reason and ``theta`` null.  Lines go to the recorder
        in dig order: a line whose dig finished after one still waiting for its worker result (the worker refused
        it, busy with that older dig) is held until the older dig's line is written."""
        record, result = self._unrecorded.pop(index)
        if worker_result is not None:
            identification = "identified" if worker_result.theta is not None else "failed"
            ident = worker_result.identification or {}
            result = {**result, "theta": worker_result.theta, "identify_s": worker_result.identify_s,
                      "identify_success": ident.get("success"),
                      "identify_unconverged": unconverged(ident) if ident else None,
                      "stderr": ident.get("stderr"), "flags": ident.get("flags"), "memory": ident.get("memory"),
                      "plan_s": worker_result.plan_s, "plan_status": worker_result.plan_status,
                      "worker_error": worker_result.error}
        else:
            result = {**result, "theta": None}
        self._held_lines[index] = (record, {**result, "identification": identification})
        oldest_waiting = min(self._unrecorded, default=math.inf)
        for ready in sorted(i for i in self._held_lines if i < oldest_waiting):  # digs.jsonl stays in dig order
            record, line = self._held_lines.pop(ready)
            self.recorder.submit_dig(ready, record, line)

    # ------------------------------------------------------------------ lifecycle

    def _wind_down(self) -> None:
        """Ramp the commands to zero on the schedule (at most the ramp time and two periods more)."""
        cycles = math.ceil(self.settings.ramp_time / self.settings.period) + 2
        mode = "Auto" if self.mode == "Auto" else ("Off" if self.mode == "Rearm" else self.mode)
        for _ in range(cycles):
            if self.ramp.at_zero:
                break
            self.schedule.begin()
            self.io.discard(self._sampling_instant())
            self.command = self.ramp(ZERO3)
            self.io.sync_time_base()
            sent = self.clock.now()
            self.io.write_command(self.command, mode, sent)
            self.schedule.end(sent)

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

