"""Soil identification: recovery, next-dig prediction under noise, ROMs, multistart, uncertainty."""

import dataclasses
import itertools

import numpy as np
import pytest

from conftest import GUESS, MACHINE, PAPER_ENV, PAPER_SOIL
from wlctl import config
from wlctl.soil import synthetic
from wlctl.soil.identify import IdentifyOptions, identify, predict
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
