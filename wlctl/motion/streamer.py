"""Stream a planned tip trajectory as jerk-limited setpoints at the loop rate (Ruckig).

The plan gives tip waypoints (x_b, z_b, Φ) and their rates every ΔT (10 Hz).  Each control
period the streamer re-targets Ruckig online at the first waypoint at least ``lookahead`` ahead —
its position, its velocity and, as ``minimum_duration``, the time left until it is due — so the setpoint stays on the
plan's schedule while velocity, acceleration and jerk of every axis stay within the configured
limits.  The setpoint rates then become travel, boom and bucket rate commands through the
machine's inverse velocity kinematics (``wlctl.machine.kinematics.joint_rates``), with tip-position
feedback and a feedforward that inverts the controller's estimate of each joint rate's first-order lag
(:func:`joint_rate_command`, eq. 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ruckig import InputParameter, OutputParameter, Result, Ruckig, RuckigError, Synchronization

from .. import config

AXES = ("x_b", "z_b", "tilt")


@dataclass(frozen=True)
class MotionLimits:
    """Per-axis Ruckig limits for (x_b, z_b, Φ): m/s | rad/s, m/s² | rad/s², m/s³ | rad/s³."""

    max_velocity: tuple[float, float, float]
    max_acceleration: tuple[float, float, float]
    max_jerk: tuple[float, float, float]
    lookahead: float  # s
    position_gain: tuple[float, float, float]  # 1/s
    rate_lag: tuple[float, float, float] = (0.0, 0.0, 0.0)  # s, travel, boom, bucket: the lags the feedforward inverts
    rate_lag_memory: float = 0.0  # s, memory of their identification (wlctl.motion.lag); 0: rate_lag stands

    def __post_init__(self) -> None:
        if not (np.isfinite(self.lookahead) and self.lookahead >= 0):
            raise ValueError(f"lookahead must be >= 0 s, got {self.lookahead}")
        if len(self.position_gain) != 3 or not all(np.isfinite(v) and v >= 0 for v in self.position_gain):
            raise ValueError(f"position_gain must be three numbers >= 0, got {self.position_gain}")
        if len(self.rate_lag) != 3 or not all(np.isfinite(v) and v >= 0 for v in self.rate_lag):
            raise ValueError(f"rate_lag must be three numbers >= 0 s (travel, boom, bucket), got {self.rate_lag}")
        if not (np.isfinite(self.rate_lag_memory) and self.rate_lag_memory >= 0):
            raise ValueError(f"rate_lag_memory must be >= 0 s, got {self.rate_lag_memory}")
        for name in ("max_velocity", "max_acceleration", "max_jerk"):
            values = getattr(self, name)
            if len(values) != 3 or not all(np.isfinite(v) and v > 0 for v in values):
                raise ValueError(f"{name} must be three positive numbers (x_b, z_b, tilt), got {values}")


def load_limits(path=None) -> MotionLimits:
    """MotionLimits from the ``[motion]`` table of ``configs/controller.toml`` (or ``path``)."""
    path = path or config.config_dir() / "controller.toml"
    triple = config.numbers(3, "[x_b, z_b, tilt]")
    m = config.read_table(config.load_toml(path), path, "motion", {
        "max_velocity": triple, "max_acceleration": triple, "max_jerk": triple, "lookahead_s": config.NUMBER,
        "position_gain_per_s": triple, "rate_lag_s": config.numbers(3, "[travel, boom, bucket]"),
        "rate_lag_memory_s": config.NUMBER})
    with config.checked(path, "motion"):
        return MotionLimits(m["max_velocity"], m["max_acceleration"], m["max_jerk"], lookahead=m["lookahead_s"],
                            position_gain=m["position_gain_per_s"], rate_lag=m["rate_lag_s"],
                            rate_lag_memory=m["rate_lag_memory_s"])


@dataclass(frozen=True)
class Setpoint:
    position: tuple[float, float, float]  # x_b (m), z_b (m), Φ (rad)
    velocity: tuple[float, float, float]  # m/s, m/s, rad/s
    acceleration: tuple[float, float, float]
    done: bool  # the last waypoint has been reached
    ok: bool = True  # False: Ruckig could not compute this period (the setpoint holds, at rest); counted in ``errors``


def _waypoints(t, positions, velocities) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t [K], positions [K, 3], velocities [K, 3]) as float arrays; ValueError unless the times strictly increase and
    everything is finite."""
    t, positions, velocities = (np.asarray(a, dtype=float) for a in (t, positions, velocities))
    if positions.shape != (len(t), 3) or velocities.shape != (len(t), 3) or np.any(np.diff(t) <= 0):
        raise ValueError("waypoints need strictly increasing times and [K, 3] positions and velocities")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(positions)) and np.all(np.isfinite(velocities))):
        raise ValueError("waypoints must be finite")
    return t, positions, velocities


