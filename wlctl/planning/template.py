"""Fallback template path: a feasible operator-like dig built without the NLP (docs/planner.md).

The family, with piecewise-constant inputs on the planner's grid (as the optimal plans look):
push in — u_l = +1 for τ, then −1 until v_b = 0 (at t_s = 2τ + v_b(0)) — then curl at a constant
angular speed ω_c reached with u_r = +1.  For every push time τ of a grid, ω_c is found by
bisection (vectorised over the grid) so that the tip meets the pile surface exactly at t_f;
of the members that satisfy every constraint, the one with the largest payload is returned.
The template thus satisfies dynamics, bounds and exit by construction, and the payload whenever
any member of the family can; otherwise the largest-payload member is returned with the
constraints it violates, and the planner's status says so.
"""

from __future__ import annotations

import numpy as np

from .dynamics import exit_gap
from .settings import PlannerSettings
from .trajectory import Scenario, simulate, violations
from .variables import PlanInput, PlanState, vector

PUSH_TIMES = np.linspace(0.05, 0.8, 16)  # s
CURL_ACCELERATION = 1.0  # rad/s²
_BISECTIONS = 50


def _overlap(t0, t1, a, b):
    return np.clip(np.minimum(t1, b) - np.maximum(t0, a), 0.0, None)


def template_inputs(settings: PlannerSettings, push, omega_c) -> np.ndarray:
    """Inputs [N, NU, M] for push times ``push`` (s) and curl speeds ``omega_c`` (rad/s), arrays of M."""
    dt, v0 = settings.dt, settings.x0[PlanState.V_B]
    t = (np.arange(settings.N) * dt)[:, None]
    push, omega_c = np.atleast_1d(push)[None, :], np.atleast_1d(omega_c)[None, :]
    t_stop = 2 * push + v0
    u_l = (_overlap(t, t + dt, 0.0, push) - _overlap(t, t + dt, push, t_stop)) / dt
    u_r = _overlap(t, t + dt, t_stop, t_stop + omega_c / CURL_ACCELERATION) / dt * CURL_ACCELERATION
    return np.stack(vector({PlanInput.U_L: u_l, PlanInput.U_R: u_r}), axis=1)


def fallback(scenario: Scenario, settings: PlannerSettings) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(x [N+1, NX], u [N, NU], violations) of the best template member for ``scenario``."""
    lo = np.zeros_like(PUSH_TIMES)  # no curl: the tip stays in the pile (gap < 0)
    hi = np.full_like(PUSH_TIMES, settings.x_upper[PlanState.OMEGA_B])  # fastest curl: out before t_f (gap > 0)
    for _ in range(_BISECTIONS):
        mid = 0.5 * (lo + hi)
        states = simulate(settings.x0, template_inputs(settings, PUSH_TIMES, mid), scenario, settings)
        inside = exit_gap(states[-1], scenario.profile) < 0
        lo, hi = np.where(inside, mid, lo), np.where(inside, hi, mid)
    u_all = template_inputs(settings, PUSH_TIMES, 0.5 * (lo + hi))
    x_all = simulate(settings.x0, u_all, scenario, settings)
    best = None
    for j in range(len(PUSH_TIMES)):
        x, u = x_all[:, :, j], u_all[:, :, j]
        found = violations(x, u, scenario, settings)
        key = (not found, -len(found), x[-1, PlanState.M_P])
        if best is None or key > best[0]:
            best = (key, x, u, found)
    return best[1], best[2], best[3]
