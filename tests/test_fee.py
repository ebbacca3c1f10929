"""The FEE of the paper, eqs. (1)-(8): N-factors, textbook limits, force properties, CasADi parity.

The reference for the N-factors is the paper's own cotangent form (eqs. 5-8), written out here
independently of :mod:`wlctl.soil.fee`, which implements the equivalent closed sin-forms.
"""

from __future__ import annotations

import functools
import warnings

import casadi as ca
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from wlctl.soil import beta as beta_mod
from wlctl.soil import geometry
from wlctl.soil.fee import bekker_pressure, n_factors
from wlctl.soil.forces import RHO_MIN, SAMPLE_FIELDS, soil_forces
from wlctl.soil.params import BOUNDS, PARAM_NAMES, SoilParams

G = 9.81  # m/s², standard gravity (textbook value; the model's own constant is not imported)

BETA_MIN = beta_mod.BETA_MIN
EPS = beta_mod.SIN_MARGIN
RULES = beta_mod.RULES
W, B = 1.69, 0.03  # the paper's bucket width and blade thickness, m

SETTINGS = settings(deadline=None, max_examples=150)
FEW = settings(deadline=None, max_examples=60)


def cot(x):
    return np.cos(x) / np.sin(x)


def paper_n_factors(alpha, beta, rho, delta, phi):
    """Eqs. (5)-(8) literally, with D = cos(rho+delta) + sin(rho+delta) cot(beta+phi)."""
    D = np.cos(rho + delta) + np.sin(rho + delta) * cot(beta + phi)
    n_gamma = (cot(beta) - np.tan(alpha)) * (np.cos(alpha) + np.sin(alpha) * cot(beta + phi)) / (2.0 * D)
    n_c = (1.0 + cot(beta) * cot(beta + phi)) / D
    n_a = (1.0 - cot(rho) * cot(beta + phi)) / D
    n_q = (np.cos(alpha) + np.sin(alpha) * cot(beta + phi)) / D
    return n_gamma, n_c, n_a, n_q


def natural_scales(alpha, beta, rho, delta, phi):
    """The magnitude each factor is computed against (its denominators with numerators of size 1).

    A factor that is close to zero through cancellation (e.g. N_gamma near beta = pi/2 - alpha)
    can only be compared to absolute precision of this size; elsewhere rtol applies.
    """
    s = abs(np.sin(rho + delta + beta + phi))
    return (1.0 / (2 * np.sin(beta) * np.cos(alpha) * s), 1.0 / (np.sin(beta) * s), 1.0 / (np.sin(rho) * s), 1.0 / s)


@st.composite
def admissible_angles(draw):
    """(alpha, beta, rho, delta, phi) with beta anywhere in the admissible interval [beta_min, beta_hi]."""
    phi = draw(st.floats(*BOUNDS["phi"]))
    delta = draw(st.floats(*BOUNDS["delta"]))
    alpha = draw(st.floats(0.0, np.pi / 2 - BETA_MIN - 1e-3))
    rho = draw(st.floats(1e-3, np.pi - EPS - BETA_MIN - 1e-3 - phi - delta))
    hi = min(np.pi / 2 - alpha, np.pi - EPS - (rho + delta + phi))
    beta = BETA_MIN + draw(st.floats(0.0, 1.0)) * (hi - BETA_MIN)
    return alpha, beta, rho, delta, phi


# --------------------------------------------------------------------------- (1) N-factors


@SETTINGS
@given(admissible_angles())
def test_n_factors_match_paper_cot_forms(angles):
    ours = n_factors(*angles)
    paper = paper_n_factors(*angles)
    for name, a, p, scale in zip(("N_gamma", "N_c", "N_a", "N_q"), ours, paper, natural_scales(*angles)):
        np.testing.assert_allclose(a, p, rtol=1e-12, atol=1e-12 * scale, err_msg=f"{name} at {angles}")


