"""Sobol' sensitivity of the dig force (wlctl.soil.sensitivity, paper Sec. III-A)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import MACHINE

from wlctl.soil import synthetic
from wlctl.soil.forces import soil_forces
from wlctl.soil.params import BOUNDS, PARAM_NAMES, Environment, SoilParams
from wlctl.soil.sensitivity import (
    SobolResult,
    format_ranking,
    mean_resultant_force,
    plot_sobol,
    sobol_indices,
)

SOIL = SoilParams(1850.0, 518.0, 53.8, 0.075, 0.609, 1930.0, 190.0, 0.94)
ENV = Environment(1.69, 0.03, 0.785)
N_BASE = 256


@pytest.fixture(scope="module")
def record():
    return synthetic.dig_record(synthetic.REFERENCE_PATH, SOIL, ENV, MACHINE, n=100)


@pytest.fixture(scope="module")
def result(record):
    return sobol_indices(record, ENV.w, ENV.b, n_base=N_BASE, seed=0)


def test_result_shape_and_sane_range(result):
    assert isinstance(result, SobolResult)
    for field in (result.S_T, result.S_T_conf, result.S_1, result.S_1_conf):
        assert list(field) == list(PARAM_NAMES)
        assert all(np.isfinite(v) for v in field.values())
    assert all(-0.05 <= v <= 1.5 for v in result.S_T.values())
    assert all(v >= 0 for v in result.S_T_conf.values())
    assert sorted(result.ranking) == sorted(PARAM_NAMES)
    assert [result.S_T[n] for n in result.ranking] == sorted(result.S_T.values(), reverse=True)
    assert result.n_base == N_BASE
    assert result.n_evaluations == N_BASE * (len(PARAM_NAMES) + 2)


def test_bekker_terms_dominate(result):
    # The paper's finding with its ranges: n, k_c, k_phi are the influential parameters.
    assert set(result.ranking[:3]) == {"n", "k_c", "k_phi"}
    assert result.ranking[0] == "n"
    assert sum(result.S_T[p] for p in ("n", "k_c", "k_phi")) > 0.8
    assert max(result.S_T[p] for p in ("gamma", "C", "C_a", "phi", "delta")) < 0.02


def test_gamma_has_no_influence_under_min_n_gamma(result):
    # alpha = 0.785: beta = pi/2 - alpha gives N_gamma = 0 except where the S-margin binds.
    assert abs(result.S_T["gamma"]) < 1e-3
    assert abs(result.S_1["gamma"]) < 1e-3


def test_first_order_sum_at_most_one(result):
    total = sum(result.S_1.values())
    assert 0.5 < total <= 1.05
    # Total order includes interactions: S_T >= S_1 up to estimator noise for the big three.
    for p in ("n", "k_c", "k_phi"):
        assert result.S_T[p] >= result.S_1[p] - result.S_1_conf[p]


def test_same_seed_is_bit_identical(record, result):
    again = sobol_indices(record, ENV.w, ENV.b, n_base=N_BASE, seed=0)
    assert again.as_json() == result.as_json()


def test_different_seed_differs_but_agrees(record, result):
    other = sobol_indices(record, ENV.w, ENV.b, n_base=N_BASE, seed=1)
    assert other.S_T != result.S_T
    assert set(other.ranking[:3]) == {"n", "k_c", "k_phi"}
    for p in PARAM_NAMES:
        assert abs(other.S_T[p] - result.S_T[p]) <= 2.0 * (other.S_T_conf[p] + result.S_T_conf[p]) + 1e-3


def test_collapsed_interval_gets_zero_index(record):
    tiny = sobol_indices(record, ENV.w, ENV.b, n_base=N_BASE, seed=0, bounds={**BOUNDS, "phi": (0.075, 0.075 + 1e-12)})
    assert abs(tiny.S_T["phi"]) < 1e-6
    assert abs(tiny.S_1["phi"]) < 1e-6
    assert set(tiny.ranking[:3]) == {"n", "k_c", "k_phi"}
    assert tiny.ranking[-1] in ("phi", "gamma")

    fixed = sobol_indices(record, ENV.w, ENV.b, n_base=N_BASE, seed=0, bounds={"phi": (0.075, 0.075)})
    assert fixed.S_T["phi"] == fixed.S_1["phi"] == fixed.S_T_conf["phi"] == fixed.S_1_conf["phi"] == 0.0
    assert fixed.n_evaluations == N_BASE * (len(PARAM_NAMES) - 1 + 2)


def test_mean_resultant_force_matches_per_soil_loop(record):
    rng = np.random.default_rng(3)
    rows = 7
    columns = {p: rng.uniform(*BOUNDS[p], size=rows) for p in PARAM_NAMES}
    columns["n"] = rng.uniform(0.1, 1.5, size=rows)
    thetas = SoilParams.unchecked([columns[p] for p in PARAM_NAMES])
    expected = []
    for i in range(rows):
        soil = SoilParams(**{p: columns[p][i] for p in PARAM_NAMES})
        f_t, f_n = soil_forces(record.sample, soil, ENV.w, ENV.b, "min_n_gamma")
        expected.append(np.mean(np.sqrt(f_t**2 + f_n**2)))
    for chunk in (1, 3, 256):
        got = mean_resultant_force(record, thetas, ENV.w, ENV.b, "min_n_gamma", chunk_rows=chunk)
        np.testing.assert_allclose(got, expected, rtol=1e-12)
    # The reference soil reproduces the record's own forces.
    own = mean_resultant_force(record, SoilParams.unchecked([[v] for v in SOIL.as_tuple()]), ENV.w, ENV.b)
    np.testing.assert_allclose(own, np.mean(np.hypot(record.F_T, record.F_N)), rtol=1e-12)


def test_min_total_force_rule_runs(record):
    res = sobol_indices(record, ENV.w, ENV.b, n_base=64, seed=0, rule="min_total_force", num_resamples=50)
    assert set(res.ranking[:3]) == {"n", "k_c", "k_phi"}
    assert all(-0.05 <= v <= 1.5 for v in res.S_T.values())


def test_as_json_round_trips(result):
    data = json.loads(json.dumps(result.as_json()))
    assert set(data) == {"S_T", "S_T_conf", "S_1", "S_1_conf", "ranking", "n_base", "n_evaluations"}
    assert data["S_T"] == result.S_T
    assert data["ranking"] == result.ranking
    assert data["n_base"] == N_BASE
    assert all(type(v) is float for v in data["S_1"].values())


def test_format_ranking_lists_every_parameter_in_order(result):
    text = format_ranking(result)
    lines = text.splitlines()
    assert lines[0].split()[:3] == ["rank", "param", "S_T"]
    body = lines[1 : 1 + len(PARAM_NAMES)]
    assert [line.split()[1] for line in body] == result.ranking
    assert [line.split()[0] for line in body] == [str(i) for i in range(1, len(PARAM_NAMES) + 1)]
    assert len({line.index("±") for line in body}) == 1  # aligned
    assert str(N_BASE) in lines[-1]


def test_plot_sobol_writes_png(result, tmp_path):
    path = tmp_path / "sobol.png"
    plot_sobol(result, path)
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data) > 5000


def test_plot_sobol_handles_negative_indices(result, tmp_path):
    negative = SobolResult(**{**result.__dict__, "S_1": {**result.S_1, "gamma": -1e-4}, "S_T": {**result.S_T, "phi": -2e-3}})
    path = tmp_path / "neg.png"
    plot_sobol(negative, path)
    assert path.stat().st_size > 5000


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"n_base": 1000}, "power of two"),
        ({"n_base": 0}, "power of two"),
        ({"rule": "nope"}, "unknown beta rule"),
        ({"bounds": {"rho": (0, 1)}}, "unknown parameter"),
        ({"bounds": {"C": (10.0, 5.0)}}, "low <= high"),
        ({"bounds": {"C": (-1.0, 5.0)}}, ">= 0"),
        ({"conf_level": 1.0}, "conf_level"),
        ({"seed": -1}, "seed"),
    ],
)
def test_bad_arguments_are_rejected(record, kwargs, match):
    with pytest.raises(ValueError, match=match):
        sobol_indices(record, ENV.w, ENV.b, **{"n_base": 8, **kwargs})


def test_record_without_contact_is_rejected(record):
    flat = type(record)(**{**{k: getattr(record, k) for k in ("t", "L_t", "rho", "alpha", "W_load", "F_T", "F_N")},
                          "d": np.zeros(len(record))})
    with pytest.raises(ValueError, match="no sample in contact"):
        sobol_indices(flat, ENV.w, ENV.b, n_base=8)
