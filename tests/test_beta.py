"""Failure-wedge angle beta: admissible interval, the two rules against brute force, errors."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from wlctl.soil import beta as beta_mod
from wlctl.soil.beta import BETA_MIN, SIN_MARGIN, InadmissibleGeometry, solve, upper_limits
from wlctl.soil.fee import n_factors, wedge_force
from wlctl.soil.forces import soil_forces
from wlctl.soil.params import BOUNDS, PARAM_NAMES, SoilParams

W = 1.69  # bucket width, m
PAPER_SOIL = SoilParams(gamma=1850.0, C=518.0, C_a=53.8, phi=0.075, delta=0.609, k_c=1930.0, k_phi=190.0, n=0.94)
SETTINGS = settings(deadline=None, max_examples=80)


def hi_limits(sample, theta):
    hi_gamma = np.pi / 2 - sample["alpha"]
    hi_sin = np.pi - SIN_MARGIN - (sample["rho"] + theta.delta + theta.phi)
    return hi_gamma, hi_sin


@st.composite
def cases(draw, margin="any"):
    """(sample, theta) with a non-empty interval; ``margin`` = "inactive" | "binding" | "any" for the S-margin."""
    theta = SoilParams(**{name: draw(st.floats(*BOUNDS[name])) for name in PARAM_NAMES})
    phi, delta = theta.phi, theta.delta
    alpha = draw(st.floats(0.0, np.pi / 2 - BETA_MIN - 1e-3))
    rho_top = np.pi - SIN_MARGIN - BETA_MIN - 1e-3 - phi - delta  # keeps beta_hi > beta_min
    switch = np.pi / 2 + alpha - SIN_MARGIN - delta - phi  # S-margin binds for rho above this
    lo, hi = {"any": (1e-3, rho_top), "inactive": (1e-3, min(switch - 1e-9, rho_top)), "binding": (max(switch + 1e-6, 1e-3), rho_top)}[margin]
    assume(hi - lo > 1e-6)
    sample = {
        "d": draw(st.floats(1e-3, 1.5)),
        "L_t": draw(st.floats(0.0, 1.0)),
        "rho": draw(st.floats(lo, hi)),
        "alpha": alpha,
        "W_load": draw(st.floats(0.0, 5e4)),
    }
    return sample, theta


def objective(rule, beta, sample, theta):
    factors = n_factors(sample["alpha"], beta, sample["rho"], theta.delta, theta.phi)
    if rule == "min_n_gamma":
        return factors[0]
    return wedge_force(sample["d"], W, theta.gamma, theta.C, theta.C_a, sample["W_load"], factors)


def brute_force_min(rule, sample, theta, points=4001):
    """(beta*, f*) by a dense grid on [beta_min, beta_hi], refined twice around the best point."""
    lo, hi = BETA_MIN, min(hi_limits(sample, theta))
    for _ in range(3):
        grid = np.linspace(lo, hi, points)
        values = objective(rule, grid, sample, theta)
        k = int(np.argmin(values))
        step = grid[1] - grid[0]
        lo, hi = max(grid[0], grid[k] - 2 * step), min(grid[-1], grid[k] + 2 * step)
    return grid[k], values[k]


# --------------------------------------------------------------------------- admissible interval


@SETTINGS
@given(case=cases())
def test_upper_limits_are_the_gamma_and_sin_margin_bounds(case):
    sample, theta = case
    limits = upper_limits(sample["alpha"], sample["rho"], theta.delta, theta.phi)
    np.testing.assert_allclose(limits, hi_limits(sample, theta), rtol=0, atol=1e-15)


@pytest.mark.parametrize("rule", beta_mod.RULES)
@SETTINGS
@given(case=cases())
def test_solution_lies_in_the_admissible_interval_and_flags_its_position(rule, case):
    sample, theta = case
    sol = solve(rule, sample, theta, W)
    hi_gamma, hi_sin = hi_limits(sample, theta)
    hi = min(hi_gamma, hi_sin)
    beta = float(sol.beta)
    assert BETA_MIN <= beta <= hi + 1e-15
    upper, lower = int(sol.upper), bool(sol.lower)
    assert upper in (0, 1, 2) and not (lower and upper)
    if upper == 1:
        assert hi_gamma <= hi_sin and beta == pytest.approx(hi_gamma, abs=1e-15)
    if upper == 2:
        assert hi_sin < hi_gamma and beta == pytest.approx(hi_sin, abs=1e-15)
    if lower:
        assert beta == BETA_MIN
    # S = sin(rho + delta + beta + phi) never falls below sin(margin).
    assert np.sin(sample["rho"] + theta.delta + beta + theta.phi) >= np.sin(SIN_MARGIN) - 1e-12


# --------------------------------------------------------------------------- min_n_gamma


@SETTINGS
@given(case=cases("inactive"))
def test_min_n_gamma_is_exactly_the_gamma_limit_when_the_margin_is_inactive(case):
    sample, theta = case
    sol = solve("min_n_gamma", sample, theta, W)
    assert float(sol.beta) == np.pi / 2 - sample["alpha"]
    assert int(sol.upper) == 1 and not bool(sol.lower)


@SETTINGS
@given(case=cases("binding"))
def test_min_n_gamma_matches_brute_force_when_the_margin_binds(case):
    sample, theta = case
    beta = float(solve("min_n_gamma", sample, theta, W).beta)
    assert BETA_MIN <= beta <= hi_limits(sample, theta)[1] + 1e-15
    beta_ref, f_ref = brute_force_min("min_n_gamma", sample, theta)
    f = float(objective("min_n_gamma", beta, sample, theta))
    assert f_ref > 0  # N_gamma > 0 below pi/2 - alpha
    assert f <= f_ref * (1 + 1e-9)
    assert beta == pytest.approx(beta_ref, abs=1e-6)


@pytest.mark.parametrize("phi", [0.075, 0.2, 0.4, 0.785])  # phi = 0: N_gamma = 1/2 for every beta
def test_min_n_gamma_finds_the_rankine_passive_plane(phi):
    """Smooth vertical blade in level ground: the S-margin binds and beta* = pi/4 - phi/2 (closed form)."""
    theta = PAPER_SOIL.replace(phi=phi, delta=0.0)
    sample = {"d": 0.3, "L_t": 0.3, "rho": np.pi / 2, "alpha": 0.0, "W_load": 0.0}
    sol = solve("min_n_gamma", sample, theta, W)
    assert float(sol.beta) == pytest.approx(np.pi / 4 - phi / 2, abs=1e-6)
    assert int(sol.upper) == 0 and not bool(sol.lower)


def test_min_n_gamma_vectorised_rows_match_their_scalar_solutions():
    """A batch mixing inactive and binding rows: the masked search must not mix rows up."""
    rho = np.array([0.5, 2.6, 1.0, 2.8, 1.6, 2.2])
    sample = {"d": np.full(6, 0.3), "L_t": np.full(6, 0.2), "rho": rho, "alpha": np.array([0.785, 0.0, 0.3, 0.1, 0.0, 0.5]), "W_load": np.zeros(6)}
    theta = PAPER_SOIL.replace(phi=0.1, delta=0.05)
    batch = solve("min_n_gamma", sample, theta, W)
    hi_gamma, hi_sin = hi_limits(sample, theta)
    assert np.any(hi_sin < hi_gamma) and np.any(hi_gamma <= hi_sin)
    np.testing.assert_array_equal(batch.upper == 1, hi_gamma <= hi_sin)
    for i in range(6):
        row = {k: v[i] for k, v in sample.items()}
        assert batch.beta[i] == float(solve("min_n_gamma", row, theta, W).beta)


def random_binding_rows(n, seed):
    """n (sample, theta) rows drawn uniformly where the S-margin binds, theta anywhere in the bounds (arrays)."""
    rng = np.random.default_rng(seed)
    rows = {name: rng.uniform(*BOUNDS[name], 4 * n) for name in PARAM_NAMES}
    alpha = rng.uniform(0.0, np.pi / 2 - BETA_MIN - 1e-3, 4 * n)
    top = np.pi - SIN_MARGIN - BETA_MIN - 1e-3 - rows["phi"] - rows["delta"]
    bottom = np.maximum(np.pi / 2 + alpha - SIN_MARGIN - rows["delta"] - rows["phi"] + 1e-6, 1e-3)
    keep = np.flatnonzero(top > bottom)[:n]
    rho = bottom[keep] + rng.uniform(0.0, 1.0, keep.size) * (top[keep] - bottom[keep])
    sample = {"d": np.full(keep.size, 0.3), "L_t": np.full(keep.size, 0.2), "rho": rho, "alpha": alpha[keep],
              "W_load": np.zeros(keep.size)}
    return sample, SoilParams.unchecked([rows[name][keep] for name in PARAM_NAMES])


def test_min_n_gamma_is_stationary_where_interior_and_never_above_golden_section():
    """2000 random rows with the margin binding: an interior beta is a stationary point of ln N_gamma by central
    differences (golden section's beta, good to about 4e-8 rad, misses this by about twice), and N_gamma there is
    nowhere above the golden-section search's (a second method, 48 iterations)."""
    sample, theta = random_binding_rows(2000, seed=3)
    sol = solve("min_n_gamma", sample, theta, W)
    lo, hi = np.full(sol.beta.size, BETA_MIN), hi_limits(sample, theta)[1]

    def n_gamma(beta):
        return n_factors(sample["alpha"], beta, sample["rho"], theta.delta, theta.phi)[0]

    a, b = beta_mod.golden_section(n_gamma, lo, hi)
    assert np.all(n_gamma(sol.beta) <= n_gamma(0.5 * (a + b)) * (1 + 1e-12))
    interior = (sol.upper == 0) & ~sol.lower
    assert np.count_nonzero(interior) > 1000
    h = 1e-6
    slope = (np.log(n_gamma(sol.beta + h)) - np.log(n_gamma(sol.beta - h))) / (2 * h)
    assert np.max(np.abs(slope[interior])) <= 1e-6


def test_min_n_gamma_rows_of_a_large_batch_equal_their_scalar_solutions():
    """Each row stops its search on its own: 300 random rows give bit for bit the betas solved one at a time."""
    sample, theta = random_binding_rows(300, seed=4)
    batch = solve("min_n_gamma", sample, theta, W).beta
    for i in range(batch.size):
        row = {k: v[i] for k, v in sample.items()}
        assert batch[i] == float(solve("min_n_gamma", row, SoilParams.unchecked([v[i] for v in theta.as_tuple()]), W).beta)


# --------------------------------------------------------------------------- min_total_force


@SETTINGS
@given(case=cases())
def test_min_total_force_matches_brute_force(case):
    sample, theta = case
    sol = solve("min_total_force", sample, theta, W)
    beta = float(sol.beta)
    beta_ref, f_ref = brute_force_min("min_total_force", sample, theta)
    f = float(objective("min_total_force", beta, sample, theta))
    scale = 1.0 + abs(f_ref)
    assert f <= f_ref + 1e-9 * scale
    if not (bool(sol.lower) or int(sol.upper)):  # interior: the objective is stationary there
        assert beta == pytest.approx(beta_ref, abs=1e-5) or abs(f - f_ref) <= 1e-12 * scale


def test_min_total_force_picks_the_lower_end_when_the_wedge_is_weightless():
    """d = 0: F = W_load N_q, increasing in beta when rho + delta > alpha, so beta = beta_min."""
    sample = {"d": 0.0, "L_t": 0.0, "rho": 1.0, "alpha": 0.3, "W_load": 2e3}
    sol = solve("min_total_force", sample, PAPER_SOIL, W)
    assert float(sol.beta) == BETA_MIN and bool(sol.lower) and int(sol.upper) == 0


def test_min_total_force_wedge_is_never_heavier_than_min_n_gamma():
    sample = {"d": np.linspace(0.05, 1.0, 20), "L_t": np.full(20, 0.5), "rho": np.linspace(0.3, 1.8, 20), "alpha": np.full(20, 0.785), "W_load": np.linspace(0.0, 1e4, 20)}
    f = {rule: objective("min_total_force", solve(rule, sample, PAPER_SOIL, W).beta, sample, PAPER_SOIL) for rule in beta_mod.RULES}
    assert np.all(f["min_total_force"] <= f["min_n_gamma"] * (1 + 1e-12))
    assert np.any(f["min_total_force"] < f["min_n_gamma"] * (1 - 1e-3))


# --------------------------------------------------------------------------- CasADi


@pytest.mark.parametrize("rule", beta_mod.RULES)
def test_symbolic_solve_matches_numpy(rule):
    names = ("d", "L_t", "rho", "alpha", "W_load")
    x, p = ca.SX.sym("x", 5), ca.SX.sym("p", len(PARAM_NAMES))
    sym_beta = solve(rule, dict(zip(names, ca.vertsplit(x))), SoilParams.unchecked(ca.vertsplit(p)), W)
    f = ca.Function("beta", [x, p], [sym_beta])
    theta = PAPER_SOIL.as_array()
    for row in ([0.3, 0.2, 1.0, 0.785, 500.0], [0.6, 0.4, 2.3, 0.1, 0.0], [0.1, 0.1, 0.4, 0.0, 3e3], [0.0, 0.0, 1.0, 0.3, 2e3]):
        numeric = float(solve(rule, dict(zip(names, row)), PAPER_SOIL, W).beta)
        assert float(f(row, theta)) == pytest.approx(numeric, abs=1e-9)


# --------------------------------------------------------------------------- errors


@pytest.mark.parametrize("rule", beta_mod.RULES)
@pytest.mark.parametrize("excess", [1e-9, 0.1, 1.0])
def test_inadmissible_when_rho_delta_phi_is_too_large(rule, excess):
    theta = PAPER_SOIL.replace(phi=0.5, delta=0.6)
    rho = np.pi - SIN_MARGIN - BETA_MIN - 1.1 + excess
    sample = {"d": 0.3, "L_t": 0.2, "rho": rho, "alpha": 0.0, "W_load": 0.0}
    with pytest.raises(InadmissibleGeometry, match="rho \\+ delta \\+ phi"):
        solve(rule, sample, theta, W)
    with pytest.raises(InadmissibleGeometry):
        soil_forces(sample, theta, W, 0.03, rule)
    sample["rho"] = rho - 2 * excess  # just inside: solvable
    assert BETA_MIN < float(solve(rule, sample, theta, W).beta)


def test_inadmissible_names_the_first_bad_sample():
    theta = PAPER_SOIL.replace(phi=0.5, delta=0.6)
    rho = np.array([1.0, 1.2, 2.5, 2.6, 0.4])
    sample = {"d": np.full(5, 0.3), "L_t": np.full(5, 0.2), "rho": rho, "alpha": np.zeros(5), "W_load": np.zeros(5)}
    with pytest.raises(InadmissibleGeometry, match="2 sample.*first index 2"):
        solve("min_n_gamma", sample, theta, W)


def test_inadmissible_is_a_value_error():
    assert issubclass(InadmissibleGeometry, ValueError)


def test_inadmissible_when_the_pile_is_too_steep():
    sample = {"d": 0.3, "L_t": 0.2, "rho": 0.5, "alpha": np.pi / 2 - BETA_MIN / 2, "W_load": 0.0}
    with pytest.raises(InadmissibleGeometry):
        solve("min_n_gamma", sample, PAPER_SOIL, W)


def test_inadmissible_message_for_a_steep_pile_names_the_slope():
    sample = {"d": 0.3, "L_t": 0.2, "rho": 0.5, "alpha": np.pi / 2 - BETA_MIN / 2, "W_load": 0.0}
    with pytest.raises(InadmissibleGeometry) as info:
        solve("min_n_gamma", sample, PAPER_SOIL, W)
    assert "alpha" in str(info.value)


@pytest.mark.parametrize("rule", beta_mod.RULES)
def test_out_of_contact_samples_need_no_admissible_angle(rule):
    """Documented in solve(): only samples with d > 0 raise; forces there are zero anyway."""
    theta = PAPER_SOIL.replace(phi=0.5, delta=0.6)
    sample = {"d": np.array([0.0, 0.3]), "L_t": np.array([0.0, 0.2]), "rho": np.array([2.0, 1.0]), "alpha": np.zeros(2), "W_load": np.zeros(2)}
    assert min(hi_limits({k: v[0] for k, v in sample.items()}, theta)) <= BETA_MIN
    sol = solve(rule, sample, theta, W)
    assert np.all(np.isfinite(sol.beta)) and BETA_MIN <= sol.beta[1]
    f_t, f_n = soil_forces(sample, theta, W, 0.03, rule)
    assert f_t[0] == 0.0 and f_n[0] == 0.0 and f_n[1] > 0
    with pytest.raises(InadmissibleGeometry):
        solve(rule, {**sample, "d": np.array([1e-6, 0.3])}, theta, W)


@pytest.mark.parametrize("rule", ["min_N_gamma", "", "minimum_force", "max_n_gamma"])
def test_unknown_rule_is_rejected(rule):
    sample = {"d": 0.3, "L_t": 0.2, "rho": 1.0, "alpha": 0.3, "W_load": 0.0}
    with pytest.raises(ValueError, match="unknown beta rule"):
        beta_mod.check_rule(rule)
    with pytest.raises(ValueError, match="min_n_gamma, min_total_force"):
        solve(rule, sample, PAPER_SOIL, W)
    with pytest.raises(ValueError, match="unknown beta rule"):
        soil_forces(sample, PAPER_SOIL, W, 0.03, rule)


def test_known_rules_pass_the_check():
    assert [beta_mod.check_rule(r) for r in beta_mod.RULES] == ["min_n_gamma", "min_total_force"]
    assert beta_mod.DEFAULT_RULE == "min_n_gamma"