def test_n_factors_match_paper_on_a_vectorised_grid():
    alpha, beta, rho, delta, phi = np.meshgrid(
        [0.0, 0.3, 0.785], [0.1, 0.4, 0.7], [0.3, 1.0, 1.6], [0.0, 0.609], [0.0, 0.075, 0.5], indexing="ij"
    )
    ours = n_factors(alpha, beta, rho, delta, phi)
    paper = paper_n_factors(alpha, beta, rho, delta, phi)
    for a, p in zip(ours, paper):
        assert a.shape == alpha.shape
        np.testing.assert_allclose(a, p, rtol=1e-12, atol=1e-13)


def test_n_factors_at_a_vertical_failure_plane_direction():
    """beta + phi = pi/2, where cot(beta + phi) = 0 and the sin-forms have no special case."""
    alpha, rho, delta, phi = 0.2, 0.4, 0.1, 0.6
    beta = np.pi / 2 - phi
    np.testing.assert_allclose(n_factors(alpha, beta, rho, delta, phi), paper_n_factors(alpha, beta, rho, delta, phi), rtol=1e-12)


# --------------------------------------------------------------------------- (2) textbook limits


@SETTINGS
@given(admissible_angles())
def test_horizontal_surface_surcharge_factor(angles):
    _, beta, rho, delta, phi = angles
    n_q = n_factors(0.0, beta, rho, delta, phi)[3]
    np.testing.assert_allclose(n_q, np.sin(beta + phi) / np.sin(rho + delta + beta + phi), rtol=1e-13)


@SETTINGS
@given(admissible_angles())
def test_frictionless_soil_and_blade(angles):
    """phi = delta = 0: the factors reduce to plain trigonometry and N_c - N_a = cot(beta)/sin(rho)."""
    alpha, beta, rho, _, _ = angles
    n_gamma, n_c, n_a, n_q = n_factors(alpha, beta, rho, 0.0, 0.0)
    s = np.sin(rho + beta)
    np.testing.assert_allclose(n_q, np.sin(alpha + beta) / s, rtol=1e-13)
    np.testing.assert_allclose(n_c, 1.0 / (np.sin(beta) * s), rtol=1e-13)
    np.testing.assert_allclose(n_a, -np.cos(rho + beta) / (np.sin(rho) * s), rtol=1e-12, atol=1e-13 / (np.sin(rho) * s))
    np.testing.assert_allclose(n_c - n_a, cot(beta) / np.sin(rho), rtol=1e-11, atol=1e-12 * (abs(n_c) + abs(n_a)))
    np.testing.assert_allclose(2 * n_gamma * np.cos(alpha) * np.sin(beta), n_q * np.cos(alpha + beta), rtol=1e-12, atol=1e-14 * abs(n_q))


@pytest.mark.parametrize("beta", [0.1, 0.3, np.pi / 4, 1.2, 1.5])
def test_smooth_vertical_wall_frictionless_soil(beta):
    """rho = pi/2, alpha = phi = delta = 0: N_gamma = 1/2 for every wedge, N_a = N_q = tan(beta)."""
    n_gamma, n_c, n_a, n_q = n_factors(0.0, beta, np.pi / 2, 0.0, 0.0)
    assert n_gamma == pytest.approx(0.5, rel=1e-14)
    assert n_a == pytest.approx(np.tan(beta), rel=1e-13)
    assert n_q == pytest.approx(np.tan(beta), rel=1e-13)
    assert n_c == pytest.approx(2.0 / np.sin(2 * beta), rel=1e-13)


@pytest.mark.parametrize("phi", [0.0, 0.075, 0.3, 0.6, 0.785])
def test_rankine_passive_pressure(phi):
    """Smooth vertical wall, horizontal surface: at beta = pi/4 - phi/2, 2 N_gamma = K_p and N_c = 2 sqrt(K_p)."""
    k_p = np.tan(np.pi / 4 + phi / 2) ** 2
    n_gamma, n_c, _, _ = n_factors(0.0, np.pi / 4 - phi / 2, np.pi / 2, 0.0, phi)
    assert 2 * n_gamma == pytest.approx(k_p, rel=1e-13)
    assert n_c == pytest.approx(2 * np.sqrt(k_p), rel=1e-13)
    # ... and that wedge is the least resistant one (the passive failure plane).
    betas = np.linspace(0.05, np.pi / 2 - phi - 0.05, 2001)
    assert np.min(n_factors(0.0, betas, np.pi / 2, 0.0, phi)[0]) >= n_gamma * (1 - 1e-12)


