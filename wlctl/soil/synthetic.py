"""Synthetic digs: smooth bucket-tip paths through the default pile and the records the FEE predicts for them.

Used by the tests (known-truth identification), the Sobol study (reference dig) and the demo.
A path enters the pile surface at ``x_start``, dips to ``depth_max`` below the surface and
leaves it again at ``x_start + length`` while the bucket curls from Φ = 0 to ``tilt_end``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import geometry
from .forces import soil_forces
from .params import Environment, SoilParams
from .record import DigRecord


@dataclass(frozen=True)
class DigPath:
    """A smooth dig through the pile: times in s, lengths in m, angles in rad."""

    duration: float = 5.0
    x_start: float = 0.1
    length: float = 0.8
    depth_max: float = 0.3
    shape: float = 1.0  # exponent of the depth profile sin(πs)^shape
    tilt_end: float = 0.6

    def pose(self, n: int, alpha: float):
        """(t, x_b, z_b, Φ) at ``n`` equally spaced times."""
        t = np.linspace(0.0, self.duration, n)
        s = t / self.duration
        x = self.x_start + self.length * s
        z = geometry.pile_height(x, alpha) - self.depth_max * np.sin(np.pi * s) ** self.shape
        return t, x, z, self.tilt_end * s**2


#: The reference dig of the Sobol study and the demo.
REFERENCE_PATH = DigPath()
#: A different path in the same pile (the "next dig" of the prediction tests).
NEXT_PATH = DigPath(duration=4.0, x_start=0.15, length=0.6, depth_max=0.38, shape=0.7, tilt_end=0.45)


def dig_record(path: DigPath, soil: SoilParams, env: Environment, bucket, n: int = 500,
               rule: str = "min_n_gamma") -> DigRecord:
    """The noise-free dig record the FEE predicts for ``soil`` along ``path`` with the effective blade of
    ``bucket``: its ``rho0`` (rad) and ``blade_length`` (m), the machine's (:class:`wlctl.machine.model.LoaderModel`)."""
    t, x, z, tilt = path.pose(n, env.alpha)
    d = geometry.depth(x, z, env.alpha)
    rho = geometry.rake_angle(tilt, bucket.rho0)
    l_t = geometry.contact_length(x, z, rho, env.alpha, bucket.blade_length)
    rate = geometry.payload_rate(np.gradient(x, t), x, z, env.alpha, soil.gamma, env.w)
    mass = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))])
    alpha = np.full(n, env.alpha)
    sample = {"d": d, "L_t": l_t, "rho": rho, "alpha": alpha, "W_load": geometry.surcharge(mass)}
    f_t, f_n = soil_forces(sample, soil, env.w, env.b, rule)
    return DigRecord(t=t, **sample, F_T=f_t, F_N=f_n)


def add_noise(record: DigRecord, level: float, seed: int) -> DigRecord:
    """Gaussian noise of standard deviation ``level`` × (channel peak |F|) on both force channels."""
    rng = np.random.default_rng(seed)
    f_t = record.F_T + rng.normal(0.0, level * np.max(np.abs(record.F_T)), len(record))
    f_n = record.F_N + rng.normal(0.0, level * np.max(np.abs(record.F_N)), len(record))
    return record.with_forces(f_t, f_n)
