"""Payload feedback (wlctl.control.filling, docs/control.md "Payload feedback").

The unit tests check eqs. (1)-(2), the median and the spread by hand.  The closed-loop test digs twice on the
simulated loader and checks that the second dig's planning job asks for m_target over the first dig's fill factor,
the placed payload recomputed here from the template plan on an untouched linear pile (x0 = 0 there), that the second
dig is placed to sweep m_target over that factor (eq. 3), and that the exit move backs out of the face.  The entry
rule (PileMap.place), and its rule against a lift-off before the curl, are checked on maps made by hand.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rigs import ENV, LOOP, MODEL, PLAN, PLANNER, SOIL, Rig
from wlctl.control.dig import LIFT_STEP_M
from wlctl.control.filling import FillModel
from wlctl.control.pilemap import PileMap
from wlctl.control.plans import TipPlan
from wlctl.control.states import LoopSettings, State
from wlctl.machine import inverse
from wlctl.soil.surface import Pile


def test_the_next_plan_is_made_for_the_target_over_the_median_fill_factor_eqs_1_2():
    fill = FillModel(memory=3)
    assert fill.factor == 1.0 and fill.spread is None and fill.plan_payload(150.0) == 150.0  # no dig weighed yet
    assert fill.add(180.0, 150.0) == pytest.approx(1.2)
    assert fill.spread is None  # one dig
    fill.add(75.0, 150.0)  # 0.5: a dig whose placement was cut short
    fill.add(165.0, 150.0)  # 1.1
    assert fill.factor == pytest.approx(1.1)  # the median of 1.2, 0.5, 1.1: the short dig does not move it
    assert fill.plan_payload(150.0) == pytest.approx(150.0 / 1.1)
    fill.add(150.0, 150.0)  # 1.0 pushes 1.2 out of the 3-dig memory
    assert fill.factor == pytest.approx(1.0)  # median of 0.5, 1.1, 1.0


def test_a_restarted_fill_model_goes_on_from_the_factors_it_is_given():
    """A restart's factors (wlctl.control.rundir.fill_factors, in the order they were weighed): the last ``memory``
    of them are kept, so κ̂ is the median of 0.9 and 1.1 = 1.0, as for the process that weighed them."""
    fill = FillModel(memory=2, factors=(1.2, 0.9, 1.1))
    assert list(fill.factors) == [0.9, 1.1] and fill.factor == pytest.approx(1.0)
    assert fill.plan_payload(150.0) == pytest.approx(150.0)


def test_the_spread_is_the_scaled_median_absolute_deviation_of_ln_kappa():
    fill = FillModel(memory=5)
    for kappa in (math.exp(0.1), 1.0, math.exp(-0.1)):
        fill.add(kappa * 100.0, 100.0)
    assert fill.factor == pytest.approx(1.0)
    assert fill.spread == pytest.approx(1.4826 * 0.1)  # |ln κ − 0| = 0.1, 0, 0.1: median 0.1


def test_no_feedback_with_no_memory_and_no_factor_from_a_dig_not_weighed():
    off = FillModel(memory=0)
    assert off.add(300.0, 150.0) == pytest.approx(2.0)  # still reported for the dig's log
    assert off.factor == 1.0 and off.plan_payload(150.0) == 150.0
    fill = FillModel(memory=3)
    for weighed, placed in ((None, 150.0), (150.0, None), (0.0, 150.0), (150.0, 0.0), (math.nan, 150.0),
                            (150.0, math.inf), (-5.0, 150.0)):
        assert fill.add(weighed, placed) is None
    assert not fill.factors
    with pytest.raises(ValueError, match="fill memory"):
        FillModel(memory=-1)
    with pytest.raises(ValueError, match="payload_target"):
        LoopSettings(payload_target=0.0)
    with pytest.raises(ValueError, match="exit_back"):
        LoopSettings(exit_back=-0.1)


class RefusingWorker:
    """Refuses every job (the loop goes on with its plan), keeping the m_min each job asked for."""

    def __init__(self):
        self.m_min: list[float | None] = []
        self.counters = {}

    def submit(self, job_id, record, prior, *, m_min=None, **kwargs):
        self.m_min.append(m_min)
        return False

    def poll(self):
        return None

    def stop(self, timeout=None):
        return 0


def test_the_second_dig_s_job_asks_for_the_target_over_the_first_dig_s_fill():
    rig = Rig(digs=2)
    worker = rig.loop.worker = RefusingWorker()
    try:
        assert rig.run_until(lambda: rig.loop.dig.state == State.EXIT, 3000)
        dig = rig.loop.dig
        x_end, z_end, _ = dig._sp.position  # the EXIT move starts at the dig's last setpoint
        assert dig._move_goal[:2] == pytest.approx((x_end - LOOP.exit_back, z_end + LOOP.exit_lift))  # lift, back out
        assert rig.run_until(lambda: rig.loop.dig_count == 2, 6000), rig.loop.status()
        first = dig.dig_log[0]
        placed = SOIL.gamma * ENV.w * Pile(alpha=ENV.alpha).swept_area(PLAN.x_b, PLAN.z_b)  # x0 = 0: untouched pile
        assert first["placed_payload_kg"] == pytest.approx(placed, rel=1e-9)
        assert first["fill_factor"] == pytest.approx(first["payload_weighed_kg"] / placed)
        assert worker.m_min[0] == LOOP.payload_target  # dig 1 ended before it was weighed
        assert worker.m_min[1] == pytest.approx(LOOP.payload_target * placed / first["payload_weighed_kg"])
        # Dig 2 was placed after dig 1 was weighed: to sweep m_target/κ1 (eq. 3).  The bisection ends on the side at
        # or above it; the map's swept area steps as the plan's end, below the cut map's surface, crosses a 5 mm grid
        # node (there by 0.0017 m², 4 %), so within 5 % above.
        want = LOOP.payload_target / first["fill_factor"]
        assert want <= dig.dig_log[1]["placed_payload_kg"] <= 1.05 * want
    finally:
        rig.close()


def _pile_map(heights) -> PileMap:
    grid = Pile(alpha=ENV.alpha)
    return PileMap(ENV.alpha, PLANNER.bucket, LOOP.slope_span, LOOP.slope_max, Pile.from_heights(grid.x, heights(grid.x)))


def test_on_a_raised_floor_the_plan_enters_higher_and_sweeps_its_planned_area():
    """The linear pile raised by 0.15 m and moved 0.3 m in (a bench a previous dig left, flat in front): at the
    planner's own start height the start would lie under the bench's surface, so the lowest entry from which the
    approach clears the bench (start height 0.15 m, within the 2 cm floor) is z0 = 0.05 m; there the plan sweeps
    the area it sweeps on the linear pile."""
    slope = math.tan(ENV.alpha)
    pile_map = _pile_map(lambda x: 0.15 + slope * np.maximum(x - 0.3, 0.0))
    x0, z0 = pile_map.place(PLAN)
    want = Pile(alpha=ENV.alpha).swept_area(PLAN.x_b, PLAN.z_b)
    assert z0 == pytest.approx(0.05)
    assert pile_map.swept_area(PLAN, x0, z0) == pytest.approx(want, rel=0.01)
    x_s, z_s, _ = PLAN.start
    assert pile_map.pile.height(x_s + x0) <= z_s + z0 + 0.02  # the approach's last leg meets no soil
    assert _pile_map(lambda x: slope * np.maximum(x, 0.0)).place(PLAN) == (0.0, 0.0)  # the untouched pile


def test_asked_for_another_area_the_plan_moves_in_or_out_on_the_untouched_pile():
    """Eq. (3) on the linear pile: a plan placed to sweep 10 % more than its own area moves into the pile (its start
    still within the 2 cm floor of the face), 10 % less out of it, both at the planner's own entry height; the area
    swept is the one asked for, the bisection ending on the side at or above it (within the grid's 5 mm steps, 1 %
    here); asked for its own area it stays at (0, 0)."""
    slope = math.tan(ENV.alpha)
    pile_map = _pile_map(lambda x: slope * np.maximum(x, 0.0))
    own = Pile(alpha=ENV.alpha).swept_area(PLAN.x_b, PLAN.z_b)
    x_s, z_s, _ = PLAN.start
    for factor, inward in ((1.1, True), (0.9, False)):
        x0, z0 = pile_map.place(PLAN, factor * own)
        assert (x0 > 0.0) == inward and z0 == 0.0
        assert factor * own <= pile_map.swept_area(PLAN, x0, z0) <= 1.02 * factor * own
        assert pile_map.pile.height(x_s + x0) <= z_s + 0.02
    assert pile_map.place(PLAN, own) == (0.0, 0.0)


def test_behind_a_wall_the_plan_moves_up_the_face_to_end_on_its_surface():
    """A previous dig left a floor at 0 and a 0.6 m wall at x = 0.6 m, the untouched 45° face above it.  Pushed in
    at the floor, the plan sweeps its area but ends ~0.3 m inside the face; moved up the face, it ends on the surface
    (within 2 cm), and where it then lies (right of the wall, on the 45° face) the map is the planner's pile shifted
    by (s, s): so x0 = z0 (the curve z0 = h(x_e + x0) − z_e with h(x) = x and z_e = x_e there), and it sweeps its
    own area.  With no lift allowed (a machine that cannot reach higher) the push at the floor stands."""
    pile_map = _pile_map(lambda x: np.where(x < 0.6, 0.0, x))
    own = Pile(alpha=ENV.alpha).swept_area(PLAN.x_b, PLAN.z_b)
    x_e, z_e = PLAN.x_b[-1], PLAN.z_b[-1]
    x0, z0 = pile_map.place(PLAN, lift_max=0.0)
    assert z0 == 0.0 and pile_map.pile.height(x_e + x0) - z_e > 0.2  # ends deep inside the face
    x0, z0 = pile_map.place(PLAN, lift_max=2.0)
    assert z0 > 0.2 and abs(pile_map.pile.height(x_e + x0) - (z_e + z0)) <= 0.02
    assert x0 == pytest.approx(z0, abs=0.01)
    assert own <= pile_map.swept_area(PLAN, x0, z0) <= 1.02 * own
    x_s, z_s, _ = PLAN.start
    assert pile_map.pile.first_above(z_s + z0 + 0.02) >= x_s + x0  # the approach's last leg meets no soil


def test_the_plan_may_be_lifted_as_far_as_the_machine_reaches_its_poses_and_its_exit():
    """DigController.plan_lift_max (what PileMap.place may lift the plan by): at that lift inverse kinematics reach
    every pose of the plan and the EXIT move's goal after it (its end backed out by exit_back, lifted by exit_lift,
    tilted to at least exit_tilt); one step higher, one of them is out of the machine's reach."""
    rig = Rig(seed=1, digs=0)
    try:
        dig = rig.loop.dig
        lift = dig.plan_lift_max
        x_e, z_e, phi_e = PLAN.positions[-1]
        goal = (x_e - LOOP.exit_back, z_e + LOOP.exit_lift, max(phi_e, LOOP.exit_tilt))
        x, z, phi = np.vstack([PLAN.positions, goal]).T
        assert 0.5 < lift < 4.0  # within the search: a limit, not its end
        inverse(MODEL, x, z + lift, phi)  # raises if not reachable
        with pytest.raises(ValueError, match="unreachable"):
            inverse(MODEL, x, z + lift + LIFT_STEP_M, phi)
    finally:
        rig.close()


