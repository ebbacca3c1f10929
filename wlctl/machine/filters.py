"""Kalman filters of the 100 Hz input side (filterpy): joint angles and rates, cylinder pressures.

Each channel is a constant-velocity model x = [value, rate], x_{k+1} = F x_k + w_k with white
acceleration of spectral density q (filterpy's ``Q_discrete_white_noise``).  Joint channels
(travel, boom, bucket) measure value *and* rate; pressure channels measure the value only.
All channels of one kind share one block-diagonal filter, so a cycle costs one predict and one
update.  A channel whose frame did not arrive this cycle is predicted only (its row is left out
of the update).  Noise parameters: ``configs/estimation.toml``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy import kalman
from scipy.linalg import block_diag

from .. import config


@dataclass(frozen=True)
class FilterSettings:
    dt: float  # s
    angle_noise: float  # rad
    rate_noise: float  # rad/s
    distance_noise: float  # m
    speed_noise: float  # m/s
    joint_accel_psd: float  # (rad/s²)²·s
    travel_accel_psd: float  # (m/s²)²·s
    pressure_noise: float  # Pa
    pressure_q_over_r: float  # s⁻³


def load_settings(path=None) -> FilterSettings:
    """FilterSettings from ``configs/estimation.toml`` (or ``path``)."""
    path = path or config.config_dir() / "estimation.toml"
    doc = config.load_toml(path)
    rate = config.read_table(doc, path, "rate", {"dt_s": config.NUMBER})
    j = config.read_table(doc, path, "joints", dict.fromkeys(
        ("angle_noise_rad", "rate_noise_rad_per_s", "distance_noise_m", "speed_noise_m_per_s", "accel_psd_rad2_per_s3",
         "travel_accel_psd_m2_per_s3"), config.NUMBER))
    p = config.read_table(doc, path, "pressures", {"noise_Pa": config.NUMBER, "q_over_R_per_s3": config.NUMBER})
    return FilterSettings(dt=rate["dt_s"], angle_noise=j["angle_noise_rad"], rate_noise=j["rate_noise_rad_per_s"],
                          distance_noise=j["distance_noise_m"], speed_noise=j["speed_noise_m_per_s"],
                          joint_accel_psd=j["accel_psd_rad2_per_s3"], travel_accel_psd=j["travel_accel_psd_m2_per_s3"],
                          pressure_noise=p["noise_Pa"], pressure_q_over_r=p["q_over_R_per_s3"])


class ChannelFilter:
    """Block-diagonal constant-velocity Kalman filter over ``n`` channels (filterpy's predict/update).

    ``value_noise`` (and ``rate_noise`` if the rate is measured) are per-channel standard
    deviations, ``accel_psd`` per-channel spectral densities of the white acceleration.
    """

    def __init__(self, dt: float, value_noise, accel_psd, rate_noise=None):
        value_noise = np.asarray(value_noise, dtype=float)
        self.n = len(value_noise)
        self.measure_rate = rate_noise is not None
        self._F = block_diag(*[np.array([[1.0, dt], [0.0, 1.0]])] * self.n)
        self._Q = block_diag(*[Q_discrete_white_noise(2, dt, q) for q in np.asarray(accel_psd, dtype=float)])
        if self.measure_rate:
            rate_noise = np.asarray(rate_noise, dtype=float)
            self._H = np.eye(2 * self.n)
            self._R = np.diag(np.column_stack([value_noise, rate_noise]).ravel() ** 2)
            rate_start = rate_noise**2
        else:
            self._H = np.kron(np.eye(self.n), [[1.0, 0.0]])
            self._R = np.diag(value_noise**2)
            rate_start = (1e3 * value_noise) ** 2  # any plausible rate fits: value noise per millisecond
        # a channel starts, on its first measurement, from that measurement and its variance
        self._start_var = np.column_stack([value_noise**2, rate_start])
        self.x = np.zeros((2 * self.n, 1))
        self.P = np.diag(self._start_var.ravel())
        self.initialised = np.zeros(self.n, dtype=bool)

    def step(self, z: np.ndarray | None, present: np.ndarray | None = None) -> None:
        """Predict one period, then update with the channels in ``present`` (all if None).

        ``z`` is [n] values, or [n, 2] value/rate pairs for rate-measuring filters; rows of absent
        channels are ignored.  A channel's first measurement initialises it.
        """
        self.x, self.P = kalman.predict(self.x, self.P, self._F, self._Q)
        if z is None:
            return
        z = np.asarray(z, dtype=float).reshape(self.n, -1)
        present = np.ones(self.n, dtype=bool) if present is None else np.asarray(present, dtype=bool)
        fresh = present & ~self.initialised
        for i in np.flatnonzero(fresh):
            block = slice(2 * i, 2 * i + 2)
            self.x[block, 0] = [z[i, 0], z[i, 1] if self.measure_rate else 0.0]
            self.P[block, :] = 0.0
            self.P[:, block] = 0.0
            self.P[block, block] = np.diag(self._start_var[i])
        self.initialised |= fresh
        update = present & ~fresh
        if update.any():
            rows = np.repeat(update, 2 if self.measure_rate else 1)
            self.x, self.P = kalman.update(self.x, self.P, z[update].reshape(-1, 1), self._R[np.ix_(rows, rows)],
                                           self._H[rows])

    @property
    def value(self) -> np.ndarray:
        return self.x[0::2, 0].copy()

    @property
    def rate(self) -> np.ndarray:
        return self.x[1::2, 0].copy()


def joint_filter(s: FilterSettings) -> ChannelFilter:
    """Travel, boom, bucket: value and rate measured (m, m/s; rad, rad/s)."""
    return ChannelFilter(s.dt, value_noise=[s.distance_noise, s.angle_noise, s.angle_noise],
                         rate_noise=[s.speed_noise, s.rate_noise, s.rate_noise],
                         accel_psd=[s.travel_accel_psd, s.joint_accel_psd, s.joint_accel_psd])


def pressure_filter(s: FilterSettings, channels: int = 4) -> ChannelFilter:
    """Lift head/rod, tilt head/rod pressures (Pa), value only."""
    return ChannelFilter(s.dt, value_noise=[s.pressure_noise] * channels,
                         accel_psd=[s.pressure_q_over_r * s.pressure_noise**2] * channels)
