"""Kinematics of the Z-bar loader: joints (s, θ1, θ2) ↔ tip pose (x_b, z_b, Φ), rates, Z-bar closure.

Joints (docs/machine.md, "Joints and sensors"):

* s  — travel distance, m: the machine-frame origin is at pile-frame x = s + ``start_x``;
* θ1 — BoomAngle, rad: angle of A→H above the horizontal (boom up positive);
* θ2 — BucketAngle, rad: angle from the boom axis A→H to the bucket axis H→E (curl positive),
  so the bucket frame's absolute angle is ψ = θ1 + θ2 and the tip tilt Φ = ψ + φ_f, φ_f being the
  floor's angle in the bucket frame (``model.tilt_offset``).

Forward kinematics, with R(a) the rotation by a, L = |A→H| and e = H→E in the bucket frame::

    H = (s + x0 + A_x + L·cos θ1,  A_z + L·sin θ1)       (pile frame; x0 = start_x)
    B = (x_b, z_b) = H + R(ψ)·e,   Φ = θ1 + θ2 + φ_f

Inverse (closed form): ψ = Φ − φ_f, H = B − R(ψ)·e, θ1 = asin((H_z − A_z)/L) on the branch with
H ahead of A (|θ1| < π/2; the other root, π − θ1, points the boom backwards),
s = H_x − A_x − L·cos θ1 − x0, θ2 = ψ − θ1 wrapped to (−π, π].  A pose is *reachable* when the
Z-bar closes and both cylinders and the bucket stops are within their limits
(:func:`check_reachable`); otherwise :class:`ValueError` names the limit.

Jacobian d(x_b, z_b, Φ)/d(s, θ1, θ2), with (r_x, r_z) = R(ψ)·e::

    [ 1   −L sin θ1 − r_z   −r_z ]
    [ 0    L cos θ1 + r_x    r_x ]
    [ 0    1                 1   ]

Its determinant is L·cos θ1 (non-zero on the forward branch), and :func:`joint_rates` inverts it in
closed form: Ḣ = (ẋ_b + Φ̇·r_z, ż_b − Φ̇·r_x), θ̇1 = Ḣ_z/(L cos θ1), ṡ = Ḣ_x + L sin θ1·θ̇1,
θ̇2 = Φ̇ − θ̇1.

Z-bar closure (in the boom frame).  The bell crank turns about its pivot P on the boom by χ
(relative to the boom, χ = 0 at the config's reference pose); its bottom pin D(χ) = P + R(χ)·d must
lie at the tilt-link length L_DK from the bucket's link pin K = H + R(θ2)·k.  D is the intersection
of the circle |D − P| = |d| with |D − K| = L_DK::

    v = K − P, δ = |v|, a = (|d|² − L_DK² + δ²)/(2δ), h = √(|d|² − a²)
    D = P + a·v/δ + σ·h·v⊥/δ,   v⊥ = (−v_z, v_x),   σ = ``link_branch`` (−1: D clockwise of P→K)

(no closure when |d|² < a², i.e. δ outside [| |d| − L_DK |, |d| + L_DK]), χ is the angle from d to
D − P, and the crank's top pin is C = P + R(χ)·c.  Cylinder lengths are pin to pin: lift
|A + R(θ1)·l_b − L_f|, tilt |A + R(θ1)·C − T_f|.

Numbers (floats, numpy floats) use :mod:`math` (fast, for the 10 ms loop); numpy arrays evaluate
elementwise; CasADi symbols are supported by :func:`forward`, :func:`linkage` (``check=False``) and
:func:`cylinder_lengths` (``check=False``) without any reachability check.
"""

from __future__ import annotations

import math
import types
from typing import NamedTuple

import numpy as np

from .model import LoaderModel

#: Tolerance on cylinder-length and bucket-stop limits (m, rad): poses this far outside still count as reachable.
LIMIT_TOL = 1e-12

_MATH = types.SimpleNamespace(kind="math", sin=math.sin, cos=math.cos, sqrt=math.sqrt, atan2=math.atan2, asin=math.asin)
_NUMPY = types.SimpleNamespace(kind="numpy", sin=np.sin, cos=np.cos, sqrt=np.sqrt, atan2=np.arctan2, asin=np.arcsin)
_CASADI = None


