"""The joint-rate lags identified from commands and rates (wlctl.motion.lag): on first-order lags simulated here, on
the gaps and stops that must not count, and in the closed loop against the simulator's configured lags."""

import math
import tomllib

import numpy as np
import pytest

from rigs import Rig, dig_until
from wlctl import config
from wlctl.motion.lag import TAU_MAX_S, LagEstimator

DT = 0.01
TAU = (0.4, 0.12, 0.1)  # s
PRIOR = (0.3, 0.1, 0.1)


def drive(estimator, cycles=3000, tau=TAU, noise=0.0, seed=0, slots=None, driving=True, follows=True, commit=True):
    """Feed ``estimator`` a machine whose rates follow the commands through first-order lags ``tau`` with one period
    of transport, integrated exactly over each period (y ← u + (y − u)·e^(−Δt/τ), u the previous cycle's command),
    commands stepping every 0.5 s to random rates, the measured rates with Gaussian ``noise``; then, with
    ``commit``, the samples count (a dig ended)."""
    rng = np.random.default_rng(seed)
    decay = np.exp(-DT / np.asarray(tau))
    y = np.zeros(3)
    u_prev = u = np.zeros(3)
    for k in range(cycles):
        if k % 50 == 0:
            u = rng.uniform(-0.5, 0.5, 3)
        measured = y + noise * rng.standard_normal(3)
        estimator.update(k if slots is None else slots[k], u, measured, driving)
        if follows:
            y = u_prev + (y - u_prev) * decay  # the machine applies last cycle's command during this period
        u_prev = u
    if commit:
        estimator.commit()


def test_the_lags_of_first_order_axes_are_recovered():
    """Without noise eq. (1) is the simulated response itself: τ to 1e-9.  With white noise σ on the measured rates
    (here 0.005, 1 % of the commands' ±0.5), y_k's noise is in both e_k and Δy_k: Σ e·Δy gains σ² a sample and τ comes
    out short, within 3 % here (the estimator's filtered rates are smoother than white noise)."""
    exact = LagEstimator(DT, memory_s=60.0)
    drive(exact)
    assert exact.time_constants(PRIOR) == pytest.approx(TAU, rel=1e-9)
    noisy = LagEstimator(DT, memory_s=60.0)
    drive(noisy, noise=0.005)
    assert noisy.time_constants(PRIOR) == pytest.approx(TAU, rel=0.03)


def test_a_changed_machine_is_followed_within_the_memory():
    """After 30 s of lags 0.4/0.12/0.1 s the machine's become 0.2/0.06/0.05 s: 60 s later (memory 10 s) the estimate
    is the new machine's, the old one's weight e^(−6) ≈ 0.25 %."""
    estimator = LagEstimator(DT, memory_s=10.0)
    drive(estimator, cycles=3000)
    new = tuple(t / 2 for t in TAU)
    drive(estimator, cycles=6000, tau=new, seed=1)
    assert estimator.time_constants(PRIOR) == pytest.approx(new, rel=0.02)


def test_cycles_that_tell_nothing_of_the_lag_are_not_samples():
    """A late cycle (its slot skips: the machine ran the previous command for longer than a period), a cycle that did
    not drive the machine (IDLE, FAULT) and a cycle without an estimate give no sample; with no samples, or with a
    machine that does not follow its commands at all (an infinite lag), the configured lags stand."""
    late = LagEstimator(DT, memory_s=60.0)
    drive(late, cycles=1000, slots=[2 * k for k in range(1000)])  # every cycle late
    assert late.samples == 0 and late.time_constants(PRIOR) == PRIOR
    idle = LagEstimator(DT, memory_s=60.0)
    drive(idle, cycles=1000, driving=False)
    assert idle.samples == 0 and idle.time_constants(PRIOR) == PRIOR
    gaps = LagEstimator(DT, memory_s=60.0)
    for k in range(100):
        gaps.update(k, (0.1, 0.1, 0.1), None if k % 2 else (0.0, 0.0, 0.0), True)
    assert gaps.samples == 0
    stuck = LagEstimator(DT, memory_s=60.0)
    drive(stuck, follows=False)  # rates stay at zero: a latched machine the loop commands in vain
    assert stuck.samples > 0 and stuck.time_constants(PRIOR) == PRIOR
    slow = LagEstimator(DT, memory_s=60.0)
    drive(slow, tau=(3 * TAU_MAX_S,) * 3)
    assert slow.time_constants(PRIOR) == PRIOR  # longer than TAU_MAX_S: not taken


def test_samples_count_once_their_dig_ended_and_not_after_a_fault():
    """Until a dig ends (commit) its samples do not count; a stretch of a latched machine driven in vain (rates at
    zero) ended by a fault (discard) leaves the lags of the dig before it; committed instead, it makes the lags look
    longer (its e² with no Δy)."""
    clean = LagEstimator(DT, memory_s=60.0)
    drive(clean, commit=False)
    assert clean.samples > 0 and clean.time_constants(PRIOR) == PRIOR
    clean.commit()
    identified = clean.time_constants(PRIOR)
    assert identified == pytest.approx(TAU, rel=1e-9)
    for counted in (False, True):
        estimator = LagEstimator(DT, memory_s=1e9)  # no discount: the comparison is the samples alone
        drive(estimator)
        drive(estimator, cycles=300, seed=2, follows=False, commit=False)
        estimator.commit() if counted else estimator.discard()
        lags = estimator.time_constants(PRIOR)
        if counted:  # every axis longer (3 s of e² without Δy after 30 s of driving: +4 … +36 % here) or refused
            assert all(tau > t or tau == p for tau, t, p in zip(lags, identified, PRIOR)), lags
            assert max(tau / t for tau, t in zip(lags, identified)) > 1.2, lags
        else:
            assert lags == pytest.approx(identified, rel=1e-9)


def test_bad_settings_are_refused():
    for period, memory in ((0.0, 60.0), (DT, 0.0), (DT, math.nan), (math.inf, 60.0)):
        with pytest.raises(ValueError, match="period"):
            LagEstimator(period, memory)


@pytest.mark.parametrize("prior", [PRIOR, (0.0, 0.0, 0.0)], ids=["configured", "feedforward_off"])
def test_the_closed_loop_identifies_the_simulator_s_lags_in_its_first_dig(prior):
    """The rig's loop starts from the configured 0.3/0.1/0.1 s (configs/controller.toml), or from no feedforward at
    all; after its first dig the feedforward inverts what it identified, within 5 % of the simulator's own time
    constants (configs/sim.toml, a model the controller does not read), where the configured travel lag is 25 % off."""
    with open(config.config_dir() / "sim.toml", "rb") as f:
        actuators = tomllib.load(f)["actuators"]
    truth = tuple(actuators[axis]["time_constant_s"] for axis in ("travel", "boom", "bucket"))
    rig = Rig(seed=1, digs=0)
    try:
        assert rig.loop.rate_lag_prior == pytest.approx(PRIOR) and abs(PRIOR[0] / truth[0] - 1) > 0.2
        rig.loop.rate_lag_prior = prior
        rig.loop.dig.retune(prior)
        dig_until(rig, 1)
        assert rig.loop.dig.limits.rate_lag == pytest.approx(truth, rel=0.05)
    finally:
        rig.close()
