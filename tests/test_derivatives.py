"""CasADi-generated Jacobians against central finite differences of the numpy model, in every β regime."""

import numpy as np
import pytest

from conftest import MACHINE, PAPER_ENV, PAPER_SOIL
from wlctl.soil import synthetic
from wlctl.soil.derivatives import INPUT_FIELDS, MappedModel, Output, _output_jacobian, _rule_curvature
from wlctl.soil.params import PARAM_NAMES, Environment


def finite_difference(model, theta, row, i):
    """Fourth-order central difference; h well above the 1e-10 rad resolution of the β search."""
    h = 1e-4 * max(abs(theta[i]), 1.0)

    def at(k):
        shifted = theta.copy()
        shifted[i] += k * h
        return model.values(shifted)[row]

    return (-at(2) + 8 * at(1) - 8 * at(-1) + at(-2)) / (12 * h)


CASES = {
    # rule, pile slope, soil changes: which β regime the samples sit in
    "pi/2-alpha": ("min_n_gamma", 0.785, {}),
    "S-margin": ("min_n_gamma", 0.785, {"phi": 0.7, "delta": 0.75}),
    "interior": ("min_total_force", 0.3, {}),
}


@pytest.mark.parametrize("case", CASES)
def test_jacobian_matches_finite_differences(case):
    rule, alpha, changes = CASES[case]
    env = Environment(w=PAPER_ENV.w, b=PAPER_ENV.b, alpha=alpha)
    soil = PAPER_SOIL.replace(**changes)
    record = synthetic.dig_record(synthetic.REFERENCE_PATH, soil, env, MACHINE, n=80, rule=rule)
    model = MappedModel({**record.sample, "F_N_obs": record.F_N}, env.w, env.b, rule)
    theta = soil.as_array()
    model.values(theta)
    regimes = {"pi/2-alpha": 1, "S-margin": 2, "interior": 0}
    assert np.mean(model._beta.upper[record.d > 0] == regimes[case]) > 0.1  # the case exercises its regime
    for row in Output:
        jac = model.jacobian(theta, row)
        for i, name in enumerate(PARAM_NAMES):
            fd = finite_difference(model, theta, row, i)
            scale = np.max(np.abs(fd)) + np.max(np.abs(jac[:, i])) + 1e-12
            assert np.max(np.abs(jac[:, i] - fd)) <= 1e-5 * scale + 1e-7, (row.name, name)


def test_the_named_rows_are_the_forces_they_name():
    """On a noise-free dig: F^T and F^N are the record's forces (eqs. 1–2), F^N = F·cosδ (eq. 2) with F the wedge force,
    and F^T of stage 1, F·sinδ replaced by F^N_obs·tanδ (eq. 10), is F^T itself when F^N_obs is the exact F^N."""
    record = synthetic.dig_record(synthetic.REFERENCE_PATH, PAPER_SOIL, PAPER_ENV, MACHINE, n=80)
    values = MappedModel({**record.sample, "F_N_obs": record.F_N}, PAPER_ENV.w, PAPER_ENV.b, "min_n_gamma").values(
        PAPER_SOIL.as_array())
    assert np.max(np.abs(record.F_T)) > 1e3 and np.max(np.abs(record.F_N)) > 1e3  # a dig with forces to tell apart
    np.testing.assert_allclose(values[Output.F_T], record.F_T, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(values[Output.F_N], record.F_N, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(values[Output.F_WEDGE] * np.cos(PAPER_SOIL.delta), record.F_N, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(values[Output.F_T_STAGE1], record.F_T, rtol=1e-12, atol=1e-9)


def test_the_buffered_evaluation_is_the_mapped_function_called_with_numpy_arguments():
    """MappedModel evaluates CasADi's map through a buffer, θ and (w, b) shared by all samples: every output equals
    CasADi's own map(n) called with numpy arguments (θ repeated per sample), exactly; and an array it returned stays
    as it was when the model is evaluated at another θ."""
    rule, alpha, changes = CASES["S-margin"]
    env = Environment(w=PAPER_ENV.w, b=PAPER_ENV.b, alpha=alpha)
    soil = PAPER_SOIL.replace(**changes)
    record = synthetic.dig_record(synthetic.REFERENCE_PATH, soil, env, MACHINE, n=60, rule=rule)
    data = {**record.sample, "F_N_obs": record.F_N}
    model = MappedModel(data, env.w, env.b, rule, use_library=False)  # CasADi's evaluation (compiled: test_compiled)
    theta = soil.as_array()
    model.values(theta)
    beta = model._beta.beta
    matrix = np.vstack([np.asarray(data[k], dtype=float) for k in INPUT_FIELDS])
    consts = np.repeat([[env.w], [env.b]], model.n, 1)
    args = (np.repeat(theta[:, None], model.n, axis=1), beta[None, :], matrix, consts)
    for row, mapped in zip(Output, model._row_jacobians):
        expected = _output_jacobian(row).map(model.n)(*args)
        for got, want in zip(mapped(theta, beta), expected):
            assert np.array_equal(got, np.asarray(want).ravel(order="F")), row.name
    for got, want in zip(model._curvature(theta, beta), _rule_curvature(rule).map(model.n)(*args)):
        assert np.array_equal(got, np.asarray(want).ravel(order="F"))
    first = model.jacobian(theta, Output.F_T_STAGE1)
    kept = first.copy()
    model.jacobian(theta * 1.1, Output.F_T_STAGE1)
    assert np.array_equal(first, kept)
