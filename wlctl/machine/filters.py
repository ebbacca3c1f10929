"""Kalman filters of the 100 Hz input side: joint angles and rates, cylinder pressures.

Each channel is a constant-velocity model x = [value, rate], x_{k+1} = F x_k + w_k with white
acceleration of spectral density q (filterpy's ``Q_discrete_white_noise``).  Joint channels
(travel, boom, bucket) measure value *and* rate; pressure channels measure the value only.
Channels share no noise, so each kind's filter is block-diagonal and runs as independent 2-state
filters, with filterpy's predict and (Joseph-form) update written out on floats
(:class:`ChannelFilter`).  A channel whose frame did not arrive this cycle is predicted only.
Noise parameters: ``configs/estimation.toml``.
"""

from __future__ import annotations

from dataclasses import dataclass

from filterpy.common import Q_discrete_white_noise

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
    """``n`` independent constant-velocity Kalman filters, one per channel, in scalar code.

    Channel i has the state x = [value, rate], x_{k+1} = F x_k + w_k with F = [[1, dt], [0, 1]] and
    Q = filterpy's ``Q_discrete_white_noise(2, dt, q_i)``; it measures z = H x + v with H = [1, 0] (value
    only) or H = I (value and rate), R = diag(value_noise², rate_noise²).  The update is filterpy's
    (``kalman.update``: gain K = P Hᵀ S⁻¹, S = H P Hᵀ + R, Joseph form P = (I − KH) P (I − KH)ᵀ + K R Kᵀ).
    The channels share no noise, so this is exactly the block-diagonal filter over all channels
    (tests/test_filters.py checks it against filterpy's matrix predict/update); per channel the
    2×2 algebra is written out on floats, because numpy's per-call overhead on 2×2 matrices made
    the matrix form cost about 70 µs of the 10 ms cycle per filter.

    ``value_noise`` (and ``rate_noise`` if the rate is measured) are per-channel standard
    deviations, ``accel_psd`` per-channel spectral densities of the white acceleration.
    """

    def __init__(self, dt: float, value_noise, accel_psd, rate_noise=None):
        value_noise = [float(v) for v in value_noise]
        self.n = len(value_noise)
        self.dt = float(dt)
        self.measure_rate = rate_noise is not None
        self._Q = []  # per channel (q_vv, q_vr, q_rr)
        for q in accel_psd:
            m = Q_discrete_white_noise(2, dt, float(q))
            self._Q.append((float(m[0, 0]), float(m[0, 1]), float(m[1, 1])))
        if self.measure_rate:
            rate_var = [float(r) ** 2 for r in rate_noise]
            self._R = [(v**2, r) for v, r in zip(value_noise, rate_var)]
            rate_start = rate_var
        else:
            self._R = [(v**2, None) for v in value_noise]
            rate_start = [(1e3 * v) ** 2 for v in value_noise]  # any plausible rate fits: value noise per millisecond
        # a channel starts, on its first measurement, from that measurement and its variance
        self._start_var = [(v**2, r) for v, r in zip(value_noise, rate_start)]
        self._x = [[0.0, 0.0] for _ in range(self.n)]  # per channel [value, rate]
        self._P = [[v, 0.0, r] for v, r in self._start_var]  # per channel [P_vv, P_vr, P_rr] (P is symmetric)
        self._initialised = [False] * self.n

    def step(self, z) -> None:
        """Predict one period, then update each channel with its entry of ``z``.

        ``z`` is None (no frame this cycle) or a sequence of n entries: a value (value-only filters) or a
        (value, rate) pair, or None for a channel absent this cycle (predicted only).  A channel's first
        measurement initialises it.  A ``z`` of another length raises ValueError, the filter unchanged.
        """
        if z is not None and len(z) != self.n:
            raise ValueError(f"{self.n} channel measurements expected, got {len(z)}")
        dt = self.dt
        for i in range(self.n):
            x, P = self._x[i], self._P[i]
            q_vv, q_vr, q_rr = self._Q[i]
            # predict: x = F x, P = F P Fᵀ + Q
            x[0] += dt * x[1]
            P[0] += dt * (2.0 * P[1] + dt * P[2]) + q_vv
            P[1] += dt * P[2] + q_vr
            P[2] += q_rr
            zi = None if z is None else z[i]
            if zi is None:
                continue
            if self.measure_rate:
                value, rate = float(zi[0]), float(zi[1])
            else:
                value, rate = float(zi), 0.0
            if not self._initialised[i]:
                x[0], x[1] = value, rate
                P[0], P[1], P[2] = self._start_var[i][0], 0.0, self._start_var[i][1]
                self._initialised[i] = True
            elif self.measure_rate:
                _update_value_and_rate(x, P, value, rate, *self._R[i])
            else:
                _update_value(x, P, value, self._R[i][0])

    @property
    def value(self) -> tuple[float, ...]:
        """Each channel's filtered value."""
        return tuple(x[0] for x in self._x)

    @property
    def rate(self) -> tuple[float, ...]:
        """Each channel's filtered rate (value per second)."""
        return tuple(x[1] for x in self._x)

    @property
    def initialised(self) -> tuple[bool, ...]:
        """Whether each channel has been measured at least once."""
        return tuple(self._initialised)


