"""Soil identification: recovery, next-dig prediction under noise, ROMs, multistart, uncertainty."""

import dataclasses
import itertools

import numpy as np
import pytest

from conftest import GUESS, MACHINE, PAPER_ENV, PAPER_SOIL
from wlctl import config
from wlctl.soil import synthetic
from wlctl.soil import identify as identify_mod
from wlctl.soil.identify import IdentifyOptions, identify, predict, unconverged
from wlctl.soil.params import FIXABLE, PARAM_NAMES, Environment


def next_dig_error(result, truth_record, env=PAPER_ENV):
    """RMSE of the predicted next dig against its noise-free truth, over the channel peak."""
    f_t, f_n = predict(truth_record, result.theta, env.w, env.b, result.rule)
    return (np.sqrt(np.mean((f_t - truth_record.F_T) ** 2)) / np.max(np.abs(truth_record.F_T)),
            np.sqrt(np.mean((f_n - truth_record.F_N) ** 2)) / np.max(np.abs(truth_record.F_N)))


@pytest.mark.parametrize("rule", ["min_n_gamma", "min_total_force"])
@pytest.mark.parametrize("refine", [False, True])
def test_noise_free_dig_forces_recovered(rule, refine):
    record = synthetic.dig_record(synthetic.REFERENCE_PATH, PAPER_SOIL, PAPER_ENV, MACHINE, rule=rule)
    result = identify(record, PAPER_ENV.w, PAPER_ENV.b, GUESS, IdentifyOptions(rule=rule, refine=refine))
    assert result.success
    assert result.nrmse["F_T"] <= 1e-6 and result.nrmse["F_N"] <= 1e-6
    # The identifiable parameters themselves come back too.
    assert result.theta.n == pytest.approx(PAPER_SOIL.n, rel=1e-6)
    assert result.theta.delta == pytest.approx(PAPER_SOIL.delta, rel=1e-6)
    assert result.k_eq == pytest.approx(PAPER_SOIL.k_c / PAPER_ENV.b + PAPER_SOIL.k_phi, rel=1e-6)


@pytest.mark.parametrize("soil_name", ["paper", "sand", "gravel", "dirt"])
@pytest.mark.parametrize("seed", [1, 2])
def test_noisy_next_dig_prediction(soil_name, seed):
    """3 % noise: the next dig (another path, same soil) within 8 % staged and 2 % refined, both channels."""
    truth, env = config.load_soil(soil_name)
    noisy = synthetic.add_noise(synthetic.dig_record(synthetic.REFERENCE_PATH, truth, env, MACHINE), 0.03, seed)
    following = synthetic.dig_record(synthetic.NEXT_PATH, truth, env, MACHINE)
    staged = identify(noisy, env.w, env.b, GUESS, IdentifyOptions(refine=False))
    refined = identify(noisy, env.w, env.b, GUESS, IdentifyOptions(refine=True))
    assert max(next_dig_error(staged, following, env)) <= 0.08
    assert max(next_dig_error(refined, following, env)) <= 0.02
    assert [s.stage for s in refined.stages] == [1, 2, 3, 4]
    assert [s.cost for s in refined.stages[:3]] == [s.cost for s in staged.stages]  # stage 4 only adds


SUBSETS = [()] + [c for k in range(1, len(FIXABLE) + 1) for c in itertools.combinations(FIXABLE, k)]


def test_all_31_rom_subsets_and_full_model_run():
    assert len(SUBSETS) == 32
    record = synthetic.add_noise(synthetic.dig_record(synthetic.REFERENCE_PATH, PAPER_SOIL, PAPER_ENV, MACHINE, n=150), 0.03, 7)
    for fixed in SUBSETS:
        result = identify(record, PAPER_ENV.w, PAPER_ENV.b, PAPER_SOIL, IdentifyOptions(fixed=fixed))
        assert result.success, fixed
        assert result.fixed == tuple(n for n in PARAM_NAMES if n in fixed)
        for name in fixed:  # fixed exactly at the nominal value, and absent from every stage
            assert getattr(result.theta, name) == getattr(PAPER_SOIL, name)
            assert all(name not in stage.params for stage in result.stages)
            assert name not in result.stderr
        assert result.nrmse["F_T"] < 0.05 and result.nrmse["F_N"] < 0.05, fixed