@SETTINGS
@given(admissible_angles())
def test_n_gamma_vanishes_at_the_upper_gamma_limit_and_changes_sign(angles):
    alpha, _, rho, delta, phi = angles
    top = np.pi / 2 - alpha
    assume(top <= np.pi - EPS - (rho + delta + phi))  # pi/2 - alpha is admissible (S-margin inactive)
    scale = natural_scales(alpha, top, rho, delta, phi)[0]
    # Not bit-exact: cos(fl(alpha + fl(pi/2 - alpha))) is an ulp-sized number.
    assert abs(n_factors(alpha, top, rho, delta, phi)[0]) <= 4 * np.finfo(float).eps * scale
    assert n_factors(alpha, top - 1e-6, rho, delta, phi)[0] > 0
    if np.sin(rho + delta + top + 1e-6 + phi) > 0:
        assert n_factors(alpha, top + 1e-6, rho, delta, phi)[0] < 0


@SETTINGS
@given(
    d=st.floats(1e-6, 2.0),
    k_c=st.floats(*BOUNDS["k_c"]),
    k_phi=st.floats(*BOUNDS["k_phi"]),
    n=st.floats(*BOUNDS["n"]),
    b=st.floats(0.005, 0.2),
)
def test_bekker_pressure_formula(d, k_c, k_phi, n, b):
    np.testing.assert_allclose(bekker_pressure(d, k_c, k_phi, n, b), (k_c / b + k_phi) * d**n, rtol=1e-13)


@pytest.mark.parametrize("d", [0.0, -0.0, -1e-12, -0.3])
@pytest.mark.parametrize("n", [0.1, 0.94, 1.5])
def test_bekker_pressure_is_zero_out_of_contact_without_warnings(d, n):
    with warnings.catch_warnings(), np.errstate(all="raise"):
        warnings.simplefilter("error")
        assert bekker_pressure(d, 1930.0, 190.0, n, B) == 0.0
        mixed = bekker_pressure(np.array([d, 0.2]), 1930.0, 190.0, n, B)
        assert mixed[0] == 0.0 and mixed[1] == pytest.approx((1930.0 / B + 190.0) * 0.2**n, rel=1e-14)


@pytest.mark.parametrize("n", [0.1, 0.94, 1.0, 1.5])
def test_bekker_pressure_derivatives_are_finite_at_zero_depth(n):
    d, k_c, k_phi, n_sym = ca.SX.sym("d"), ca.SX.sym("k_c"), ca.SX.sym("k_phi"), ca.SX.sym("n")
    p = bekker_pressure(d, k_c, k_phi, n_sym, B)
    grad = ca.Function("dp", [d, k_c, k_phi, n_sym], [ca.jacobian(p, ca.vertcat(d, k_c, k_phi, n_sym))])
    at_zero = np.array(grad(0.0, 1930.0, 190.0, n)).ravel()
    assert np.all(np.isfinite(at_zero)) and np.all(at_zero == 0.0)
    d0 = 0.3  # in contact: dP/dn = P ln d
    at_d0 = np.array(grad(d0, 1930.0, 190.0, n)).ravel()
    pressure = (1930.0 / B + 190.0) * d0**n
    np.testing.assert_allclose(at_d0, [n * pressure / d0, d0**n / B, d0**n, pressure * np.log(d0)], rtol=1e-13)


# --------------------------------------------------------------------------- (3) force properties


@st.composite
def dig_cases(draw, rho_min=RHO_MIN, n_a_nonnegative=False):
    """(sample, theta): admissible geometry, theta anywhere in the identification bounds, d > 0."""
    theta = SoilParams(**{name: draw(st.floats(*BOUNDS[name])) for name in PARAM_NAMES})
    phi, delta = theta.phi, theta.delta
    if n_a_nonnegative:  # rho + beta + phi >= pi/2 for every admissible beta, so N_a >= 0
        rho_min = max(rho_min, np.pi / 2 - phi - BETA_MIN)
    sample = {
        "d": draw(st.floats(1e-4, 1.5)),
        "L_t": draw(st.floats(0.0, 1.5)),
        "rho": draw(st.floats(rho_min, min(np.pi - RHO_MIN, np.pi - EPS - BETA_MIN - 1e-3 - phi - delta))),
        "alpha": draw(st.floats(0.0, np.pi / 2 - BETA_MIN - 1e-3)),
        "W_load": draw(st.floats(0.0, 5e4)),
    }
    return sample, theta


