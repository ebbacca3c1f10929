"""Input-side Kalman filters: noise cut and phase lag at 1 Hz, missing frames, first-measurement start."""

import numpy as np
import pytest

from filterpy import kalman
from filterpy.common import Q_discrete_white_noise
from scipy.linalg import block_diag

from wlctl.machine.filters import ChannelFilter, joint_filter, load_settings, pressure_filter

SETTINGS = load_settings()
DT = SETTINGS.dt


def run(make, signal):
    f = make()
    out = []
    for z in signal:
        f.step(np.atleast_1d(z))
        out.append(f.value)
    return np.array(out)


def phase_lag_and_gain(t, out, freq):
    w = 2 * np.pi * freq
    keep = t > 5.0
    a, b = np.linalg.lstsq(np.column_stack([np.sin(w * t[keep]), np.cos(w * t[keep])]), out[keep], rcond=None)[0]
    return -np.arctan2(b, a) / w, np.hypot(a, b)


def test_pressure_filter_cuts_noise_3x_with_under_50ms_lag_at_1hz():
    t = np.arange(0.0, 40.0, DT)
    sigma = SETTINGS.pressure_noise
    rng = np.random.default_rng(1)
    # the filter is linear: the noise response and the signal response can be measured apart
    noise_out = run(lambda: pressure_filter(SETTINGS, 1), rng.normal(0.0, sigma, t.size))[:, 0]
    cut = sigma / np.std(noise_out[500:])
    amplitude = 5e6  # Pa
    signal_out = run(lambda: pressure_filter(SETTINGS, 1), 1e7 + amplitude * np.sin(2 * np.pi * t))[:, 0]
    lag, gain = phase_lag_and_gain(t, signal_out - 1e7, 1.0)
    assert cut >= 3.0
    assert 0.0 <= lag < 0.050
    assert 0.8 < gain / amplitude < 1.3


def test_pressure_filter_follows_a_ramp_without_lag():
    t = np.arange(0.0, 5.0, DT)
    out = run(lambda: pressure_filter(SETTINGS, 1), 2e6 * t)[:, 0]
    np.testing.assert_allclose(out[-50:], 2e6 * t[-50:], rtol=0, atol=1.0)  # constant-velocity model: no ramp lag


def test_joint_filter_uses_the_rate_measurement():
    t = np.arange(0.0, 20.0, DT)
    rng = np.random.default_rng(2)
    angle = 0.5 * np.sin(2 * np.pi * 0.5 * t)
    rate = 0.5 * np.pi * np.cos(2 * np.pi * 0.5 * t)
    f = joint_filter(SETTINGS)
    estimates = []
    for a, r in zip(angle, rate):
        z = [(0.0, 0.0), (a + rng.normal(0, SETTINGS.angle_noise), r + rng.normal(0, SETTINGS.rate_noise)), (0.0, 0.0)]
        f.step(z)
        estimates.append([f.value[1], f.rate[1]])
    estimates = np.array(estimates)[200:]
    angle_error = np.std(estimates[:, 0] - angle[200:])
    assert angle_error < SETTINGS.angle_noise / 3
    # the rate estimate is essentially the measured rate (the angle's derivative is 14x noisier): it
    # must not be degraded by more than the tracking error of a 4.9 rad/s² swing
    assert np.std(estimates[:, 1] - rate[200:]) < 1.5 * SETTINGS.rate_noise


def test_missing_frames_are_predicted_and_first_frame_initialises():
    f = pressure_filter(SETTINGS, 2)
    f.step([1e6, None])
    assert f.initialised == (True, False)
    assert f.value[0] == pytest.approx(1e6)
    for _ in range(10):  # channel 1 absent: only predicted, channel 0 keeps tracking
        f.step([1e6, None])
    assert f.value[1] == 0.0
    f.step([1e6, 3e6])
    assert all(f.initialised) and f.value[1] == pytest.approx(3e6)
    f.step(None)  # no frame at all this cycle
    assert np.all(np.isfinite(f.value))


