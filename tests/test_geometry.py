"""Dig geometry: pile surface, depth, contact length, payload rate; numpy and CasADi alike."""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from wlctl.soil import geometry

G = 9.81  # m/s², standard gravity (textbook value; the model's own constant is not imported)

SETTINGS = settings(deadline=None, max_examples=150)
slopes = st.floats(0.0, 1.3)
xs = st.floats(-2.0, 5.0)


def surface(x, alpha):
    """The default pile written out: ground z = 0 for x < 0, slope z = x tan(alpha) for x >= 0."""
    return np.where(np.asarray(x) >= 0, np.asarray(x) * np.tan(alpha), 0.0)


@st.composite
def buried_tips(draw, alpha_max=1.3):
    """(x_b, z_b, rho, alpha, d): a tip at depth d > 0 whose blade leaves the soil (rho + alpha < pi)."""
    alpha = draw(st.floats(0.0, alpha_max))
    rho = draw(st.floats(0.05, np.pi - alpha - 0.05))
    x_b = draw(xs)
    d = draw(st.floats(1e-4, 1.5))
    return x_b, float(surface(x_b, alpha)) - d, rho, alpha, d


# --------------------------------------------------------------------------- surface and depth


@SETTINGS
@given(x=xs, alpha=slopes)
def test_pile_height_is_the_ground_then_the_slope(x, alpha):
    h = geometry.pile_height(x, alpha)
    if x <= 0:
        assert h == 0.0
    else:
        assert h == pytest.approx(x * np.tan(alpha), rel=1e-15)
    assert h >= 0


def test_pile_height_vectorised():
    x = np.array([-1.0, 0.0, 0.5, 2.0])
    np.testing.assert_allclose(geometry.pile_height(x, np.pi / 4), [0.0, 0.0, 0.5, 2.0], rtol=1e-15)


@SETTINGS
@given(x=xs, alpha=slopes, h=st.floats(0.0, 3.0))
def test_depth_is_zero_on_and_above_the_surface(x, alpha, h):
    assert geometry.depth(x, float(surface(x, alpha)) + h, alpha) == 0.0


@SETTINGS
@given(x=xs, alpha=slopes, d=st.floats(1e-6, 3.0))
def test_depth_is_the_vertical_distance_below_the_surface(x, alpha, d):
    z = float(surface(x, alpha)) - d
    assert geometry.depth(x, z, alpha) == pytest.approx(d, rel=1e-12, abs=1e-14 * (1 + abs(z)))


def test_depth_examples():
    # 45 deg pile: the tip at (1, 0.7) is 0.3 m below (1, 1); at (-1, -0.2) it is 0.2 m below ground.
    np.testing.assert_allclose(geometry.depth(np.array([1.0, -1.0, 1.0]), np.array([0.7, -0.2, 1.2]), np.pi / 4), [0.3, 0.2, 0.0], atol=1e-15)


# --------------------------------------------------------------------------- contact length


def exit_point(x_b, z_b, rho, s):
    return x_b - s * np.cos(rho), z_b + s * np.sin(rho)


@SETTINGS
@given(tip=buried_tips())
def test_blade_leaves_the_soil_on_the_surface(tip):
    x_b, z_b, rho, alpha, d = tip
    s = float(geometry.contact_length(x_b, z_b, rho, alpha, blade_length=1e9))
    assert s > 0
    x_a, z_a = exit_point(x_b, z_b, rho, s)
    scale = 1 + abs(x_b) + abs(z_b) + s
    assert z_a == pytest.approx(float(surface(x_a, alpha)), abs=1e-12 * scale * (1 + np.tan(alpha)))
    # ... and it is the first exit: a point half way along the blade is still below the surface.
    x_m, z_m = exit_point(x_b, z_b, rho, s / 2)
    assert z_m < float(surface(x_m, alpha)) + 1e-12 * scale * (1 + np.tan(alpha))


@SETTINGS
@given(tip=buried_tips())
def test_contact_length_on_the_slope_is_d_cos_alpha_over_sin_rho_plus_alpha(tip):
    x_b, z_b, rho, alpha, d = tip
    s_slope = d * np.cos(alpha) / np.sin(rho + alpha)
    assume(x_b >= 0 and x_b - s_slope * np.cos(rho) >= 1e-9)  # tip under the slope, blade crosses the slope
    assert geometry.contact_length(x_b, z_b, rho, alpha, 1e9) == pytest.approx(s_slope, rel=1e-11, abs=1e-13)


@SETTINGS
@given(tip=buried_tips(), blade_length=st.floats(0.05, 2.0))
def test_contact_length_is_capped_at_the_blade_length(tip, blade_length):
    x_b, z_b, rho, alpha, _ = tip
    free = float(geometry.contact_length(x_b, z_b, rho, alpha, 1e9))
    capped = float(geometry.contact_length(x_b, z_b, rho, alpha, blade_length))
    assert capped == min(free, blade_length)


def test_contact_length_examples():
    # 45 deg pile, tip 0.3 m deep at x = 1, blade at 45 deg: L_t = 0.3 cos45 / sin90.
    z = 1.0 - 0.3
    assert geometry.contact_length(1.0, z, np.pi / 4, np.pi / 4, 1.0) == pytest.approx(0.3 / np.sqrt(2), rel=1e-14)
    assert geometry.contact_length(1.0, z, np.pi / 4, np.pi / 4, 0.1) == 0.1
    # Ground crossing: tip 0.2 m below level ground at x = -1, vertical blade.
    assert geometry.contact_length(-1.0, -0.2, np.pi / 2, 0.5, 1.0) == pytest.approx(0.2, rel=1e-14)


