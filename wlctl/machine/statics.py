"""Quasi-static equilibrium of the Z-bar linkage: cylinder pressures ↔ tip force (F^T, F^N), hinge forces, payload.

Bodies and forces (machine frame, x forward, z up; r×F = r_x·F_z − r_z·F_x; g = 9.81 m/s²)::

              T_f o==tilt cyl==o C            F_t: tilt-cylinder force, > 0 pushing (extending),
                                \\               acts on the crank at C along u_t = (C − T_f)/ℓ_t
       A o~~~~~~~~~~~~~~~~~~~~~~~ (P) crank    f: tilt-link tension, pulls D towards K and K towards D
          \\  boom        ~~~~~~~~  \\             (u_DK = (K − D)/L_DK)
    L_f o==\\ lift cyl              D o---link---o K
            o L_b                                 |  bucket      F_E: soil force on the bucket, at E
                                               H o----------o E   F_H1: pin force on the bucket at H
                                                   (G_b, G_p)      F_H2 = −f·u_DK: link force on it at K

    F_l: lift-cylinder force, > 0 pushing, on the boom at L_b along u_l = (L_b − L_f)/ℓ_l.
    Weights m·g·(0, −1) at the centres of mass of boom (G_boom), crank (G_c), bucket (G_b) and
    payload (G_p: r from the tip E at the angle Θ + π/2 from T, i.e. E + r·(−sin(Φ+Θ), cos(Φ+Θ))).
    The tilt link and the cylinders are massless two-force members.

(c) Bell crank, moments about its pivot P::

        F_t·(C − P)×u_t + f·(D − P)×u_DK − m_c·g·(G_c − P)_x = 0
        ⇒ f = (m_c·g·(G_c − P)_x − F_t·(C − P)×u_t) / ((D − P)×u_DK)

(a) Bucket, moments about its hinge H (f from (c))::

        −f·(K − H)×u_DK − g·[m_b·(G_b − H)_x + m_p·(G_p − H)_x] + (E − H)×F_E = 0

(b) Boom + crank + link + bucket, moments about the boom pivot A (the tilt cylinder is external)::

        F_l·(L_b − A)×u_l + F_t·(C − A)×u_t − g·Σ_i m_i·(G_i − A)_x + (E − A)×F_E = 0

Both are linear: M_cyl·(F_l, F_t) + M_E·F_E + g0 + m_p·g_p = 0 (:class:`Balance`, N·m).
*Forward* (pressures → forces): F = count·(p_head·A_head − p_rod·A_rod) for each cylinder, then
the 2×2 solve M_E·F_E = −(g0 + m_p·g_p + M_cyl·F_cyl), det M_E = (E − H)×(E − A); F^T = −F_E·T,
F^N = −F_E·N (docs/model.md: F_soil = −F^T·T − F^N·N); F_H2 = −f·u_DK and, from the bucket's
force balance, F_H1 = −(F_H2 + F_E + W_b + W_p).  *Inverse* (F^T, F^N → pressures): the same
equations solved for (F_l, F_t) (M_cyl is triangular: (a) has no F_l), then
p_head = (F/count + p_rod·A_rod)/A_head with p_rod given (default ``model.back_pressure``).
*Payload* (F_E = 0): g_p·m_p = −(g0 + M_cyl·F_cyl), least squares over the two equations.

The soil force is a resultant *at the cutting edge*: a soil force of the same value acting elsewhere
on the bucket has a different moment about H, which the cylinders cannot tell from a different force.
Near the reference pose E, H and A are nearly collinear (sin∠HEA ≈ 0.14): the component of F_E
along that line is weakly observable from the cylinders (:attr:`TipForce.sin_HEA`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..soil.params import G
from .kinematics import Linkage, linkage
from .model import LoaderModel


def _cross(r, f):
    return r[0] * f[1] - r[1] * f[0]


@dataclass(frozen=True)
class Balance:
    """The two moment equations at one pose (N·m), linear in the cylinder forces, the tip force and the payload:

    eq. (a), bucket about H:   a_tilt·F_t                 + aE·F_E + a0 + m_p·ap = 0
    eq. (b), assembly about A: b_lift·F_l + b_tilt·F_t    + bE·F_E + b0 + m_p·bp = 0

    with aE = (−(E−H)_z, (E−H)_x), bE = (−(E−A)_z, (E−A)_x).  The tilt-link tension is
    f = link_tilt·F_t + link0 (N); ``u_dk`` is the unit vector D → K.
    """

    a_tilt: object
    aE: tuple
    a0: object
    ap: object
    b_lift: object
    b_tilt: object
    bE: tuple
    b0: object
    bp: object
    link_tilt: object
    link0: object
    u_dk: tuple
    linkage: Linkage


def balance(model: LoaderModel, theta1, theta2, lk: Linkage | None = None) -> Balance:
    """Coefficients of the moment balances at (θ1, θ2) (rad); an unreachable pose raises ValueError."""
    if lk is None:
        lk = linkage(model, theta1, theta2)
    A, P, C, D, H, K, E = lk.A, lk.P, lk.C, lk.D, lk.H, lk.K, lk.E
    tf, lb, lf = lk.tilt_frame_pin, lk.lift_boom_pin, lk.lift_frame_pin
    ut = ((C[0] - tf[0]) / lk.tilt_length, (C[1] - tf[1]) / lk.tilt_length)
    ul = ((lb[0] - lf[0]) / lk.lift_length, (lb[1] - lf[1]) / lk.lift_length)
    L_dk = model.link_length
    udk = ((K[0] - D[0]) / L_dk, (K[1] - D[1]) / L_dk)
    # (c) crank about P: f = link_tilt·F_t + link0
    cD = _cross((D[0] - P[0], D[1] - P[1]), udk)
    cC = _cross((C[0] - P[0], C[1] - P[1]), ut)
    wc = model.crank_mass * G
    link_tilt = -cC / cD
    link0 = wc * (lk.crank_com[0] - P[0]) / cD
    # (a) bucket about H
    kK = _cross((K[0] - H[0], K[1] - H[1]), udk)
    wb = model.bucket_mass * G
    a_tilt = -kK * link_tilt
    a0 = -kK * link0 - wb * (lk.bucket_com[0] - H[0])
    ap = -G * (lk.payload_com[0] - H[0])
    aE = (-(E[1] - H[1]), E[0] - H[0])
    # (b) boom + crank + bucket about A
    b_lift = _cross((lb[0] - A[0], lb[1] - A[1]), ul)
    b_tilt = _cross((C[0] - A[0], C[1] - A[1]), ut)
    b0 = -G * (model.boom_mass * (lk.boom_com[0] - A[0]) + model.crank_mass * (lk.crank_com[0] - A[0])
               + model.bucket_mass * (lk.bucket_com[0] - A[0]))
    bp = -G * (lk.payload_com[0] - A[0])
    bE = (-(E[1] - A[1]), E[0] - A[0])
    return Balance(a_tilt=a_tilt, aE=aE, a0=a0, ap=ap, b_lift=b_lift, b_tilt=b_tilt, bE=bE, b0=b0, bp=bp,
                   link_tilt=link_tilt, link0=link0, u_dk=udk, linkage=lk)


@dataclass(frozen=True)
class TipForce:
    """Result of the forward statics (N; vectors as (x, z) in the machine/pile axes)."""

    F_T: object  # tangential soil force, positive resisting (docs/model.md)
    F_N: object  # normal soil force, positive pressing the floor down
    F_E: tuple  # soil force on the bucket at the tip E
    F_H1: tuple  # force on the bucket from the boom at the hinge pin H
    F_H2: tuple  # force on the bucket from the tilt link at K
    link_tension: object  # tilt-link force f, > 0 tension
    F_lift: object  # cylinder forces used (N, > 0 pushing)
    F_tilt: object
    sin_HEA: object  # (E−H)×(E−A)/(|E−H||E−A|): conditioning of the tip-force solve (0 = singular)


def _check_payload(payload) -> None:
    if (payload < 0 or not math.isfinite(payload)) if not isinstance(payload, np.ndarray) else \
            not np.all(np.isfinite(payload) & (payload >= 0)):
        raise ValueError(f"payload mass must be finite and >= 0 kg, got {payload!r}")


def cylinder_forces(model: LoaderModel, p_lift_head, p_lift_rod, p_tilt_head, p_tilt_rod):
    """(F_lift, F_tilt) in N (> 0 pushing) from the four pressures in Pa."""
    return model.lift.force(p_lift_head, p_lift_rod), model.tilt.force(p_tilt_head, p_tilt_rod)


def _resolve(bal: Balance, F_lift, F_tilt, fex, fez, payload, model: LoaderModel) -> TipForce:
    lk = bal.linkage
    Phi = lk.Phi
    c, s = (np.cos(Phi), np.sin(Phi)) if isinstance(Phi, np.ndarray) else (math.cos(Phi), math.sin(Phi))
    F_T = -(fex * c + fez * s)  # −F_E·T
    F_N = -(-fex * s + fez * c)  # −F_E·N
    f = bal.link_tilt * F_tilt + bal.link0
    h2 = (-f * bal.u_dk[0], -f * bal.u_dk[1])
    w = (model.bucket_mass + payload) * G
    h1 = (-(h2[0] + fex), -(h2[1] + fez) + w)
    E, H, A = lk.E, lk.H, lk.A
    eh = (E[0] - H[0], E[1] - H[1])
    ea = (E[0] - A[0], E[1] - A[1])
    sin_hea = _cross(eh, ea) / ((eh[0] ** 2 + eh[1] ** 2) * (ea[0] ** 2 + ea[1] ** 2)) ** 0.5
    return TipForce(F_T=F_T, F_N=F_N, F_E=(fex, fez), F_H1=h1, F_H2=h2, link_tension=f, F_lift=F_lift,
                    F_tilt=F_tilt, sin_HEA=sin_hea)


def tip_force(model: LoaderModel, theta1, theta2, F_lift, F_tilt, payload=0.0, check: bool = True) -> TipForce:
    """Forward statics: cylinder forces (N, > 0 pushing) and payload (kg) at (θ1, θ2) → tip force, hinge forces.

    ``check=False`` accepts a pose slightly past the cylinder strokes (a filtered estimate can
    overshoot a stop); a pose where the linkage does not close still raises ``ValueError``.
    """
    return tip_force_at(model, balance(model, theta1, theta2, linkage(model, theta1, theta2, check=check)), F_lift,
                        F_tilt, payload)


def tip_force_at(model: LoaderModel, bal: Balance, F_lift, F_tilt, payload=0.0) -> TipForce:
    """:func:`tip_force` at the pose of the moment balances ``bal`` (:func:`balance`), for a caller that uses them
    twice in one cycle."""
    _check_payload(payload)
    ra = bal.a_tilt * F_tilt + bal.a0 + payload * bal.ap
    rb = bal.b_lift * F_lift + bal.b_tilt * F_tilt + bal.b0 + payload * bal.bp
    (a1, a2), (b1, b2) = bal.aE, bal.bE
    det = a1 * b2 - a2 * b1  # = (E−H)×(E−A)
    if (det == 0) if not isinstance(det, np.ndarray) else np.any(det == 0):
        raise ValueError("singular tip-force solve: E, H and A are collinear")
    fex = (-ra * b2 + rb * a2) / det
    fez = (-rb * a1 + ra * b1) / det
    return _resolve(bal, F_lift, F_tilt, fex, fez, payload, model)


def tip_force_from_pressures(model: LoaderModel, theta1, theta2, p_lift_head, p_lift_rod, p_tilt_head, p_tilt_rod,
                             payload=0.0, check: bool = True) -> TipForce:
    """Forward statics from the four cylinder pressures (Pa): the 10 ms estimation path."""
    F_lift, F_tilt = cylinder_forces(model, p_lift_head, p_lift_rod, p_tilt_head, p_tilt_rod)
    return tip_force(model, theta1, theta2, F_lift, F_tilt, payload, check)


def soil_force_vector(Phi, F_T, F_N):
    """F_soil = −F^T·T − F^N·N as (F_x, F_z) in N (docs/model.md)."""
    c, s = (np.cos(Phi), np.sin(Phi)) if isinstance(Phi, np.ndarray) else (math.cos(Phi), math.sin(Phi))
    return -F_T * c + F_N * s, -F_T * s - F_N * c


def cylinder_forces_for_tip_force(model: LoaderModel, theta1, theta2, F_T, F_N, payload=0.0, moment=0.0):
    """Inverse statics: (F_lift, F_tilt) in N that hold the soil force (F^T, F^N) at the tip, the soil's moment on the
    bucket about the tip ``moment`` (N·m, counter-clockwise positive; the DEM plant's, docs/dem.md) and the payload
    (kg) at (θ1, θ2).  A pure moment adds to both balances (bucket about H, boom and bucket about A) as it is."""
    _check_payload(payload)
    bal = balance(model, theta1, theta2)
    return cylinder_forces_at(bal, *soil_force_vector(bal.linkage.Phi, F_T, F_N), payload, moment)


def cylinder_forces_at(bal: Balance, fex, fez, payload=0.0, moment=0.0):
    """Inverse statics at the pose of the moment balances ``bal``: (F_lift, F_tilt) in N that hold the soil force
    (``fex``, ``fez``) in N at the tip (machine axes; 0, 0 for a bucket in free air), the soil's ``moment`` about the
    tip (N·m) and the payload (kg).  Eq. (a) gives F_t, then eq. (b) F_l."""
    (a1, a2), (b1, b2) = bal.aE, bal.bE
    if np.any(bal.a_tilt == 0) or np.any(bal.b_lift == 0):
        raise ValueError("singular cylinder-force solve: a cylinder has no moment arm at this pose")
    F_tilt = -(a1 * fex + a2 * fez + moment + bal.a0 + payload * bal.ap) / bal.a_tilt
    F_lift = -(bal.b_tilt * F_tilt + b1 * fex + b2 * fez + moment + bal.b0 + payload * bal.bp) / bal.b_lift
    return F_lift, F_tilt


def pressures_for_tip_force(model: LoaderModel, theta1, theta2, F_T, F_N, payload=0.0, lift_rod_pressure=None,
                            tilt_rod_pressure=None, moment=0.0):
    """Inverse statics to pressures (Pa): (p_lift_head, p_lift_rod, p_tilt_head, p_tilt_rod).

    The rod-side pressures are given (default ``model.back_pressure``); the head-side pressures follow
    from the cylinder forces (:func:`cylinder_forces_for_tip_force`, with ``moment``).  A negative head pressure means the force needs rod-side pressure: pass a
    larger rod pressure (the model does not choose the chamber).
    """
    F_lift, F_tilt = cylinder_forces_for_tip_force(model, theta1, theta2, F_T, F_N, payload, moment)
    p_lr = model.back_pressure if lift_rod_pressure is None else lift_rod_pressure
    p_tr = model.back_pressure if tilt_rod_pressure is None else tilt_rod_pressure
    return model.lift.head_pressure(F_lift, p_lr), p_lr, model.tilt.head_pressure(F_tilt, p_tr), p_tr


@dataclass(frozen=True)
class PayloadEstimate:
    mass: float  # kg, least-squares payload (may come out negative with noisy forces; not clipped)
    residual: tuple  # N·m, the two balance residuals at that mass (eq. a about H, eq. b about A)
    mass_a: float  # kg, the payload from eq. (a) alone
    mass_b: float  # kg, the payload from eq. (b) alone


def estimate_payload(model: LoaderModel, theta1, theta2, F_lift, F_tilt, check: bool = True) -> PayloadEstimate:
    """Payload (kg) that balances the measured cylinder forces (N) with the tip out of the soil (F_E = 0).

    Least squares over the two moment equations: m_p = −(ap·r_a + bp·r_b)/(ap² + bp²), r the
    residuals at m_p = 0.  Large residuals mean a tip force or a model error.  ``check`` as in
    :func:`tip_force`.
    """
    return payload_at(balance(model, theta1, theta2, linkage(model, theta1, theta2, check=check)), F_lift, F_tilt)


def payload_at(bal: Balance, F_lift, F_tilt) -> PayloadEstimate:
    """:func:`estimate_payload` at the pose of the moment balances ``bal`` (:func:`balance`)."""
    ra = bal.a_tilt * F_tilt + bal.a0
    rb = bal.b_lift * F_lift + bal.b_tilt * F_tilt + bal.b0
    mass = -(bal.ap * ra + bal.bp * rb) / (bal.ap**2 + bal.bp**2)
    return PayloadEstimate(mass=mass, residual=(ra + mass * bal.ap, rb + mass * bal.bp), mass_a=-ra / bal.ap,
                           mass_b=-rb / bal.bp)


def estimate_payload_from_pressures(model: LoaderModel, theta1, theta2, p_lift_head, p_lift_rod, p_tilt_head,
                                    p_tilt_rod) -> PayloadEstimate:
    """:func:`estimate_payload` from the four cylinder pressures (Pa)."""
    return estimate_payload(model, theta1, theta2, *cylinder_forces(model, p_lift_head, p_lift_rod, p_tilt_head, p_tilt_rod))


def tip_force_from_hinge_forces(model: LoaderModel, theta1, theta2, F_H1, F_H2, payload=0.0):
    """(F^T, F^N) in N from measured pin forces on the bucket (the paper's F_H1 at H, F_H2 at K; (x, z) N).

    The bucket's force balance: F_E = −(F_H1 + F_H2 + W_b + W_p), resolved in the T–N frame.  This is
    the estimate when load pins (or a simulator) give the hinge forces instead of cylinder pressures.
    """
    _check_payload(payload)
    Phi = theta1 + theta2 + model.floor_angle
    w = (model.bucket_mass + payload) * G
    fex, fez = -(F_H1[0] + F_H2[0]), -(F_H1[1] + F_H2[1]) + w
    c, s = (np.cos(Phi), np.sin(Phi)) if isinstance(Phi, np.ndarray) else (math.cos(Phi), math.sin(Phi))
    return -(fex * c + fez * s), -(-fex * s + fez * c)


def potential_energy(model: LoaderModel, theta1, theta2, payload=0.0) -> float:
    """Gravitational potential g·Σ m_i·z_i (J, machine-frame heights) of boom, crank, bucket and payload."""
    lk = linkage(model, theta1, theta2)
    return G * (model.boom_mass * lk.boom_com[1] + model.crank_mass * lk.crank_com[1]
                + model.bucket_mass * lk.bucket_com[1] + payload * lk.payload_com[1])
