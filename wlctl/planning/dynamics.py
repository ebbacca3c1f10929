"""Bucket-tip dynamics, contact geometry and excavation power (paper eqs. 14–18), numpy or CasADi.

State x = [m_p, v_b, ω_b, Φ, x_b, z_b] (kg, m/s, rad/s, rad, m, m), input u = [u_l, u_r]
(m/s², rad/s²), indexed by :class:`~wlctl.planning.variables.PlanState` and
:class:`~wlctl.planning.variables.PlanInput`; frames and signs of docs/model.md, positions in the plan
frame of the pile ``profile`` (:class:`~wlctl.planning.profile.Profile`: its height h(x) and slope α(x)).
The soil θ is a :class:`~wlctl.soil.params.SoilParams` of floats or of CasADi symbols.  The soil forces
come from the shared FEE (:func:`wlctl.soil.forces.forces_at`) with the failure angle of the
``min_n_gamma`` rule in closed form, β = π/2 − α, at the slope :func:`failure_slope` (the surface slope,
raised where the S-margin would bind, so that the closed form is the rule's angle everywhere).

Contact is smooth for the NLP: d = ½(h + √(h² + ε²)) with h = h(x_b) − z_b, so d → 0 above
the surface and d → h below it (ε = ``depth_eps``, 1 mm by default).
"""

from __future__ import annotations

import math

from ..soil import beta as beta_mod
from ..soil import geometry
from ..soil.backend import ops
from ..soil.forces import forces_at
from .profile import Profile
from .settings import BucketModel
from .variables import PlanInput, PlanState, vector


def smooth_depth(x_b, z_b, profile: Profile, eps):
    """Smoothed contact depth ½(h + √(h² + ε²)) in m, h = h(x_b) − z_b."""
    m = ops(x_b, z_b, profile.heights)
    h = profile.height(x_b) - z_b
    return 0.5 * (h + m.sqrt(h * h + eps * eps))


def failure_slope(slope, rho, theta):
    """The slope (rad) the FEE is evaluated with: the surface ``slope``, raised to ρ + δ + φ + ε − π/2 where it is
    below.  There the S-margin binds (π/2 − α > π − ε − (ρ+δ+φ), :mod:`wlctl.soil.beta`); at the raised slope
    the closed form β = π/2 − α is the ``min_n_gamma`` angle, on the margin (docs/planner.md)."""
    m = ops(slope, rho, theta.delta)
    return m.fmax(slope, rho + theta.delta + theta.phi + beta_mod.SIN_MARGIN - m.pi / 2)


def contact_sample(state, theta, profile: Profile, bucket: BucketModel):
    """FEE inputs (d, L_t, ρ, α, W_load) at ``state`` (docs/model.md, Geometry): L_t on the surface slope α(x_b),
    the FEE's α by :func:`failure_slope`."""
    x_b = state[PlanState.X_B]
    d = smooth_depth(x_b, state[PlanState.Z_B], profile, bucket.depth_eps)
    rho = geometry.rake_angle(state[PlanState.TILT], bucket.rho0)
    slope = profile.slope(x_b)
    return {"d": d, "L_t": geometry.slope_contact_length(d, rho, slope, bucket.blade_length), "rho": rho,
            "alpha": failure_slope(slope, rho, theta) + 0 * d, "W_load": geometry.surcharge(state[PlanState.M_P])}


def exit_gap(state, profile: Profile):
    """z_b − h(x_b) in m: the height of the tip at ``state`` above the pile surface; the plan's exit is
    z_b(t_f) = h(x_b(t_f)) (eq. 21), a gap of 0 at its last state."""
    return state[PlanState.Z_B] - profile.height(state[PlanState.X_B])


def tip_forces(state, theta, profile: Profile, w, b, bucket: BucketModel):
    """(F^T, F^N) in N at ``state`` for soil ``theta``."""
    sample = contact_sample(state, theta, profile, bucket)
    f_t, f_n, _ = forces_at(sample, theta, w, b, beta_mod.n_gamma_root(sample["alpha"]))
    return f_t, f_n


def tip_velocity(state, bucket: BucketModel):
    """(ẋ_b, ż_b) in m/s, eqs. (15)–(16)."""
    m = ops(*state)
    v_b, omega, tilt = state[PlanState.V_B], state[PlanState.OMEGA_B], state[PlanState.TILT]
    along = v_b + bucket.r * omega * m.cos(bucket.Theta)
    across = bucket.r * omega * m.sin(bucket.Theta)
    return along * m.cos(tilt) - across * m.sin(tilt), along * m.sin(tilt) + across * m.cos(tilt)


def rhs(state, u, theta, profile: Profile, w, bucket: BucketModel):
    """ẋ = f(x) + B·u (eqs. 14–17); ``state``/``u`` are sequences of NX / NU values or symbols."""
    x_dot, z_dot = tip_velocity(state, bucket)
    depth = smooth_depth(state[PlanState.X_B], state[PlanState.Z_B], profile, bucket.depth_eps)
    return vector({PlanState.M_P: geometry.swept_mass_rate(x_dot, depth, theta.gamma, w),  # eq. 17
                   PlanState.V_B: u[PlanInput.U_L], PlanState.OMEGA_B: u[PlanInput.U_R],  # eq. 14
                   PlanState.TILT: state[PlanState.OMEGA_B],  # eq. 14
                   PlanState.X_B: x_dot, PlanState.Z_B: z_dot})  # eqs. 15-16


def rk4_step(state, u, dt, theta, profile: Profile, w, bucket: BucketModel):
    """One classical Runge–Kutta step of :func:`rhs` with u held over the step (eq. 21, multiple shooting)."""

    def f(x):
        return rhs(x, u, theta, profile, w, bucket)

    k1 = f(state)
    k2 = f([s + 0.5 * dt * k for s, k in zip(state, k1)])
    k3 = f([s + 0.5 * dt * k for s, k in zip(state, k2)])
    k4 = f([s + dt * k for s, k in zip(state, k3)])
    return [s + dt / 6.0 * (a + 2 * b_ + 2 * c + d) for s, a, b_, c, d in zip(state, k1, k2, k3, k4)]


def power(state, theta, profile: Profile, w, b, bucket: BucketModel):
    """Excavation power P_r in W, eq. (18): resisting force (soil + bucket weight) times tip velocity."""
    m = ops(*state)
    v_b, omega, tilt = state[PlanState.V_B], state[PlanState.OMEGA_B], state[PlanState.TILT]
    f_t, f_n = tip_forces(state, theta, profile, w, b, bucket)
    along = v_b + bucket.r * omega * m.cos(bucket.Theta)
    across = bucket.r * omega * m.sin(bucket.Theta)
    return (f_t + bucket.F_B * m.sin(tilt)) * along + (f_n + bucket.F_B * m.cos(tilt)) * across


def margin_slope_max(phi: float, delta: float, bucket: BucketModel, tilt_min: float) -> float:
    """The largest slope :func:`failure_slope` can raise to over a plan, at the largest rake ρ₀ − Φ_min (rad):
    ρ₀ − Φ_min + δ + φ + ε − π/2.  Above SLOPE_MAX the planner's failure angle is not the rule's."""
    return float(geometry.rake_angle(tilt_min, bucket.rho0) + delta + phi + beta_mod.SIN_MARGIN - math.pi / 2)