def _ns(*values) -> types.SimpleNamespace:
    """math for numbers, numpy if any value is an array, CasADi if any is a CasADi object."""
    global _CASADI
    kind = _MATH
    for v in values:
        if isinstance(v, np.ndarray):
            kind = _NUMPY
        elif type(v).__module__.startswith("casadi"):
            if _CASADI is None:
                import casadi as ca

                _CASADI = types.SimpleNamespace(kind="casadi", sin=ca.sin, cos=ca.cos, sqrt=ca.sqrt, atan2=ca.atan2,
                                                asin=ca.asin)
            return _CASADI
    return kind


class Linkage(NamedTuple):
    """All pins and centres of mass in the machine frame (m), plus angles (rad) and cylinder lengths (m)."""

    theta1: object
    theta2: object
    psi: object  # bucket-frame absolute angle θ1 + θ2
    Phi: object  # tip tilt ψ + φ_f
    chi: object  # bell-crank angle relative to the boom
    A: tuple  # boom pivot
    lift_frame_pin: tuple
    lift_boom_pin: tuple
    tilt_frame_pin: tuple
    P: tuple  # bell-crank pivot
    C: tuple  # crank top pin (tilt cylinder)
    D: tuple  # crank bottom pin (tilt link)
    H: tuple  # bucket hinge
    K: tuple  # bucket tilt-link pin
    E: tuple  # cutting edge (tip)
    boom_com: tuple
    crank_com: tuple
    bucket_com: tuple
    payload_com: tuple  # soil centre of mass: r from E at the angle Θ + π/2 from T
    lift_length: object
    tilt_length: object
    closure: object  # |d|² − a² of the circle intersection (> 0: the Z-bar closes)


def _linkage(model: LoaderModel, theta1, theta2, m) -> Linkage:
    c1, s1 = m.cos(theta1), m.sin(theta1)
    psi = theta1 + theta2
    cp, sp = m.cos(psi), m.sin(psi)
    c2, s2 = m.cos(theta2), m.sin(theta2)
    L = model.boom_length
    ax, az = model.boom_pivot

    # --- Z-bar closure in the boom frame
    kx, kz = model.link_pin
    kbx, kbz = L + c2 * kx - s2 * kz, s2 * kx + c2 * kz  # K in the boom frame
    px, pz = model.crank_pivot
    dx, dz = model.crank_d
    vx, vz = kbx - px, kbz - pz
    r1sq = dx * dx + dz * dz
    dist = m.sqrt(vx * vx + vz * vz)
    a = (r1sq - model.link_length**2 + dist * dist) / (2.0 * dist)
    closure = r1sq - a * a
    if m is _NUMPY:
        h = np.sqrt(np.where(closure > 0, closure, np.nan))
    elif m is _MATH:
        h = math.sqrt(closure) if closure > 0 else math.nan
    else:
        h = m.sqrt(closure)
    sigma = model.link_branch
    ox = (a * vx - sigma * h * vz) / dist  # D − P in the boom frame
    oz = (a * vz + sigma * h * vx) / dist
    r1 = math.sqrt(r1sq)
    ucx, ucz = dx / r1, dz / r1
    cchi = (ucx * ox + ucz * oz) / r1  # rotation from d to D − P
    schi = (ucx * oz - ucz * ox) / r1
    chi = m.atan2(schi, cchi)

    def crank(p):  # crank-frame point → boom frame
        return px + cchi * p[0] - schi * p[1], pz + schi * p[0] + cchi * p[1]

    def boom(p):  # boom-frame point → machine frame
        return ax + c1 * p[0] - s1 * p[1], az + s1 * p[0] + c1 * p[1]

    hx, hz = ax + L * c1, az + L * s1

    def bucket(p):  # bucket-frame point (relative to H) → machine frame
        return hx + cp * p[0] - sp * p[1], hz + sp * p[0] + cp * p[1]

    P = boom(model.crank_pivot)
    C = boom(crank(model.crank_c))
    D = boom((px + ox, pz + oz))
    K = bucket(model.link_pin)
    E = bucket(model.tip)
    Phi = psi + model.floor_angle
    r = model.soil_com_distance
    ang = Phi + model.soil_com_angle  # payload at r from E at Θ + π/2 from T: r·(−sin(Φ+Θ), cos(Φ+Θ))
    payload = (E[0] - r * m.sin(ang), E[1] + r * m.cos(ang))
    Lb = boom(model.lift_boom_pin)
    lfx, lfz = model.lift_frame_pin
    tfx, tfz = model.tilt_frame_pin
    lift_length = m.sqrt((Lb[0] - lfx) ** 2 + (Lb[1] - lfz) ** 2)
    tilt_length = m.sqrt((C[0] - tfx) ** 2 + (C[1] - tfz) ** 2)
    return Linkage(
        theta1=theta1, theta2=theta2, psi=psi, Phi=Phi, chi=chi,
        A=(ax, az), lift_frame_pin=(lfx, lfz), lift_boom_pin=Lb, tilt_frame_pin=(tfx, tfz),
        P=P, C=C, D=D, H=(hx, hz), K=K, E=E,
        boom_com=boom(model.boom_com), crank_com=boom(crank(model.crank_com)), bucket_com=bucket(model.bucket_com),
        payload_com=payload, lift_length=lift_length, tilt_length=tilt_length, closure=closure,
    )