def forces(sample, theta, rule, **changes):
    theta = theta.replace(**{k: v for k, v in changes.items() if k in PARAM_NAMES})
    sample = {**sample, **{k: v for k, v in changes.items() if k in sample}}
    f_t, f_n = soil_forces(sample, theta, W, B, rule)
    assert np.isfinite(f_t) and np.isfinite(f_n)
    return float(f_t), float(f_n)


def slack(*values):
    """Round-off allowance for comparing two forces whose beta came from separate golden-section runs."""
    return 1e-9 * (1.0 + max(abs(v) for v in values))


@pytest.mark.parametrize("rule", RULES)
@SETTINGS
@given(case=dig_cases())
def test_soil_forces_follow_eqs_1_2_and_4_at_the_chosen_beta(rule, case):
    """F^T = w b P + F sin(delta) + C_a w L_t, F^N = F cos(delta), F from eq. (4) with the paper's N-factors."""
    sample, theta = case
    beta = float(beta_mod.solve(rule, sample, theta, W).beta)
    angles = (sample["alpha"], beta, sample["rho"], theta.delta, theta.phi)
    d = sample["d"]
    coefficients = (d * d * W * theta.gamma * G, theta.C * W * d, theta.C_a * W * d, sample["W_load"])
    wedge = sum(c * n for c, n in zip(coefficients, paper_n_factors(*angles)))
    pressure = (theta.k_c / B + theta.k_phi) * d ** theta.n
    f_t, f_n = soil_forces(sample, theta, W, B, rule)
    scale = sum(c * n for c, n in zip(coefficients, natural_scales(*angles))) + W * B * pressure + theta.C_a * W * sample["L_t"]
    assert f_n == pytest.approx(wedge * np.cos(theta.delta), rel=1e-10, abs=1e-10 * (1 + scale))
    expected_t = W * B * pressure + wedge * np.sin(theta.delta) + theta.C_a * W * sample["L_t"]
    assert f_t == pytest.approx(expected_t, rel=1e-10, abs=1e-10 * (1 + scale))


@pytest.mark.parametrize("rule", RULES)
@FEW
@given(case=dig_cases())
def test_forces_vanish_at_zero_depth(rule, case):
    sample, theta = case
    sample = {**sample, "d": 0.0, "L_t": max(sample["L_t"], 0.1), "W_load": max(sample["W_load"], 1e3)}
    assert forces(sample, theta, rule) == (0.0, 0.0)


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize("name", ["k_c", "k_phi"])
@FEW
@given(case=dig_cases(), fraction=st.floats(0.0, 0.9), step=st.floats(0.01, 1.0))
def test_tangential_force_increases_with_bekker_moduli(rule, name, case, fraction, step):
    sample, theta = case
    lo, hi = BOUNDS[name]
    v1 = lo + fraction * (hi - lo)
    v2 = v1 + step * (hi - v1)
    (t1, n1), (t2, n2) = forces(sample, theta, rule, **{name: v1}), forces(sample, theta, rule, **{name: v2})
    assert t2 > t1
    assert n2 == n1  # the penetration pressure does not enter F^N


@pytest.mark.parametrize("rule", RULES)
@FEW
@given(case=dig_cases(), shift=st.floats(-1.0, 1.0))
def test_bekker_moduli_enter_only_through_k_c_over_b_plus_k_phi(rule, case, shift):
    sample, theta = case
    t = shift * 1e3  # (k_c, k_phi) -> (k_c + b t, k_phi - t) keeps k_c/b + k_phi
    k_c, k_phi = theta.k_c + 1e5 + B * t, theta.k_phi + 1e5 - t
    reference = forces(sample, theta, rule, k_c=theta.k_c + 1e5, k_phi=theta.k_phi + 1e5)
    np.testing.assert_allclose(forces(sample, theta, rule, k_c=k_c, k_phi=k_phi), reference, rtol=1e-12)


