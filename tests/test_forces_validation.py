"""soil_forces input validation: bad numbers in, ValueError out; admissible numbers in, finite forces out."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wlctl.soil.beta import BETA_MIN, RULES, SIN_MARGIN
from wlctl.soil.forces import RHO_MIN, SAMPLE_FIELDS, soil_forces
from wlctl.soil.params import BOUNDS, PARAM_NAMES, SoilParams

W, B = 1.69, 0.03
GOOD_SAMPLE = {"d": 0.3, "L_t": 0.25, "rho": 1.0, "alpha": 0.785, "W_load": 500.0}
GOOD_THETA = SoilParams(gamma=1850.0, C=518.0, C_a=53.8, phi=0.075, delta=0.609, k_c=1930.0, k_phi=190.0, n=0.94)
NON_FINITE = [np.nan, np.inf, -np.inf]


def bad_theta(**changes):
    """GOOD_THETA with ``changes``, not checked by SoilParams: what soil_forces itself must reject."""
    return SoilParams.unchecked([changes.get(name, getattr(GOOD_THETA, name)) for name in PARAM_NAMES])


def bad_sample_cases():
    for name in SAMPLE_FIELDS:
        for value in NON_FINITE:
            yield name, value, "NaN or inf"
    for name in ("d", "L_t", "W_load"):
        yield name, -1e-9, ">= 0"
        yield name, -1.0, ">= 0"
    for value in (0.0, -0.1, np.pi, 4.0):
        yield "rho", value, r"\[0.01, pi - 0.01\]"
    for value in (-1e-9, np.pi / 2, 2.0):
        yield "alpha", value, r"\[0, pi/2\)"


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize(("name", "value", "why"), list(bad_sample_cases()))
def test_bad_sample_value_is_rejected(rule, name, value, why):
    with pytest.raises(ValueError, match=rf"{name}.*{why}"):
        soil_forces({**GOOD_SAMPLE, name: value}, GOOD_THETA, W, B, rule)


@pytest.mark.parametrize("name", SAMPLE_FIELDS)
@pytest.mark.parametrize("value", [np.nan, np.inf, -1.0])
def test_one_bad_element_in_an_array_is_enough(name, value):
    if value == -1.0 and name == "rho":
        value = 0.0
    sample = {k: np.full(50, v, dtype=float) for k, v in GOOD_SAMPLE.items()}
    sample[name][37] = value
    with pytest.raises(ValueError):
        soil_forces(sample, GOOD_THETA, W, B)


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize("name", PARAM_NAMES)
@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf, -1e-12, -1.0])
def test_bad_soil_parameter_is_rejected(rule, name, value):
    with pytest.raises(ValueError, match=f"soil parameter '{name}' must be finite and >= 0"):
        soil_forces(GOOD_SAMPLE, bad_theta(**{name: value}), W, B, rule)


def test_array_valued_soil_parameter_with_one_nan_is_rejected():
    sample = {k: np.full(4, v) for k, v in GOOD_SAMPLE.items()}
    with pytest.raises(ValueError, match="'C'"):
        soil_forces(sample, bad_theta(C=np.array([1.0, 2.0, np.nan, 3.0])), W, B)


def test_good_inputs_pass_and_give_finite_positive_forces():
    f_t, f_n = soil_forces(GOOD_SAMPLE, GOOD_THETA, W, B)
    assert np.isfinite(f_t) and np.isfinite(f_n) and f_t > 0 and f_n > 0


def test_validation_does_not_mutate_the_inputs():
    sample = {k: np.array([v, v]) for k, v in GOOD_SAMPLE.items()}
    before = {k: v.copy() for k, v in sample.items()}
    soil_forces(sample, GOOD_THETA, W, B, "min_total_force")
    for k in sample:
        np.testing.assert_array_equal(sample[k], before[k])


# --------------------------------------------------------------------------- finite out


def boundary_floats(lo, hi):
    """Floats in [lo, hi] with the ends themselves drawn often."""
    return st.one_of(st.sampled_from([lo, hi]), st.floats(lo, hi))


@st.composite
def admissible_inputs(draw):
    """Anything the validation accepts and the beta interval admits, theta in the identification bounds."""
    theta = SoilParams(**{name: draw(boundary_floats(*BOUNDS[name])) for name in PARAM_NAMES})
    size = draw(st.integers(1, 8))
    rho_top = np.pi - SIN_MARGIN - BETA_MIN - 1e-9 - theta.phi - theta.delta
    column = lambda s: np.array(draw(st.lists(s, min_size=size, max_size=size)))  # noqa: E731
    sample = {
        "d": column(boundary_floats(0.0, 3.0)),
        "L_t": column(boundary_floats(0.0, 3.0)),
        "rho": column(boundary_floats(RHO_MIN, rho_top)),
        "alpha": column(boundary_floats(0.0, np.pi / 2 - BETA_MIN - 1e-9)),
        "W_load": column(boundary_floats(0.0, 1e6)),
    }
    return sample, theta


@pytest.mark.parametrize("rule", RULES)
@settings(deadline=None, max_examples=120)
@given(case=admissible_inputs(), w=boundary_floats(0.5, 5.0), b=boundary_floats(0.005, 0.2))
def test_admissible_inputs_give_finite_forces(rule, case, w, b):
    sample, theta = case
    with np.errstate(over="raise", divide="raise", invalid="raise"):  # not even masked NaN/inf inside
        f_t, f_n = soil_forces(sample, theta, w, b, rule)
    assert f_t.shape == f_n.shape == sample["d"].shape
    assert np.all(np.isfinite(f_t)) and np.all(np.isfinite(f_n))


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize(("rho", "c_a"), [(1e-310, 0.0), (5e-324, 53.8), (1e-306, 2500.0), (0.0099, 53.8)])
def test_tiny_positive_rake_is_rejected(rule, rho, c_a):
    """N_a ∝ 1/sinρ would overflow to NaN/inf: rakes below RHO_MIN are a clear error."""
    with pytest.raises(ValueError, match="rake angle"):
        soil_forces({**GOOD_SAMPLE, "rho": rho}, GOOD_THETA.replace(C_a=c_a), W, B, rule)


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize("c_a", [0.0, 2500.0])
def test_smallest_admissible_rake_gives_finite_forces(rule, c_a):
    with np.errstate(over="raise", divide="raise", invalid="raise"):
        f_t, f_n = soil_forces({**GOOD_SAMPLE, "rho": RHO_MIN}, GOOD_THETA.replace(C_a=c_a), W, B, rule)
    assert np.isfinite(f_t) and np.isfinite(f_n)