def _first(mask) -> str:
    idx = np.flatnonzero(np.asarray(mask))
    return "" if np.ndim(mask) == 0 else f" (first at index {int(idx[0])}, {idx.size} of {np.size(mask)})"


def _at(value, mask):
    if np.ndim(mask) == 0:
        return float(value)
    return float(np.broadcast_to(value, np.shape(mask))[np.asarray(mask)][0])


def _within(model: LoaderModel, lk: Linkage) -> bool:
    """Scalar fast path: True if the evaluated linkage is within every limit."""
    lo, hi = model.bucket_stops
    t2 = lk.theta2
    lift, tilt = model.lift, model.tilt
    return (math.isfinite(lk.theta1) and lo - LIMIT_TOL <= t2 <= hi + LIMIT_TOL and lk.closure > 0
            and lift.length_min - LIMIT_TOL <= lk.lift_length <= lift.length_max + LIMIT_TOL
            and tilt.length_min - LIMIT_TOL <= lk.tilt_length <= tilt.length_max + LIMIT_TOL)


def _check(model: LoaderModel, lk: Linkage) -> None:
    """Raise ValueError naming the first violated limit of an evaluated linkage."""
    t1, t2 = lk.theta1, lk.theta2
    if not isinstance(t1, np.ndarray) and not isinstance(t2, np.ndarray) and _within(model, lk):
        return
    finite = np.isfinite(t1) & np.isfinite(t2)
    if not np.all(finite):
        raise ValueError(f"joint angles must be finite{_first(~finite)}")
    lo, hi = model.bucket_stops
    bad = (np.asarray(t2) < lo - LIMIT_TOL) | (np.asarray(t2) > hi + LIMIT_TOL)
    if np.any(bad):
        raise ValueError(f"unreachable: bucket angle {_at(t2, bad):.6g} rad outside the bucket stops [{lo}, {hi}] rad{_first(bad)}")
    bad = ~(np.asarray(lk.closure) > 0)
    if np.any(bad):
        raise ValueError(f"unreachable: the Z-bar does not close at boom angle {_at(t1, bad):.6g} rad, bucket angle "
                         f"{_at(t2, bad):.6g} rad (tilt link {model.link_length} m cannot join the bell crank to the bucket){_first(bad)}")
    for name, cyl, length in (("lift", model.lift, lk.lift_length), ("tilt", model.tilt, lk.tilt_length)):
        bad = (np.asarray(length) < cyl.length_min - LIMIT_TOL) | (np.asarray(length) > cyl.length_max + LIMIT_TOL)
        if np.any(bad):
            raise ValueError(f"unreachable: {name}-cylinder length {_at(length, bad):.6g} m outside [{cyl.length_min}, "
                             f"{cyl.length_max}] m at boom angle {_at(t1, bad):.6g} rad, bucket angle {_at(t2, bad):.6g} rad{_first(bad)}")


def linkage(model: LoaderModel, theta1, theta2, check: bool = True) -> Linkage:
    """Every pin, centre of mass and cylinder length at the joint angles (θ1, θ2) in rad (machine frame).

    With ``check`` (numeric input only) an unreachable pose raises :class:`ValueError`.
    """
    m = _ns(theta1, theta2)
    lk = _linkage(model, theta1, theta2, m)
    if check and m is not _CASADI:
        _check(model, lk)
    return lk


