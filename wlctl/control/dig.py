"""The dig cycle: the controller's state machine, its moves, the Ruckig stream of the plan, the dig record.

:class:`DigController` (ros2_control's *controller*, the ruckig input → update → output pattern):
``update(now, estimate, may_start)`` once per cycle gives the joint-rate command (travel m/s, boom and
bucket rad/s) of the cycle, before limiting and ramping (:class:`~wlctl.control.loop.ControlLoop` does
that).  States (:class:`~wlctl.control.states.State`):

IDLE → APPROACH (to the plan's start, placed on the pile map; the last ``approach_standoff`` m
horizontally) → DIG (the plan streamed through :class:`~wlctl.motion.streamer.TipStreamer` →
:func:`~wlctl.motion.streamer.joint_rate_command`, one record row per cycle) → EXIT (lift and curl
out of the pile, rows while still in it) → CARRY (back out: the dig is finished, its
:class:`FinishedDig` handed out by :meth:`DigController.take_finished`; the bucket is weighed,
:mod:`wlctl.control.weighing`) → DUMP → IDLE; FAULT from
anywhere (:meth:`DigController.abort`), left only by :meth:`DigController.rearm`.

A worker result offered with :meth:`DigController.offer` (soil estimate, plan) is taken at the next
APPROACH; without one the previous plan is kept (counted).  With ``replan_period`` > 0 the dig is re-planned
as it goes: :meth:`DigController.replan_request` asks for a plan from the dig's state over the time left, and
:meth:`DigController.join_replan` joins the worker's answer into the stream (:mod:`wlctl.control.replanning`).
Faults of its own (a move that times out, a machine that does not follow, a setpoint Ruckig cannot compute)
abort the dig (FAULT MOTION) and are handed to the manager by :meth:`DigController.take_fault`.

Transitions are taken on the controller's own conditions, or, replaying a recorded run
(:mod:`wlctl.control.replay`), where a transition ``policy`` says: ``policy(target, ready) -> bool``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace

import numpy as np

from ..machine import tip_reachable
from ..motion.streamer import TipStreamer, joint_rate_command
from ..planning.variables import PlanState
from ..soil.identify import predict  # here, not in the cycle: its first import loads scipy (~100 ms)
from ..soil.params import G
from .filling import FillModel
from .pilemap import PileMap
from .plans import TipPlan
from .states import DigSampler, Fault, LoopSettings, State
from .weighing import Weighing

log = logging.getLogger(__name__)

ZERO3 = (0.0, 0.0, 0.0)
LIFT_SEARCH_M = 4.0  # m, the highest lift _lift_max looks for: the map (wlctl.soil.surface grid) ends at x = 4 m
LIFT_STEP_M = 0.01  # m, the lifts _lift_max tries: 0, LIFT_STEP_M, …, LIFT_SEARCH_M
REPLAN_START_TOL = 1e-6  # a re-plan's first state this close to the one asked for (SI units of PlanState) is it
#: The dig cycle: the state each state leads to.
NEXT = {State.IDLE: State.APPROACH, State.APPROACH: State.DIG, State.DIG: State.EXIT, State.EXIT: State.CARRY,
        State.CARRY: State.DUMP, State.DUMP: State.IDLE}
COUNTERS = ("plans_used", "plans_kept", "digs_without_new_plan", "record_too_short", "unobservable_rows",
            "moves_timed_out", "moves_off_target", "dig_off_track", "setpoint_failed", "setpoints_retimed", "pile_cuts",
            "prediction_failed", "replans_asked", "replans_used", "replans_failed", "replans_late", "replans_stale",
            "replans_refused")


def own_conditions(target: State, ready: bool) -> bool:
    """The default transition policy: enter ``target`` when the controller's own condition is ``ready``."""
    return ready


@dataclass(frozen=True)
class FinishedDig:
    """A dig that reached CARRY with a record: its number, record, and log entry (soil, plan, placement, nRMSE)."""

    index: int
    record: object  # wlctl.soil.record.DigRecord
    entry: dict
    t_end: float  # s, the loop's clock


