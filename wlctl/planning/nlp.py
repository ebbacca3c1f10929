"""The planner NLP (paper eq. 21): RK4 multiple shooting over the bucket-tip dynamics, built once per process.

Decision variables, stage by stage (the order fatrop's structure detection needs):
X_0, U_0, X_1, U_1, …, X_N with X_k = [x_k (NX = 6, :class:`~wlctl.planning.variables.PlanState`), u_{k−1}
(NU = 2, :class:`~wlctl.planning.variables.PlanInput`)]: the previous input is carried as a
state so that the input-rate penalty λ‖(u_k − u_{k−1})/ΔT‖² is a stage cost.  Constraints in
stage order: gap closing X_{k+1} = [RK4(x_k, u_k), u_k], then X_0 = [x0, 0] at k = 0, and the
exit z_b(t_f) = h(x_b(t_f)) and payload m_p(t_f) ≥ m_min at k = N−1.  Bounds on x and u are
simple bounds.  Parameters: θ (8), x0 (6), the pile profile's heights (101, :mod:`~wlctl.planning.profile`),
m_min, and the interval ΔT (s; N·ΔT the horizon) — a new soil, start, pile or horizon needs no rebuild (a re-plan
inside the dig solves the same NLP from the dig's state over the time left).

Cost (``settings.cost``, docs/planner.md "The two costs"): Σ_{i=0..N} w_i·φ(P_r(x_i), ΔT) + λ Σ_{k=1..N−1}
‖(u_k − u_{k−1})/ΔT‖², P_r of eq. 18 (W, :func:`~wlctl.planning.dynamics.power`) at the nodes, :func:`node_cost`:

* ``"power2"`` (the paper's eq. 21): φ(P) = (P/P_ref)², w_0 = 0, w_i = 1 (i ≥ 1): Σ_{i=1..N} (P_r(x_i)/P_ref)².
* ``"energy"``: φ(P) = P·ΔT/E_ref (dimensionless), w_0 = w_N = ½, w_i = 1 otherwise: E/E_ref with
  E = Σ_{k=0..N−1} ½ΔT (P_r(x_k) + P_r(x_{k+1})) (J), the trapezoid rule on the plan's nodes.  That is exactly
  how :func:`wlctl.planning.energy.energy` meters a plan (the trapezoid over its N+1 samples, signed power:
  negative power is counted, not clipped), so the NLP minimises the energy the plan reports and ``wlctl
  compare`` compares; P_r is smooth already (the contact depth is smoothed, dynamics.smooth_depth), and
  a signed integral needs no positive-part smoothing.  P_r(x_0) is fixed by x_0 = x0 and only shifts the
  cost.

Every term depends on one stage's variables (X_k; the rate term on X_k and U_k), so the cost stays stage-wise
for fatrop's structure detection.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import casadi as ca
import numpy as np

from ..soil.params import PARAM_NAMES, SoilParams
from .dynamics import exit_gap, power, rk4_step
from .profile import GRID, SLOPE_SPAN, Profile
from .settings import PlannerSettings
from .variables import NU, NX, PlanState

NP = len(PARAM_NAMES) + NX + GRID.size + 2  # θ, x0, profile heights, m_min, ΔT


def _parameter_split(p):
    """(θ, x0, profile, m_min, ΔT) of the parameter vector p [NP], θ a SoilParams and the profile a Profile of its
    symbols."""
    n_theta = len(PARAM_NAMES)
    theta = SoilParams.unchecked(ca.vertsplit(p[:n_theta]))
    x0 = p[n_theta: n_theta + NX]
    return theta, x0, Profile(p[n_theta + NX: NP - 2]), p[NP - 2], p[NP - 1]


def node_cost(settings: PlannerSettings) -> tuple[np.ndarray, Callable]:
    """(w [N+1], φ) of the cost's node sum Σ_{i=0..N} w_i·φ(P_r(x_i), ΔT) for ``settings.cost`` (module docstring):
    ``"power2"`` w = (0, 1, …, 1), φ(P) = (P/P_ref)²; ``"energy"`` w = (½, 1, …, 1, ½), φ(P) = P·ΔT/E_ref
    (P in W, ΔT in s, E_ref in J; φ dimensionless)."""
    weights = np.ones(settings.N + 1)
    if settings.cost == "power2":
        weights[0] = 0.0
        return weights, lambda p_r, dt: (p_r / settings.P_ref) ** 2
    weights[[0, -1]] = 0.5  # "energy" (PlannerSettings admits only COSTS)
    return weights, lambda p_r, dt: p_r * (dt / settings.E_ref)


class ShootingNLP:
    """The NLP of one planner configuration (``settings``, the cost kind included) and the CasADi solver built for it."""

    def __init__(self, settings: PlannerSettings, w: float, b: float, solver: str, options: dict | None = None):
        t0 = time.perf_counter()
        reach = (settings.x_lower[PlanState.X_B] - SLOPE_SPAN, settings.x_upper[PlanState.X_B] + SLOPE_SPAN)
        if not GRID[0] <= reach[0] < reach[1] <= GRID[-1]:
            raise ValueError(f"the x_b bounds (less/plus the slope span) {reach} m must lie within the pile "
                             f"profile's grid [{GRID[0]}, {GRID[-1]}] m")
        self.settings, self.solver_name = settings, solver
        n, bucket = settings.N, settings.bucket
        xs, us = ca.SX.sym("x", NX + NU), ca.SX.sym("u", NU)
        p = ca.SX.sym("p", NP)
        theta, x0, profile, m_min, dt = _parameter_split(p)
        state = ca.vertsplit(xs[:NX])
        step = ca.Function("step", [xs, us, p],
                           [ca.vertcat(*rk4_step(state, ca.vertsplit(us), dt, theta, profile, w, bucket), us)])
        weights, phi = node_cost(settings)
        stage_power = ca.Function("stage_power", [xs, p], [phi(power(state, theta, profile, w, b, bucket), dt)])
        rate = ca.Function("rate", [xs, us, p], [ca.sumsqr((us - xs[NX:]) / dt)])
        gap = ca.Function("exit_gap", [xs, p], [exit_gap(xs, profile)])

        P = ca.MX.sym("P", NP)
        X = [ca.MX.sym(f"X{k}", NX + NU) for k in range(n + 1)]
        U = [ca.MX.sym(f"U{k}", NU) for k in range(n)]
        _, x0_mx, _, m_min_mx, _ = _parameter_split(P)
        variables, g, lbg, ubg, equality = [], [], [], [], []
        cost = 0
        for k in range(n + 1):
            variables.append(X[k])
            if k < n:
                variables.append(U[k])
        for k in range(n):
            g.append(X[k + 1] - step(X[k], U[k], P))
            lbg += [0.0] * (NX + NU); ubg += [0.0] * (NX + NU); equality += [True] * (NX + NU)
            if k == 0:
                g.append(X[0] - ca.vertcat(x0_mx, ca.DM.zeros(NU)))
                lbg += [0.0] * (NX + NU); ubg += [0.0] * (NX + NU); equality += [True] * (NX + NU)
            if k == n - 1:
                g += [gap(X[n], P), X[n][PlanState.M_P] - m_min_mx]
                lbg += [0.0, 0.0]; ubg += [0.0, ca.inf]; equality += [True, False]
            if k == 0 and weights[0]:
                cost += weights[0] * stage_power(X[0], P)
            cost += weights[k + 1] * stage_power(X[k + 1], P)
            if k >= 1:
                cost += settings.lam * rate(X[k], U[k], P)
        self.lbx, self.ubx = [], []
        x_lo = list(settings.x_lower) + list(settings.u_lower)
        x_hi = list(settings.x_upper) + list(settings.u_upper)
        for k in range(n + 1):
            self.lbx += x_lo; self.ubx += x_hi
            if k < n:
                self.lbx += list(settings.u_lower); self.ubx += list(settings.u_upper)
        self.lbg, self.ubg = lbg, ubg
        nlp = {"x": ca.vertcat(*variables), "f": cost, "g": ca.vertcat(*g), "p": P}
        #: The cost as a function of the decision vector and the parameters: cost(z, p) (dimensionless).
        self.cost = ca.Function("cost", [nlp["x"], P], [cost])
        opts = {"expand": True, "print_time": False, "error_on_fail": False}
        if solver == "fatrop":
            opts.update({"structure_detection": "auto", "equality": equality, "debug": False,
                         "fatrop": {"print_level": 0, "max_iter": settings.max_iter, "tol": settings.tol}})
        else:
            opts.update({"ipopt": {"print_level": 0, "max_iter": settings.max_iter, "tol": settings.tol, "sb": "yes"}})
        for key, value in (options or {}).items():
            if isinstance(value, dict):
                opts.setdefault(key, {}).update(value)
            else:
                opts[key] = value
        self.solver = ca.nlpsol("planner", solver, nlp, opts)
        self.n_var = nlp["x"].numel()
        self.build_time = time.perf_counter() - t0

    def pack(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Decision vector from states [N+1, NX] and inputs [N, NU]."""
        n = self.settings.N
        u_prev = np.vstack([np.zeros((1, NU)), u])
        parts = []
        for k in range(n + 1):
            parts += [x[k], u_prev[k]]
            if k < n:
                parts.append(u[k])
        return np.concatenate(parts)

    def unpack(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n, width = self.settings.N, NX + NU + NU
        z = np.asarray(z, dtype=float).ravel()
        x = np.array([z[k * width: k * width + NX] for k in range(n + 1)])
        u = np.array([z[k * width + NX + NU: (k + 1) * width] for k in range(n)])
        return x, u

    def parameters(self, theta: SoilParams, x0, profile: Profile, m_min: float, dt: float | None = None) -> np.ndarray:
        """The parameter vector p [NP] = [θ (PARAM_NAMES order, SI), x0 [NX], profile heights [101] (m), m_min (kg),
        ΔT (s; default the settings')]."""
        return np.concatenate([theta.as_array(), np.asarray(x0, float), profile.heights,
                               [m_min, self.settings.dt if dt is None else dt]])

    def solve(self, z0: np.ndarray, params: np.ndarray, lam_x0=None, lam_g0=None) -> dict:
        args = {"x0": z0, "p": params, "lbx": self.lbx, "ubx": self.ubx, "lbg": self.lbg, "ubg": self.ubg}
        if lam_x0 is not None:
            args.update(lam_x0=lam_x0, lam_g0=lam_g0)
        t0 = time.perf_counter()
        result = self.solver(**args)
        stats = self.solver.stats()
        return {"z": np.asarray(result["x"]).ravel(), "lam_x": np.asarray(result["lam_x"]).ravel(),
                "lam_g": np.asarray(result["lam_g"]).ravel(), "f": float(result["f"]),
                "solve_time": time.perf_counter() - t0, "success": bool(stats.get("success", False)),
                "status": str(stats.get("return_status", "unknown")), "iterations": int(stats.get("iter_count", -1))}
