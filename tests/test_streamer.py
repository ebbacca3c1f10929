"""Ruckig streaming of a plan: limits respected, plan tracked, final stop, hold, commands through the kinematics."""

import numpy as np
import pytest

from wlctl import config
from wlctl.machine import kinematics, load_loader
from wlctl.motion.streamer import TipStreamer, joint_rate_command, load_limits
from wlctl.planning import settings as planner_settings
from wlctl.planning.dynamics import tip_velocity
from wlctl.planning.planner import Planner
from wlctl.planning.variables import PlanState

LIMITS = load_limits()
DT = 0.01


@pytest.fixture(scope="module")
def waypoints():
    soil, env = config.load_soil("paper")
    st = planner_settings.load()
    plan = Planner(st, env.w, env.b).plan(soil, env.alpha)
    assert plan.success
    x_dot, z_dot = tip_velocity(list(plan.x.T), st.bucket)
    pos = plan.x[:, [PlanState.X_B, PlanState.Z_B, PlanState.TILT]]
    vel = np.column_stack([x_dot, z_dot, plan.x[:, PlanState.OMEGA_B]])
    return plan.t, pos, vel


def stream(waypoints, cycles):
    t, pos, vel = waypoints
    s = TipStreamer(LIMITS, DT)
    s.start(t[1:], pos[1:], vel[1:], pos[0], vel[0])
    return s, [s.step() for _ in range(cycles)]


def test_setpoints_respect_the_limits_and_track_the_plan(waypoints):
    t, pos, _ = waypoints
    s, sps = stream(waypoints, 560)
    p = np.array([sp.position for sp in sps])
    v = np.array([sp.velocity for sp in sps])
    a = np.array([sp.acceleration for sp in sps])
    tol = 1e-9
    assert np.all(np.abs(v) <= np.array(LIMITS.max_velocity) + tol)
    assert np.all(np.abs(a) <= np.array(LIMITS.max_acceleration) + tol)
    jerk = np.abs(np.diff(a, axis=0)) / DT
    assert np.all(jerk <= np.array(LIMITS.max_jerk) * (1 + 1e-6) + 1e-6)
    times = DT * np.arange(1, len(sps) + 1)
    reference = np.column_stack([np.interp(times, t, pos[:, i]) for i in range(3)])
    on_plan = times <= t[-1]
    error = np.abs(p[on_plan] - reference[on_plan]).max(axis=0)
    assert error[0] < 0.01 and error[1] < 0.01 and error[2] < 0.005  # m, m, rad
    assert sps[-1].done and np.allclose(sps[-1].position, pos[-1], atol=1e-9) and np.allclose(sps[-1].velocity, 0.0)
    assert s.errors == 0


def test_hold_brings_the_tip_to_rest_within_the_limits(waypoints):
    s, sps = stream(waypoints, 60)
    s.hold()
    rest = [s.step() for _ in range(100)]
    a = np.array([sp.acceleration for sp in rest])
    assert np.all(np.abs(a) <= np.array(LIMITS.max_acceleration) + 1e-9)
    assert np.allclose(rest[-1].velocity, 0.0, atol=1e-12)


def test_bad_waypoints_are_rejected():
    s = TipStreamer(LIMITS, DT)
    with pytest.raises(ValueError):
        s.start([0.1, 0.1], np.zeros((2, 3)), np.zeros((2, 3)), (0, 0, 0))
    with pytest.raises(ValueError):
        s.start([0.1, 0.2], np.full((2, 3), np.nan), np.zeros((2, 3)), (0, 0, 0))


def test_waypoint_rates_beyond_the_limits_are_clipped_not_an_error():
    s = TipStreamer(LIMITS, DT)
    fast = 3.0 * np.array(LIMITS.max_velocity)
    s.start([0.5, 1.0], [[0.2, 0.1, 0.3], [0.4, 0.2, 0.5]], [fast, [0, 0, 0]], (0.0, 0.0, 0.2))
    sps = [s.step() for _ in range(200)]
    assert s.errors == 0 and all(sp.ok for sp in sps)
    assert np.all(np.abs([sp.velocity for sp in sps]) <= np.array(LIMITS.max_velocity) + 1e-9)
    assert sps[-1].done and np.allclose(sps[-1].position, (0.4, 0.2, 0.5), atol=1e-9)


def test_a_ruckig_failure_is_counted_and_holds_the_setpoint_at_rest(waypoints):
    s, sps = stream(waypoints, 30)
    s._inp.current_position = [float("nan")] * 3  # Ruckig rejects a non-finite state
    sp = s.step()
    assert not sp.ok and s.errors == 1 and sp.velocity == (0.0, 0.0, 0.0) and sp.acceleration == (0.0, 0.0, 0.0)


def test_commands_reproduce_the_setpoint_rates_through_the_kinematics(waypoints):
    model = load_loader()
    joints = (3.2, -0.5, 0.25)
    _, sps = stream(waypoints, 30)
    sp = sps[-1]
    pose = kinematics.forward(model, *joints)
    command = joint_rate_command(model, joints, sp, sp.position, LIMITS.position_gain)  # no position error
    np.testing.assert_allclose(kinematics.tip_rates(model, joints[1], joints[2], *command), sp.velocity, atol=1e-12)
    corrected = joint_rate_command(model, joints, sp, np.asarray(sp.position) - [0.01, 0.0, 0.0], LIMITS.position_gain)
    rates = kinematics.tip_rates(model, joints[1], joints[2], *corrected)
    assert rates[0] == pytest.approx(sp.velocity[0] + LIMITS.position_gain[0] * 0.01)
    assert np.isfinite(pose).all()