def _update_value(x: list, P: list, value: float, r: float) -> None:
    """Kalman update of one channel, in place, with H = [1, 0]: K = P Hᵀ/S, S = P_vv + r; Joseph form
    P = A P Aᵀ + r K Kᵀ with A = I − K H = [[1 − k0, 0], [−k1, 1]]."""
    p_vv, p_vr, p_rr = P
    s = p_vv + r
    k0, k1 = p_vv / s, p_vr / s
    y = value - x[0]
    x[0] += k0 * y
    x[1] += k1 * y
    a = 1.0 - k0
    P[0] = a * a * p_vv + r * k0 * k0
    P[1] = a * (p_vr - k1 * p_vv) + r * k0 * k1
    P[2] = k1 * (k1 * p_vv - 2.0 * p_vr) + p_rr + r * k1 * k1


def _update_value_and_rate(x: list, P: list, value: float, rate: float, r_v: float, r_r: float) -> None:
    """Kalman update of one channel, in place, with H = I, R = diag(r_v, r_r): K = P S⁻¹, S = P + R; Joseph form
    P = A P Aᵀ + K R Kᵀ with A = I − K."""
    p_vv, p_vr, p_rr = P
    s_vv, s_rr = p_vv + r_v, p_rr + r_r
    det = s_vv * s_rr - p_vr * p_vr
    # K = P S⁻¹, S⁻¹ = [[s_rr, −p_vr], [−p_vr, s_vv]] / det
    k00 = (p_vv * s_rr - p_vr * p_vr) / det
    k01 = (p_vr * s_vv - p_vv * p_vr) / det
    k10 = (p_vr * s_rr - p_rr * p_vr) / det
    k11 = (p_rr * s_vv - p_vr * p_vr) / det
    y0, y1 = value - x[0], rate - x[1]
    x[0] += k00 * y0 + k01 * y1
    x[1] += k10 * y0 + k11 * y1
    a00, a01, a10, a11 = 1.0 - k00, -k01, -k10, 1.0 - k11
    # B = A P, then P = B Aᵀ + K R Kᵀ (symmetric: the upper triangle)
    b00, b01 = a00 * p_vv + a01 * p_vr, a00 * p_vr + a01 * p_rr
    b10, b11 = a10 * p_vv + a11 * p_vr, a10 * p_vr + a11 * p_rr
    P[0] = b00 * a00 + b01 * a01 + r_v * k00 * k00 + r_r * k01 * k01
    P[1] = b00 * a10 + b01 * a11 + r_v * k00 * k10 + r_r * k01 * k11
    P[2] = b10 * a10 + b11 * a11 + r_v * k10 * k10 + r_r * k11 * k11


def joint_filter(s: FilterSettings) -> ChannelFilter:
    """Travel, boom, bucket: value and rate measured (m, m/s; rad, rad/s)."""
    return ChannelFilter(s.dt, value_noise=[s.distance_noise, s.angle_noise, s.angle_noise],
                         rate_noise=[s.speed_noise, s.rate_noise, s.rate_noise],
                         accel_psd=[s.travel_accel_psd, s.joint_accel_psd, s.joint_accel_psd])


def pressure_filter(s: FilterSettings, channels: int = 4) -> ChannelFilter:
    """Lift head/rod, tilt head/rod pressures (Pa), value only."""
    return ChannelFilter(s.dt, value_noise=[s.pressure_noise] * channels,
                         accel_psd=[s.pressure_q_over_r * s.pressure_noise**2] * channels)
