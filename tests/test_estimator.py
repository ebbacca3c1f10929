"""Input-side estimation: frames → filtered pressures and joints → tip forces; noise, lag, payload, missing frames."""

import numpy as np
import pytest

from wlctl.machine import kinematics, load_loader, statics
from dataclasses import replace

from wlctl.canbus.messages import MachineInputs
from wlctl.machine.estimator import InputEstimator
from wlctl.machine.filters import load_settings

MODEL = load_loader()
SETTINGS = load_settings()
POSE = (3.2, -0.5, 0.25)  # s (m), boom angle, bucket angle (rad): a digging pose


def frames(pressures, joints=POSE, rates=(0.0, 0.0, 0.0)):
    """One cycle's machine inputs: every joint (value, rate) and the four pressures."""
    return MachineInputs(tuple(zip(joints, rates)), tuple(pressures))


def test_noise_free_tip_force_and_pose_are_exact():
    est = InputEstimator(MODEL, SETTINGS)
    p = statics.pressures_for_tip_force(MODEL, POSE[1], POSE[2], 3000.0, 2000.0, payload=120.0)
    for _ in range(20):
        e = est.update(frames(p), payload=120.0)
    assert e.ready
    assert e.F_T == pytest.approx(3000.0, rel=1e-9) and e.F_N == pytest.approx(2000.0, rel=1e-9)
    assert e.pose == pytest.approx(kinematics.forward(MODEL, *POSE), abs=1e-12)


def test_payload_of_a_bucket_hanging_free():
    est = InputEstimator(MODEL, SETTINGS)
    lifted = (3.0, 0.6, 0.1)  # boom up, bucket curled back
    p = statics.pressures_for_tip_force(MODEL, lifted[1], lifted[2], 0.0, 0.0, payload=180.0)
    for _ in range(20):
        e = est.update(frames(p, joints=lifted))
    assert e.payload_hanging == pytest.approx(180.0, rel=1e-9)


def test_filtered_tip_force_noise_cut_3x_and_lag_under_50ms():
    t = np.arange(0.0, 30.0, SETTINGS.dt)
    rng = np.random.default_rng(3)
    f_t = 4000.0 + 1500.0 * np.sin(2 * np.pi * t)
    clean = np.array([statics.pressures_for_tip_force(MODEL, POSE[1], POSE[2], f, 2500.0, payload=100.0) for f in f_t]).T
    noise = rng.normal(0.0, SETTINGS.pressure_noise, clean.shape)
    est_noisy, est_clean = InputEstimator(MODEL, SETTINGS), InputEstimator(MODEL, SETTINGS)
    raw_error, filtered_error, clean_out = [], [], []
    for k in range(t.size):
        noisy_p = clean[:, k] + noise[:, k]
        raw = statics.tip_force_from_pressures(MODEL, POSE[1], POSE[2], *noisy_p, payload=100.0)
        e_noisy = est_noisy.update(frames(noisy_p), payload=100.0)
        e_clean = est_clean.update(frames(clean[:, k]), payload=100.0)
        raw_error.append(raw.F_T - f_t[k])
        filtered_error.append(e_noisy.F_T - e_clean.F_T)  # the filter's response to the noise alone
        clean_out.append(e_clean.F_T)
    keep = t > 5.0
    assert np.std(np.array(raw_error)[keep]) / np.std(np.array(filtered_error)[keep]) >= 3.0
    w = 2 * np.pi
    a, b = np.linalg.lstsq(np.column_stack([np.sin(w * t[keep]), np.cos(w * t[keep])]),
                           np.array(clean_out)[keep] - 4000.0, rcond=None)[0]
    lag = -np.arctan2(b, a) / w
    assert 0.0 <= lag < 0.050


def test_missing_frames_are_predicted_not_lost():
    est = InputEstimator(MODEL, SETTINGS)
    p = statics.pressures_for_tip_force(MODEL, POSE[1], POSE[2], 3000.0, 2000.0)
    est.update(frames(p))
    only_joints = replace(frames(p), pressures=None)
    for _ in range(5):
        e = est.update(only_joints)
    assert np.isfinite(e.F_T) and e.F_T == pytest.approx(3000.0, rel=1e-6)
    e = est.update(MachineInputs((None, None, None), None))
    assert all(np.isfinite(e.pose))


def test_not_ready_until_every_channel_was_seen():
    est = InputEstimator(MODEL, SETTINGS)
    p = statics.pressures_for_tip_force(MODEL, POSE[1], POSE[2], 3000.0, 2000.0)
    partial = replace(frames(p), joints=(None, *frames(p).joints[1:]))  # no travel (MachineMotion) yet
    assert not est.update(partial).ready
    assert est.update(frames(p)).ready


def test_a_pose_just_past_a_cylinder_stop_does_not_raise():
    lo, hi = (float(v) for v in __import__("wlctl.machine", fromlist=["x"]).bucket_angle_range(MODEL, POSE[1]))
    past = (POSE[0], POSE[1], hi + 1e-4)  # the filtered bucket angle overshoots the tilt-cylinder stop
    p = statics.pressures_for_tip_force(MODEL, POSE[1], POSE[2], 3000.0, 2000.0)
    est = InputEstimator(MODEL, SETTINGS)
    e = est.update(frames(p, joints=past))
    assert np.isfinite(e.F_T) and est.statics_errors == 0


def _sin_hea(theta1, theta2):
    """sin∠HEA from the linkage's points by hand: (E − H) × (E − A) / (|E − H|·|E − A|)."""
    lk = kinematics.linkage(MODEL, theta1, theta2, check=False)
    eh, ea = np.subtract(lk.E, lk.H), np.subtract(lk.E, lk.A)
    return (eh[0] * ea[1] - eh[1] * ea[0]) / (np.linalg.norm(eh) * np.linalg.norm(ea))


def test_where_tip_hinge_and_boom_pivot_line_up_the_estimate_says_its_force_is_unobservable():
    """The tip-force solve balances moments about the bucket hinge H and the boom pivot A; with the tip E on the line
    through them, a force along it has no moment about either, and the cylinders cannot see it.  On this loader that
    happens at a bucket angle near 0 rad (found here by bisection on the cross product of the linkage's points):
    there the estimate's ``force_conditioning`` is |sin∠HEA| by hand, below 1e-3, and a 1 kPa error of the lift head
    pressure moves the estimated F_T by more than 100 times what it does at the digging pose (sin∠HEA ≈ 0.18)."""
    from scipy.optimize import brentq

    theta1 = POSE[1]
    theta2 = brentq(lambda t2: _sin_hea(theta1, t2), -0.2, 0.2, xtol=1e-12) + 2e-4
    kinematics.check_reachable(MODEL, theta1, theta2)

    def response(joints):
        p = statics.pressures_for_tip_force(MODEL, joints[1], joints[2], 3000.0, 2000.0)
        forces = []
        for dp in (0.0, 1000.0):
            est = InputEstimator(MODEL, SETTINGS)
            for _ in range(20):
                e = est.update(frames((p[0] + dp, *p[1:]), joints=joints))
            forces.append(e)
        assert forces[0].F_T == pytest.approx(3000.0, rel=1e-6)  # noise-free: exact, however poorly conditioned
        assert forces[0].force_conditioning == pytest.approx(abs(_sin_hea(joints[1], joints[2])), rel=1e-9)
        return forces[0].force_conditioning, abs(forces[1].F_T - forces[0].F_T)

    near, far = response((POSE[0], theta1, theta2)), response(POSE)
    assert near[0] < 1e-3 and far[0] > 0.1
    assert near[1] > 100.0 * far[1], (near, far)
