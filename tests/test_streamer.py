"""Ruckig streaming of a plan: limits respected, plan tracked, final stop, hold, commands through the kinematics, the
feedforward through first-order lags."""

import dataclasses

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


def test_new_waypoints_are_joined_from_the_setpoint_as_it_is_without_a_jump(waypoints):
    """Mid-stream ``follow``: the plan's rest, lifted 2 cm and 0.05 rad, from 1.5 s on.  Position and velocity go on
    continuously (each cycle's change within what the velocity and acceleration limits allow in one period, the
    jerk within its limit), and the stream ends on the new path's last waypoint."""
    t, pos, vel = waypoints
    s, before = stream(waypoints, 150)
    k = int(np.searchsorted(t, s.clock, side="right"))
    lifted = pos[k:] + np.array([0.0, 0.02, 0.05])
    s.follow(t[k:], lifted, vel[k:])
    after = [s.step() for _ in range(500)]
    sps = before + after
    p, v, a = (np.array([getattr(sp, name) for sp in sps]) for name in ("position", "velocity", "acceleration"))
    tol = 1e-9
    assert np.all(np.abs(np.diff(p, axis=0)) <= np.array(LIMITS.max_velocity) * DT + tol)
    assert np.all(np.abs(np.diff(v, axis=0)) <= np.array(LIMITS.max_acceleration) * DT + tol)
    assert np.all(np.abs(np.diff(a, axis=0)) / DT <= np.array(LIMITS.max_jerk) * (1 + 1e-6) + 1e-6)
    assert after[-1].done and np.allclose(after[-1].position, lifted[-1], atol=1e-9)
    assert s.errors == 0


def test_waypoints_not_ahead_of_the_stream_are_refused_and_the_old_ones_stay(waypoints):
    t, pos, vel = waypoints
    s, _ = stream(waypoints, 150)
    with pytest.raises(ValueError, match="after the stream's clock"):
        s.follow(t, pos, vel)  # starts at t = 0, behind the clock (1.5 s)
    with pytest.raises(ValueError, match="finite"):
        s.follow(t[20:] + 1.0, np.full_like(pos[20:], np.nan), vel[20:])
    rest = [s.step() for _ in range(500)]
    assert rest[-1].done and np.allclose(rest[-1].position, pos[-1], atol=1e-9)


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
    no_lead = dataclasses.replace(LIMITS, rate_lag=(0.0, 0.0, 0.0))
    command = joint_rate_command(model, joints, sp, sp.position, no_lead)  # no position error
    np.testing.assert_allclose(kinematics.tip_rates(model, joints[1], joints[2], *command), sp.velocity, atol=1e-12)
    corrected = joint_rate_command(model, joints, sp, np.asarray(sp.position) - [0.01, 0.0, 0.0], no_lead)
    rates = kinematics.tip_rates(model, joints[1], joints[2], *corrected)
    assert rates[0] == pytest.approx(sp.velocity[0] + LIMITS.position_gain[0] * 0.01)
    assert np.isfinite(pose).all()


def test_through_first_order_lags_the_feedforward_gives_the_setpoint_joint_rates(waypoints):
    """Eq. (1)'s last term, by hand: a joint rate behind a first-order lag q̇' = (u − q̇)/τ follows q̇_sp exactly if u =
    q̇_sp + τ q̈_sp.  Here each joint rate goes through that lag (exact discretisation over the 10 ms hold, τ the
    config's rate_lag_s), the tip on the setpoint (no feedback): along the paper soil's plan the joint rates stay
    within a small fraction of the lag's error without the feedforward (what is left: the hold, and J's rate of
    change that eq. (1) neglects)."""
    model = load_loader()
    _, sps = stream(waypoints, 300)
    tau = np.array(LIMITS.rate_lag)
    assert np.all(tau > 0)  # the shipped config has the feedforward on
    x0 = -2.0  # the machine stands back from the pile: every setpoint pose within its reach
    desired = []
    for sp in sps:
        _, t1, t2 = kinematics.inverse(model, sp.position[0] + x0, sp.position[1], sp.position[2])
        desired.append(kinematics.joint_rates(model, t1, t2, *sp.velocity))
    desired = np.array(desired)

    def lagged(limits) -> np.ndarray:  # the joint rates through the lags, started on the first setpoint's
        q, out = desired[0].copy(), []
        for sp in sps:
            _, t1, t2 = kinematics.inverse(model, sp.position[0] + x0, sp.position[1], sp.position[2])
            u = np.array(joint_rate_command(model, (0.0, t1, t2), sp, sp.position, limits))
            q = q + (1.0 - np.exp(-DT / tau)) * (u - q)
            out.append(q.copy())
        return np.array(out)

    def error(q) -> np.ndarray:  # RMS error per joint against the setpoint's joint rates one hold later
        return np.sqrt(np.mean((q[:-1] - desired[1:]) ** 2, axis=0))

    with_lead, without = error(lagged(LIMITS)), error(lagged(dataclasses.replace(LIMITS, rate_lag=(0.0, 0.0, 0.0))))
    assert np.all(without > 0)
    assert np.all(with_lead < 0.2 * without), (with_lead, without)