class MatrixFilter:
    """The reference: one block-diagonal filter over all channels with filterpy's matrix ``kalman.predict`` and
    ``kalman.update`` (the form the input side used before its scalar code), from the same settings."""

    def __init__(self, dt, value_noise, accel_psd, rate_noise=None):
        value_noise = np.asarray(value_noise, dtype=float)
        self.n, self.measure_rate = len(value_noise), rate_noise is not None
        self.F = block_diag(*[np.array([[1.0, dt], [0.0, 1.0]])] * self.n)
        self.Q = block_diag(*[Q_discrete_white_noise(2, dt, q) for q in accel_psd])
        if self.measure_rate:
            self.H = np.eye(2 * self.n)
            self.R = np.diag(np.column_stack([value_noise, rate_noise]).ravel() ** 2)
            start = np.column_stack([value_noise**2, np.asarray(rate_noise) ** 2])
        else:
            self.H = np.kron(np.eye(self.n), [[1.0, 0.0]])
            self.R = np.diag(value_noise**2)
            start = np.column_stack([value_noise**2, (1e3 * value_noise) ** 2])
        self.start = start
        self.x, self.P = np.zeros((2 * self.n, 1)), np.diag(start.ravel())
        self.initialised = np.zeros(self.n, dtype=bool)

    def step(self, z):
        self.x, self.P = kalman.predict(self.x, self.P, self.F, self.Q)
        if z is None:
            return
        present = np.array([zi is not None for zi in z])
        values = np.array([(zi if zi is not None else (0.0, 0.0)) if self.measure_rate else (zi or 0.0) for zi in z],
                          dtype=float).reshape(self.n, -1)
        for i in np.flatnonzero(present & ~self.initialised):
            block = slice(2 * i, 2 * i + 2)
            self.x[block, 0] = [values[i, 0], values[i, 1] if self.measure_rate else 0.0]
            self.P[block, :] = 0.0
            self.P[:, block] = 0.0
            self.P[block, block] = np.diag(self.start[i])
        update = present & self.initialised
        self.initialised |= present
        if update.any():
            rows = np.repeat(update, 2 if self.measure_rate else 1)
            self.x, self.P = kalman.update(self.x, self.P, values[update].reshape(-1, 1), self.R[np.ix_(rows, rows)],
                                           self.H[rows])


@pytest.mark.parametrize("rate_measured", [True, False])
def test_the_scalar_filter_is_filterpys_block_diagonal_filter(rate_measured):
    """Random measurements with channels missing at random (and whole cycles without a frame): the per-channel scalar
    code gives filterpy's matrix predict/update of the block-diagonal filter, state and covariance, to round-off."""
    rng = np.random.default_rng(7)
    noise, psd, rate_noise = [0.02, 0.5, 3.0], [4.0, 0.3, 20.0], ([0.1, 0.05, 0.7] if rate_measured else None)
    scalar = ChannelFilter(DT, noise, psd, rate_noise)
    matrix = MatrixFilter(DT, noise, psd, rate_noise)
    for k in range(600):
        if rng.uniform() < 0.05:
            z = None
        else:
            z = [None if rng.uniform() < 0.2 else ((float(rng.normal(np.sin(0.01 * k), 0.1)), float(rng.normal(0, 1)))
                                                   if rate_measured else float(rng.normal(np.sin(0.01 * k), 0.1)))
                 for _ in range(3)]
        scalar.step(z)
        matrix.step(z)
        np.testing.assert_allclose(scalar.value, matrix.x[0::2, 0], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(scalar.rate, matrix.x[1::2, 0], rtol=1e-9, atol=1e-9)
        assert scalar.initialised == tuple(matrix.initialised)
    blocks = [matrix.P[2 * i:2 * i + 2, 2 * i:2 * i + 2] for i in range(3)]
    np.testing.assert_allclose([[b[0, 0], b[0, 1], b[1, 1]] for b in blocks], scalar._P, rtol=1e-9)


def test_a_measurement_of_the_wrong_length_is_refused_and_the_filter_is_unchanged():
    f = pressure_filter(SETTINGS, 2)
    f.step([1e6, 2e6])
    before = (f.value, f.rate, f.initialised)
    for z in ([1e6], [1e6, 2e6, 3e6]):
        with pytest.raises(ValueError, match="2 channel measurements expected"):
            f.step(z)
        assert (f.value, f.rate, f.initialised) == before