def test_rom_skips_a_stage_with_nothing_left_to_fit():
    record = synthetic.dig_record(synthetic.REFERENCE_PATH, PAPER_SOIL, PAPER_ENV, MACHINE, n=100)
    result = identify(record, PAPER_ENV.w, PAPER_ENV.b, PAPER_SOIL, IdentifyOptions(fixed=("C", "gamma", "phi")))
    assert [s.stage for s in result.stages] == [1, 3, 4]


def test_multistart_is_seeded_and_bit_identical(reference_dig):
    noisy = synthetic.add_noise(reference_dig, 0.03, 4)
    options = IdentifyOptions(starts=12, seed=5)
    first = identify(noisy, PAPER_ENV.w, PAPER_ENV.b, GUESS, options)
    second = identify(noisy, PAPER_ENV.w, PAPER_ENV.b, GUESS, options)
    assert first.theta.as_array().tobytes() == second.theta.as_array().tobytes()
    assert [s.cost for s in first.stages] == [s.cost for s in second.stages]
    single = identify(noisy, PAPER_ENV.w, PAPER_ENV.b, GUESS, IdentifyOptions(starts=1, seed=5, refine=False))
    multi = identify(noisy, PAPER_ENV.w, PAPER_ENV.b, GUESS, IdentifyOptions(starts=12, seed=5, refine=False))
    # Stage 1 sees the same data in both runs, and the best of 12 starts includes the single start.
    assert multi.stages[0].cost <= single.stages[0].cost * (1 + 1e-9)


def test_standard_errors_match_the_scatter_over_noise_draws(reference_dig):
    estimates, errors = [], []
    for seed in range(12):
        result = identify(synthetic.add_noise(reference_dig, 0.03, 100 + seed), PAPER_ENV.w, PAPER_ENV.b,
                          PAPER_SOIL, IdentifyOptions(fixed=("gamma",)))
        estimates.append([result.theta.n, result.theta.delta, result.k_eq])
        errors.append([result.stderr["n"], result.stderr["delta"], result.k_eq_stderr])
    scatter = np.std(estimates, axis=0, ddof=1)
    reported = np.median(errors, axis=0)
    assert np.all(reported > scatter / 3) and np.all(reported < scatter * 3), (scatter, reported)


def test_unidentifiable_parameters_are_reported(reference_dig):
    result = identify(synthetic.add_noise(reference_dig, 0.03, 9), PAPER_ENV.w, PAPER_ENV.b, GUESS, IdentifyOptions())
    assert result.stderr["k_c"] is None and result.stderr["k_phi"] is None
    assert result.k_eq_stderr is not None and result.k_eq_stderr > 0
    assert result.stderr["gamma"] is None  # N_gamma = 0 under min_n_gamma at alpha = 0.785
    assert any("k_eq" in note for note in result.notes)
    assert any(note.startswith("gamma is not identifiable") for note in result.notes)
    for name in ("C", "phi", "delta", "n"):
        assert result.stderr[name] is not None and result.stderr[name] > 0


def test_gamma_identifiable_where_n_gamma_is_not_zero():
    env = Environment(w=1.69, b=0.03, alpha=0.3)
    record = synthetic.dig_record(synthetic.REFERENCE_PATH, PAPER_SOIL, env, MACHINE, rule="min_total_force")
    result = identify(record, env.w, env.b, GUESS, IdentifyOptions(rule="min_total_force"))
    assert result.stderr["gamma"] is not None
    assert result.theta.gamma == pytest.approx(PAPER_SOIL.gamma, rel=1e-4)


