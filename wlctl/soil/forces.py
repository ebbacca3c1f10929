"""The complete soil–tool force model: dig samples and θ → β → (F^T, F^N).

This is the one entry point that identification, prediction, Sobol analysis, the planner and
the simulator's comparison all call.  numpy inputs are validated (no NaN/inf in, none out);
CasADi inputs are passed through symbolically.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from . import beta as beta_mod
from .backend import ops
from .fee import blade_forces, n_factors, wedge_force
from .params import PARAM_NAMES, SoilParams

#: Per-sample inputs of the model: depth d (m), contact length L_t (m), rake ρ (rad),
#: pile slope α (rad), surcharge W_load (N).
SAMPLE_FIELDS: tuple[str, ...] = ("d", "L_t", "rho", "alpha", "W_load")
#: Admissible rake angles are [RHO_MIN, π − RHO_MIN] rad: N_a ∝ 1/sinρ overflows as ρ → 0.
RHO_MIN = 0.01


def _validate(sample: Mapping, theta: SoilParams) -> None:
    for name in SAMPLE_FIELDS:
        value = np.asarray(sample[name], dtype=float)
        if not np.all(np.isfinite(value)):
            raise ValueError(f"sample field {name!r} contains NaN or inf")
    for name in ("d", "L_t", "W_load"):
        if np.any(np.asarray(sample[name]) < 0):
            raise ValueError(f"sample field {name!r} must be >= 0")
    rho, alpha = np.asarray(sample["rho"]), np.asarray(sample["alpha"])
    if np.any((rho < RHO_MIN) | (rho > np.pi - RHO_MIN)):
        raise ValueError(f"rake angle rho must lie in [{RHO_MIN}, pi - {RHO_MIN}] rad")
    if np.any((alpha < 0) | (alpha >= np.pi / 2)):
        raise ValueError("pile slope alpha must lie in [0, pi/2) rad")
    for name in PARAM_NAMES:
        value = np.asarray(getattr(theta, name), dtype=float)
        if not np.all(np.isfinite(value)) or np.any(value < 0):
            raise ValueError(f"soil parameter {name!r} must be finite and >= 0")


def forces_at(sample: Mapping, theta: SoilParams, w, b, beta):
    """(F^T, F^N, F) in N for a given failure angle β, eqs. (1)–(8); no validation."""
    factors = n_factors(sample["alpha"], beta, sample["rho"], theta.delta, theta.phi)
    f_wedge = wedge_force(sample["d"], w, theta.gamma, theta.C, theta.C_a, sample["W_load"], factors)
    f_t, f_n = blade_forces(sample["d"], sample["L_t"], w, b, theta, f_wedge)
    m = ops(f_t, f_wedge)
    return f_t, f_n, m.where(sample["d"] > 0, f_wedge, 0.0)


def soil_forces(sample: Mapping, theta: SoilParams, w, b, rule: str = beta_mod.DEFAULT_RULE):
    """Tip forces (F^T, F^N) in N for every sample, with β chosen by ``rule``.

    ``sample`` maps :data:`SAMPLE_FIELDS` to arrays (or symbols); ``theta`` is a
    :class:`~wlctl.soil.params.SoilParams` of floats, of arrays of soils broadcast against the samples, or of
    CasADi symbols (:meth:`~wlctl.soil.params.SoilParams.unchecked`).  Zero depth gives zero force.  numpy inputs
    raise ``ValueError`` on NaN/inf/negative/out-of-range values (ρ outside [RHO_MIN, π − RHO_MIN], θ of an
    unchecked instance included) and :class:`~wlctl.soil.beta.InadmissibleGeometry` when no failure angle is
    admissible.
    """
    symbolic = ops(*sample.values(), *theta.as_tuple()).symbolic
    if symbolic:
        beta = beta_mod.solve(rule, sample, theta, w)
    else:
        _validate(sample, theta)
        sample = {k: np.asarray(sample[k], dtype=float) for k in SAMPLE_FIELDS}
        theta = SoilParams.unchecked([np.asarray(v, dtype=float) for v in theta.as_tuple()])
        beta = beta_mod.solve(rule, sample, theta, w).beta
    f_t, f_n, _ = forces_at(sample, theta, w, b, beta)
    return f_t, f_n
