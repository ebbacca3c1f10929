"""Tip trajectories: integration of input sequences and the plan checks (bounds, dynamics, payload, exit).

States x [N+1, NX] and inputs u [N, NU] have the columns of :class:`~wlctl.planning.variables.PlanState`
and :class:`~wlctl.planning.variables.PlanInput`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..soil.params import SoilParams
from .dynamics import exit_gap, rk4_step
from .profile import Profile
from .settings import PlannerSettings
from .variables import NU, NX, PlanState


@dataclass(frozen=True)
class Scenario:
    """What a plan is computed for: soil θ, bucket width w and blade thickness b (m), the pile profile."""

    theta: SoilParams
    w: float
    b: float
    profile: Profile

    @property
    def alpha(self) -> float:
        """The slope (rad) of a linear pile profile; ValueError for a profile of the pile map."""
        if self.profile.alpha is None:
            raise ValueError("this needs a linear pile; the scenario's profile is the pile map's")
        return self.profile.alpha


def simulate(x0, inputs, scenario: Scenario, settings: PlannerSettings) -> np.ndarray:
    """States [N+1, NX] from x0 under piecewise-constant ``inputs`` [N, NU], one RK4 step per interval.

    A batch of input sequences [N, NU, M] gives states [N+1, NX, M] (all from the same x0).
    """
    inputs = np.asarray(inputs, dtype=float)
    batch = inputs.shape[2:]
    state = np.broadcast_to(np.asarray(x0, dtype=float).reshape(NX, *([1] * len(batch))), (NX, *batch))
    states = [state]
    for u in inputs:
        states.append(np.array(rk4_step(list(states[-1]), list(u), settings.dt, scenario.theta, scenario.profile,
                                        scenario.w, settings.bucket)))
    return np.array(states)


def violations(x, u, scenario: Scenario, settings: PlannerSettings) -> list[str]:
    """Every way the trajectory (x [N+1, NX], u [N, NU]) breaks the plan's constraints; empty if none."""
    tol = settings.check
    found = []
    x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
    if x.shape != (settings.N + 1, NX) or u.shape != (settings.N, NU):
        return [f"shape: x {x.shape}, u {u.shape}, expected ({settings.N + 1}, {NX}), ({settings.N}, {NU})"]
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(u))):
        return ["non-finite values in the trajectory"]
    for name, values, lo, hi in (("state", x, settings.x_lower, settings.x_upper), ("input", u, settings.u_lower, settings.u_upper)):
        excess = np.maximum(np.asarray(lo) - values, values - np.asarray(hi)).max(axis=0)
        for i in np.flatnonzero(excess > tol.bound):
            found.append(f"{name} {i} outside its bounds by {excess[i]:.3g}")
    if np.max(np.abs(x[0] - np.asarray(settings.x0))) > tol.bound:
        found.append("x(0) differs from x0")
    defect = _defect(x, u, scenario, settings)
    if defect > tol.dynamics:
        found.append(f"dynamics defect {defect:.3g} > {tol.dynamics:g}")
    gap = exit_gap(x[-1], scenario.profile)
    if abs(gap) > tol.exit:
        found.append(f"exit off the surface by {gap:.3g} m")
    payload = x[-1, PlanState.M_P]
    if payload < settings.m_min - tol.payload:
        found.append(f"payload {payload:.1f} kg < m_min {settings.m_min:g} kg")
    return found


def _defect(x, u, scenario: Scenario, settings: PlannerSettings) -> float:
    """Largest multiple-shooting defect |x_{k+1} − RK4(x_k, u_k)| over intervals and states."""
    nxt = rk4_step(list(x[:-1].T), list(u.T), settings.dt, scenario.theta, scenario.profile, scenario.w, settings.bucket)
    return float(np.max(np.abs(np.array(nxt).T - x[1:])))
