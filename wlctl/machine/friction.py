"""The cylinders' friction in the measured forces, and its identification from free motion (docs/machine.md,
"Cylinder friction").

The statics (:mod:`.statics`) take a cylinder's force from its pressures, F = count·(p_head·A_head − p_rod·A_rod).
A moving cylinder's pressures also carry the friction of its seals, and a constant error (a pressure transducer's
zero offset times its area, a mass the machine model has wrong) comes with every reading.  Through the tip-force
solve, whose E, H and A are nearly collinear, a few kN at the cylinders became several kN of tip force in free
motion: the controller saw soil where there was none.  Per cylinder group (lift, tilt), with v its extension
rate (m/s):

    F_meas = F_load + F_e(v),    F_e(v) = o + F_c·tanh(v/v_s) + c_v·v                                  (1)

o the offset (N), F_c the Coulomb friction (N, ≥ 0), c_v the viscous coefficient (N·s/m, ≥ 0) and v_s a
smoothing speed (m/s, the controller's choice, ``smoothing_speed_m_per_s``).  Friction is taken as symmetric:
the same F_c and c_v extending and retracting.

Extension rates by virtual work: the moment arms of the balances (:class:`~.statics.Balance`) are the lengths'
derivatives, ∂ℓ_l/∂θ1 = b_lift, ∂ℓ_t/∂θ1 = b_tilt, ∂ℓ_t/∂θ2 = a_tilt, so

    ℓ̇_l = b_lift·θ̇1,    ℓ̇_t = b_tilt·θ̇1 + a_tilt·θ̇2                                                (2)

(the test compares them with central differences of the cylinder lengths).

What is observed: in a cycle with no soil force on the bucket and a known payload m_p, the load force F_load is
the statics' (:func:`~.statics.cylinder_forces_at` with F_E = 0), so

    F_e,obs = F_meas − F_load(θ1, θ2, m_p)                                                                  (3)

is eq. (1) plus noise.  :class:`FrictionEstimator` fits (o, F_c, c_v) per cylinder by least squares over such
cycles, the sums discounted by λ = exp(−Δt/memory) a sample (the friction of warm oil is not that of cold), so the
memory is counted in seconds of free motion, not of the clock.  A cylinder's fit is used once the discounted count of
its samples faster than ``MIN_SPEED_FACTOR``·v_s, in one direction or the other, is at least ``MIN_SAMPLES``, its
normal equations are well conditioned (the moves' starts and stops, where tanh turns, tell the offset from the Coulomb
term when only one direction is seen) and F_c, c_v ≥ 0; until then, or for a fit that fails these, that cylinder has
no compensation (F_e = 0: the statics as before).  A restarted process starts without a fit.  The inertia of the boom and bucket is not in
eq. (1) or the statics; a real machine's accelerations would show up in F_e,obs (the simulator has none).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import config
from .statics import Balance

#: A sample counts towards a direction when |v| > MIN_SPEED_FACTOR·v_s (tanh ≥ 0.995 there: Coulomb saturated).
MIN_SPEED_FACTOR = 3.0
#: Discounted samples in one direction before a cylinder's fit is used: 0.2 s of moving at 100 Hz.
MIN_SAMPLES = 20.0
#: Largest condition number of the scaled normal equations of a fit that is used.
MAX_CONDITION = 1e8
CYLINDERS: tuple[str, ...] = ("lift", "tilt")


@dataclass(frozen=True)
class CylinderFriction:
    """Eq. (1) of one cylinder group: offset o (N), Coulomb F_c (N), viscous c_v (N·s/m), smoothing v_s (m/s)."""

    offset_N: float
    coulomb_N: float
    viscous_N_s_per_m: float
    smoothing_speed_m_per_s: float

    def force(self, v: float) -> float:
        """F_e(v) in N of eq. (1) for the extension rate v (m/s)."""
        return self.offset_N + self.coulomb_N * math.tanh(v / self.smoothing_speed_m_per_s) + self.viscous_N_s_per_m * v

    def as_json(self) -> dict[str, float]:
        return {"offset_N": self.offset_N, "coulomb_N": self.coulomb_N, "viscous_N_s_per_m": self.viscous_N_s_per_m}


@dataclass(frozen=True)
class FrictionIdentification:
    """How the loop identifies eq. (1) (configs/estimation.toml ``[friction]``): the memory (s; 0, the default = no
    identification, no compensation: docs/machine.md says why it is off), v_s (m/s) and how far the tip must be out
    of the mapped pile (m) for a cycle to count as free motion."""

    memory_s: float = 0.0
    smoothing_speed_m_per_s: float = 0.01
    clearance_m: float = 0.05

    def __post_init__(self) -> None:
        for name in ("memory_s", "clearance_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"friction {name} must be finite and >= 0, got {value!r}")
        if not (math.isfinite(self.smoothing_speed_m_per_s) and self.smoothing_speed_m_per_s > 0):
            raise ValueError(f"friction smoothing_speed_m_per_s must be finite and > 0, got {self.smoothing_speed_m_per_s!r}")


def load_identification(path: str | Path | None = None) -> FrictionIdentification:
    """The optional ``[friction]`` table of configs/estimation.toml (or ``path``); its defaults without one."""
    path = Path(path) if path else config.config_dir() / "estimation.toml"
    doc = config.load_toml(path)
    keys = dict.fromkeys(("memory_s", "smoothing_speed_m_per_s", "clearance_m"), config.Key(required=False))
    with config.checked(path):
        return FrictionIdentification(**config.read_table(doc, path, "friction", keys, required=False))


def cylinder_rates(bal: Balance, theta1_dot: float, theta2_dot: float) -> tuple[float, float]:
    """(ℓ̇_lift, ℓ̇_tilt) in m/s from the joint rates (rad/s) at the pose of ``bal``, eq. (2)."""
    return bal.b_lift * theta1_dot, bal.b_tilt * theta1_dot + bal.a_tilt * theta2_dot


class FrictionEstimator:
    """Eq. (1) per cylinder from free-motion samples of eq. (3) (module docstring): :meth:`add` once per such cycle,
    :meth:`compensation` for the fits that may be used."""

    def __init__(self, settings: FrictionIdentification, period: float):
        if not (settings.memory_s > 0 and math.isfinite(period) and period > 0):
            raise ValueError(f"need a memory > 0 s and a period > 0 s, got {settings.memory_s!r}, {period!r}")
        self.settings = settings
        self.discount = math.exp(-period / settings.memory_s)
        # per cylinder the discounted sums of the normal equations, φ = (1, t, v) with t = tanh(v/v_s):
        # Σ1, Σt, Σv, Σt², Σtv, Σv², ΣF, ΣtF, ΣvF, then the samples retracting and extending faster than 3·v_s
        self._sums = [[0.0] * 11 for _ in CYLINDERS]

    def add(self, rates, observed) -> None:
        """One free-motion cycle: the extension rates (m/s) and F_e,obs of eq. (3) (N), lift then tilt (scalar code:
        it runs in the 10 ms cycle)."""
        v_s, lam = self.settings.smoothing_speed_m_per_s, self.discount
        for sums, v, f in zip(self._sums, rates, observed):
            t = math.tanh(v / v_s)
            moving = abs(v) > MIN_SPEED_FACTOR * v_s
            new = (1.0, t, v, t * t, t * v, v * v, f, t * f, v * f, float(moving and v < 0), float(moving and v > 0))
            for i, value in enumerate(new):
                sums[i] = lam * sums[i] + value

    def fit(self, cylinder: int) -> CylinderFriction | None:
        """The least-squares eq. (1) of ``cylinder`` (0 lift, 1 tilt), or None where it may not be used."""
        n, st, sv, stt, stv, svv, sf, stf, svf, retracting, extending = self._sums[cylinder]
        if max(retracting, extending) < MIN_SAMPLES:
            return None
        a = np.array([[n, st, sv], [st, stt, stv], [sv, stv, svv]])
        scale = 1.0 / np.sqrt(np.diag(a))
        scaled = a * np.outer(scale, scale)
        if np.linalg.cond(scaled) > MAX_CONDITION:
            return None
        offset, coulomb, viscous = scale * np.linalg.solve(scaled, scale * np.array([sf, stf, svf]))
        if coulomb < 0 or viscous < 0:
            return None
        return CylinderFriction(float(offset), float(coulomb), float(viscous), self.settings.smoothing_speed_m_per_s)

    def compensation(self) -> tuple[CylinderFriction | None, CylinderFriction | None]:
        """(lift, tilt): each cylinder's fit, or None (no compensation) where it may not be used."""
        return self.fit(0), self.fit(1)
