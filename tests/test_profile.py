"""The pile profile the planner plans on (wlctl.planning.profile, docs/planner.md "The pile profile").

The linear pile through the profile must give the plans of the planner before the profile existed (constant slope
α): tests/data/plans-before-profile.json was written by ``wlctl plan --soil paper|sand --json`` at commit 8e10f4d.
"""

import json
import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from wlctl import config
from wlctl.planning import comparison
from wlctl.planning import settings as planner_settings
from wlctl.planning.planner import Planner
from wlctl.planning.profile import GRID, SLOPE_MAX, Profile
from wlctl.planning.variables import PlanState
from wlctl.soil.surface import Pile

SETTINGS = planner_settings.load()
BEFORE = json.loads((Path(__file__).parent / "data" / "plans-before-profile.json").read_text())["plans"]


@pytest.mark.parametrize("soil_name", sorted(BEFORE))
def test_the_linear_pile_gives_the_plan_of_the_constant_slope_planner(soil_name):
    soil, env = config.load_soil(soil_name)
    before = BEFORE[soil_name]
    plan = Planner(SETTINGS, env.w, env.b).plan(soil, Profile.linear(before["alpha"]), warm_start=False)
    assert plan.success, plan.status
    assert np.max(np.abs(plan.x - np.array(before["x"]))) < 1e-6
    assert np.max(np.abs(plan.u - np.array(before["u"]))) < 1e-6
    assert plan.energy.energy_per_kg == pytest.approx(before["energy_per_kg"], rel=1e-7)


def test_the_uncut_pile_map_is_the_linear_pile_and_gives_its_plan():
    soil, env = config.load_soil("paper")
    mapped = Profile.from_pile(Pile(alpha=env.alpha), 0.0, 0.0)
    assert mapped.alpha is None
    assert np.max(np.abs(mapped.heights - math.tan(env.alpha) * np.maximum(GRID, 0.0))) < 1e-12
    planner = Planner(SETTINGS, env.w, env.b)
    linear = planner.plan(soil, env.alpha, warm_start=False)
    on_map = planner.plan(soil, mapped, warm_start=False)
    assert on_map.success and np.max(np.abs(on_map.x - linear.x)) < 1e-8


def test_height_and_slope_are_the_maps_on_numbers_and_on_symbols():
    pile = Pile(alpha=0.785)
    pile.cut([0.2, 0.5, 0.8], [0.1, 0.0, 0.6])
    profile = Profile.from_pile(pile, 0.1, 0.05)
    x = np.linspace(-0.45, 1.95, 487)
    # by hand: the map's height seen from the origin (0.1, 0.05), resampled on the 25 mm grid and interpolated linearly
    nodes = pile.height(0.1 + GRID) - 0.05
    assert np.allclose(profile.height(x), np.interp(x, GRID, nodes), rtol=0, atol=1e-12)
    by_hand = np.clip(np.arctan((np.interp(x + 0.025, GRID, nodes) - np.interp(x - 0.025, GRID, nodes)) / 0.05),
                      0.0, SLOPE_MAX)
    assert np.allclose(profile.slope(x), by_hand, rtol=0, atol=1e-12)
    xs, hs = ca.SX.sym("x"), ca.SX.sym("h", GRID.size)
    symbolic = Profile(hs)
    f = ca.Function("f", [xs, hs], [symbolic.height(xs), symbolic.slope(xs)])
    values = np.array([np.array(f(xi, profile.heights)).ravel() for xi in x])
    assert np.allclose(values[:, 0], profile.height(x), rtol=0, atol=1e-12)
    assert np.allclose(values[:, 1], profile.slope(x), rtol=0, atol=1e-12)


def test_a_profile_must_be_finite_heights_on_the_grid():
    with pytest.raises(ValueError, match="101 finite heights"):
        Profile(np.zeros(5))
    with pytest.raises(ValueError, match="101 finite heights"):
        Profile(np.full(GRID.size, np.nan))
    with pytest.raises(ValueError, match=r"alpha must lie in \[0, pi/2\)"):
        Profile.linear(2.0)


def test_a_plan_on_a_two_slope_pile_exits_on_its_surface_with_the_payload_it_encloses():
    soil, env = config.load_soil("paper")
    knee = 0.3  # m: slope 0.5 rad below, 0.9 rad above (a pile steepened by slumping at its foot)

    def surface(x):  # by hand
        x = np.maximum(np.asarray(x, dtype=float), 0.0)
        return np.where(x < knee, math.tan(0.5) * x, math.tan(0.5) * knee + math.tan(0.9) * (x - knee))

    plan = Planner(SETTINGS, env.w, env.b).plan(soil, Profile(surface(GRID)), warm_start=False)
    assert plan.success, plan.status
    end = plan.x[-1]
    assert abs(end[PlanState.Z_B] - surface(end[PlanState.X_B])) <= SETTINGS.check.exit
    assert end[PlanState.X_B] > knee  # the plan digs across the knee
    # a second method: the payload is gamma w times the area between the densified path and the surface
    _, px, pz = comparison.plan_path(plan.t, plan.x, SETTINGS)
    area = comparison.enclosed_area(px, pz, plan.scenario.profile)
    assert end[PlanState.M_P] == pytest.approx(soil.gamma * env.w * area, rel=3e-3)
