"""The path planner: build the NLP once, re-plan per dig with warm starts, never hand on an invalid plan.

``Planner.plan`` solves the NLP of :mod:`wlctl.planning.nlp` for a soil, a start state and a
pile profile (:class:`~wlctl.planning.profile.Profile`: the linear pile or the controller's map), then checks the returned trajectory itself (:func:`~wlctl.planning.trajectory.violations`:
bounds, RK4 defect, x(0), exit, payload).  A plan is handed on as ``success`` only if the solver
converged *and* the check passed.  Otherwise: a warm solve is retried cold; if that fails too, the
feasible fallback template (:mod:`wlctl.planning.template`) is returned with ``success=False``
and a status that says why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..soil import ranges
from ..soil.params import PARAM_NAMES, SoilParams
from .dynamics import margin_slope_max
from .energy import EnergyReport, energy
from .nlp import ShootingNLP
from .profile import SLOPE_MAX, Profile
from .settings import SOLVERS, PlannerSettings
from .template import fallback
from .trajectory import Scenario, simulate, violations
from .variables import NU, PlanState

#: IPOPT options for warm re-solves (tuned: start close to the old barrier, keep the old point).
IPOPT_WARM = {"ipopt": {"warm_start_init_point": "yes", "mu_init": 1e-4, "warm_start_bound_push": 1e-6,
                        "warm_start_mult_bound_push": 1e-6, "warm_start_slack_bound_push": 1e-6}}
#: fatrop options for warm re-solves (fatrop has no warm-start switch; a small initial barrier does it).
FATROP_WARM = {"fatrop": {"mu_init": 1e-4}}


@dataclass(frozen=True)
class Plan:
    success: bool
    status: str
    solver: str
    t: np.ndarray  # s, [N+1]
    x: np.ndarray  # [N+1, NX], columns PlanState
    u: np.ndarray  # [N, NU], columns PlanInput
    scenario: Scenario
    settings: PlannerSettings
    solve_time_s: float
    build_time_s: float
    iterations: int
    warm: bool
    fallback: bool
    violations: tuple[str, ...]
    energy: EnergyReport

    def as_json(self) -> dict:
        settings = {**self.settings.as_json(), "w": self.scenario.w, "b": self.scenario.b,
                    "alpha": self.scenario.profile.alpha, "profile": self.scenario.profile.as_json(),
                    "soil": self.scenario.theta.as_dict()}
        return {"success": self.success, "status": self.status, "solver": self.solver, "t": self.t.tolist(),
                "x": self.x.tolist(), "u": self.u.tolist(), "settings": settings,
                "solve_time_s": self.solve_time_s, "build_time_s": self.build_time_s, "iterations": self.iterations,
                "warm_start": self.warm, "fallback": self.fallback, "violations": list(self.violations),
                **self.energy.as_json()}


class Planner:
    """Energy-optimal bucket paths for one machine (w, b) and planner configuration."""

    def __init__(self, settings: PlannerSettings, w: float, b: float, solver: str | None = None):
        self.settings = settings
        self.solver = solver or settings.solver
        if self.solver not in SOLVERS:
            raise ValueError(f"unknown solver {self.solver!r}; choose one of {', '.join(SOLVERS)}")
        self.w, self.b = float(w), float(b)
        self.cold = ShootingNLP(settings, w, b, self.solver)
        self.warm = ShootingNLP(settings, w, b, self.solver, IPOPT_WARM if self.solver == "ipopt" else FATROP_WARM)
        self.build_time_s = self.cold.build_time + self.warm.build_time
        self._last: dict[str, dict] = {}  # per warm slot: decision vector and multipliers of its last good plan

    def plan(self, theta: SoilParams, pile: float | Profile, x0=None, m_min: float | None = None,
             warm_start: bool = True, horizon_s: float | None = None, warm_slot: str = "dig",
             start_slot: str | None = None) -> Plan:
        """Plan the next dig for soil ``theta`` on ``pile``: a Profile, or a slope α (rad) for the linear pile.

        ``horizon_s`` (s, default the settings' N·ΔT) is the plan's duration: its N intervals are ΔT = horizon_s/N
        long (a re-plan inside the dig plans the time left).  A good plan is kept in ``warm_slot`` ("dig": the plans
        between digs; the re-plans inside a dig keep their own, so that they do not disturb the next dig's warm start),
        and a warm start starts from the plan kept in ``start_slot`` (default ``warm_slot``; a dig's first re-plan
        starts from the dig's plan).

        ``ValueError`` for a θ or α outside its physical range (:mod:`wlctl.soil.ranges`), a non-finite x0 or
        m_min, or a horizon that is not positive: the solver is never started on them (on NaN or absurd values it can
        iterate without end)."""
        changes = {}
        if horizon_s is not None:
            if not (math.isfinite(horizon_s) and horizon_s > 0):
                raise ValueError(f"horizon_s must be a positive number of seconds, got {horizon_s}")
            changes["dt"] = float(horizon_s) / self.settings.N
        settings = self.settings.with_(x0=tuple(map(float, x0 if x0 is not None else self.settings.x0)),
                                       m_min=float(self.settings.m_min if m_min is None else m_min), **changes)
        for name in PARAM_NAMES:
            ranges.check(name, getattr(theta, name), f"theta.{name}")
        profile = pile if isinstance(pile, Profile) else Profile.linear(ranges.check("alpha", pile, "alpha"))
        scenario = Scenario(theta, self.w, self.b, profile)
        raised = margin_slope_max(theta.phi, theta.delta, settings.bucket, settings.x_lower[PlanState.TILT])
        if raised > SLOPE_MAX:
            return self._fallback(scenario, settings, "soil outside the planner's failure-angle model (rho0 + delta "
                                  f"+ phi too large: the S-margin needs a slope of {raised:.3f} rad > {SLOPE_MAX})",
                                  solve_time=0.0, iterations=0, warm=False)
        params = self.cold.parameters(theta, settings.x0, profile, settings.m_min, settings.dt)

        def cold_start():  # the zero-input trajectory, simulated only when the cold solve runs
            guess_u = np.zeros((settings.N, NU))
            return self.cold.pack(simulate(settings.x0, guess_u, scenario, settings), guess_u), None, None

        attempts = []
        last = self._last.get(warm_slot if start_slot is None else start_slot)
        if warm_start and last is not None:
            attempts.append((self.warm, lambda: (last["z"], last["lam_x"], last["lam_g"]), True))
        attempts.append((self.cold, cold_start, False))
        total_time, total_iter, reasons = 0.0, 0, []
        for nlp, start, is_warm in attempts:
            z0, lam_x, lam_g = start()
            result = nlp.solve(z0, params, lam_x, lam_g)
            total_time += result["solve_time"]
            total_iter += result["iterations"]
            x, u = nlp.unpack(result["z"])
            found = violations(x, u, scenario, settings)
            if result["success"] and not found:
                self._last[warm_slot] = result
                return self._plan(x, u, scenario, settings, "optimal",
                                  solve_time=total_time, iterations=total_iter, warm=is_warm)
            reasons.append(f"{'warm' if is_warm else 'cold'} {self.solver}: {result['status']}"
                           + (f", check failed: {found[0]} (+{len(found) - 1} more)" if found else ""))
        return self._fallback(scenario, settings, " | ".join(reasons), solve_time=total_time, iterations=total_iter,
                              warm=bool(last is not None and warm_start))

    def _fallback(self, scenario, settings, why: str, *, solve_time: float, iterations: int, warm: bool) -> Plan:
        """The fallback template's Plan, its status saying ``why`` there is no optimal plan (solver runs as in
        :meth:`_plan`)."""
        x, u, found = fallback(scenario, settings)
        status = f"no optimal plan ({why}); fallback template returned"
        if found:
            status += f", template violates: {'; '.join(found)}"
        return self._plan(x, u, scenario, settings, status, solve_time=solve_time, iterations=iterations, warm=warm,
                          is_fallback=True, violations=tuple(found))

    def _plan(self, x, u, scenario, settings, status: str, *, solve_time: float, iterations: int, warm: bool,
              is_fallback: bool = False, violations: tuple[str, ...] = ()) -> Plan:
        """The Plan of states ``x`` and inputs ``u``: optimal, or the fallback template breaking ``violations``;
        ``solve_time`` (s) and ``iterations`` of all solver runs, ``warm``: a warm start found it (or was tried)."""
        t = np.arange(settings.N + 1) * settings.dt
        return Plan(success=not is_fallback, status=status, solver=self.solver, t=t, x=x, u=u, scenario=scenario,
                    settings=settings, solve_time_s=solve_time, build_time_s=self.build_time_s,
                    iterations=iterations, warm=warm, fallback=is_fallback, violations=violations,
                    energy=energy(t, x, scenario, settings.bucket))
