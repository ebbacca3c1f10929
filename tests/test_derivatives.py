"""CasADi-generated Jacobians against central finite differences of the numpy model, in every β regime."""

import numpy as np
import pytest

from conftest import MACHINE, PAPER_ENV, PAPER_SOIL
from wlctl.soil import synthetic
from wlctl.soil.derivatives import OUTPUTS, MappedModel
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
    for row in range(len(OUTPUTS)):
        jac = model.jacobian(theta, row)
        for i, name in enumerate(PARAM_NAMES):
            fd = finite_difference(model, theta, row, i)
            scale = np.max(np.abs(fd)) + np.max(np.abs(jac[:, i])) + 1e-12
            assert np.max(np.abs(jac[:, i] - fd)) <= 1e-5 * scale + 1e-7, (OUTPUTS[row], name)