@pytest.mark.parametrize("kwargs", [dict(fixed=("k_c",)), dict(fixed=("phi", "phi")), dict(starts=0),
                                    dict(rule="coulomb"), dict(bounds={**{n: (0.0, 1.0) for n in PARAM_NAMES},
                                                                       "C": (5.0, 5.0)})])
def test_bad_options_are_rejected(kwargs):
    with pytest.raises(ValueError):
        IdentifyOptions(**kwargs)


def _sse_slope(record, theta, name: str) -> float:
    """d ln(Σ (F^T_pred − F^T_obs)²) / d ln(name) at ``theta``, by central differences."""
    def sse(value):
        f_t, _ = predict(record, theta.replace(**{name: value}), PAPER_ENV.w, PAPER_ENV.b)
        return float(np.sum((f_t - record.F_T) ** 2))

    x, h = getattr(theta, name), 1e-5
    return (sse(x * (1 + h)) - sse(x * (1 - h))) / (2 * h * sse(x))


def test_stage_3_fits_the_tangential_force():
    """The paper's stage 3 (eq. 13) fits k_c, k_phi, n on F^T with the rest fixed, after stage 2 has moved C, gamma and
    phi.  On a dig whose normal force carries a model error (F_N × 1.25) stage 1's n and k (fitted with F^N_obs·tanδ
    in place of F·sinδ) are not the F^T optimum under stage 2's values; without the refinement the result must sit at
    that optimum: the F^T residual stationary in n and k_phi."""
    exact = synthetic.dig_record(synthetic.REFERENCE_PATH, PAPER_SOIL, PAPER_ENV, MACHINE)
    record = dataclasses.replace(exact, F_N=1.25 * exact.F_N)
    theta = identify(record, PAPER_ENV.w, PAPER_ENV.b, GUESS, IdentifyOptions(refine=False)).theta
    for name in ("n", "k_phi"):
        assert abs(_sse_slope(record, theta, name)) < 1e-3, name


def test_a_fit_to_forces_that_are_zero_throughout_is_not_a_success(reference_dig):
    zero = np.zeros(len(reference_dig))
    result = identify(reference_dig.with_forces(zero, zero), PAPER_ENV.w, PAPER_ENV.b, GUESS)
    assert not result.success and all(stage.success for stage in result.stages)  # the optimiser itself converged
    assert [p.split(" is zero")[0] for p in result.fit_problems] == ["the measured F_T", "the measured F_N"]
    assert result.as_json()["success"] is False and result.as_json()["fit_problems"] == list(result.fit_problems)


def test_a_fit_that_explains_nothing_of_the_forces_is_not_a_success(reference_dig):
    """Forces alternating +-1 kN from sample to sample: no smooth model follows them, the best is about zero force
    (RMSE = the measured RMS), so the fit is meaningless on both channels whatever the parameters."""
    flip = 1e3 * (-1.0) ** np.arange(len(reference_dig))
    result = identify(reference_dig.with_forces(flip, flip), PAPER_ENV.w, PAPER_ENV.b, GUESS)
    assert not result.success
    assert len(result.fit_problems) == 2 and all("explains almost nothing" in p for p in result.fit_problems)
    assert min(result.rmse.values()) >= 0.9 * 1e3  # the measured RMS is 1 kN on both channels


def test_a_good_fit_reports_no_fit_problem(reference_dig):
    result = identify(reference_dig, PAPER_ENV.w, PAPER_ENV.b, GUESS)
    assert result.success and result.fit_problems == ()
    assert unconverged(result.as_json()) == []