def test_a_map_with_no_clear_entry_still_gives_a_finite_placement():
    """A floor 0.8 m high over the whole grid lies above every entry height (0 … 0.5 m): no start clears it, and the
    plan goes as far out as the map reaches (its left end), not to −inf."""
    pile_map = _pile_map(lambda x: np.full_like(x, 0.8))
    x0, z0 = pile_map.place(PLAN)
    assert x0 == pytest.approx(pile_map.pile.x[0] - PLAN.x_b.min()) and 0.0 <= z0 <= 0.5


def _rising_plan() -> TipPlan:
    """A plan from its linear pile's toe (0, 0) that rises at tan⁻¹ 0.45 (25°, under the 45° face, so ever deeper in
    it) for 0.4 m, bucket flat, then curls to 0.6 rad and ends on the surface at (0.5, 0.5): like the worker's
    plans, which rise from the toe at once."""
    xs = np.linspace(0.0, 0.4, 41)
    positions = np.vstack([np.column_stack([xs, 0.45 * xs, np.zeros_like(xs)]), [[0.45, 0.35, 0.3], [0.5, 0.5, 0.6]]])
    k = len(positions)
    return TipPlan(t=np.linspace(0.0, 4.0, k), positions=positions, velocities=np.zeros((k, 3)), x=np.zeros((k, 6)),
                   source="test")


