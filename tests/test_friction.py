"""The cylinders' friction (wlctl.machine.friction): the extension rates by virtual work against central differences of
the cylinder lengths, eq. (1) recovered from samples of a known law, the fits that must not be used, the estimator's
compensation against the simulator's hydraulics, and the closed loop's tip force in free motion."""

import math

import numpy as np
import pytest

from rigs import Rig
from wlctl.canbus.messages import MachineInputs
from wlctl.control.states import State
from wlctl.machine import kinematics, load_loader, statics
from wlctl.machine.estimator import InputEstimator
from wlctl.machine.filters import load_settings
from wlctl.machine.friction import (MIN_SAMPLES, CylinderFriction, FrictionEstimator, FrictionIdentification,
                                    cylinder_rates, load_identification)
from wlctl.sim.sensors import FrictionSettings, hydraulics

MODEL = load_loader()
DT = 0.01
V_S = 0.01  # m/s, the estimator's smoothing speed in these tests
LAW = (300.0, 2000.0, 1.0e4)  # offset N, Coulomb N, viscous N·s/m


def test_extension_rates_by_virtual_work_equal_central_differences_of_the_lengths():
    """Eq. (2) from the balances' moment arms against (ℓ(θ + h) − ℓ(θ − h))/2h of kinematics.cylinder_lengths, at 200
    random reachable poses and joint rates."""
    rng = np.random.default_rng(0)
    h, checked = 1e-6, 0
    while checked < 200:
        t1, t2 = rng.uniform(-1.2, 1.2), rng.uniform(-1.5, 1.5)
        if not kinematics.is_reachable(MODEL, t1, t2):
            continue
        w1, w2 = rng.normal(size=2)
        l1p, c1p = kinematics.cylinder_lengths(MODEL, t1 + h, t2)
        l1m, c1m = kinematics.cylinder_lengths(MODEL, t1 - h, t2)
        _, c2p = kinematics.cylinder_lengths(MODEL, t1, t2 + h)
        _, c2m = kinematics.cylinder_lengths(MODEL, t1, t2 - h)
        lift = (l1p - l1m) / (2 * h) * w1
        tilt = (c1p - c1m) / (2 * h) * w1 + (c2p - c2m) / (2 * h) * w2
        assert cylinder_rates(statics.balance(MODEL, t1, t2), w1, w2) == pytest.approx((lift, tilt), rel=1e-6, abs=1e-9)
        checked += 1


def moves(speed, cycles=400, directions=(-1.0,)):
    """Extension rates of jerk-limited-like moves: each a smooth rise from rest to ``speed`` and back (a sin² bump of
    ``cycles`` periods), in each of ``directions`` in turn."""
    bump = speed * np.sin(np.linspace(0.0, np.pi, cycles)) ** 2
    return np.concatenate([sign * bump for sign in directions])