HEX_INPUTS = {  # (position, velocity, acceleration, target, target velocity, time left): exact doubles
    "due in 0.2 s, fastest 0.1995 s": (
        ["0x1.200e6bf839225p-1", "0x1.07c64e8c50789p-2", "0x1.fabe3b6fc5955p-3"],
        ["0x1.7980714c29a0dp-2", "0x1.c859e4d4bc032p-3", "0x1.9e62af91493a5p-3"],
        ["0x0.0p+0", "-0x1.24fb5f5299e49p+0", "-0x1.e15d447819d1ep+0"],
        ["0x1.3f2eb9ece36ccp-1", "0x1.1c5a86aa638abp-2", "0x1.03233340ad251p-2"],
        ["0x1.c0a3634cc0e47p-3", "0x1.38a7dac3cd59cp-7", "-0x1.5d8ba374e582fp-4"], "0x1.9999999999988p-3"),
    "due in less than the slowest axis's 0.275 s": (
        ["0x1.1b1a9620d8fd8p-1", "0x1.cbf8862071b98p-3", "0x1.c4f55135ed749p-3"],
        ["0x1.aa6e31172659fp-2", "0x1.70f7554b268aap-2", "0x1.de240dd2ce820p-2"],
        ["0x1.cd3d6bb933d7dp-1", "-0x1.999999999999cp-3", "-0x1.99b786ecfb3fep+0"],
        ["0x1.507d048e8703cp-1", "0x1.32eaa3a726df5p-2", "0x1.29c05b0c6026cp-2"],
        ["0x1.11b7e87607feep-2", "0x1.0b57a10c4a6b6p-3", "0x1.731f99abc4b81p-4"], "0x1.999999999999ap-3"),
}


@pytest.mark.parametrize("case", HEX_INPUTS)
def test_a_cycle_ruckig_cannot_time_synchronise_heads_for_the_waypoint_unsynchronised(case):
    """Inputs recorded in closed-loop digs (dirt, seeds 4 and 1): Ruckig 0.19 raises "error in step 2 in dof: 2 for t
    sync" on them.  The streamer then moves every axis towards the waypoint as fast as its limits allow for that
    cycle (counted), instead of failing the dig, and the next cycle is computed as before."""
    position, velocity, acceleration, target, target_velocity = ([float.fromhex(v) for v in values]
                                                                 for values in HEX_INPUTS[case][:5])
    due = float.fromhex(HEX_INPUTS[case][5])  # s: the first waypoint is the one within the 0.2 s lookahead
    s = TipStreamer(LIMITS, DT)
    s.start([due, due + 0.1], [target, target], [target_velocity, [0.0] * 3], position, velocity)
    s._inp.current_acceleration = acceleration  # mid-dig: start() begins at rest in acceleration
    sp = s.step()
    assert sp.ok and s.errors == 0 and s.retimed == 1
    assert np.all(np.abs(sp.velocity) <= np.array(LIMITS.max_velocity))
    assert np.all(np.abs(sp.acceleration) <= np.array(LIMITS.max_acceleration) + 1e-9)
    assert np.array(sp.position) == pytest.approx(np.array(position) + DT * np.array(velocity), abs=1e-3)
    assert s.step().ok and s.retimed == 1  # the next cycle is synchronised again