def test_a_plan_that_scrapes_a_floor_and_rises_off_it_flat_leaves_the_soil_uncurled():
    """leaves_uncurled by hand, on a floor at 0 in front of a 45° face from x = 0.3 m.  Started on the floor at x = 0
    the approach's leg runs along it (0 m above it: within the 1 cm margin), and the plan, rising at 0.45, is 1 cm
    above it 2.2 cm on, bucket flat: True (and False with no tilt too flat to spill).  Started 2 cm above the floor at
    x = 0.28 m, the leg and the path stay 2–2.9 cm above the floor; the path meets the face at x = 0.353 m
    (0.02 + 0.45 (x − 0.28) = x − 0.3), stays in it and leaves it only in its last segment, curling from 0.3 to
    0.6 rad: False.  On the plan's own pile the leg runs at the toe's height over the flat ground in front of it and the
    path stays in the pile to its end on the surface: False."""
    plan = _rising_plan()
    floor = _pile_map(lambda x: np.maximum(x - 0.3, 0.0))
    assert floor.leaves_uncurled(plan, 0.0, 0.0, approach=0.3, spill_tilt=0.3)
    assert not floor.leaves_uncurled(plan, 0.0, 0.0, approach=0.3, spill_tilt=-math.inf)
    assert not floor.leaves_uncurled(plan, 0.28, 0.02, approach=0.3, spill_tilt=0.3)
    own = _pile_map(lambda x: np.maximum(x, 0.0))
    assert not own.leaves_uncurled(plan, 0.0, 0.0, approach=0.3, spill_tilt=0.3)


