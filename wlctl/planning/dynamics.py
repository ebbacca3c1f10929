"""Bucket-tip dynamics, contact geometry and excavation power (paper eqs. 14–18), numpy or CasADi.

State x = [m_p, v_b, ω_b, Φ, x_b, z_b] (kg, m/s, rad/s, rad, m, m), input u = [u_l, u_r]
(m/s², rad/s²), frames and signs of docs/model.md.  The soil θ is a :class:`~wlctl.soil.params.SoilParams`
of floats or of CasADi symbols.  The soil forces come from the shared FEE
(:func:`wlctl.soil.forces.forces_at`) with the failure angle of the ``min_n_gamma`` rule, β = π/2 − α,
which is exact while the S-margin is inactive (the planner checks that for the soil it is given:
:func:`delta_limit`).

Contact is smooth for the NLP: d = ½(h + √(h² + ε²)) with h = p(x_b) − z_b, so d → 0 above
the surface and d → h below it (ε = ``depth_eps``, 1 mm by default).
"""

from __future__ import annotations

import math

from ..soil import beta as beta_mod
from ..soil import geometry
from ..soil.backend import ops
from ..soil.forces import forces_at
from .settings import BucketModel


def smooth_depth(x_b, z_b, alpha, eps):
    """Smoothed contact depth ½(h + √(h² + ε²)) in m, h = p(x_b) − z_b."""
    m = ops(x_b, z_b, alpha)
    h = geometry.pile_height(x_b, alpha) - z_b
    return 0.5 * (h + m.sqrt(h * h + eps * eps))


def contact_sample(state, alpha, bucket: BucketModel):
    """FEE inputs (d, L_t, ρ, α, W_load) at ``state`` (docs/model.md, Geometry)."""
    m_p, _, _, tilt, x_b, z_b = state
    d = smooth_depth(x_b, z_b, alpha, bucket.depth_eps)
    rho = geometry.rake_angle(tilt, bucket.rho0)
    return {"d": d, "L_t": geometry.slope_contact_length(d, rho, alpha, bucket.blade_length), "rho": rho,
            "alpha": alpha + 0 * d, "W_load": geometry.surcharge(m_p)}


def tip_forces(state, theta, alpha, w, b, bucket: BucketModel):
    """(F^T, F^N) in N at ``state`` for soil ``theta``."""
    sample = contact_sample(state, alpha, bucket)
    f_t, f_n, _ = forces_at(sample, theta, w, b, beta_mod.n_gamma_root(sample["alpha"]))
    return f_t, f_n


def tip_velocity(state, bucket: BucketModel):
    """(ẋ_b, ż_b) in m/s, eqs. (15)–(16)."""
    m = ops(*state)
    _, v_b, omega, tilt, _, _ = state
    along = v_b + bucket.r * omega * m.cos(bucket.Theta)
    across = bucket.r * omega * m.sin(bucket.Theta)
    return along * m.cos(tilt) - across * m.sin(tilt), along * m.sin(tilt) + across * m.cos(tilt)


def rhs(state, u, theta, alpha, w, bucket: BucketModel):
    """ẋ = f(x) + B·u (eqs. 14–17); ``state``/``u`` are sequences of 6 / 2 values or symbols."""
    _, v_b, omega, tilt, x_b, z_b = state
    x_dot, z_dot = tip_velocity(state, bucket)
    m_dot = geometry.swept_mass_rate(x_dot, smooth_depth(x_b, z_b, alpha, bucket.depth_eps), theta.gamma, w)
    return [m_dot, u[0], u[1], omega, x_dot, z_dot]


def rk4_step(state, u, dt, theta, alpha, w, bucket: BucketModel):
    """One classical Runge–Kutta step of :func:`rhs` with u held over the step (eq. 21, multiple shooting)."""

    def f(x):
        return rhs(x, u, theta, alpha, w, bucket)

    k1 = f(state)
    k2 = f([s + 0.5 * dt * k for s, k in zip(state, k1)])
    k3 = f([s + 0.5 * dt * k for s, k in zip(state, k2)])
    k4 = f([s + dt * k for s, k in zip(state, k3)])
    return [s + dt / 6.0 * (a + 2 * b_ + 2 * c + d) for s, a, b_, c, d in zip(state, k1, k2, k3, k4)]


def power(state, theta, alpha, w, b, bucket: BucketModel):
    """Excavation power P_r in W, eq. (18): resisting force (soil + bucket weight) times tip velocity."""
    m = ops(*state)
    _, v_b, omega, tilt, _, _ = state
    f_t, f_n = tip_forces(state, theta, alpha, w, b, bucket)
    along = v_b + bucket.r * omega * m.cos(bucket.Theta)
    across = bucket.r * omega * m.sin(bucket.Theta)
    return (f_t + bucket.F_B * m.sin(tilt)) * along + (f_n + bucket.F_B * m.cos(tilt)) * across


def delta_limit(phi: float, alpha: float, bucket: BucketModel, tilt_min: float) -> float:
    """The largest δ (rad) for which β = π/2 − α is the ``min_n_gamma`` angle over the whole plan: the S-margin
    inactive at the largest rake ρ₀ − Φ_min, δ ≤ π/2 + α − ε − (ρ₀ − Φ_min) − φ (docs/planner.md), less 1e-9 rad
    so that the inequality holds in floating point too."""
    rho_max = geometry.rake_angle(tilt_min, bucket.rho0)
    return float(math.pi / 2 + alpha - beta_mod.SIN_MARGIN - rho_max - phi) - 1e-9

