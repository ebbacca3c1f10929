"""SoilParams: its vector and dict forms (PARAM_NAMES order), the checks, and unchecked instances of symbols/arrays."""

import casadi as ca
import numpy as np
import pytest

from wlctl.soil.params import PARAM_NAMES, SoilParams

SOIL = SoilParams(gamma=1850.0, C=518.0, C_a=53.8, phi=0.075, delta=0.609, k_c=1930.0, k_phi=190.0, n=0.94)
#: The same soil written out in the order of the paper's θ = [γ, C, C_a, φ, δ, k_c, k_φ, n] (eq. 9).
VECTOR = [1850.0, 518.0, 53.8, 0.075, 0.609, 1930.0, 190.0, 0.94]


def test_the_vector_form_is_the_papers_theta_order():
    assert PARAM_NAMES == ("gamma", "C", "C_a", "phi", "delta", "k_c", "k_phi", "n")
    assert SOIL.as_array().tolist() == VECTOR and list(SOIL.as_tuple()) == VECTOR
    assert SoilParams.from_array(VECTOR) == SOIL


def test_the_dict_form_round_trips_and_is_checked():
    assert SOIL.as_dict() == dict(zip(PARAM_NAMES, VECTOR))
    assert SoilParams.from_dict(SOIL.as_dict()) == SOIL
    with pytest.raises(TypeError):
        SoilParams.from_dict({k: v for k, v in SOIL.as_dict().items() if k != "n"})
    with pytest.raises(TypeError):
        SoilParams.from_dict({**SOIL.as_dict(), "psi": 1.0})
    with pytest.raises(ValueError, match="SoilParams.C must be >= 0"):
        SoilParams.from_dict({**SOIL.as_dict(), "C": -1.0})
    with pytest.raises(ValueError, match="finite"):
        SoilParams.from_dict({**SOIL.as_dict(), "phi": float("nan")})


def test_replace_changes_one_parameter_and_checks_it():
    assert SOIL.replace(delta=0.3).as_tuple() == (*VECTOR[:4], 0.3, *VECTOR[5:])
    with pytest.raises(ValueError, match="gamma"):
        SOIL.replace(gamma=0.0)


def test_unchecked_holds_casadi_symbols_and_arrays_as_they_are():
    p = ca.SX.sym("p", len(PARAM_NAMES))
    symbols = ca.vertsplit(p)
    soil = SoilParams.unchecked(symbols)
    assert all(ca.is_equal(getattr(soil, name), symbols[i]) for i, name in enumerate(PARAM_NAMES))
    delta = ca.Function("delta", [p], [soil.delta])
    assert float(delta(VECTOR)) == SOIL.delta
    many = SoilParams.unchecked([np.array([v, -v]) for v in VECTOR])  # a negative soil: not checked here
    np.testing.assert_array_equal(many.C, [518.0, -518.0])
    with pytest.raises(ValueError, match="expected 8 soil parameters"):
        SoilParams.unchecked(VECTOR[:7])