def check_reachable(model: LoaderModel, theta1, theta2) -> None:
    """Raise :class:`ValueError` unless (θ1, θ2) is within the bucket stops, the Z-bar closes and both cylinders are within their strokes."""
    linkage(model, theta1, theta2, check=True)


def is_reachable(model: LoaderModel, theta1, theta2):
    """Elementwise reachability of (θ1, θ2): bool for numbers, a bool array for arrays."""
    m = _ns(theta1, theta2)
    with np.errstate(invalid="ignore"):
        lk = _linkage(model, theta1, theta2, m)
        lo, hi = model.bucket_stops
        ok = np.isfinite(theta1) & np.isfinite(theta2) & (np.asarray(lk.closure) > 0)
        ok &= (np.asarray(theta2) >= lo - LIMIT_TOL) & (np.asarray(theta2) <= hi + LIMIT_TOL)
        for cyl, length in ((model.lift, lk.lift_length), (model.tilt, lk.tilt_length)):
            ok &= (np.asarray(length) >= cyl.length_min - LIMIT_TOL) & (np.asarray(length) <= cyl.length_max + LIMIT_TOL)
    return bool(ok) if np.ndim(ok) == 0 else ok


def bell_crank_angle(model: LoaderModel, theta1, theta2, check: bool = True):
    """χ, the bell crank's angle relative to the boom in rad (0 at the config's reference pose)."""
    return linkage(model, theta1, theta2, check).chi


def cylinder_lengths(model: LoaderModel, theta1, theta2, check: bool = True):
    """(lift, tilt) cylinder pin-to-pin lengths in m; with ``check`` an unreachable pose raises ValueError."""
    lk = linkage(model, theta1, theta2, check)
    return lk.lift_length, lk.tilt_length


def forward(model: LoaderModel, s, theta1, theta2):
    """Tip pose (x_b, z_b, Φ) in the pile frame (m, m, rad) from travel distance s (m), boom and bucket angles (rad).

    Pure geometry: no reachability check (use :func:`check_reachable`).
    """
    m = _ns(s, theta1, theta2)
    psi = theta1 + theta2
    cp, sp = m.cos(psi), m.sin(psi)
    ex, ez = model.tip
    L = model.boom_length
    ax, az = model.boom_pivot
    x_b = s + model.start_x + ax + L * m.cos(theta1) + cp * ex - sp * ez
    z_b = az + L * m.sin(theta1) + sp * ex + cp * ez
    return x_b, z_b, psi + model.floor_angle


def _joints(model: LoaderModel, x_b, z_b, Phi, m):
    """(s, sin θ1, θ1 or None, θ2 or None) of the inverse (module docstring) in namespace ``m``; θ1 and θ2 only where
    |sin θ1| ≤ 1 (for arrays θ1 is taken at the clipped sine, and the caller masks the rest)."""
    psi = Phi - model.floor_angle
    cp, sp = m.cos(psi), m.sin(psi)
    ex, ez = model.tip
    hx = x_b - (cp * ex - sp * ez)
    hz = z_b - (sp * ex + cp * ez)
    ax, az = model.boom_pivot
    L = model.boom_length
    sin1 = (hz - az) / L
    if m is _MATH and abs(sin1) > 1.0:
        return None, sin1, None, None
    theta1 = m.asin(np.clip(sin1, -1.0, 1.0) if m is _NUMPY else sin1)
    s = hx - ax - L * m.cos(theta1) - model.start_x
    t2 = psi - theta1
    if m is _NUMPY:
        theta2 = t2 - 2.0 * math.pi * np.floor((t2 + math.pi) / (2.0 * math.pi))
        theta2 = np.where(theta2 <= -math.pi, theta2 + 2.0 * math.pi, theta2)
    else:
        theta2 = t2 - 2.0 * math.pi * math.floor((t2 + math.pi) / (2.0 * math.pi))
        if theta2 <= -math.pi:
            theta2 += 2.0 * math.pi
    return s, sin1, theta1, theta2