@dataclass(frozen=True)
class ReplanRequest:
    """A re-plan of the running dig (docs/control.md, "Re-planning inside the dig"): ``dig`` the serial number of
    the dig (every dig started, finished or aborted, has its own), the planner's state ``x0`` (plan frame,
    :class:`~wlctl.planning.variables.PlanState`) of the setpoint when it was asked for, ``stream_t`` the stream's
    clock then (s, :attr:`~wlctl.motion.streamer.TipStreamer.clock`), the time left ``horizon_s`` (s), the model
    payload to end with ``m_min`` (kg), joined at ``due`` (s, the loop's clock)."""

    dig: int
    stream_t: float
    due: float
    x0: tuple[float, ...]
    horizon_s: float
    m_min: float


def _within(pose, goal, tolerance) -> bool:
    return all(abs(p - g) <= tol for p, g, tol in zip(pose, goal, tolerance))


class DigController:
    """The dig cycle (module docstring).  ``soil`` the first soil estimate, ``env`` the machine (w, b) and pile
    slope; ``plan`` the first plan; ``pile`` the pile map's surface (default the linear pile); ``digs_before``
    the digs a previous process recorded (the next dig is number ``digs_before + 1``); ``journal`` receives the
    pile map's events and the weighings (:mod:`wlctl.control.rundir`); ``policy`` the transition policy."""

    def __init__(self, model, soil, env, settings: LoopSettings, limits, bucket, plan: TipPlan, *, pile=None,
                 digs_before: int = 0, fill_factors=(), journal=lambda event: None, policy=own_conditions,
                 clock_now: float = 0.0):
        self.model, self.soil, self.env, self.settings, self.limits = model, soil, env, settings, limits
        self.policy = policy
        self.journal = journal
        self.streamer = TipStreamer(limits, settings.period)
        self.sampler = DigSampler(settings.max_dig_samples)
        self.map = PileMap(env.alpha, bucket, settings.slope_span, settings.slope_max, pile)
        self.plan = plan
        self.plan_lift_max = self._lift_max()  # m, how far the plan may be lifted within the machine's reach
        self.information = None  # the information matrix of ``soil`` (8×8 SI, wlctl.soil.identify); None: unknown
        self.counters = dict.fromkeys(COUNTERS, 0)
        self.state = State.IDLE
        self.state_log: list[tuple[float, State]] = [(clock_now, self.state)]
        self.dig_count = self._digs_before = int(digs_before)
        self.m_p = 0.0  # kg, estimated payload (γ·w·swept area along the estimated pose during the dig)
        self.weighing = Weighing(settings.weigh_cycles)
        self.records: list = []  # DigRecord of every finished dig
        self.dig_log: list[dict] = []  # per dig: soil used, plan, pile_x0, predicted-vs-measured nRMSE
        self.fill = FillModel(settings.fill_memory, fill_factors)  # payload feedback (wlctl.control.filling)
        self.pile_x0 = self.pile_z0 = 0.0  # m, where the plan's linear pile is placed on the map (PileMap.place)
        self.placed_payload = 0.0  # kg, what the plan sweeps on the map there
        self._place()
        self.pile_log: list[float] = [self.pile_x0]  # pile_x0 of dig 1, 2, ...
        self._dig_soil = soil
        self._pending = None  # a worker result waiting for the next APPROACH
        self._finished: FinishedDig | None = None
        self._fault = Fault.NONE
        self._sp = None  # last setpoint
        self._move_goal, self._move_t0, self._arrived_at = ZERO3, 0.0, None
        self._dump_since: float | None = None
        self._next_replan: float | None = None  # s, the loop's clock: when the next re-plan is due to be asked for
        self._replans_dug = 0  # re-plans joined into the current dig
        self._dig_serial = 0  # digs started by this controller (ReplanRequest.dig)
        self._setpoint_sweep = None  # the current dig's setpoint path below the map (wlctl.control.pilemap.Sweep)
        self.m_setpoint = 0.0  # kg, γ·w·(area swept below the map along the setpoints) in the current dig

    # ------------------------------------------------------------------ the manager's side

    @property
    def pile(self):
        """The pile map's surface (:class:`wlctl.soil.surface.Pile`)."""
        return self.map.pile

    @property
    def area(self) -> float:
        """m², swept below the map by the current dig (DIG and EXIT): m_p/(γ·w), γ the soil it is dug with."""
        return self.m_p / (self._dig_soil.gamma * self.env.w)

    @property
    def plan_start(self) -> tuple[float, float, float]:
        """The start of the current plan on the pile map (pile frame: shifted by ``pile_x0``, ``pile_z0``)."""
        x, z, phi = self.plan.start
        return (x + self.pile_x0, z + self.pile_z0, phi)

    def offer(self, result) -> None:
        """A worker result (soil estimate, plan) to take at the next APPROACH."""
        self._pending = result

    def take_finished(self) -> FinishedDig | None:
        """The dig finished in this cycle (once), or None."""
        done, self._finished = self._finished, None
        return done

    def take_fault(self) -> Fault:
        """The fault the controller raised in this cycle (once), or Fault.NONE."""
        fault, self._fault = self._fault, Fault.NONE
        return fault

    def abort(self, fault: Fault, now: float) -> None:
        """Enter FAULT: a dig cut short drops its record, but the soil it moved is cut from the map (a fault in CARRY
        leaves the bucket unweighed)."""
        log.warning("%.3f s: FAULT %s in %s", now, fault.name, self.state.name)
        if self.state in (State.DIG, State.EXIT):
            self._cut_pile(complete=False)
        self.sampler.reset()
        self._enter(State.FAULT, now)

    def rearm(self, now: float) -> None:
        """Leave FAULT for IDLE (the manager checked that it may)."""
        self._enter(State.IDLE, now)

    def update(self, now: float, est, may_start: bool) -> tuple[float, float, float]:
        """The command of this cycle for estimate ``est`` (None: not available); ``may_start``: a dig may begin."""
        state = self.state
        if state == State.FAULT or est is None:
            return ZERO3
        if state == State.IDLE:
            if not self._advance(may_start, now, est):
                return ZERO3
            state = State.APPROACH  # the approach starts in this cycle
        if state == State.DIG:
            sp = self._streamer_step(now)
            if sp is None:
                return ZERO3
            if not _within(est.pose, sp.position, self.settings.tracking_limit):
                return self._motion_fault("dig_off_track", now)  # the machine does not follow the plan
            if self._setpoint_sweep is not None:  # re-planning: the payload the stream has swept so far
                self.m_setpoint += self._dig_soil.gamma * self.env.w * self._setpoint_sweep.add(*sp.position[:2])
            self._track(now, est, record=True)
            cmd = joint_rate_command(self.model, est.joints, sp, est.pose, self.limits)
            self._advance(sp.done, now, est)
            return cmd
        cmd, finished = self._move(now, est)  # APPROACH, EXIT, CARRY and DUMP are moves
        if self.state != state:  # the move faulted
            return cmd
        if state == State.EXIT:
            self._track(now, est, record=self.map.in_soil(est.pose[0], est.pose[1]))
        elif state == State.CARRY:
            self.weighing.add(est.payload_hanging)
        if state == State.DUMP:
            if finished and self._dump_since is None:
                self._dump_since = now
            finished = self._dump_since is not None and now - self._dump_since >= self.settings.dump_hold
        self._advance(finished, now, est)
        return cmd

    # ------------------------------------------------------------------ transitions

    def _enter(self, state: State, now: float) -> None:
        if state != self.state:
            log.debug("%.3f s: %s -> %s", now, self.state.name, state.name)
        self.state = state
        self.state_log.append((now, state))

    def _motion_fault(self, counter: str, now: float) -> tuple[float, float, float]:
        self.counters[counter] += 1
        self._fault = Fault.MOTION
        self.abort(Fault.MOTION, now)
        return ZERO3

    def _advance(self, ready: bool, now: float, est) -> bool:
        """Enter the next state of the dig cycle if the policy says so (by default: if ``ready``), with that
        state's entry actions.  True if it did."""
        target = NEXT[self.state]
        if not self.policy(target, ready):
            return False
        sp, s = self._sp, self.settings
        if target == State.APPROACH:
            self._take_pending()
            self._start_approach(est, now)
        elif target == State.DIG:
            self._start_dig(now)
        elif target == State.EXIT:
            x, z, phi = sp.position
            self._start_move(sp.position, sp.velocity, (x - s.exit_back, z + s.exit_lift, max(phi, s.exit_tilt)), now,
                             speed=0.4)
        elif target == State.CARRY:
            self._finish_dig(now)
            self.weighing.start()
            self._start_move(sp.position, sp.velocity, s.carry_pose, now, speed=0.6)
        elif target == State.DUMP:
            self._weigh()
            self._start_move(sp.position, sp.velocity, s.dump_pose, now, speed=0.6)
            self._dump_since = None
        else:  # IDLE: the bucket is empty
            self.m_p = 0.0
        self._enter(target, now)
        return True

    # ------------------------------------------------------------------ moves

    def _start_move(self, position, velocity, goal, now: float, speed: float, via=None) -> None:
        """Stream a jerk-limited move from ``position`` to ``goal`` (pile frame), at about ``speed`` m/s,
        through the pose ``via`` (stopping there) if given."""
        times, points, here = [], [], position
        for point in ((via, goal) if via is not None else (goal,)):
            leg = max(math.dist(here[:2], point[:2]) / speed, abs(point[2] - here[2]) / speed, 0.5)
            times.append((times[-1] if times else 0.0) + leg)
            points.append(point)
            here = point
        self.streamer.start(times, points, [ZERO3] * len(points), position, velocity)
        self._move_goal = tuple(float(v) for v in goal)
        self._move_t0 = now
        self._arrived_at = None

    def retune(self, rate_lag) -> None:
        """From now on the commands' feedforward inverts the joint-rate lags ``rate_lag`` (s: travel, boom, bucket;
        the loop's identified ones, wlctl.motion.lag)."""
        self.limits = replace(self.limits, rate_lag=tuple(float(v) for v in rate_lag))

    def _start_approach(self, est, now: float) -> None:
        """To the plan's start, the last ``approach_standoff`` m horizontally (clear of the map's soil: PileMap.place)."""
        x, z, phi = self.plan_start
        self._start_move(est.pose, est.tip_rates, (x, z, phi), now, speed=0.4,
                         via=(x - self.settings.approach_standoff, z, phi))

    def _streamer_step(self, now: float):
        """The next setpoint, or None (and FAULT MOTION) if Ruckig could not compute one."""
        sp = self.streamer.step()
        self.counters["setpoints_retimed"] = self.streamer.retimed
        if not sp.ok:
            self._motion_fault("setpoint_failed", now)
            return None
        self._sp = sp
        return sp

    def _move(self, now: float, est) -> tuple[tuple[float, float, float], bool]:
        sp = self._streamer_step(now)
        if sp is None:
            return ZERO3, False
        s = self.settings
        cmd = joint_rate_command(self.model, est.joints, sp, est.pose, self.limits)
        finished = False
        if sp.done:
            if self._arrived_at is None:
                self._arrived_at = now
            close = _within(est.pose, self._move_goal, s.approach_tolerance)
            settled = now - self._arrived_at >= s.settle_time
            if settled and not close and not _within(est.pose, self._move_goal, s.tracking_limit):
                return self._motion_fault("moves_off_target", now), False  # stopped, stuck, not in Auto
            finished = close or settled
        if not finished and now - self._move_t0 > s.move_timeout:
            return self._motion_fault("moves_timed_out", now), False
        return cmd, finished

    # ------------------------------------------------------------------ the dig and its record

    def _start_dig(self, now: float) -> None:
        plan, sp = self.plan, self._sp
        self.streamer.start(*plan.waypoints(self.pile_x0, self.pile_z0), sp.position, sp.velocity)
        self._next_replan = now + self.settings.replan_period if self.settings.replan_period > 0 else None
        self._replans_dug = 0
        self._dig_serial += 1
        if self._next_replan is not None:
            self._setpoint_sweep, self.m_setpoint = self.map.sweep(sp.position[0], sp.position[1]), 0.0
        self.sampler.reset()
        self.map.start_dig(sp.position[0], sp.position[1])
        self._dig_soil = self.soil
        self.m_p = 0.0
        self.journal({"event": "dig_started", "dig": self.dig_count + 1})

    def _track(self, now: float, est, record: bool) -> None:
        """The tip on the pile map this cycle (wlctl.control.pilemap): the payload grows by γ·w·(area the tip swept
        since the last cycle); with ``record`` one dig-record row against the map the dig started on."""
        x_b, z_b, phi = est.pose
        self.m_p += self._dig_soil.gamma * self.env.w * self.map.track(x_b, z_b)
        if record and est.force_conditioning < self.settings.record_min_conditioning:
            self.counters["unobservable_rows"] += 1  # near the statics' singular pose: the forces are not measured
        elif record:
            d, l_t, rho, alpha = self.map.geometry(x_b, z_b, phi)
            self.sampler.add(now, d, l_t, rho, alpha, G * self.m_p, est.F_T, est.F_N)

    def _finish_dig(self, now: float) -> None:
        self.dig_count += 1
        record = self.sampler.record()
        pile_x0, pile_z0 = self.pile_x0, self.pile_z0
        self._cut_pile(complete=True)
        if record is None:
            self.counters["record_too_short"] += 1
            return
        self.records.append(record)
        entry = {"index": self.dig_count, "soil": self._dig_soil, "plan": self.plan.source, "pile_x0_m": pile_x0,
                 "pile_z0_m": pile_z0, "payload_estimate_kg": self.m_p, "swept_area_m2": self.area,
                 "payload_target_kg": self.settings.payload_target,
                 "plan_payload_kg": float(self.plan.x[-1, PlanState.M_P]), "placed_payload_kg": self.placed_payload,
                 "replans": self._replans_dug}
        try:
            entry.update(prediction_error(record, self._dig_soil, self.env))
        except ValueError as exc:  # a record the FEE cannot evaluate: logged and counted, the dig goes on to the worker
            self.counters["prediction_failed"] += 1
            entry.update(nrmse_F_T=None, nrmse_F_N=None)
            log.warning("dig %d: no prediction error: %s", self.dig_count, exc)
        self.dig_log.append(entry)
        self._finished = FinishedDig(self.dig_count, record, entry, now)

    def _weigh(self) -> None:
        """CARRY is over: weigh the bucket of the dig just finished (:mod:`wlctl.control.weighing`): its payload and
        density (``payload_weighed_kg``, ``density_weighed_kg_per_m3``, None if not had) into its ``dig_log`` entry and
        the journal (``weighed``; its digs.jsonl line went out with the record)."""
        entry = self.dig_log[-1] if self.dig_log else None
        if entry is None or entry["index"] != self.dig_count:
            return
        area = self.area
        weight, rho = self.weighing.finish(area, self.env.w)
        kappa = self.fill.add(weight, entry["placed_payload_kg"])
        entry.update(payload_weighed_kg=weight, density_weighed_kg_per_m3=rho, fill_factor=kappa)
        if weight is not None:
            self.journal({"event": "weighed", "dig": self.dig_count, "payload_kg": weight, "area_m2": area,
                          "density_kg_per_m3": rho, "placed_payload_kg": entry["placed_payload_kg"],
                          "fill_factor": kappa})

    def _cut_pile(self, complete: bool) -> None:
        """Cut the pile map along the current dig's estimated tip path, and journal the cut (a restart rebuilds the
        map from it: :mod:`wlctl.control.rundir`); ``complete``: the dig finished (False: a fault cut it short
        before CARRY)."""
        cut = self.map.cut()
        if cut is None:
            return
        path_x, path_z, removed = cut
        if removed > 0.0:
            self.counters["pile_cuts"] += 1
        dig = self.dig_count if complete else self.dig_count + 1  # _finish_dig has counted a finished dig
        self.journal({"event": "cut", "dig": dig, "complete": complete, "x_m": list(path_x), "z_m": list(path_z)})

    # ------------------------------------------------------------------ re-planning inside the dig

    def replan_request(self, now: float) -> ReplanRequest | None:
        """In DIG, every ``replan_period`` (s) while at least ``replan_min_horizon`` of the dig is left: a re-plan
        from the dig's state now (counted ``replans_asked``; the loop sends it to the worker), else None.

        The state is the setpoint's, the pose and rates the stream is at (the plan frame's: less the plan's
        placement on the map), so that the re-plan starts where the stream it is joined into goes on; the machine's
        lag behind the setpoint is the position feedback's (:func:`~wlctl.motion.streamer.joint_rate_command`), not
        the plan's (planned from the estimated, lagging rates the machine slowed down dig after dig).  The bucket
        speed v_b comes from the rates by inverting eqs. (15)–(16) (v_b = ẋ_b cosΦ + ż_b sinΦ − r ω cosΘ, ω = Φ̇).
        The payload so far is the setpoints' on the map, γ·w·(area their path has swept below the map), consistent
        with that state (the machine's own sweep lags it by its tracking lag, and a re-plan that took it for the
        payload at the setpoint overfilled), in the plan's own terms, times m_p(t_f)/m_placed (the plan's model
        payload over what it sweeps on the map where placed, "Payload feedback"); the re-plan ends with the plan's
        m_p(t_f): what corrects is the map, cut by earlier digs, where the plan's linear pile is not."""
        s = self.settings
        if self.state != State.DIG or self._next_replan is None or now < self._next_replan:
            return None
        self._next_replan = now + s.replan_period
        left = self.streamer.end - self.streamer.clock
        if left < s.replan_min_horizon:
            return None
        bucket, (x_b, z_b, phi), (x_dot, z_dot, omega) = self.map.bucket, self._sp.position, self._sp.velocity
        v_b = x_dot * math.cos(phi) + z_dot * math.sin(phi) - bucket.r * omega * math.cos(bucket.Theta)
        m_plan = float(self.plan.x[-1, PlanState.M_P])
        m_p = self.m_setpoint * (m_plan / self.placed_payload if self.placed_payload > 0 else 1.0)
        x0 = [0.0] * len(PlanState)
        for name, value in ((PlanState.M_P, m_p), (PlanState.V_B, v_b), (PlanState.OMEGA_B, omega),
                            (PlanState.TILT, phi), (PlanState.X_B, x_b - self.pile_x0),
                            (PlanState.Z_B, z_b - self.pile_z0)):
            x0[name] = float(value)
        self.counters["replans_asked"] += 1
        return ReplanRequest(self._dig_serial, self.streamer.clock, now + s.replan_delay, tuple(x0), left, m_plan)

    def replan_refused(self) -> None:
        """The loop could not send the last re-plan (the worker busy or not there): the dig goes on as planned."""
        self.counters["replans_refused"] += 1

    def join_replan(self, request: ReplanRequest, result) -> bool:
        """At ``request.due``: join the worker's re-plan ``result`` (None: not back in time) into the stream from the
        setpoint as it is (:meth:`~wlctl.motion.streamer.TipStreamer.follow`: no jump in position or velocity).  The
        running plan stays, counted, if the dig is over or another (``replans_stale``), the result is not back
        (``replans_late``), or it has no optimal plan, does not start at the request's state (the worker clipped it
        into the planner's bounds), leaves the machine's reach where placed, or its waypoints cannot be followed
        (``replans_failed``).  True if joined (``replans_used``)."""
        if self.state != State.DIG or request.dig != self._dig_serial:
            self.counters["replans_stale"] += 1
            return False
        if result is None:
            self.counters["replans_late"] += 1
            return False
        try:
            if not result.ok or result.t is None:
                raise ValueError(result.error or result.plan_status or "no plan")
            if not np.allclose(np.asarray(result.x)[0], request.x0, rtol=0.0, atol=REPLAN_START_TOL):
                raise ValueError("the re-plan does not start at the state it was asked for")
            plan = TipPlan.from_states(result.t, result.x, self.map.bucket, f"replan:{result.job_id}")
            t, positions, velocities = plan.waypoints(self.pile_x0, self.pile_z0)
            if not tip_reachable(self.model, *positions.T).all():
                raise ValueError("the re-plan leaves the machine's reach")
            t = t + request.stream_t
            ahead = t > self.streamer.clock
            self.streamer.follow(t[ahead], positions[ahead], velocities[ahead])
        except ValueError as exc:
            self.counters["replans_failed"] += 1
            log.info("re-plan %r not joined: %s", getattr(result, "job_id", None), exc)
            return False
        self._replans_dug += 1
        self.counters["replans_used"] += 1
        return True

    # ------------------------------------------------------------------ plans from the worker

    def _take_pending(self) -> None:
        """Between digs: use a worker result if one came back, else keep the previous soil estimate and plan."""
        result, self._pending = self._pending, None
        self._take_result(result)
        if self.dig_count > self._digs_before or self.counters["pile_cuts"] > 0:  # this process has cut its map
            self._place()
            self.pile_log.append(self.pile_x0)

    def _place(self) -> None:
        """Place the plan on the map (PileMap.place): ``pile_x0``, ``pile_z0``, and the payload it sweeps there,
        γ·w·A_map (kg).  Once a dig was weighed, the plan is placed to sweep m_target/κ̂ with the fill factor known
        now (eq. 3 of wlctl.control.filling); before, the area it sweeps on the linear pile."""
        area = None
        if self.fill.factors:
            area = self.fill.plan_payload(self.settings.payload_target) / (self.soil.gamma * self.env.w)
        s = self.settings
        self.pile_x0, self.pile_z0 = self.map.place(self.plan, area, lift_max=self.plan_lift_max,
                                                    approach=s.approach_standoff, spill_tilt=s.spill_tilt)
        self.placed_payload = self.soil.gamma * self.env.w * self.map.swept_area(self.plan, self.pile_x0, self.pile_z0)

    def _lift_max(self) -> float:
        """m, how far the plan may be lifted on the map with every pose of it, and the EXIT move's goal after it,
        within the machine's reach (the boom's, the cylinders' strokes, the bucket stops: wlctl.machine.tip_reachable):
        the highest lift of 0, LIFT_STEP_M, …, LIFT_SEARCH_M below the first one that is not reachable; 0 if the plan
        is not reachable at all.  Once per plan, in two vectorised evaluations: every 10th lift, then the lifts between
        the last reachable and the first unreachable of those (the reach is taken to end once, as the boom's does)."""
        s = self.settings
        x_e, z_e, phi_e = self.plan.positions[-1]  # and the EXIT move's goal from the plan's end (_advance)
        x, z, phi = np.vstack([self.plan.positions, (x_e - s.exit_back, z_e + s.exit_lift, max(phi_e, s.exit_tilt))]).T

        def reachable(lifts: np.ndarray) -> int:  # how many of the lifts, from the first, are reachable
            ok = tip_reachable(self.model, x, z + lifts[:, None], phi).all(axis=1)
            return ok.size if ok.all() else int(np.argmin(ok))

        coarse = np.arange(0.0, LIFT_SEARCH_M + 0.5 * LIFT_STEP_M, 10 * LIFT_STEP_M)
        k = reachable(coarse)
        if k in (0, coarse.size):
            return float(coarse[k - 1]) if k else 0.0
        fine = coarse[k - 1] + LIFT_STEP_M * np.arange(1, 10)
        return float(np.concatenate([[coarse[k - 1]], fine])[reachable(fine)])

    def _take_result(self, result) -> None:
        if result is None:
            if self.dig_count > self._digs_before:  # a dig of this process ended without a new plan
                self.counters["digs_without_new_plan"] += 1
            return
        if result.theta is not None:
            self.soil = result.theta
            self.information = (result.identification or {}).get("information")
        else:  # no estimate: the next dig's fit starts from the kept soil without a prior (a bad one is not resent)
            self.information = None
        if result.ok and result.t is not None:
            try:
                self.plan = TipPlan.from_states(result.t, result.x, self.map.bucket, f"worker:{result.job_id}")
                self.plan_lift_max = self._lift_max()
                self.counters["plans_used"] += 1
                return
            except ValueError as exc:
                log.warning("worker plan %r unusable: %s", result.job_id, exc)
        self.counters["plans_kept"] += 1


def prediction_error(record, soil, env) -> dict:
    """nRMSE of the forces ``soil`` predicts for ``record`` (before the dig) against those measured in it:
    RMSE over the channel's peak |measured|, keys ``nrmse_F_T``, ``nrmse_F_N`` (about 1 ms for 1000 samples)."""
    out = {}
    f_t, f_n = predict(record, soil, env.w, env.b)
    for key, pred, meas in (("nrmse_F_T", f_t, record.F_T), ("nrmse_F_N", f_n, record.F_N)):
        peak = float(np.max(np.abs(meas)))
        out[key] = float(np.sqrt(np.mean((pred - meas) ** 2)) / peak) if peak > 0 else None
    return out