def test_stages_stopped_at_their_evaluation_limit_are_named_with_the_solvers_message(reference_dig, monkeypatch):
    """Every stage capped at 2 residual evaluations (scipy's max_nfev) stops short of its tolerances: the
    identification is no success, and ``unconverged`` names each stage, scipy's message and the count; the fit's
    problems (forces zero throughout) follow the stages."""
    monkeypatch.setitem(identify_mod._LSQ, "max_nfev", 2)
    result = identify(reference_dig, PAPER_ENV.w, PAPER_ENV.b, GUESS)
    assert not result.success and not any(stage.success for stage in result.stages)
    report = unconverged(result.as_json())
    assert [line.split(":")[0] for line in report] == [f"stage {s.stage}" for s in result.stages]
    assert all("maximum number of function evaluations" in line for line in report)
    assert all(line.endswith(f"({s.nfev} evaluations)") and s.nfev <= 3 for line, s in zip(report, result.stages))
    zero = np.zeros(len(reference_dig))
    nothing = identify(reference_dig.with_forces(zero, zero), PAPER_ENV.w, PAPER_ENV.b, GUESS).as_json()
    assert unconverged(nothing)[-2:] == nothing["fit_problems"] and len(nothing["fit_problems"]) == 2


# ---- stage 5: the MAP fit with the previous estimate as the prior

def _noisy(path, seed, soil=PAPER_SOIL, env=PAPER_ENV, level=0.03):
    return synthetic.add_noise(synthetic.dig_record(path, soil, env, MACHINE), level, seed)


def test_two_digs_fitted_in_turn_with_full_memory_agree_with_their_joint_fit():
    """λ = 1: dig B fitted with dig A's estimate as the prior against a second method, the joint weighted
    least-squares fit of both digs written here with scipy on the public model (``predict``), each dig's residual
    over its own peak and σ, as the MAP cost assumes.  Gaussian noise and the right model: the Laplace
    approximation behind the prior is close, so the two agree well inside the posterior's σ."""
    from scipy.optimize import least_squares

    from wlctl.soil.params import BOUNDS, SoilParams

    options = IdentifyOptions(fixed=("gamma",), memory=1.0)
    dig_a, dig_b = _noisy(synthetic.REFERENCE_PATH, 11), _noisy(synthetic.NEXT_PATH, 12)
    first = identify(dig_a, PAPER_ENV.w, PAPER_ENV.b, GUESS, options)
    alone = identify(dig_b, PAPER_ENV.w, PAPER_ENV.b, first.theta, options)  # no prior: stages 1-4
    second = identify(dig_b, PAPER_ENV.w, PAPER_ENV.b, first.theta, options, prior=first.as_prior())
    assert [s.stage for s in alone.stages] == [1, 2, 3, 4] and [s.stage for s in second.stages] == [1, 2, 3, 4, 5]
    assert second.memory == 1.0 and alone.memory == 0.0

    free = [n for n in PARAM_NAMES if n != "gamma"]
    lo = np.array([BOUNDS[n][0] for n in free])
    span = np.array([BOUNDS[n][1] for n in free]) - lo

    def theta_of(u):
        return SoilParams(**{**first.theta.as_dict(), **dict(zip(free, lo + u * span))})

    digs = [(dig_a, first), (dig_b, alone)]  # each with its data-only fit: its σ, sqrt(‖r‖² / (2m − k))

    def residual(u):
        parts = []
        for record, fit in digs:
            f_t, f_n = predict(record, theta_of(u), PAPER_ENV.w, PAPER_ENV.b)
            n_res = 2 * len(record) - len(free)
            sigma = np.sqrt((fit.stages[3].rmse_F_T ** 2 / np.max(np.abs(record.F_T)) ** 2
                             + fit.stages[3].rmse_F_N ** 2 / np.max(np.abs(record.F_N)) ** 2) * len(record) / n_res)
            parts += [(f_t - record.F_T) / np.max(np.abs(record.F_T)) / sigma,
                      (f_n - record.F_N) / np.max(np.abs(record.F_N)) / sigma]
        return np.concatenate(parts)

    u0 = (np.array([getattr(first.theta, n) for n in free]) - lo) / span
    joint = least_squares(residual, u0, bounds=(0.0, 1.0), method="trf", xtol=1e-12, ftol=1e-12, gtol=1e-12)
    joint_theta = theta_of(joint.x)
    for name in ("n", "delta", "C", "phi"):
        sigma = second.stderr[name]
        assert sigma is not None and abs(getattr(second.theta, name) - getattr(joint_theta, name)) <= 0.25 * sigma, name
    k_eq_joint = joint_theta.k_c / PAPER_ENV.b + joint_theta.k_phi
    assert abs(second.k_eq - k_eq_joint) <= 0.25 * second.k_eq_stderr
    # Two digs' information: every standard error smaller than from either dig alone.
    for name in ("n", "delta", "C", "phi"):
        assert second.stderr[name] < min(first.stderr[name], alone.stderr[name]), name