def test_on_a_floor_at_the_start_height_the_plan_is_placed_to_meet_the_face_clear_of_the_floor():
    """The map of a third dig: a floor at 0 that the first dig left, the face from x = 0.3 m.  Asked for 60 % of its
    area (eq. 3 with a fill factor above 1), the rising plan at its lowest entry (z0 = 0) is moved out of the face
    onto the floor, 4.9 cm in front of it: its approach scrapes the floor, and the plan rises off it flat (2.2 cm
    above it at the face's foot) before it meets the face (the previous test).  Placed with the rule, it is raised off the floor by less than one
    entry step (5 cm), does not lift off, and sweeps the area asked (to the bisection's 2 %); with the rule off
    (spill_tilt −inf), the placement on the floor."""
    plan = _rising_plan()
    pile_map = _pile_map(lambda x: np.maximum(x - 0.3, 0.0))
    want = 0.6 * Pile(alpha=ENV.alpha).swept_area(plan.x_b, plan.z_b)
    x0, z0 = pile_map.place(plan, want, approach=0.3, spill_tilt=0.3)
    assert 0.0 < z0 < 0.05 and not pile_map.leaves_uncurled(plan, x0, z0, approach=0.3, spill_tilt=0.3)
    assert want <= pile_map.swept_area(plan, x0, z0) <= 1.02 * want
    x0, z0 = pile_map.place(plan, want, approach=0.3, spill_tilt=-math.inf)
    assert z0 == 0.0 and x0 < 0.26 and pile_map.leaves_uncurled(plan, x0, z0, approach=0.3, spill_tilt=0.3)


def test_placement_refuses_a_raise_step_it_cannot_use():
    """raise_step must lie in (0, entry_step] and lift_off_tries be at least 1 (else the search has no heights)."""
    pile_map = _pile_map(lambda x: np.maximum(x - 0.3, 0.0))
    for kwargs in ({"raise_step": 0.0}, {"raise_step": 0.2}, {"lift_off_tries": 0}):
        with pytest.raises(ValueError, match="raise_step"):
            pile_map.place(PLAN, **kwargs)