class TipStreamer:
    """Ruckig-smoothed tracking of one waypoint sequence; ``step()`` once per control period ``dt``."""

    def __init__(self, limits: MotionLimits, dt: float):
        self.dt = float(dt)
        self.lookahead = limits.lookahead
        self._otg = Ruckig(3, self.dt)
        self._inp = InputParameter(3)
        self._out = OutputParameter(3)
        self._inp.max_velocity = list(limits.max_velocity)
        self._inp.max_acceleration = list(limits.max_acceleration)
        self._inp.max_jerk = list(limits.max_jerk)
        self._t = np.zeros(0)
        self._positions = self._velocities = np.zeros((0, 3))
        self._clock = 0.0
        self._vmax = np.asarray(limits.max_velocity)
        self.errors = 0  # Ruckig failures (invalid input or no solution): the setpoint then holds, at rest
        self.retimed = 0  # cycles Ruckig could not time-synchronise, its axes then unsynchronised (step)

    def start(self, t, positions, velocities, current_position, current_velocity=(0.0, 0.0, 0.0)) -> None:
        """Follow waypoints ``positions`` [K, 3] with ``velocities`` [K, 3] due at times ``t`` [K] (s, from now)."""
        self._t, self._positions, self._velocities = _waypoints(t, positions, velocities)
        self._clock = 0.0
        self._inp.current_position = [float(v) for v in current_position]
        self._inp.current_velocity = [float(v) for v in current_velocity]
        self._inp.current_acceleration = [0.0, 0.0, 0.0]

    @property
    def clock(self) -> float:
        """s since :meth:`start`: the time the waypoints' ``t`` count in."""
        return self._clock

    @property
    def end(self) -> float:
        """s on :attr:`clock`'s time: when the last waypoint is due (inf while holding)."""
        return float(self._t[-1])

    def follow(self, t, positions, velocities) -> None:
        """From now on follow these waypoints instead (due at ``t`` on :attr:`clock`'s time, every one still ahead),
        from the setpoint as it is: Ruckig's state (position, velocity, acceleration) carries on, so the new path is
        joined without a jump, within the same limits (a re-plan inside the dig).  ValueError as :meth:`start`, and
        for a waypoint not after :attr:`clock`; the current waypoints then stay."""
        t, positions, velocities = _waypoints(t, positions, velocities)
        if len(t) == 0 or t[0] <= self._clock:
            raise ValueError(f"waypoints must all lie after the stream's clock {self._clock:.3f} s")
        self._t, self._positions, self._velocities = t, positions, velocities

    def hold(self) -> None:
        """Stop following: target the current position at rest (a jerk-limited stop)."""
        self._t = np.array([np.inf])
        self._positions = np.array([self._inp.current_position])
        self._velocities = np.zeros((1, 3))

    def _update(self) -> Result:
        try:
            return self._otg.update(self._inp, self._out)
        except RuckigError:  # input validation (a non-finite or out-of-limit target), or no profile found
            return Result.ErrorInvalidInput

    def step(self) -> Setpoint:
        """Advance one period and return the new setpoint."""
        inp = self._inp
        k = int(np.searchsorted(self._t, self._clock + self.lookahead - 0.5 * self.dt))
        last = k >= len(self._t)
        k = min(k, len(self._t) - 1)
        inp.target_position = [float(v) for v in self._positions[k]]
        # A waypoint rate beyond the limits cannot be followed: Ruckig would reject it, so it is clipped.
        inp.target_velocity = [0.0, 0.0, 0.0] if last else \
            [float(v) for v in np.clip(self._velocities[k], -self._vmax, self._vmax)]
        inp.target_acceleration = [0.0, 0.0, 0.0]
        remaining = self._t[k] - self._clock
        inp.minimum_duration = float(remaining) if (not last and np.isfinite(remaining)) else None
        result = self._update()
        if result not in (Result.Working, Result.Finished):
            # Ruckig 0.19 can fail to time-synchronise an axis ("error in step 2 in dof ... for t sync") at the edge
            # of feasibility: seen in closed-loop digs, once synchronising to a waypoint due in 0.2 s whose fastest
            # profile took 0.1995 s, once to the slowest axis's own 0.275 s.  This cycle every axis then heads for
            # the waypoint as fast as its limits allow, unsynchronised (the next cycle re-targets as before).
            self.retimed += 1
            inp.minimum_duration, inp.synchronization = None, Synchronization.No
            result = self._update()
            inp.synchronization = Synchronization.Time
        if result not in (Result.Working, Result.Finished):
            self.errors += 1
            inp.current_velocity = [0.0, 0.0, 0.0]
            inp.current_acceleration = [0.0, 0.0, 0.0]
            return Setpoint(tuple(inp.current_position), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), last, ok=False)
        self._out.pass_to_input(inp)
        self._clock += self.dt
        return Setpoint(tuple(inp.current_position), tuple(inp.current_velocity), tuple(inp.current_acceleration),
                        bool(last and result == Result.Finished))


def joint_rate_command(model, joints, setpoint: Setpoint, pose, limits: MotionLimits) -> tuple[float, float, float]:
    """(travel speed m/s, boom rate rad/s, bucket rate rad/s) that move the tip along ``setpoint``.

    With J the machine's velocity Jacobian at ``joints`` (s, θ1, θ2), K = ``limits.position_gain`` (1/s) and
    T = diag(``limits.rate_lag``) (s)::

        u = J⁻¹ (v_sp + K (p_sp − p̂)) + T J⁻¹ a_sp                                       (1)

    v_sp, a_sp the setpoint's tip rates and accelerations, p_sp − p̂ the tip-position error against the estimated
    ``pose``.  The last term inverts a first-order lag q̇ = (u − q̇)/τ on each joint rate: through that lag, u = q̇_sp +
    τ q̈_sp gives q̇ = q̇_sp exactly once started on it (with q̈_sp = J⁻¹ a_sp, J's own rate of change neglected).
    The machine's rate lags are not known to the controller (the simulator's differ from the config's); the
    feedback term takes up the rest.
    """
    from ..machine import kinematics

    rates = np.asarray(setpoint.velocity) + np.asarray(limits.position_gain) * (
        np.asarray(setpoint.position) - np.asarray(pose))
    feedback = np.array(kinematics.joint_rates(model, joints[1], joints[2], *rates))
    lead = np.asarray(limits.rate_lag) * np.array(kinematics.joint_rates(model, joints[1], joints[2],
                                                                         *setpoint.acceleration))
    return tuple(float(v) for v in feedback + lead)