def test_the_prior_pulls_in_proportion_to_its_information():
    """No information: stage 5 ends where stage 4 did.  Overwhelming information: θ stays at the prior's, to a
    fraction of the data-only σ.  λ scales the prior's information in the posterior exactly (I = JᵀJ/σ² + λ·I_p,
    checked against the data-only result's information plus λ·I_p)."""
    from wlctl.soil.identify import Prior

    options = IdentifyOptions(fixed=("gamma",), memory=0.5)
    dig = _noisy(synthetic.REFERENCE_PATH, 3)
    alone = identify(dig, PAPER_ENV.w, PAPER_ENV.b, GUESS, IdentifyOptions(fixed=("gamma",)))
    empty = identify(dig, PAPER_ENV.w, PAPER_ENV.b, GUESS, options, prior=Prior(GUESS, np.zeros((8, 8))))
    for name in ("n", "delta", "C", "C_a", "phi"):  # k_c, k_phi only through k_eq
        assert getattr(empty.theta, name) == pytest.approx(getattr(alone.theta, name), rel=1e-5), name
    assert empty.k_eq == pytest.approx(alone.k_eq, rel=1e-6)
    assert np.allclose(empty.information, alone.information, rtol=1e-3, atol=1e-9 * np.max(np.abs(alone.information)))

    prior_theta = dataclasses.replace(PAPER_SOIL, n=1.1, delta=0.5)
    from wlctl.soil.params import BOUNDS

    # σ_prior = 1e-6 of each parameter's bound range (none for γ, fixed)
    strong = np.diag([1e12 / (BOUNDS[n][1] - BOUNDS[n][0]) ** 2 if n != "gamma" else 0.0 for n in PARAM_NAMES])
    pinned = identify(dig, PAPER_ENV.w, PAPER_ENV.b, GUESS, options, prior=Prior(prior_theta, strong))
    for name in ("n", "delta", "C", "phi"):
        assert abs(getattr(pinned.theta, name) - getattr(prior_theta, name)) <= 0.01 * alone.stderr[name], name

    informed = identify(dig, PAPER_ENV.w, PAPER_ENV.b, GUESS, options, prior=alone.as_prior())
    data_only = identify(dig, PAPER_ENV.w, PAPER_ENV.b, informed.theta, IdentifyOptions(fixed=("gamma",), refine=True))
    for name in ("n", "delta", "C", "C_a", "phi"):  # the same data twice: the same θ
        assert getattr(informed.theta, name) == pytest.approx(getattr(alone.theta, name), rel=1e-3), name
    expected = data_only.information + 0.5 * alone.information
    assert informed.flags["k_c"] == informed.flags["k_phi"] == ("not_identifiable",)  # the prior adds no k_c/k_φ split
    assert informed.stderr["k_c"] is None and informed.k_eq_stderr < alone.k_eq_stderr
    assert np.allclose(informed.information, expected, rtol=2e-2, atol=1e-12 * np.max(np.abs(expected)))