def feed(estimator, v_lift, v_tilt, law_lift=LAW, law_tilt=LAW, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    for vl, vt in zip(v_lift, v_tilt):
        observed = [o + c * math.tanh(v / V_S) + b * v + noise * rng.standard_normal()
                    for v, (o, c, b) in ((vl, law_lift), (vt, law_tilt))]
        estimator.add((vl, vt), observed)


def settings(memory_s=600.0):
    return FrictionIdentification(memory_s=memory_s, smoothing_speed_m_per_s=V_S)


def test_a_known_law_is_recovered_from_one_direction_and_from_both():
    """Samples of eq. (1) itself: without noise the fit is the law to round-off, from moves in one direction only (the
    starts and stops, where tanh turns, tell the offset from the Coulomb term) and from both; with 100 N of white noise
    (5 % of the Coulomb force) over 1200 samples (one direction) and 2400 (both) each parameter within 2 %, the offset
    within 15 N."""
    for directions in ((-1.0,), (-1.0, 1.0)):
        v = moves(0.1, directions=directions * 3)
        exact = FrictionEstimator(settings(), DT)
        feed(exact, v, -v, law_tilt=(-150.0, 900.0, 4000.0))
        lift, tilt = exact.compensation()
        assert (lift.offset_N, lift.coulomb_N, lift.viscous_N_s_per_m) == pytest.approx(LAW, rel=1e-6)
        assert (tilt.offset_N, tilt.coulomb_N, tilt.viscous_N_s_per_m) == pytest.approx((-150.0, 900.0, 4000.0), rel=1e-6)
        noisy = FrictionEstimator(settings(), DT)
        feed(noisy, v, -v, noise=100.0)
        lift, _ = noisy.compensation()
        assert lift.coulomb_N == pytest.approx(LAW[1], rel=0.02) and lift.viscous_N_s_per_m == pytest.approx(LAW[2], rel=0.02)
        assert lift.offset_N == pytest.approx(LAW[0], abs=15.0)


def test_fits_that_must_not_be_used_give_no_compensation():
    """Too few moving samples, a cylinder that never moved (no moving samples), one that only ever moved at one speed
    (offset, Coulomb and viscous terms one column: singular normal equations), and a fit with a negative viscous term
    (a force that grows against the motion's friction: not friction) each leave that cylinder uncompensated."""
    few = FrictionEstimator(settings(), DT)
    v = moves(0.1, cycles=int(MIN_SAMPLES) + 4)  # fewer than MIN_SAMPLES of them faster than 3 v_s
    feed(few, v, v)
    assert few.compensation() == (None, None)
    still = FrictionEstimator(settings(), DT)
    feed(still, np.zeros(500), moves(0.1, cycles=500))
    lift, tilt = still.compensation()
    assert lift is None and tilt is not None
    steady = FrictionEstimator(settings(), DT)
    feed(steady, np.full(500, -0.1), moves(0.1, cycles=500))
    lift, tilt = steady.compensation()
    assert lift is None and tilt is not None
    negative = FrictionEstimator(settings(), DT)
    feed(negative, moves(0.1, cycles=600), moves(0.1, cycles=600), law_lift=(0.0, 500.0, -2.0e4))
    lift, tilt = negative.compensation()
    assert lift is None and tilt.coulomb_N == pytest.approx(LAW[1], rel=1e-6)


def test_a_changed_friction_is_followed_within_the_memory():
    """2000 samples of one law, then 6000 (60 s) of a law with half the friction: with a 10 s memory the old samples
    weigh e^(−6) ≈ 0.25 % of the new ones, and the fit is the new law within that."""
    estimator = FrictionEstimator(settings(memory_s=10.0), DT)
    v = moves(0.1, cycles=500, directions=(-1.0, 1.0) * 2)
    feed(estimator, v, v)
    half = (150.0, 1000.0, 5.0e3)
    feed(estimator, np.tile(v, 3), np.tile(v, 3), law_lift=half, law_tilt=half)
    lift, _ = estimator.compensation()
    assert (lift.offset_N, lift.coulomb_N, lift.viscous_N_s_per_m) == pytest.approx(half, rel=0.005)


def test_bad_settings_are_refused(tmp_path):
    for kwargs in ({"memory_s": -1.0}, {"memory_s": math.nan}, {"smoothing_speed_m_per_s": 0.0},
                   {"clearance_m": math.inf}):
        with pytest.raises(ValueError, match="friction"):
            FrictionIdentification(**kwargs)
    with pytest.raises(ValueError, match="memory"):
        FrictionEstimator(FrictionIdentification(), DT)  # memory 0: off
    bad = tmp_path / "estimation.toml"
    bad.write_text("[friction]\nmemory_s = -5.0\n")
    with pytest.raises(ValueError, match=r"estimation\.toml.*friction.*memory_s"):
        load_identification(bad)
    bad.write_text("[friction]\nmemroy_s = 5.0\n")
    with pytest.raises(ValueError, match="memroy_s"):
        load_identification(bad)


def test_the_compensated_estimate_is_the_tip_force_under_the_simulator_s_friction():
    """The simulator's hydraulics (wlctl.sim.sensors: the inverse statics plus its friction law, with its own
    central-difference extension rates) make the pressures of a constant tip force while the boom lowers and the bucket
    curls at constant rates.  An estimator that takes off that law reads what an estimator reads of the same motion
    without friction, to 1 N (both within 50 N of the tip force: the pressure filter's lag on pressures that change
    with the pose); one without reads the friction as soil force, kN off."""
    lift_law, tilt_law = FrictionSettings(2000.0, 1.0e4, V_S), FrictionSettings(1000.0, 5.0e3, V_S)
    rates = (0.0, -0.05, 0.2)  # travel m/s, boom and bucket rad/s
    compensated, plain, frictionless = (InputEstimator(MODEL, load_settings()) for _ in range(3))
    compensated.friction = tuple(CylinderFriction(0.0, law.coulomb, law.viscous, V_S) for law in (lift_law, tilt_law))
    s, t1, t2 = 3.2, -0.3, 0.0
    for k in range(300):
        joints = (s, t1 + rates[1] * k * DT, t2 + rates[2] * k * DT)
        hyd = hydraulics(MODEL, joints[1], joints[2], rates[1], rates[2], 8000.0, 3000.0, 50.0, lift_law, tilt_law)
        ideal = hydraulics(MODEL, joints[1], joints[2], rates[1], rates[2], 8000.0, 3000.0, 50.0)
        frame = MachineInputs(tuple(zip(joints, rates)), hyd.pressures)
        a, b = compensated.update(frame, payload=50.0), plain.update(frame, payload=50.0)
        c = frictionless.update(MachineInputs(tuple(zip(joints, rates)), ideal.pressures), payload=50.0)
    assert abs(hyd.F_lift - hyd.F_lift_static) > 2000.0 and abs(hyd.F_tilt - hyd.F_tilt_static) > 1000.0
    assert (a.F_T, a.F_N) == pytest.approx((c.F_T, c.F_N), abs=1.0)
    assert (c.F_T, c.F_N) == pytest.approx((8000.0, 3000.0), abs=50.0)
    assert max(abs(b.F_T - 8000.0), abs(b.F_N - 3000.0)) > 1000.0


def identifying(rig):
    """``rig`` with its loop identifying and taking off the friction (configs/estimation.toml ships it off), memory
    120 s."""
    rig.loop.friction = FrictionEstimator(FrictionIdentification(memory_s=120.0), DT)
    return rig


def free_motion_forces(rig, digs):
    """|F^T|, |F^N| the loop estimates in APPROACH cycles after the second dig where the plant's truth has no soil
    force on the bucket (and no payload): what the controller reads as soil where there is none."""
    out = []
    rig.loop.digs_wanted = digs
    for _ in range(5000 * digs):
        rig.step()
        truth, est = rig.plant.truth, rig.loop.estimate
        if (rig.loop.dig_count >= 2 and rig.loop.state == State.APPROACH and est is not None
                and truth.F_T == 0.0 and truth.F_N == 0.0 and truth.payload == 0.0):
            out.append((abs(est.F_T), abs(est.F_N)))
        if rig.loop.dig_count >= digs and rig.loop.state == State.IDLE:
            return np.array(out)
    raise AssertionError(f"dig {digs} not done: {rig.loop.status()}")


def test_in_free_motion_the_closed_loop_reads_a_fraction_of_the_force_it_read_without_compensation():
    """The sand rig (simulator friction 2000 N + 10⁴ N·s/m on the lift, 1000 N + 5000 N·s/m on the tilt, configs/
    sim.toml) over four digs: in the approaches of digs 3 and 4, away from the soil, the loop that identifies and
    takes off the friction (fitted on the approaches before: the first one, a few cm at a few mm/s, does not move the
    cylinders fast enough to be used) reads a median |F^T| and |F^N| under 300 N and a third or less of what the same
    loop reads with the identification off (the soil forces of a dig are 10-30 kN)."""
    with_friction, without = identifying(Rig(seed=1)), Rig(seed=1)
    try:
        assert without.loop.friction is None  # the shipped configs
        on, off = free_motion_forces(with_friction, 4), free_motion_forces(without, 4)
        assert with_friction.loop.status()["friction"]["lift"] is not None
        assert without.loop.status()["friction"] == {"lift": None, "tilt": None}
    finally:
        with_friction.close()
        without.close()
    assert len(on) > 100 and len(off) > 100
    median_on, median_off = np.median(on, axis=0), np.median(off, axis=0)
    assert np.all(median_on < 300.0)
    assert np.all(median_on <= median_off / 3.0)


def test_a_dig_s_record_is_made_with_one_compensation():
    """The compensation is fitted when a stretch of free-motion cycles of APPROACH ends (ControlLoop._free_motion):
    through each stretch of DIG, EXIT and CARRY (the record and the weighing) it stays what it was when the dig
    began."""
    rig = identifying(Rig(seed=1))
    try:
        stretches, current = [], None
        rig.loop.digs_wanted = 3
        for _ in range(15000):
            rig.step()
            state = rig.loop.state
            if state in (State.DIG, State.EXIT, State.CARRY):
                if current is None:
                    current = set()
                    stretches.append(current)
                current.add(rig.loop.estimator.friction)
            elif state == State.APPROACH:
                current = None
            if rig.loop.dig_count >= 3 and state == State.IDLE:
                break
        assert len(stretches) == 3 and all(len(laws) == 1 for laws in stretches)
        assert next(iter(stretches[-1]))[0] is not None
    finally:
        rig.close()

