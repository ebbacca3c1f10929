"""The energy cost against the matched comparison paths, on every shipped soil, with both solvers (issue 14, item 3).

The issue asks that with the energy cost the optimal plan be no worse than every matched comparison path in the
planner's own model (:func:`wlctl.planning.comparison.compare`: one force and power model, one energy meter).  It is
not, on three of the four soils (docs/planner.md, "The verdict": up to 1.8 % below the plan), and every comparison
path breaks the planner's own constraints (tilt >= 0, v_b >= 0, the input bounds, x0's v_b and omega_b).  What these
tests pin is why, and they can fail either way:

* ``breaks`` (:func:`~wlctl.planning.comparison.planner_constraints_broken`) is what an independent check of the
  path's states and inputs against configs/planner.toml finds, and every path that beats the plan breaks one;
* once the planner's constraints are widened just enough to admit a path (its start state, its bounds, the same
  exit), the energy NLP beats it, metered on its 10x refined RK4 trajectory (no credit from the coarser nodal
  meter): the gap is the constraints, not the quadrature (the NLP's cost is the meter's own trapezoid,
  tests/test_planner.py) nor a local optimum.
"""

import functools

import numpy as np
import pytest

from wlctl import config
from wlctl.planning import comparison
from wlctl.planning import settings as planner_settings
from wlctl.planning.energy import energy
from wlctl.planning.nlp import ShootingNLP
from wlctl.planning.planner import Planner
from wlctl.planning.trajectory import simulate, violations
from wlctl.planning.variables import NU, PlanState

SOILS = tuple(sorted(p.stem for p in (config.config_dir() / "soils").glob("*.toml")))  # every shipped soil
SOLVERS = planner_settings.SOLVERS
PATHS = (*comparison.BEZIER_VARIANTS, "linear", "stepwise")
SETTINGS = planner_settings.load().with_(cost="energy")
#: Samples of a path per plan interval (comparison.SAMPLES on the plan's N intervals), and RK4 sub-steps of the
#: refined meter.
PER_INTERVAL = (comparison.SAMPLES - 1) // SETTINGS.N
REFINE = 10


def test_the_shipped_soils_are_the_four():
    assert SOILS == ("dirt", "gravel", "paper", "sand")


@functools.cache
def compared(soil: str, solver: str):
    """The energy plan for ``soil`` (cold) and its comparison rows by name."""
    theta, env = config.load_soil(soil)
    plan = Planner(SETTINGS, env.w, env.b, solver).plan(theta, env.alpha, warm_start=False)
    assert plan.success, plan.status
    return plan, {row["name"]: row for row in comparison.compare(plan.t, plan.x, plan.scenario, SETTINGS)}


def _path_states(plan, row):
    """States [K, NX] and inputs u = (v̇_b, ω̇_b) [K, NU] (eq. 14) along the comparison path of ``row``."""
    t = row["path"]["t"]
    states = comparison.path_states(t, row["path"]["x_b"], row["path"]["z_b"], plan.scenario, SETTINGS)
    return states, np.column_stack([np.gradient(states[:, s], t, edge_order=2) for s in (PlanState.V_B, PlanState.OMEGA_B)])


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("soil", SOILS)
def test_every_path_that_beats_the_energy_plan_breaks_the_planners_constraints(soil, solver):
    plan, rows = compared(soil, solver)
    tol = SETTINGS.check.bound
    for name in PATHS:
        states, u = _path_states(plan, rows[name])
        outside = (np.any(states < np.array(SETTINGS.x_lower) - tol) or np.any(states > np.array(SETTINGS.x_upper) + tol)
                   or np.any(u < np.array(SETTINGS.u_lower) - tol) or np.any(u > np.array(SETTINGS.u_upper) + tol)
                   or np.any(np.abs(states[0] - np.array(SETTINGS.x0)) > tol))
        assert bool(rows[name]["breaks"]) == outside, name
        if rows["optimal"]["energy_per_kg"] > (1 + comparison.EQUAL_RTOL) * rows[name]["energy_per_kg"]:
            assert outside, f"{name} beats the energy plan inside the planner's constraints"


def refined_energy(plan_x0, u, scenario, settings):
    """The energy report of inputs ``u`` [N, NU] from ``plan_x0``, metered on REFINE RK4 sub-steps per interval."""
    fine = settings.with_(N=settings.N * REFINE, dt=settings.dt / REFINE)
    states = simulate(plan_x0, np.repeat(u, REFINE, axis=0), scenario, fine)
    return energy(np.arange(len(states)) * fine.dt, states, scenario, settings.bucket)


def admitted(soil: str, solver: str, path: str):
    """The energy NLP with the planner's bounds widened to hold the path's states and inputs, x0 its start state and
    the exit fixed at the plan's (the path's), solved from the path: (x, u, settings) of its solution, which must be
    a plan (converged, every constraint of those settings kept) to that exit."""
    plan, rows = compared(soil, solver)
    states, u = _path_states(plan, rows[path])
    margin = 1e-3  # beyond the path's own extremes
    wide = SETTINGS.with_(x_lower=tuple(np.minimum(SETTINGS.x_lower, states.min(axis=0) - margin)),
                          x_upper=tuple(np.maximum(SETTINGS.x_upper, states.max(axis=0) + margin)),
                          u_lower=tuple(np.minimum(SETTINGS.u_lower, u.min(axis=0) - margin)),
                          u_upper=tuple(np.maximum(SETTINGS.u_upper, u.max(axis=0) + margin)),
                          x0=tuple(states[0]), max_iter=1000)
    nlp = ShootingNLP(wide, plan.scenario.w, plan.scenario.b, solver)
    position = [PlanState.X_B, PlanState.Z_B]
    marker = np.zeros_like(plan.x)
    marker[-1, position] = 1.0
    for i, value in zip(np.flatnonzero(nlp.pack(marker, np.zeros((wide.N, NU)))), plan.x[-1, position]):
        nlp.lbx[i] = nlp.ubx[i] = float(value)
    result = nlp.solve(nlp.pack(states[::PER_INTERVAL], u[::PER_INTERVAL][:-1]),
                       nlp.parameters(plan.scenario.theta, wide.x0, plan.scenario.profile, wide.m_min))
    x, inputs = nlp.unpack(result["z"])
    assert result["success"] and violations(x, inputs, plan.scenario, wide) == [], result["status"]
    np.testing.assert_allclose(x[-1, position], plan.x[-1, position], atol=1e-9)
    return x, inputs, wide


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("soil", SOILS)
def test_once_its_constraints_admit_a_path_the_energy_nlp_beats_it(soil, solver, path):
    """:func:`admitted`: a plan with no more J/kg than the path, metered on its refined RK4 trajectory (no credit from
    the coarser nodal meter)."""
    _, inputs, wide = admitted(soil, solver, path)
    plan, rows = compared(soil, solver)
    assert refined_energy(wide.x0, inputs, plan.scenario, wide).energy_per_kg <= (
        (1 + comparison.EQUAL_RTOL) * rows[path]["energy_per_kg"])