@pytest.mark.parametrize("rule", RULES)
@SETTINGS
@given(case=dig_cases(n_a_nonnegative=True), c_a=st.floats(0.0, 2000.0), step=st.floats(1.0, 500.0))
def test_tangential_force_increases_with_adhesion_when_n_a_is_nonnegative(rule, case, c_a, step):
    sample, theta = case
    t1, _ = forces(sample, theta, rule, C_a=c_a)
    t2, _ = forces(sample, theta, rule, C_a=c_a + step)
    assert t2 >= t1 - slack(t1, t2)
    if sample["L_t"] > 1e-3:
        assert t2 > t1


def test_adhesion_can_lower_the_tangential_force_for_a_shallow_rake():
    """Characterisation, not a code choice: eq. (7) gives N_a < 0 when rho + beta + phi < pi/2.

    Then dF^T/dC_a = w (L_t + d N_a sin(delta)) is negative when L_t is short, so "F^T increases
    with C_a" is not a property of the paper's model in general (geometry-consistent L_t here).
    """
    alpha, rho, d = 0.6, 0.05, 0.3
    x_b = 1.0
    z_b = geometry.pile_height(x_b, alpha) - d
    l_t = float(geometry.contact_length(x_b, z_b, rho, alpha, 1.0))
    theta = SoilParams(gamma=1850.0, C=518.0, C_a=0.0, phi=0.0, delta=0.785, k_c=1930.0, k_phi=190.0, n=0.94)
    sample = {"d": d, "L_t": l_t, "rho": rho, "alpha": alpha, "W_load": 0.0}
    assert n_factors(alpha, np.pi / 2 - alpha, rho, theta.delta, theta.phi)[2] < 0
    assert forces(sample, theta, "min_n_gamma", C_a=1000.0)[0] < forces(sample, theta, "min_n_gamma", C_a=0.0)[0]


@pytest.mark.parametrize("rule", RULES)
@SETTINGS
@given(case=dig_cases(), c=st.floats(0.0, 2000.0), step=st.floats(1.0, 500.0))
def test_normal_force_increases_with_cohesion(rule, case, c, step):
    """N_c = cos(phi)/(sin(beta) S) >= cos(phi), so dF^N >= w d dC cos(phi) cos(delta) under either rule."""
    sample, theta = case
    (_, n1), (_, n2) = forces(sample, theta, rule, C=c), forces(sample, theta, rule, C=c + step)
    least = W * sample["d"] * step * np.cos(theta.phi) * np.cos(theta.delta)
    assert n2 - n1 >= least * (1 - 1e-9) - slack(n1, n2)
    assert n2 > n1


@pytest.mark.parametrize("rule", RULES)
@SETTINGS
@given(case=dig_cases(), load=st.floats(0.0, 4e4), step=st.floats(10.0, 1e4))
def test_normal_force_increases_with_surcharge(rule, case, load, step):
    """N_q = sin(alpha+beta+phi)/S >= min(sin(alpha+beta_min+phi), cos(phi)) on the admissible interval."""
    sample, theta = case
    (_, n1), (_, n2) = forces(sample, theta, rule, W_load=load), forces(sample, theta, rule, W_load=load + step)
    n_q_least = min(np.sin(sample["alpha"] + BETA_MIN + theta.phi), np.cos(theta.phi))
    assert n2 - n1 >= step * n_q_least * np.cos(theta.delta) * (1 - 1e-9) - slack(n1, n2)
    assert n2 > n1


@pytest.mark.parametrize("rule", RULES)
@SETTINGS
@given(case=dig_cases())
def test_forces_are_nonnegative_without_adhesion(rule, case):
    sample, theta = case
    f_t, f_n = forces(sample, theta, rule, C_a=0.0)
    assert f_t >= 0.0 and f_n >= 0.0


def test_adhesion_can_make_the_normal_force_negative():
    """Characterisation: with N_gamma = 0 (min_n_gamma), C = 0 and N_a < 0 the wedge force F < 0."""
    theta = SoilParams(gamma=1850.0, C=0.0, C_a=2500.0, phi=0.0, delta=0.3, k_c=1930.0, k_phi=190.0, n=0.94)
    sample = {"d": 0.3, "L_t": 0.3, "rho": 0.4, "alpha": 0.6, "W_load": 0.0}
    assert forces(sample, theta, "min_n_gamma")[1] < 0


