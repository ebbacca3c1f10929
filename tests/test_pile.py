"""The pile height map (wlctl/soil/surface.py: cutting along a tip path) and the simulated payload (wlctl/sim/pile.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wlctl.sim.pile import PayloadTracker
from wlctl.soil import geometry, synthetic
from wlctl.soil.surface import Pile

ALPHA = 0.785
G = 9.81  # m/s², gravity as the paper takes it (written here, not imported from the code under test)
FEW = settings(deadline=None, max_examples=40)


def brute_lowest(grid, px, pz):
    """Lowest path height at each node by looping over the segments (reference for Pile.lowest_tip)."""
    px, pz = np.atleast_1d(px), np.atleast_1d(pz)
    if len(px) == 1:
        px, pz = np.repeat(px, 2), np.repeat(pz, 2)
    low = np.full(grid.shape, np.inf)
    for k in range(len(px) - 1):
        x0, x1, z0, z1 = px[k], px[k + 1], pz[k], pz[k + 1]
        inside = (grid >= min(x0, x1)) & (grid <= max(x0, x1))
        # on a segment hypothesis made ~1e-300 m long, the division overflows only at nodes outside it (discarded)
        with np.errstate(over="ignore", invalid="ignore"):
            z = np.full(grid.shape, min(z0, z1)) if x0 == x1 else z0 + (grid - x0) / (x1 - x0) * (z1 - z0)
        low = np.where(inside, np.minimum(low, z), low)
    return low


def check_cut(pile, px, pz):
    old = pile.z.copy()
    area = pile.cut(px, pz)
    new = pile.z
    lowest = brute_lowest(pile.x, px, pz)
    below = lowest < old
    assert np.all(new <= old)
    assert np.array_equal(new < old, below)  # strictly lower exactly where the tip passed below the surface
    assert np.array_equal(new[~below], old[~below])  # identical elsewhere
    np.testing.assert_allclose(new[below], lowest[below], rtol=0, atol=1e-12)
    assert area == pytest.approx(np.trapezoid(old - new, pile.x), rel=0, abs=1e-9)
    return area


def test_default_pile_is_the_linear_pile_on_a_5_mm_grid():
    pile = Pile()
    assert pile.x[0] == -1.0 and pile.x[-1] == 4.0 and np.allclose(np.diff(pile.x), 0.005)
    x = np.linspace(-1.0, 4.0, 777)
    np.testing.assert_allclose(pile.height(x), geometry.pile_height(x, ALPHA), rtol=0, atol=1e-12)
    assert pile.height(-5.0) == 0.0 and pile.height(9.0) == pytest.approx(4.0 * math.tan(ALPHA))  # flat beyond
    np.testing.assert_allclose(pile.depth(np.array([0.5, 0.5, -0.5]), np.array([0.1, 1.0, -0.2])),
                               [0.5 * math.tan(ALPHA) - 0.1, 0.0, 0.2], atol=1e-12)


def test_local_slope_of_the_linear_pile():
    pile = Pile()
    np.testing.assert_allclose(pile.local_slope(np.array([0.5, 1.0, 3.0])), ALPHA, atol=1e-9)
    np.testing.assert_allclose(pile.local_slope(np.array([-0.5, -0.1])), 0.0, atol=1e-12)
    assert 0 < pile.local_slope(0.0) < ALPHA  # the toe's kink, seen over the span


def test_cut_along_the_reference_dig():
    pile = Pile()
    t, x, z, _ = synthetic.REFERENCE_PATH.pose(500, ALPHA)
    area = check_cut(pile, x, z)
    # a monotone path removes the swept area ∫ (p(x) − z_tip(x)) dx (to the grid's resolution)
    swept = np.trapezoid(geometry.depth(x, z, ALPHA), x)
    assert area == pytest.approx(swept, rel=2e-3)
    assert pile.cut(x, z) == 0.0  # the same path again removes nothing
    # the next dig meets the surface the last one left
    t2, x2, z2, _ = synthetic.NEXT_PATH.pose(400, ALPHA)
    check_cut(pile, x2, z2)


def test_record_geometry_is_the_map_queries_with_the_rake_clipped_to_the_fee_range():
    """Pile.record_geometry (the controller's dig record and the studies' dig cases): per pose the depth, the contact
    length, ρ₀ − Φ clipped to [RHO_MIN, π − RHO_MIN] and the local slope; one pose gives floats, several arrays."""
    from wlctl.soil.forces import RHO_MIN

    pile = Pile(alpha=0.6)
    pile.cut(np.array([0.2, 0.6, 1.0]), np.array([0.2, 0.15, 0.55]))
    x = np.array([0.1, 0.4, 0.7, 0.9, 1.5])
    z = np.array([0.0, 0.1, 0.2, 0.3, 2.0])  # the last pose is above the surface
    tilt = np.array([0.0, 0.3, 0.9, 1.5, 0.2])  # 1.5 rad curls past the 1.0 rad chord: ρ clipped to RHO_MIN
    d, l_t, rho, slope = pile.record_geometry(x, z, tilt, 1.0, 0.8, 0.05)
    np.testing.assert_array_equal(d, pile.depth(x, z))
    np.testing.assert_array_equal(rho, np.clip(1.0 - tilt, RHO_MIN, math.pi - RHO_MIN))
    assert rho[3] == RHO_MIN
    np.testing.assert_array_equal(slope, pile.local_slope(x, 0.05))
    assert np.array_equal(l_t > 0, d > 0) and np.all(d[:-1] > 0) and d[-1] == 0.0
    for k in range(len(x)):
        one = pile.record_geometry(x[k], z[k], tilt[k], 1.0, 0.8, 0.05)
        assert all(isinstance(v, float) for v in one)
        assert one == (d[k], l_t[k], rho[k], slope[k])
        assert one[1] == pile.contact_length(x[k], z[k], rho[k], 0.8)


def test_path_above_the_surface_removes_nothing():
    pile = Pile()
    old = pile.z.copy()
    assert pile.cut([0.2, 0.6, 1.0], [2.0, 2.5, 3.0]) == 0.0
    assert np.array_equal(pile.z, old)


def test_vertical_and_backtracking_paths():
    pile = Pile()
    x0 = pile.x[300]  # a grid node
    check_cut(pile, [x0, x0, x0 + 0.1, x0 - 0.05], [x0 * math.tan(ALPHA) + 0.1, -0.2, 0.3, 0.0])
    assert pile.z[300] == pytest.approx(-0.2, abs=1e-12)


@FEW
@given(st.lists(st.tuples(st.floats(-1.2, 4.2), st.floats(-0.5, 3.5)), min_size=1, max_size=12))
def test_cut_property(points):
    pile = Pile()
    px, pz = (np.array(v) for v in zip(*points))
    check_cut(pile, px, pz)
    check_cut(pile, px[::-1] + 0.013, pz[::-1] - 0.1)  # a second dig on the cut surface


def test_bad_input_is_rejected():
    pile = Pile()
    with pytest.raises(ValueError):
        pile.cut([0.0, np.nan], [0.0, 0.0])
    with pytest.raises(ValueError):
        pile.cut([0.0, 1.0], [0.0])
    with pytest.raises(ValueError):
        Pile(alpha=math.pi / 2)
    with pytest.raises(ValueError):
        Pile.from_heights([0.0, 0.0, 1.0], [0.0, 0.0, 0.0])


# --------------------------------------------------------------------------- payload


def test_payload_accumulates_the_removed_material():
    pile = Pile()
    payload = PayloadTracker(gamma=1600.0, w=1.69, capacity_m3=5.0)
    t, x, z, _ = synthetic.REFERENCE_PATH.pose(500, ALPHA)
    for k in range(1, len(t)):
        payload.update(t[k] - t[k - 1], pile.cut(x[k - 1:k + 1], z[k - 1:k + 1]), tilt=0.0, lifted=False)
    rate = geometry.payload_rate(np.gradient(x, t), x, z, ALPHA, 1600.0, 1.69)
    assert payload.mass == pytest.approx(np.trapezoid(rate, t), rel=3e-3)  # the paper's ṁ_p, integrated
    assert payload.spilled == 0.0 and payload.collected == payload.mass
    assert payload.W_load == pytest.approx(G * payload.mass)


def test_payload_spills_above_capacity():
    payload = PayloadTracker(gamma=1600.0, w=1.69, capacity_m3=0.9)
    assert payload.capacity_kg == pytest.approx(1440.0)
    assert payload.add_area(0.3) == 0.0  # 811 kg
    over = payload.add_area(0.3)  # another 811 kg: 182 kg too much
    assert over == pytest.approx(2 * 1600 * 1.69 * 0.3 - 1440.0)
    assert payload.mass == pytest.approx(1440.0) and payload.spilled == pytest.approx(over)
    assert payload.collected == pytest.approx(payload.mass + payload.spilled)
    assert payload.empty() == pytest.approx(1440.0) and payload.mass == 0.0


def test_payload_spills_when_lifted_below_the_level_tilt():
    payload = PayloadTracker(gamma=1600.0, w=1.69, level_tilt_rad=0.2, spill_rate_per_s=0.3)
    payload.add_area(0.2)
    m0 = payload.mass
    assert payload.step(1.0, tilt=0.1, lifted=False) == 0.0  # in the pile: no spill
    assert payload.step(1.0, tilt=0.5, lifted=True) == 0.0  # curled back: holds
    lost = payload.step(1.0, tilt=0.1, lifted=True)
    assert lost == pytest.approx(m0 * (1 - math.exp(-0.3)))
    other = PayloadTracker(gamma=1600.0, w=1.69, level_tilt_rad=0.2, spill_rate_per_s=0.3)
    other.add_area(0.2)
    for _ in range(100):
        other.step(0.01, tilt=0.1, lifted=True)
    assert other.mass == pytest.approx(payload.mass, rel=1e-12)  # independent of the step size
    assert payload.mass + payload.spilled == pytest.approx(m0)