def inverse(model: LoaderModel, x_b, z_b, Phi, check: bool = True):
    """Joints (s, θ1, θ2) in (m, rad, rad) that put the tip at (x_b, z_b) with tilt Φ (pile frame).

    Raises :class:`ValueError` if the hinge height is out of the boom's reach or (with ``check``)
    the pose is not reachable (bucket stops, Z-bar closure, cylinder strokes).
    """
    m = _NUMPY if any(isinstance(v, np.ndarray) for v in (x_b, z_b, Phi)) else _MATH
    if not (math.isfinite(x_b) and math.isfinite(z_b) and math.isfinite(Phi) if m is _MATH
            else np.all(np.isfinite(x_b) & np.isfinite(z_b) & np.isfinite(Phi))):
        raise ValueError("tip pose must be finite")
    s, sin1, theta1, theta2 = _joints(model, x_b, z_b, Phi, m)
    bad = abs(sin1) > 1.0
    if bad if m is _MATH else np.any(bad):
        hz = model.boom_pivot[1] + model.boom_length * sin1
        raise ValueError(f"unreachable: hinge height {_at(hz, bad):.6g} m is more than the boom length "
                         f"{model.boom_length} m from the boom pivot height {model.boom_pivot[1]} m{_first(bad)}")
    if check:
        check_reachable(model, theta1, theta2)
    return s, theta1, theta2


def tip_reachable(model: LoaderModel, x_b, z_b, Phi) -> np.ndarray:
    """Elementwise (arrays of any shape, broadcast): the tip pose is finite and reachable, i.e. :func:`inverse`
    would return for it without raising."""
    x_b, z_b, Phi = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (x_b, z_b, Phi)))
    with np.errstate(invalid="ignore"):
        _, sin1, theta1, theta2 = _joints(model, x_b, z_b, Phi, _NUMPY)
        ok = np.isfinite(sin1) & (np.abs(sin1) <= 1.0)
    return ok & np.asarray(is_reachable(model, theta1, theta2), dtype=bool)


def _tip_arm(m, model: LoaderModel, theta1, theta2):
    """(r_x, r_z): the hinge-to-tip vector H→E in the machine frame, m."""
    psi = theta1 + theta2
    cp, sp = m.cos(psi), m.sin(psi)
    ex, ez = model.tip
    return cp * ex - sp * ez, sp * ex + cp * ez


def jacobian(model: LoaderModel, s, theta1, theta2) -> np.ndarray:
    """d(x_b, z_b, Φ)/d(s, θ1, θ2) as a 3×3 array (rows x_b, z_b, Φ; for array inputs shape (3, 3, ...))."""
    m = _ns(s, theta1, theta2)
    rx, rz = _tip_arm(m, model, theta1, theta2)
    L = model.boom_length
    one, zero = np.ones_like(np.asarray(rx, dtype=float)), np.zeros_like(np.asarray(rx, dtype=float))
    return np.array([
        [one, -L * m.sin(theta1) - rz, -rz + zero],
        [zero, L * m.cos(theta1) + rx, rx + zero],
        [zero, one, one],
    ], dtype=float)


def tip_rates(model: LoaderModel, theta1, theta2, s_dot, theta1_dot, theta2_dot):
    """(ẋ_b, ż_b, Φ̇) in (m/s, m/s, rad/s) from travel speed and boom/bucket rates: the Jacobian times the joint rates."""
    m = _ns(theta1, theta2)
    rx, rz = _tip_arm(m, model, theta1, theta2)
    L = model.boom_length
    x_dot = s_dot + (-L * m.sin(theta1) - rz) * theta1_dot - rz * theta2_dot
    z_dot = (L * m.cos(theta1) + rx) * theta1_dot + rx * theta2_dot
    return x_dot, z_dot, theta1_dot + theta2_dot


def joint_rates(model: LoaderModel, theta1, theta2, x_dot, z_dot, Phi_dot):
    """(TravelSpeed ṡ m/s, BoomRate θ̇1 rad/s, BucketRate θ̇2 rad/s) that give the tip rates (ẋ_b, ż_b, Φ̇).

    Closed-form inverse of :func:`jacobian` (determinant L·cos θ1); raises ValueError at cos θ1 = 0.
    """
    m = _ns(theta1, theta2)
    rx, rz = _tip_arm(m, model, theta1, theta2)
    L = model.boom_length
    c1 = m.cos(theta1)
    if np.any(np.abs(c1) < 1e-9):
        raise ValueError("singular Jacobian: boom vertical (cos θ1 = 0)")
    hx_dot = x_dot + Phi_dot * rz
    hz_dot = z_dot - Phi_dot * rx
    theta1_dot = hz_dot / (L * c1)
    s_dot = hx_dot + L * m.sin(theta1) * theta1_dot
    return s_dot, theta1_dot, Phi_dot - theta1_dot