def test_a_parameter_on_its_bound_and_one_the_dig_cannot_tell_are_flagged():
    """A truth with C = 4000 Pa beyond the 2500 Pa bound: C comes back on its upper bound, flagged, in the JSON
    too; k_c and k_phi (only k_eq is identifiable from one b) are flagged not identifiable; n, δ are not flagged."""
    truth = dataclasses.replace(PAPER_SOIL, C=4000.0)
    record = synthetic.dig_record(synthetic.REFERENCE_PATH, truth, PAPER_ENV, MACHINE)
    result = identify(record, PAPER_ENV.w, PAPER_ENV.b, GUESS, IdentifyOptions(fixed=("gamma",)))
    assert result.theta.C == pytest.approx(2500.0)
    assert "at_upper_bound" in result.flags["C"]
    assert result.flags["k_c"] == ("not_identifiable",) and result.flags["k_phi"] == ("not_identifiable",)
    assert "n" not in result.flags and "delta" not in result.flags and "gamma" not in result.flags
    assert result.as_json()["flags"]["C"] == list(result.flags["C"])


def test_memory_is_checked():
    with pytest.raises(ValueError, match="memory must be in"):
        IdentifyOptions(memory=1.5)
    with pytest.raises(ValueError, match="needs refine"):
        IdentifyOptions(memory=0.5, refine=False)
    from wlctl.soil.identify import Prior

    with pytest.raises(ValueError, match="8x8"):
        Prior(PAPER_SOIL, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="semi-definite"):
        Prior(PAPER_SOIL, -np.eye(8))


def _ar1(rng, n, rho, sigma):
    """n samples of a stationary AR(1) process with lag-1 correlation rho and standard deviation sigma."""
    e = rng.normal(0.0, sigma * np.sqrt(1.0 - rho**2), n)
    x = np.empty(n)
    x[0] = rng.normal(0.0, sigma)
    for i in range(1, n):
        x[i] = rho * x[i - 1] + e[i]
    return x


def test_correlation_inflation_of_white_and_of_ar1_residuals():
    """κ = (1 + ρ)/(1 − ρ): about 1 for white noise (ρ within 3/sqrt(m) of 0), about 19 for AR(1) with ρ = 0.9."""
    from wlctl.soil.identify import correlation_inflation

    rng = np.random.default_rng(5)
    white = rng.normal(size=4000)
    assert 1.0 <= correlation_inflation(white, 2) <= (1 + 3 / np.sqrt(2000)) / (1 - 3 / np.sqrt(2000))
    red = np.concatenate([_ar1(rng, 4000, 0.9, 1.0), _ar1(rng, 4000, 0.9, 1.0)])
    assert correlation_inflation(red, 2) == pytest.approx(19.0, rel=0.2)


def test_the_standard_errors_cover_the_spread_of_estimates_under_correlated_noise():
    """Serially correlated noise (AR(1), ρ = 0.95, 3 % of the peak), 16 realisations of one dig: the reported σ of n
    and δ match the spread of the estimates, within [0.4, 2.5] (the spread of 16 draws is itself ±18 %, and the AR(1)
    factor is an approximation: measured 0.83 for n, 0.62 for δ).  A σ that took the samples for independent is
    about sqrt(39) ≈ 6 times too small: 0.15 and 0.12."""
    rng = np.random.default_rng(21)
    clean = synthetic.dig_record(synthetic.REFERENCE_PATH, PAPER_SOIL, PAPER_ENV, MACHINE)
    peak_t, peak_n = np.max(np.abs(clean.F_T)), np.max(np.abs(clean.F_N))
    estimates, sigmas = {"n": [], "delta": []}, {"n": [], "delta": []}
    for _ in range(16):
        noisy = clean.with_forces(clean.F_T + _ar1(rng, len(clean), 0.95, 0.03 * peak_t),
                                  clean.F_N + _ar1(rng, len(clean), 0.95, 0.03 * peak_n))
        result = identify(noisy, PAPER_ENV.w, PAPER_ENV.b, PAPER_SOIL, IdentifyOptions(fixed=("gamma",)))
        for name in estimates:
            estimates[name].append(getattr(result.theta, name))
            sigmas[name].append(result.stderr[name])
    for name in estimates:
        ratio = np.median(sigmas[name]) / np.std(estimates[name], ddof=1)
        assert 0.4 <= ratio <= 2.5, (name, ratio)