@pytest.mark.parametrize("rule", RULES)
@FEW
@given(case=dig_cases(), size=st.integers(1, 40), seed=st.integers(0, 2**32 - 1))
def test_forces_finite_over_the_admissible_domain(rule, case, size, seed):
    """Vectorised: many geometries at once (rows admissible by construction), theta from the case."""
    rng = np.random.default_rng(seed)
    _, theta = case
    phi, delta = theta.phi, theta.delta
    rho_max = min(np.pi - RHO_MIN, np.pi - EPS - BETA_MIN - 1e-3 - phi - delta)
    sample = {
        "d": rng.choice([0.0, 1e-9, 0.3, 1.5], size) * rng.uniform(0, 1, size),
        "L_t": rng.uniform(0.0, 1.5, size),
        "rho": rng.uniform(RHO_MIN, rho_max, size),
        "alpha": rng.uniform(0.0, np.pi / 2 - BETA_MIN - 1e-3, size),
        "W_load": rng.uniform(0.0, 5e4, size),
    }
    f_t, f_n = soil_forces(sample, theta, W, B, rule)
    assert f_t.shape == f_n.shape == (size,)
    assert np.all(np.isfinite(f_t)) and np.all(np.isfinite(f_n))
    assert np.all(f_t[sample["d"] == 0] == 0) and np.all(f_n[sample["d"] == 0] == 0)


# --------------------------------------------------------------------------- (4) CasADi parity


@functools.lru_cache(maxsize=None)
def symbolic_forces(rule: str) -> ca.Function:
    x = ca.SX.sym("sample", len(SAMPLE_FIELDS))
    p = ca.SX.sym("theta", len(PARAM_NAMES))
    wb = ca.SX.sym("wb", 2)
    sample = dict(zip(SAMPLE_FIELDS, ca.vertsplit(x)))
    theta = SoilParams.unchecked(ca.vertsplit(p))
    f_t, f_n = soil_forces(sample, theta, wb[0], wb[1], rule)
    assert isinstance(f_t, ca.SX) and isinstance(f_n, ca.SX)
    return ca.Function(f"forces_{rule}", [x, p, wb], [ca.vertcat(f_t, f_n)])


def force_scale(sample, theta):
    """Sum of the magnitudes of all terms of F^T and F (eqs. 1, 3, 4) at the numpy beta."""
    beta = beta_mod.solve(beta_mod.DEFAULT_RULE, sample, theta, W).beta
    factors = np.abs(n_factors(sample["alpha"], beta, sample["rho"], theta.delta, theta.phi))
    d = sample["d"]
    wedge = d * d * W * theta.gamma * G * factors[0] + theta.C * W * d * factors[1]
    wedge += theta.C_a * W * d * factors[2] + sample["W_load"] * factors[3]
    return 1.0 + W * B * float(bekker_pressure(d, theta.k_c, theta.k_phi, theta.n, B)) + 10 * wedge + theta.C_a * W * sample["L_t"]


@pytest.mark.parametrize("rule", RULES)
@SETTINGS
@given(case=dig_cases())
def test_casadi_evaluation_matches_numpy(rule, case):
    sample, theta = case
    numeric = np.array(soil_forces(sample, theta, W, B, rule), dtype=float)
    symbolic = np.array(
        symbolic_forces(rule)([sample[k] for k in SAMPLE_FIELDS], theta.as_array(), [W, B])
    ).ravel()
    np.testing.assert_allclose(symbolic, numeric, rtol=1e-12, atol=1e-12 * force_scale(sample, theta))


@pytest.mark.parametrize("rule", RULES)
def test_casadi_evaluation_is_zero_at_zero_depth(rule):
    theta = [1850.0, 518.0, 53.8, 0.075, 0.609, 1930.0, 190.0, 0.94]
    out = np.array(symbolic_forces(rule)([0.0, 0.4, 0.9, 0.785, 2e3], theta, [W, B])).ravel()
    assert np.all(out == 0.0)
