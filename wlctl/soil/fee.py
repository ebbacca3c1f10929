"""Fundamental Earthmoving Equation (Reece 1964, McKyes 1985) in the paper's form, eqs. (1)–(8).

All functions are elementwise and backend-agnostic: arguments may be floats, numpy arrays
(broadcast against each other) or CasADi ``SX``/``MX`` values; the same source serves the
identifier (numpy), the Sobol study (numpy) and the planner (CasADi).  Frames, sign
conventions and units: docs/model.md.  Inputs here are assumed admissible (see
:mod:`wlctl.soil.beta` and :func:`wlctl.soil.forces.soil_forces`, which validate).

Bearing-capacity factors.  The paper writes eqs. (5)–(8) with cotangents over the common
denominator D = cos(ρ+δ) + sin(ρ+δ)·cot(β+φ).  Multiplying numerator and denominator by
sin(β+φ) gives D·sin(β+φ) = sin(ρ+δ+β+φ) =: S and the closed sin-forms used here:

    N_q = sin(α+β+φ) / S                                  (8)
    N_γ = cos(α+β) · sin(α+β+φ) / (2 sinβ cosα S)         (5)
    N_c = cos φ / (sinβ · S)                              (6)
    N_a = −cos(ρ+β+φ) / (sinρ · S)                        (7)

which have no cotangent singularity at β+φ = π/2 and cost fewer operations.  The test suite
checks them against the paper's cot-forms to machine precision.
"""

from __future__ import annotations

from .backend import ops
from .params import G


def n_factors(alpha, beta, rho, delta, phi):
    """Bearing-capacity factors (N_γ, N_c, N_a, N_q), eqs. (5)–(8); angles in rad, results dimensionless."""
    m = ops(alpha, beta, rho, delta, phi)
    s = m.sin(rho + delta + beta + phi)
    n_q = m.sin(alpha + beta + phi) / s
    n_gamma = m.cos(alpha + beta) * n_q / (2.0 * m.sin(beta) * m.cos(alpha))
    n_c = m.cos(phi) / (m.sin(beta) * s)
    n_a = -m.cos(rho + beta + phi) / (m.sin(rho) * s)
    return n_gamma, n_c, n_a, n_q


def bekker_pressure(d, k_c, k_phi, n, b):
    """Penetration pressure P = (k_c/b + k_φ)·dⁿ in Pa, eq. (3); d, b in m, k_c in N/m^(n+1), k_φ in N/m^(n+2).

    Zero for d ≤ 0.  The base is guarded so that neither the value nor its derivative in n
    (dⁿ·ln d) is NaN at d = 0.
    """
    m = ops(d, k_c, k_phi, n)
    in_contact = d > 0
    d_safe = m.where(in_contact, d, 1.0)
    return m.where(in_contact, (k_c / b + k_phi) * m.power(d_safe, n), 0.0)


def wedge_force(d, w, gamma, C, C_a, w_load, factors):
    """Net blade force on the failure wedge F in N, eq. (4).

    F = d²·w·γ·g·N_γ + C·w·d·N_c + C_a·w·d·N_a + W_load·N_q, with d, w in m, γ in kg/m³,
    C, C_a in Pa, W_load (weight of the soil already in the bucket) in N.
    """
    n_gamma, n_c, n_a, n_q = factors
    return d * d * w * gamma * G * n_gamma + C * w * d * n_c + C_a * w * d * n_a + w_load * n_q


def blade_forces(d, l_t, w, b, theta, f_wedge):
    """Tangential and normal tip forces (F^T, F^N) in N, eqs. (1)–(2), from the wedge force F.

    F^T = w·b·P + F·sinδ + C_a·w·L_t, F^N = F·cosδ; both are zero out of contact (d ≤ 0).
    ``theta`` is a :class:`~wlctl.soil.params.SoilParams` (of floats, arrays or CasADi symbols).
    """
    m = ops(d, l_t, f_wedge, *theta.as_tuple())
    pressure = bekker_pressure(d, theta.k_c, theta.k_phi, theta.n, b)
    in_contact = d > 0
    f_t = w * b * pressure + f_wedge * m.sin(theta.delta) + theta.C_a * w * l_t
    f_n = f_wedge * m.cos(theta.delta)
    return m.where(in_contact, f_t, 0.0), m.where(in_contact, f_n, 0.0)
