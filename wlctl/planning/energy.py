"""Excavation energy of a tip trajectory: E = ∫ P_r dt (eq. 18) and energy per kilogram of payload.

The one energy function of wlctl: plans, comparison paths, the simulator's metering and the
demo's J/kg all call :func:`energy`.  Power is the shared P_r (soil forces of the FEE plus the
bucket weight, times the tip velocity), integrated with the trapezoidal rule over the samples.
Negative power (the load doing work on the machine) is counted as it comes, not clipped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .dynamics import power
from .settings import BucketModel
from .trajectory import Scenario
from .variables import PlanState


@dataclass(frozen=True)
class EnergyReport:
    energy_J: float
    payload_kg: float
    energy_per_kg: float  # J/kg; inf if the payload is not positive

    def as_json(self) -> dict:
        per_kg = self.energy_per_kg if np.isfinite(self.energy_per_kg) else None
        return {"energy_J": self.energy_J, "payload_kg": self.payload_kg, "energy_per_kg": per_kg}


def power_profile(states, scenario: Scenario, bucket: BucketModel) -> np.ndarray:
    """P_r in W at every row of ``states`` [K, NX] (columns :class:`~wlctl.planning.variables.PlanState`)."""
    states = np.asarray(states, dtype=float)
    return np.asarray(power(list(states.T), scenario.theta, scenario.profile, scenario.w, scenario.b, bucket), dtype=float)


def energy(t, states, scenario: Scenario, bucket: BucketModel) -> EnergyReport:
    """E = ∫ P_r dt (J) over the samples, the final payload m_p (kg) and E / m_p (J/kg)."""
    t = np.asarray(t, dtype=float)
    p = power_profile(states, scenario, bucket)
    e = float(np.trapezoid(p, t))
    payload = float(np.asarray(states, dtype=float)[-1, PlanState.M_P])
    return EnergyReport(energy_J=e, payload_kg=payload, energy_per_kg=e / payload if payload > 0 else float("inf"))