@SETTINGS
@given(x=xs, alpha=slopes, rho=st.floats(0.05, np.pi - 0.05), h=st.floats(0.0, 2.0))
def test_contact_length_is_zero_at_zero_depth_and_above(x, alpha, rho, h):
    assume(rho + alpha < np.pi - 0.05)
    z = float(surface(x, alpha)) + h
    assert geometry.contact_length(x, z, rho, alpha, 1.0) == 0.0


def test_blade_shallower_than_the_slope_stays_in_contact():
    alpha, rho, d = 0.6, 2.7, 0.2
    x_b = 1.0
    z_b = x_b * np.tan(alpha) - d
    # every point of the 1 m blade is below the surface ...
    s = np.linspace(0.0, 1.0, 101)
    x_a, z_a = exit_point(x_b, z_b, rho, s)
    assert np.all(z_a < surface(x_a, alpha))
    # ... so the whole blade is in contact
    assert geometry.contact_length(x_b, z_b, rho, alpha, 1.0) == 1.0


# --------------------------------------------------------------------------- rake, payload, surcharge


def test_rake_angle_is_rho0_minus_tilt():
    np.testing.assert_allclose(geometry.rake_angle(np.array([0.0, 0.3, -0.2]), 1.0), [1.0, 0.7, 1.2], rtol=1e-15)


@SETTINGS
@given(x_dot=st.floats(-2.0, 2.0), tip=buried_tips(), gamma=st.floats(1200.0, 2500.0), w=st.floats(0.5, 4.0))
def test_payload_rate_is_gamma_w_xdot_depth(x_dot, tip, gamma, w):
    x_b, z_b, _, alpha, d = tip
    rate = geometry.payload_rate(x_dot, x_b, z_b, alpha, gamma, w)
    assert rate == pytest.approx(gamma * w * x_dot * d, rel=1e-11, abs=1e-9)
    assert np.sign(rate) == np.sign(x_dot) or abs(rate) < 1e-9
    assert geometry.payload_rate(x_dot, x_b, float(surface(x_b, alpha)) + 0.1, alpha, gamma, w) == 0.0


def test_payload_rate_units_kg_per_s():
    """1500 kg/m^3 * 2 m * 0.5 m/s * 0.2 m = 300 kg/s."""
    x = 1.0
    assert geometry.payload_rate(0.5, x, x * np.tan(0.5) - 0.2, 0.5, 1500.0, 2.0) == pytest.approx(300.0, rel=1e-12)


def test_integrated_payload_is_the_swept_cross_section_times_gamma_w():
    """A tip moving horizontally at z = -0.1 m from x = -0.5 to 1 m under a 30 deg pile."""
    alpha, z, gamma, w, speed = np.pi / 6, -0.1, 1850.0, 1.69, 0.4
    t = np.linspace(0.0, 1.5 / speed, 30001)
    x = -0.5 + speed * t
    rate = geometry.payload_rate(np.full_like(t, speed), x, np.full_like(t, z), alpha, gamma, w)
    mass = np.trapezoid(rate, t)
    area = 0.1 * 1.5 + 0.5 * np.tan(alpha) * 1.0**2  # rectangle under the tip line + triangle of the slope
    assert mass == pytest.approx(gamma * w * area, rel=1e-6)
    assert geometry.surcharge(mass) == pytest.approx(G * mass, rel=1e-15)


def test_surcharge_is_weight_in_newton():
    np.testing.assert_allclose(geometry.surcharge(np.array([0.0, 150.0])), [0.0, 150.0 * 9.81], rtol=1e-15)


# --------------------------------------------------------------------------- CasADi


def payload_rate_paper_soil(x_dot, x_b, z_b, alpha):
    return geometry.payload_rate(x_dot, x_b, z_b, alpha, 1850.0, 1.69)


GEOMETRY_FUNCTIONS = (geometry.pile_height, geometry.depth, geometry.rake_angle, geometry.contact_length,
                      payload_rate_paper_soil, geometry.surcharge)


@functools.lru_cache(maxsize=None)
def casadi_version(fn):
    args = [ca.SX.sym(f"a{i}") for i in range(fn.__code__.co_argcount)]
    out = fn(*args)
    assert isinstance(out, ca.SX)
    return ca.Function(fn.__name__, args, [out])


@SETTINGS
@given(tip=buried_tips(), lift=st.sampled_from([0.0, -0.5, 1.0]), blade_length=st.floats(0.1, 2.0), x_dot=st.floats(-1.0, 1.0))
def test_every_geometry_function_evaluates_on_casadi_sx(tip, lift, blade_length, x_dot):
    """``lift``: 0 keeps the drawn depth, -0.5 puts the tip 0.5 m deep, 1.0 lifts it 1 m above the surface (d = 0)."""
    x_b, z_b, rho, alpha, d = tip
    z_b = z_b + (d + lift if lift else 0.0)
    arguments = [(x_b, alpha), (x_b, z_b, alpha), (0.3, rho), (x_b, z_b, rho, alpha, blade_length), (x_dot, x_b, z_b, alpha), (d,)]
    for fn, args in zip(GEOMETRY_FUNCTIONS, arguments):
        symbolic = float(casadi_version(fn)(*args))
        numeric = float(fn(*args))
        assert symbolic == pytest.approx(numeric, rel=1e-13, abs=1e-13), fn.__name__
