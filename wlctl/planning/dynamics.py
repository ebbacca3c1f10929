"""Bucket-tip dynamics, contact geometry and excavation power (paper eqs. 14–18), numpy or CasADi.

State x = [m_p, v_b, ω_b, Φ, x_b, z_b] (kg, m/s, rad/s, rad, m, m), input u = [u_l, u_r]
(m/s², rad/s²), indexed by :class:`~wlctl.planning.variables.PlanState` and
:class:`~wlctl.planning.variables.PlanInput`; frames and signs of docs/model.md.  The soil θ is a
:class:`~wlctl.soil.params.SoilParams` of floats or of CasADi symbols.  The soil forces come from the
shared FEE (:func:`wlctl.soil.forces.forces_at`) with the failure angle of the ``min_n_gamma`` rule,
β = π/2 − α, which is exact while the S-margin is inactive (the planner checks that for the
soil it is given: :func:`delta_limit`).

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
from .variables import PlanInput, PlanState, vector


def smooth_depth(x_b, z_b, alpha, eps):
    """Smoothed contact depth ½(h + √(h² + ε²)) in m, h = p(x_b) − z_b."""
    m = ops(x_b, z_b, alpha)
    h = geometry.pile_height(x_b, alpha) - z_b
    return 0.5 * (h + m.sqrt(h * h + eps * eps))


def contact_sample(state, alpha, bucket: BucketModel):
    """FEE inputs (d, L_t, ρ, α, W_load) at ``state`` (docs/model.md, Geometry)."""
    d = smooth_depth(state[PlanState.X_B], state[PlanState.Z_B], alpha, bucket.depth_eps)
    rho = geometry.rake_angle(state[PlanState.TILT], bucket.rho0)
    return {"d": d, "L_t": geometry.slope_contact_length(d, rho, alpha, bucket.blade_length), "rho": rho,
            "alpha": alpha + 0 * d, "W_load": geometry.surcharge(state[PlanState.M_P])}


def exit_gap(state, alpha):
    """z_b − p(x_b) in m: the height of the tip at ``state`` above the pile surface; the plan's exit is
    z_b(t_f) = p(x_b(t_f)) (eq. 21), a gap of 0 at its last state."""
    return state[PlanState.Z_B] - geometry.pile_height(state[PlanState.X_B], alpha)


def tip_forces(state, theta, alpha, w, b, bucket: BucketModel):
    """(F^T, F^N) in N at ``state`` for soil ``theta``."""
    sample = contact_sample(state, alpha, bucket)
    f_t, f_n, _ = forces_at(sample, theta, w, b, beta_mod.n_gamma_root(sample["alpha"]))
    return f_t, f_n


def tip_velocity(state, bucket: BucketModel):
    """(ẋ_b, ż_b) in m/s, eqs. (15)–(16)."""
    m = ops(*state)
    v_b, omega, tilt = state[PlanState.V_B], state[PlanState.OMEGA_B], state[PlanState.TILT]
    along = v_b + bucket.r * omega * m.cos(bucket.Theta)
    across = bucket.r * omega * m.sin(bucket.Theta)
    return along * m.cos(tilt) - across * m.sin(tilt), along * m.sin(tilt) + across * m.cos(tilt)


def rhs(state, u, theta, alpha, w, bucket: BucketModel):
    """ẋ = f(x) + B·u (eqs. 14–17); ``state``/``u`` are sequences of NX / NU values or symbols."""
    x_dot, z_dot = tip_velocity(state, bucket)
    depth = smooth_depth(state[PlanState.X_B], state[PlanState.Z_B], alpha, bucket.depth_eps)
    return vector({PlanState.M_P: geometry.swept_mass_rate(x_dot, depth, theta.gamma, w),  # eq. 17
                   PlanState.V_B: u[PlanInput.U_L], PlanState.OMEGA_B: u[PlanInput.U_R],  # eq. 14
                   PlanState.TILT: state[PlanState.OMEGA_B],  # eq. 14
                   PlanState.X_B: x_dot, PlanState.Z_B: z_dot})  # eqs. 15-16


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
    v_b, omega, tilt = state[PlanState.V_B], state[PlanState.OMEGA_B], state[PlanState.TILT]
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