def bucket_tip_velocity(v_b, omega_b, Phi, r, Theta):
    """Tip velocity (ẋ_b, ż_b, Φ̇) of the planner's bucket motion (paper eqs. 15–16, docs/model.md T–N frame).

    v = (v_b + r·ω_b·cosΘ)·T + (r·ω_b·sinΘ)·N with T = (cosΦ, sinΦ), N = (−sinΦ, cosΦ); Φ̇ = ω_b.
    """
    m = _ns(v_b, omega_b, Phi)
    along = v_b + r * omega_b * m.cos(Theta)
    across = r * omega_b * m.sin(Theta)
    return along * m.cos(Phi) - across * m.sin(Phi), along * m.sin(Phi) + across * m.cos(Phi), omega_b


def joint_rates_from_bucket_rates(model: LoaderModel, theta1, theta2, v_b, omega_b):
    """(ṡ, θ̇1, θ̇2) for the planner's commands (v_b m/s, ω_b rad/s), with the model's r and Θ."""
    Phi = theta1 + theta2 + model.floor_angle
    x_dot, z_dot, Phi_dot = bucket_tip_velocity(v_b, omega_b, Phi, model.soil_com_distance, model.soil_com_angle)
    return joint_rates(model, theta1, theta2, x_dot, z_dot, Phi_dot)


def boom_angle_range(model: LoaderModel) -> tuple[float, float]:
    """BoomAngle interval (rad) allowed by the lift-cylinder stroke (closed form; the stops of θ1)."""
    ax, az = model.boom_pivot
    fx, fz = model.lift_frame_pin
    bx, bz = model.lift_boom_pin
    # ℓ² = |a|² + |b|² + 2(p cosθ − q sinθ), a = A − L_f, b = l_b, p = a·b, q = a×b
    a_x, a_z = ax - fx, az - fz
    k0 = a_x**2 + a_z**2 + bx**2 + bz**2
    p, q = a_x * bx + a_z * bz, a_x * bz - a_z * bx
    rho, phi = math.hypot(p, q), math.atan2(q, p)
    out = []
    for length in (model.lift.length_min, model.lift.length_max):
        c = (length**2 - k0) / (2.0 * rho)
        if abs(c) > 1.0:
            raise ValueError(f"lift-cylinder length {length} m is not attainable by this boom geometry")
        # root with d(ℓ²)/dθ = −2ρ sin(θ + φ) > 0 (cylinder extends as the boom rises)
        theta = -phi - math.acos(c)
        theta = (theta + math.pi) % (2.0 * math.pi) - math.pi
        out.append(theta)
    lo, hi = out
    if not (-math.pi / 2 < lo < hi < math.pi / 2):
        raise ValueError(f"lift-cylinder stroke gives boom angles {lo:.4f}..{hi:.4f} rad, not an interval within (-pi/2, pi/2)")
    return lo, hi


def bucket_angle_range(model: LoaderModel, theta1: float, samples: int = 721, tol: float = 1e-12) -> tuple[float, float]:
    """Reachable BucketAngle interval (rad) at boom angle θ1: scan of the bucket stops refined by bisection.

    Assumes the reachable set at θ1 is one interval (true for the shipped geometry); raises ValueError if empty.
    """
    lo, hi = model.bucket_stops
    grid = np.linspace(lo, hi, samples)
    ok = is_reachable(model, np.full_like(grid, theta1), grid)
    if not np.any(ok):
        raise ValueError(f"no bucket angle is reachable at boom angle {theta1} rad")
    idx = np.flatnonzero(ok)
    i0, i1 = idx[0], idx[-1]

    def edge(inside: float, outside: float) -> float:
        while abs(outside - inside) > tol:
            mid = 0.5 * (inside + outside)
            if is_reachable(model, theta1, mid):
                inside = mid
            else:
                outside = mid
        return inside

    a = grid[i0] if i0 == 0 else edge(grid[i0], grid[i0 - 1])
    b = grid[i1] if i1 == samples - 1 else edge(grid[i1], grid[i1 + 1])
    return float(a), float(b)
