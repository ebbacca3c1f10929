"""The control process's states, fault codes, settings and the small hot-path helpers of one cycle.

* :class:`State` is the ``State`` value table of ``ControllerStatus`` (drivers/wlctl.dbc):
  IDLE → APPROACH → DIG → EXIT → CARRY → DUMP → IDLE, and FAULT from anywhere.
* :class:`Fault` is the ``FaultCode`` of ``ControllerStatus`` (0 = none).
* :class:`LoopSettings` holds the loop's constants (period, input timeout, command limits and ramp,
  the waypoints of the approach, exit, carry and dump moves).  Defaults are in code; a
  ``[loop]`` table in ``configs/controller.toml`` (keys with units) overrides them.
* :class:`CommandRamp` limits the rate of change of every command (the FAULT ramp to zero uses it).
* :class:`RearmHandshake` sends Mode Rearm until the machine reports its command latch clear.
* :class:`DigSampler` collects one dig's samples (t, d, L_t, ρ, α, W_load, F_T, F_N) into a
  preallocated buffer and hands them out as a :class:`~wlctl.soil.record.DigRecord`.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, fields, replace

import numpy as np

from .. import config
from ..canbus.messages import JOINTS, PRESSURES
from ..planning.profile import SLOPE_MAX, SLOPE_SPAN
from ..soil.record import COLUMNS, MIN_ROWS, DigRecord


class State(enum.IntEnum):
    IDLE = 0
    APPROACH = 1
    DIG = 2
    EXIT = 3
    CARRY = 4
    DUMP = 5
    FAULT = 6


class Fault(enum.IntEnum):
    NONE = 0
    PRESSURES_MISSING = 1  # no HydraulicPressures for input_timeout_cycles periods
    JOINTS_MISSING = 2  # no JointAngles for input_timeout_cycles periods
    BOTH_MISSING = 3  # neither
    ESTIMATOR = 4  # the estimate could not be computed (statics/kinematics raised)
    MOTION = 5  # a move did not finish within its time limit, or the machine did not follow (tracking_limit)
    COMMAND_NOT_SENT = 6  # ControlCommand could not be sent for input_timeout_cycles periods
    BUS_INTEGRITY = 7  # a second sender of an input message (its alive counters interleaved: wlctl.canbus.codec)
    MACHINE_LATCHED = 8  # the machine reports its command latch set (MachineMotion Latched): it did not arm within
    #                      rearm_timeout_cycles of Rearm, or it stopped (its own safety rule) while the controller drove


#: Signals of the two safety-relevant input messages: (message name, fault code when it alone is missing).
WATCHED_INPUTS: tuple[tuple[str, Fault], ...] = ((PRESSURES, Fault.PRESSURES_MISSING), (JOINTS, Fault.JOINTS_MISSING))

#: Keys of the optional ``[loop]`` table of controller.toml → LoopSettings field.
_TOML_KEYS = {
    "period_s": "period", "status_period_s": "status_period", "input_timeout_cycles": "input_timeout_cycles",
    "startup_timeout_cycles": "startup_timeout_cycles", "switch_interval_s": "switch_interval",
    "rearm_cycles": "rearm_cycles", "rearm_timeout_cycles": "rearm_timeout_cycles", "command_limit": "command_limit",
    "command_ramp_per_s": "command_ramp",
    "approach_tolerance": "approach_tolerance", "tracking_limit": "tracking_limit",
    "approach_standoff_m": "approach_standoff", "spill_tilt_rad": "spill_tilt",
    "slope_span_m": "slope_span", "slope_max_rad": "slope_max", "settle_time_s": "settle_time", "move_timeout_s": "move_timeout",
    "exit_lift_m": "exit_lift", "exit_back_m": "exit_back", "exit_tilt_rad": "exit_tilt", "carry_pose": "carry_pose",
    "dump_pose": "dump_pose",
    "dump_hold_s": "dump_hold", "max_dig_samples": "max_dig_samples", "plan_wait_s": "plan_wait",
    "weigh_cycles": "weigh_cycles", "payload_target_kg": "payload_target", "fill_memory_digs": "fill_memory",
    "record_min_sin_hea": "record_min_conditioning", "replan_period_s": "replan_period",
    "replan_delay_s": "replan_delay", "replan_min_horizon_s": "replan_min_horizon",
}


@dataclass(frozen=True)
class LoopSettings:
    """Constants of the control loop (SI units; triples are (travel m/s, boom rad/s, bucket rad/s) or a tip pose)."""

    period: float = 0.01  # s
    status_period: float = 0.1  # s, ControllerStatus
    input_timeout_cycles: int = 3  # periods without HydraulicPressures or JointAngles → FAULT
    startup_timeout_cycles: int = 100  # periods from the start without a first one of them → FAULT (1 s at 100 Hz)
    switch_interval: float = 0.0005  # s, sys.setswitchinterval while ControlLoop.run runs (GIL hand-over latency)
    rearm_cycles: int = 3  # cycles of Mode = Rearm at least (start-up and operator re-arm); then Rearm goes on until the
    #                        machine reports Armed (MachineMotion Latched = 0), and Auto follows
    rearm_timeout_cycles: int = 100  # the machine's reports of Latched after the first Rearm (one a cycle) without one
    #                                   of Armed → FAULT MACHINE_LATCHED (RearmHandshake)
    command_limit: tuple[float, float, float] = (1.0, 0.4, 1.2)  # |TravelSpeedCmd| m/s, |BoomRateCmd|, |BucketRateCmd| rad/s
    command_ramp: tuple[float, float, float] = (3.0, 3.0, 8.0)  # max |d cmd/dt|: m/s², rad/s², rad/s²
    approach_tolerance: tuple[float, float, float] = (0.03, 0.03, 0.05)  # m, m, rad: start of the dig reached
    tracking_limit: tuple[float, float, float] = (0.2, 0.2, 0.3)  # m, m, rad: |pose − setpoint| beyond → FAULT MOTION
    approach_standoff: float = 0.3  # m, the approach's last leg: horizontal, from this far short of the dig start
    spill_tilt: float = 0.3  # rad, a bucket lifted out of the soil below this tilt loses its load: no plan is placed
    #                          to leave the soil so before its end (PileMap.place, "No lift-off before the curl")
    slope_span: float = SLOPE_SPAN  # m, secant of the pile map's local slope α at the tip (the planner's profile's)
    slope_max: float = SLOPE_MAX  # rad, α of a dig record is clipped to [0, slope_max] (FEE: α < π/2; cut walls are steep)
    settle_time: float = 1.5  # s after a move's setpoint arrived: then within approach_tolerance, or go on if within
    #                           tracking_limit, else FAULT MOTION (the machine did not follow)
    move_timeout: float = 15.0  # s, any one move (approach, exit, carry, dump): longer → FAULT MOTION
    exit_lift: float = 0.35  # m, EXIT: lift the tip this far above the dig's end point
    exit_back: float = 0.1  # m, EXIT: and back it this far out of the pile (the machine's forward drift while it lifts
    #                          out of a tall face cut 20-80 kg more without it: docs/control.md, "Payload feedback")
    exit_tilt: float = 0.6  # rad, EXIT: curl to at least this tilt
    carry_pose: tuple[float, float, float] = (-0.9, 0.9, 0.6)  # x_b, z_b (m), Φ (rad): backed out, bucket rolled back
    dump_pose: tuple[float, float, float] = (-0.9, 1.2, -0.6)  # Φ below the sim's −0.40 rad dump tilt
    dump_hold: float = 0.5  # s at the dump pose
    max_dig_samples: int = 3000  # rows of the preallocated dig record buffer (30 s at 100 Hz)
    record_min_conditioning: float = 0.05  # |sin∠HEA| below which a cycle's tip forces are not recorded: with E, H
    #                                         and A near collinear the force along that line is unobservable from the
    #                                         cylinders (an error of 1/|sin| times the statics' residual moment:
    #                                         docs/control.md, "The dig record")
    plan_wait: float = 60.0  # s in IDLE waiting for the worker's result of the previous dig (its soil estimate and
    #                          plan) before the next dig starts without it (the worker's kill_after_s: 60 s)
    weigh_cycles: int = 20  # the bucket is weighed over the last this many cycles of CARRY (wlctl.control.weighing)
    payload_target: float = 150.0  # kg, m_target: what every dig should lift (the planner's m_min is set from it)
    fill_memory: int = 3  # digs whose fill factors the next plan's payload is corrected by (wlctl.control.filling;
    #                       0: no payload feedback, every plan is made for payload_target)
    replan_period: float = 0.0  # s between re-plans inside the dig (docs/control.md, "Re-planning inside the dig");
    #                             0: none, the dig follows the plan it started with
    replan_delay: float = 0.2  # s: a re-plan asked for at t is joined into the stream at t + replan_delay, if the
    #                            worker's plan is back by then (else it is dropped, counted late)
    replan_min_horizon: float = 1.0  # s: no re-plan is asked for with less of the dig left

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period) and self.period > 0):
            raise ValueError(f"period must be > 0 s, got {self.period}")
        if not self.status_period >= self.period:
            raise ValueError("status_period must be >= period")
        if min(self.input_timeout_cycles, self.rearm_cycles, self.weigh_cycles) < 1 or self.max_dig_samples < 10:
            raise ValueError("input_timeout_cycles, rearm_cycles, weigh_cycles must be >= 1 and max_dig_samples >= 10")
        if self.rearm_timeout_cycles < self.rearm_cycles:
            raise ValueError(f"rearm_timeout_cycles ({self.rearm_timeout_cycles}) must be >= rearm_cycles "
                             f"({self.rearm_cycles})")
        if not (0 < self.switch_interval <= self.period):
            raise ValueError(f"switch_interval must lie in (0, period] s, got {self.switch_interval}")
        if self.startup_timeout_cycles < self.input_timeout_cycles:
            raise ValueError("startup_timeout_cycles must be >= input_timeout_cycles")
        for name in ("command_limit", "command_ramp", "approach_tolerance", "tracking_limit", "carry_pose", "dump_pose"):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                raise ValueError(f"{name} must be three finite numbers, got {v}")
        if not all(x > 0 for x in (*self.command_limit, *self.command_ramp, *self.approach_tolerance)):
            raise ValueError("command_limit, command_ramp and approach_tolerance must be > 0")
        if not all(t >= a for t, a in zip(self.tracking_limit, self.approach_tolerance)):
            raise ValueError("tracking_limit must be >= approach_tolerance in every axis")
        if not (math.isfinite(self.approach_standoff) and self.approach_standoff >= 0):
            raise ValueError(f"approach_standoff must be finite and >= 0 m, got {self.approach_standoff}")
        if not math.isfinite(self.spill_tilt):
            raise ValueError(f"spill_tilt must be finite (rad), got {self.spill_tilt}")
        if not (math.isfinite(self.exit_back) and self.exit_back >= 0):
            raise ValueError(f"exit_back must be finite and >= 0 m, got {self.exit_back}")
        if not (math.isfinite(self.payload_target) and self.payload_target > 0) or self.fill_memory < 0:
            raise ValueError(f"need payload_target > 0 kg and fill_memory >= 0 digs, got {self.payload_target}, "
                             f"{self.fill_memory}")
        if not (math.isfinite(self.plan_wait) and self.plan_wait >= 0):
            raise ValueError(f"plan_wait must be finite and >= 0 s, got {self.plan_wait}")
        if not (0.0 <= self.record_min_conditioning < 1.0):
            raise ValueError(f"record_min_conditioning must lie in [0, 1), got {self.record_min_conditioning}")
        if not (math.isfinite(self.replan_period) and self.replan_period >= 0):
            raise ValueError(f"replan_period must be finite and >= 0 s (0: no re-planning), got {self.replan_period}")
        if self.replan_period > 0 and not (self.period <= self.replan_delay <= self.replan_period
                                           and math.isfinite(self.replan_min_horizon)
                                           and self.replan_min_horizon >= self.replan_delay):
            raise ValueError(f"with re-planning on, need period <= replan_delay <= replan_period and a finite "
                             f"replan_min_horizon >= replan_delay (a re-plan must be due before its dig ends), got "
                             f"{self.replan_delay}, {self.replan_period}, {self.replan_min_horizon} s")
        if not (self.slope_span > 0 and 0 < self.slope_max < math.pi / 2):
            raise ValueError(f"need slope_span > 0 m and 0 < slope_max < pi/2 rad, got {self.slope_span}, {self.slope_max}")

    @property
    def status_every(self) -> int:
        """ControllerStatus is sent every this many cycles."""
        return max(1, round(self.status_period / self.period))

    @property
    def ramp_time(self) -> float:
        """s: the longest time the ramp needs to bring any command from its limit to zero."""
        return max(lim / r for lim, r in zip(self.command_limit, self.command_ramp))


def load_loop_settings(path=None) -> LoopSettings:
    """LoopSettings from the optional ``[loop]`` table of ``configs/controller.toml`` (defaults otherwise)."""
    path = path or config.config_dir() / "controller.toml"
    schema = {key: config.Key.like(getattr(LoopSettings, name), required=False) for key, name in _TOML_KEYS.items()}
    values = config.read_table(config.load_toml(path), path, "loop", schema, required=False)
    with config.checked(path, "loop"):
        return replace(LoopSettings(), **{_TOML_KEYS[key]: value for key, value in values.items()})


assert set(_TOML_KEYS.values()) == {f.name for f in fields(LoopSettings)}


class CommandRamp:
    """Clip every command to ±limit and its change per period to ±ramp·period (no allocation per call)."""

    def __init__(self, limit, ramp, period: float):
        self.limit = tuple(float(v) for v in limit)
        self.step_max = tuple(float(r) * float(period) for r in ramp)
        self.value = [0.0, 0.0, 0.0]

    def reset(self) -> None:
        self.value = [0.0, 0.0, 0.0]

    def __call__(self, target) -> tuple[float, float, float]:
        v = self.value
        for i in range(3):
            lim = self.limit[i]
            want = min(max(float(target[i]), -lim), lim)
            if not math.isfinite(want):
                want = 0.0
            step = self.step_max[i]
            v[i] = min(max(want, v[i] - step), v[i] + step)
        return v[0], v[1], v[2]

    @property
    def at_zero(self) -> bool:
        return self.value == [0.0, 0.0, 0.0]


class RearmHandshake:
    """The re-arm of the machine's ECU (drivers/README.md "Rearm at the machine"): the controller sends Mode Rearm
    for at least ``least`` cycles and until the machine reports its latch clear (MachineMotion ``Latched`` = 0), so a
    Rearm frame the machine did not take (dropped stale by a stalled bus, or before the operator's confirmation) is
    sent again; ``timeout`` reports of Latched and the re-arm is unanswered (FAULT MACHINE_LATCHED).  Only reports
    stamped after the deadline of the cycle that sent the first Rearm count, either way: a report queued before it is
    no answer (a controller starting up in the HIL guest read the machine's frames up to 2.1 s late for its first 2 s,
    hil3, stop 31: counted, its re-arm went unanswered while the machine had taken it).  :meth:`update` once a cycle,
    with that cycle's report, before the cycle's command."""

    def __init__(self, least: int, timeout: int):
        self.least, self.timeout = int(least), int(timeout)
        self.active = False
        self.sent = 0  # Rearm commands of this handshake so far
        self.latched_reports = 0  # reports of Latched since the first Rearm
        self.since: float | None = None  # s (the frames' time base): the deadline of the cycle of the first Rearm

    def start(self) -> None:
        self.active, self.sent, self.latched_reports, self.since = True, 0, 0, None

    def cancel(self) -> None:
        """A FAULT ends the handshake: the loop sends Off, not Rearm."""
        self.active = False

    def update(self, latched: bool | None, stamp: float | None, due: float) -> bool:
        """Account for this cycle, due at ``due`` (s, the frames' time base): ``latched`` is the machine's report read
        in it, stamped ``stamp`` (None, None: no MachineMotion).  The handshake ends when the machine reports Armed
        after ``least`` Rearm commands, and True is returned when it reported Latched ``timeout`` times (it ends then
        too).  While :attr:`active`, this cycle's command is Rearm."""
        if not self.active:
            return False
        if self.since is None:
            self.since = due
        answer = latched if stamp is not None and stamp > self.since else None
        if self.sent >= self.least and answer is False:
            self.active = False
            return False
        self.latched_reports += answer is True
        if self.latched_reports >= self.timeout:
            self.active = False
            return True
        self.sent += 1
        return False


class DigSampler:
    """One dig's samples in a preallocated [max_rows, 8] buffer, the columns of a dig record
    (:data:`wlctl.soil.record.COLUMNS`: t s, d m, L_t m, ρ rad, α rad, W_load N, F_T N, F_N N)."""

    def __init__(self, max_rows: int):
        self.buffer = np.zeros((int(max_rows), len(COLUMNS)))
        self.rows = 0
        self.dropped = 0  # samples beyond the buffer

    def reset(self) -> None:
        self.rows = 0
        self.dropped = 0

    def add(self, t, d, L_t, rho, alpha, W_load, F_T, F_N) -> None:
        if self.rows >= len(self.buffer):
            self.dropped += 1
            return
        row = self.buffer[self.rows]
        row[0], row[1], row[2], row[3], row[4], row[5], row[6], row[7] = t, d, L_t, rho, alpha, W_load, F_T, F_N
        self.rows += 1

    def record(self) -> DigRecord | None:
        """The samples so far as a DigRecord (a copy; t relative to the first sample), or None if fewer than 10."""
        if self.rows < MIN_ROWS:
            return None
        data = self.buffer[: self.rows].copy()
        data[:, 0] -= data[0, 0]
        return DigRecord(**{name: data[:, i] for i, name in enumerate(COLUMNS)})
