"""Matched comparison paths for a plan (paper, Results: "matched comparison paths with identical
start conditions and enclosed area"): smooth cubic Bézier paths, a two-segment linear path and an
operator-style stepwise path, all evaluated with the plan's own force and power model.

Definitions (SI units; frames and signs of docs/model.md)
------------------------------------------------------------
* A *path* is the bucket-tip trajectory sampled in time: arrays ``t`` (s), ``x_b`` (m), ``z_b`` (m).
* Start S = (x_b, z_b) of ``settings.x0``; exit E = the plan's final (x_b, z_b), on the pile
  surface z = p(x) of the plan's profile (:class:`~wlctl.planning.profile.Profile`: the linear pile
  x·tanα, or the pile map's surface, piecewise linear between the nodes of its grid).
* Enclosed area A = ∫ (p(x) − z)⁺ dx (m²) between the path and the surface, taken along the path
  (a line integral, so a tip moving backwards, ẋ < 0, subtracts area just as it sheds payload,
  ṁ_p ∝ ẋ_b).  :func:`enclosed_area` evaluates it *exactly* for the polyline through the samples
  (segments are split where they cross a profile node and the surface, so (·)⁺ is integrated exactly).
  The designed payload is γ·w·A (kg).  The plan's A is that of :func:`plan_path`, the cubic
  Hermite curve through its samples with its exact tip velocities (dynamics.tip_velocity),
  10 sub-samples per interval: γ·w·A then matches the plan's m_p(t_f) to 4e-5 relative for the
  test plan (the polyline through the 51 samples alone: 5e-4).
* Each comparison path starts at S, ends at E (both exactly, they are the first and last samples),
  runs at constant tip speed along the path over the plan's horizon t_f, and has the plan's A to
  a relative 1e-6 or better (bisection on one shape parameter per family, run to 1e-10; the area
  is that of the sampled polyline that is actually evaluated).  "Identical start conditions":
  the same point, tilt Φ(0) = Φ of x0 and empty bucket m_p(0) = m_p of x0; the speed is the path's
  constant speed (length / t_f), not x0's v_b.

Choices
-------
* **Sampling.** Comparison paths have ``samples`` = 501 samples on [0, t_f] (10 per plan interval
  at N = 50, the plan's grid is every 10th sample), placed at equal arc length (constant speed).
  Paths with corners therefore cut each corner by less than one sample spacing (≈ 1–2 mm); the
  area match is made on the sampled polyline, so it is exact for what is evaluated.
* **States of a path** (:func:`path_states`).  The tip velocity (ẋ, ż) is ``np.gradient`` of the
  samples (second-order, one-sided at the ends).  The kinematics (15)–(16) of
  :func:`wlctl.planning.dynamics.tip_velocity` are linear in (v_b, ω_b) at a given tilt Φ; the map
  is built from that function (its columns at (v_b, ω_b) = (1, 0) and (0, 1)) and inverted, which
  gives ω_b = across / (r sinΘ) and v_b = along − rω_b cosΘ.  Φ then follows from Φ̇ = ω_b(Φ, ẋ, ż),
  Φ(0) of x0, integrated by classical RK4 with at most 5 ms steps, the velocity interpolated
  linearly between samples (≥ 2 RK4 steps per 10 ms sample interval, 20 per 0.1 s plan interval).
  The equation relaxes Φ towards the direction of travel with time constant r·sinΘ/|v|
  (≈ 1–3 s here), so it is stable and the bucket "trails" the path.  m_p integrates
  ṁ_p = γ·w·ẋ_b·d (geometry.swept_mass_rate) with the planner's smoothed depth
  d = dynamics.smooth_depth by the trapezoid rule from m_p of x0.
* **Evaluation.** The plan row ("optimal") is ``energy.energy`` on the plan's own states; every
  comparison row is ``energy.energy`` on :func:`path_states` of the path.  Both use the planner's
  power model (dynamics.power: smoothed depth, β = π/2 − α).  Nothing here re-integrates P.
  Evaluating the plan instead through :func:`path_states` of its densified path
  (:func:`plan_path`, 501 samples) changes its J/kg by 2e-5 relative for the test plan, so the
  different sample counts do not bias the comparison.  A comparison path whose tilt makes the
  planner's force model inapplicable while cutting (rake outside [RHO_MIN, π − RHO_MIN], or a
  binding S-margin) or that goes below the ground z = 0 is not evaluated (``skipped``).
* **Families** (one shape parameter each, bisected on a bracket whose ends enclose less and more
  than A):

  - Bézier (:data:`BEZIER_VARIANTS`): cubic S, P1, P2, E with P1 = S + λ·Δx·(a1, −b1) and
    P2 = E + λ·Δx·(−a2, −b2), Δx = x_E − x_S, the handle scale λ ≥ 0 the shape parameter
    (λ = 0 is the straight chord S→E, A ≈ 0); time-parametrised by arc length (dense
    chord-length table) at constant speed.  ``bezier_drive_curl`` (a = (0.8, 0), b = (0, 0.4))
    enters horizontally like the plan (Φ(0) = 0, v along x), drives in shallow and long and
    curls up to leave vertically: the smooth "shallow-long" shape.  ``bezier_dive``
    (a = (0.3, 0), b = (0.6, 0.8)) dives below the start level at once and sweeps up along a
    shorter, more direct arc: the "deep-short" shape (deep in z; for the test plan its largest
    depth below the surface is the smallest of the families, the depth being spread more evenly).
  - ``linear``: S → D → E, D at the x of the plan's deepest point (clipped to the middle 90 % of
    [x_S, x_E]); shape parameter the depth p(x_D) − z_D of D.
  - ``stepwise``: the operator's "drive straight until resistance rises, then lift and repeat".
    ``steps`` (3) horizontal drives, each followed by a vertical lift.  Shape parameter: the
    *trigger depth* D at which the operator stops driving and lifts (F^T of eqs. 1–4 grows with
    the depth, through dⁿ, d², d, L_t and the growing surcharge, so a trigger depth stands for a
    resistance threshold).  Each lift brings the tip up to the depth e (same for all but the last lift,
    which goes to E), and e follows from the exit: the first drive runs from the start to depth
    D, the others from e to D, and the last one ends exactly at x_E.  D ranges from
    (Δx·tanα + d_S)/steps (e = 0, lifts back to the surface) to Δx·tanα + d_S (one long drive and
    a single lift), d_S the start depth.  A plan whose A is below that range is matched with more
    steps (shorter drives; up to ``MAX_STEPS``); one outside the range of every step count cannot be
    matched (ValueError; :func:`compare` then lists the family under ``skipped``).
    On a profile, the drives end where the depth reaches D and each lift goes to the depth D
    less the rise of the surface over the next drive (on the linear pile: the formulas above).
    Needs a surface that rises from S to E (on flat ground a horizontal drive does not deepen the cut).

Rows (:func:`compare`): ``name``, ``kind`` (plan, bezier, linear, stepwise), ``energy_J``,
``payload_kg``, ``energy_per_kg`` (J/kg), ``area_m2``, ``max_depth_m`` (largest (p − z)⁺ over the
samples), ``breaks`` and ``path`` = {"t", "x_b", "z_b"} (numpy arrays; lists in :func:`compare_json`),
the samples the row was evaluated on (for the plan: :func:`plan_path`), so that
:func:`plot_comparison` can draw them.

The verdict
-----------
:func:`verdict` says whether the plan beats or equals every evaluated comparison path: its J/kg
at most (1 + :data:`EQUAL_RTOL`) times each path's.  The tolerance is the comparison paths'
discretisation: a path's J/kg changes by at most 7e-6 relative from 501 to 2001 samples (the energy
plans of the shipped soils), and EQUAL_RTOL is 10× that.  The plan's own meter needs none: it is
the trapezoid on the plan's N+1 nodes (the energy the plan reports, and what the energy cost
minimises), and it reads 0.02–0.5 % *below* the energy of the plan's 10× RK4-refined trajectory
(the energy cost's plans the most, dirt the most), an error in the plan's favour.  A comparison
path need not satisfy the planner's own constraints; ``breaks`` lists those it does not
(:func:`planner_constraints_broken`: the ``[bounds]`` of configs/planner.toml on its states and on its
inputs u = (v̇_b, ω̇_b) of eq. 14, and the start state x0), so that a path that beats the plan says
whether it could have been planned.  The plan row's ``breaks`` is None: the planner checked the plan
itself (:func:`wlctl.planning.trajectory.violations`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..soil import beta as beta_mod
from ..soil import geometry
from ..soil.forces import RHO_MIN
from . import dynamics
from .energy import energy
from .profile import GRID, Profile
from .settings import INPUT_NAMES, INPUT_UNITS, STATE_NAMES, STATE_UNITS, PlannerSettings
from .trajectory import Scenario
from .variables import NX, PlanState, vector

#: Samples of each comparison path on [0, t_f] (10 per plan interval for N = 50).
SAMPLES = 501
#: Largest RK4 step of the tilt integration in :func:`path_states`, s.
TILT_MAX_STEP = 0.005
#: Required relative area match, and the relative tolerance the bisection is run to.
AREA_RTOL = 1e-6
BISECTION_RTOL = 1e-10
BISECTION_MAX_ITER = 200
#: Dense parameter table of the Bézier arc-length parametrisation.
BEZIER_TABLE = 20001
#: Number of stepwise steps (drive + lift), and the most used for a plan whose area is below the STEPS family's.
STEPS = 3
MAX_STEPS = 6
#: Relative J/kg within which the plan equals a comparison path in the verdict (module docstring, "The verdict").
EQUAL_RTOL = 1e-4

#: Bézier control polygons: P1 = S + λ·(a1·Δx, −b1·Δx), P2 = E + λ·(−a2·Δx, −b2·Δx), Δx = x_E − x_S.
BEZIER_VARIANTS: dict[str, tuple[float, float, float, float]] = {
    "bezier_drive_curl": (0.8, 0.0, 0.0, 0.4),
    "bezier_dive": (0.3, 0.6, 0.0, 0.8),
}


# ---------------------------------------------------------------------------------------------
# states of a geometric path


def _kinematic_map(tilt, bucket):
    """Columns of the linear map (v_b, ω_b) → (ẋ_b, ż_b) at tilt Φ, from dynamics.tip_velocity."""
    zero = 0.0 * tilt

    def column(rate):  # the tip velocity at unit ``rate`` (v_b or ω_b), the other states zero
        state = [zero] * NX
        state[PlanState.TILT], state[rate] = tilt, zero + 1.0
        return dynamics.tip_velocity(state, bucket)

    return column(PlanState.V_B), column(PlanState.OMEGA_B)


def _invert(tilt, x_dot, z_dot, bucket):
    """(v_b, ω_b) that give the tip velocity (ẋ, ż) at tilt Φ (eqs. 15–16 solved for v_b, ω_b)."""
    (vx, vz), (wx, wz) = _kinematic_map(tilt, bucket)
    det = vx * wz - vz * wx  # = r·sinΘ
    return (x_dot * wz - z_dot * wx) / det, (vx * z_dot - vz * x_dot) / det


def path_states(t, x_path, z_path, scenario: Scenario, settings: PlannerSettings) -> np.ndarray:
    """States [K, NX] (columns :class:`~wlctl.planning.variables.PlanState`) of the tip path (t, x_b(t), z_b(t))
    (module docstring)."""
    t, x, z = (np.asarray(a, dtype=float) for a in (t, x_path, z_path))
    if not (t.ndim == 1 and t.shape == x.shape == z.shape and len(t) >= 3):
        raise ValueError("t, x_b, z_b must be 1-D arrays of one length >= 3")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x)) and np.all(np.isfinite(z))):
        raise ValueError("t, x_b, z_b must be finite")
    if np.any(np.diff(t) <= 0):
        raise ValueError("t must increase strictly")
    bucket = settings.bucket
    if abs(math.sin(bucket.Theta)) < 1e-9 or bucket.r <= 0:
        raise ValueError("need r > 0 and sin(Theta) != 0 to recover omega_b from the path")
    x_dot = np.gradient(x, t, edge_order=2)
    z_dot = np.gradient(z, t, edge_order=2)

    def tilt_rate(tilt, xd, zd):
        return _invert(tilt, xd, zd, bucket)[1]

    tilt = np.empty_like(t)
    tilt[0] = float(settings.x0[PlanState.TILT])
    for k in range(len(t) - 1):
        t0, t1 = t[k], t[k + 1]
        steps = max(1, math.ceil((t1 - t0) / TILT_MAX_STEP - 1e-9))
        h = (t1 - t0) / steps
        phi = tilt[k]

        def vel(s):  # velocity linearly interpolated between the samples, s in [0, 1]
            return x_dot[k] + s * (x_dot[k + 1] - x_dot[k]), z_dot[k] + s * (z_dot[k + 1] - z_dot[k])

        for j in range(steps):
            s0, s_half, s1 = j / steps, (j + 0.5) / steps, (j + 1) / steps
            k1 = tilt_rate(phi, *vel(s0))
            k2 = tilt_rate(phi + 0.5 * h * k1, *vel(s_half))
            k3 = tilt_rate(phi + 0.5 * h * k2, *vel(s_half))
            k4 = tilt_rate(phi + h * k3, *vel(s1))
            phi = phi + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        tilt[k + 1] = phi
    v_b, omega = _invert(tilt, x_dot, z_dot, bucket)
    depth = dynamics.smooth_depth(x, z, scenario.profile, bucket.depth_eps)
    rate = geometry.swept_mass_rate(x_dot, depth, scenario.theta.gamma, scenario.w)
    swept = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))])
    m_p = float(settings.x0[PlanState.M_P]) + swept
    return np.column_stack(vector({PlanState.M_P: m_p, PlanState.V_B: v_b, PlanState.OMEGA_B: omega,
                                   PlanState.TILT: tilt, PlanState.X_B: x, PlanState.Z_B: z}))


# ---------------------------------------------------------------------------------------------
# geometry of paths


def _split_at_nodes(x, z):
    """The polyline (x, z) with a vertex added wherever a segment crosses a node of the profile grid (a kink of p)."""
    lo, hi = np.minimum(x[:-1], x[1:]), np.maximum(x[:-1], x[1:])
    first, last = np.searchsorted(GRID, lo, side="right"), np.searchsorted(GRID, hi, side="left")
    xs, zs, start = [], [], 0
    for k in np.flatnonzero(last > first):  # nodes strictly inside segment k
        nodes = GRID[first[k]:last[k]] if x[k + 1] > x[k] else GRID[first[k]:last[k]][::-1]
        xs += [x[start:k + 1], nodes]
        zs += [z[start:k + 1], z[k] + (nodes - x[k]) / (x[k + 1] - x[k]) * (z[k + 1] - z[k])]
        start = k + 1
    return np.concatenate([*xs, x[start:]]), np.concatenate([*zs, z[start:]])


def enclosed_area(x_path, z_path, profile: Profile) -> float:
    """A = ∫ (p(x) − z)⁺ dx in m² along the polyline through the samples, exact for that polyline."""
    x, z = _split_at_nodes(np.asarray(x_path, dtype=float), np.asarray(z_path, dtype=float))
    h = profile.height(x) - z
    cross = np.flatnonzero(h[:-1] * h[1:] < 0)
    if len(cross):
        s = h[cross] / (h[cross] - h[cross + 1])
        xc = x[cross] + s * (x[cross + 1] - x[cross])
        zc = z[cross] + s * (z[cross + 1] - z[cross])
        x, z = np.insert(x, cross + 1, xc), np.insert(z, cross + 1, zc)
    d = np.maximum(profile.height(x) - z, 0.0)
    return float(np.sum(0.5 * (d[1:] + d[:-1]) * np.diff(x)))


def _arc_resample(x, z, samples):
    """``samples`` points at equal arc length along the polyline (x, z), first and last kept exactly."""
    seg = np.hypot(np.diff(x), np.diff(z))
    s = np.concatenate([[0.0], np.cumsum(seg)])
    keep = np.concatenate([[True], seg > 0])
    s, x, z = s[keep], x[keep], z[keep]
    target = np.linspace(0.0, s[-1], samples)
    xs, zs = np.interp(target, s, x), np.interp(target, s, z)
    xs[0], zs[0], xs[-1], zs[-1] = x[0], z[0], x[-1], z[-1]
    return xs, zs


def _bezier(p, u):
    u = u[:, None]
    b = (1 - u) ** 3 * p[0] + 3 * (1 - u) ** 2 * u * p[1] + 3 * (1 - u) * u**2 * p[2] + u**3 * p[3]
    return b[:, 0], b[:, 1]


def _bezier_resample(p, samples):
    """``samples`` points of the cubic Bézier ``p`` [4, 2] at equal arc length (dense chord table)."""
    u = np.linspace(0.0, 1.0, BEZIER_TABLE)
    bx, bz = _bezier(p, u)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(bx), np.diff(bz)))])
    xs, zs = _bezier(p, np.interp(np.linspace(0.0, s[-1], samples), s, u))
    xs[0], zs[0], xs[-1], zs[-1] = p[0, 0], p[0, 1], p[3, 0], p[3, 1]
    return xs, zs


def _match(build, area, profile, lo, hi, name):
    """Shape parameter in [lo, hi] whose sampled path (``build``) encloses ``area``; (param, x, z)."""
    if not (np.isfinite(area) and area > 0):
        raise ValueError(f"{name}: the plan encloses no area (A = {area:.3g} m^2); nothing to match")

    def gap(p):
        xs, zs = build(p)
        return enclosed_area(xs, zs, profile) - area, xs, zs

    g_lo, g_hi = gap(lo)[0], gap(hi)[0]
    if not g_lo <= 0 <= g_hi:
        raise ValueError(f"{name}: A = {area:.4g} m^2 is outside the family's range "
                         f"[{g_lo + area:.4g}, {g_hi + area:.4g}] m^2")
    for _ in range(BISECTION_MAX_ITER):
        mid = 0.5 * (lo + hi)
        g, xs, zs = gap(mid)
        if abs(g) <= BISECTION_RTOL * area:
            break
        lo, hi = (mid, hi) if g < 0 else (lo, mid)
    if abs(g) > AREA_RTOL * area:
        raise ValueError(f"{name}: area match failed ({abs(g) / area:.2g} relative)")
    return mid, xs, zs


def _check_ends(start, exit_, t_f, samples):
    (x_s, z_s), (x_e, z_e) = (tuple(float(v) for v in start), tuple(float(v) for v in exit_))
    if not x_e > x_s:
        raise ValueError(f"the exit x_b = {x_e:.4g} m must lie beyond the start x_b = {x_s:.4g} m")
    if not (t_f > 0 and samples >= 3):
        raise ValueError("need t_f > 0 and samples >= 3")
    return np.array([x_s, z_s]), np.array([x_e, z_e])


# ---------------------------------------------------------------------------------------------
# comparison families


def bezier_paths(start, exit_, area, profile: Profile, t_f, samples: int = SAMPLES, variants=None) -> dict:
    """{name: (t, x_b, z_b)} of the cubic Bézier variants (:data:`BEZIER_VARIANTS`) matched to ``area``."""
    s, e = _check_ends(start, exit_, t_f, samples)
    span = e[0] - s[0]
    out = {}
    for name, (a1, b1, a2, b2) in (variants or BEZIER_VARIANTS).items():

        def build(lam, a1=a1, b1=b1, a2=a2, b2=b2):
            p = np.array([s, s + lam * span * np.array([a1, -b1]), e + lam * span * np.array([-a2, -b2]), e])
            return _bezier_resample(p, samples)

        _, xs, zs = _match(build, area, profile, 0.0, _upper(build, area, profile), name)
        out[name] = (np.linspace(0.0, t_f, samples), xs, zs)
    return out


def _upper(build, area, profile, hi=1.0, limit=64.0):
    """A bracket end above which ``build`` encloses at least ``area`` (doubling up to ``limit``)."""
    while hi < limit and enclosed_area(*build(hi), profile) < area:
        hi *= 2.0
    return hi


def linear_path(start, exit_, area, profile: Profile, t_f, samples: int = SAMPLES, x_deep=None):
    """(t, x_b, z_b) of the two-segment path S → D → E, the depth of D matched to ``area``.

    D lies at ``x_deep`` (default: mid-span), clipped to the middle 90 % of [x_S, x_E].
    """
    s, e = _check_ends(start, exit_, t_f, samples)
    span = e[0] - s[0]
    x_d = 0.5 * (s[0] + e[0]) if x_deep is None else float(np.clip(x_deep, s[0] + 0.05 * span, e[0] - 0.05 * span))
    p_d = float(profile.height(x_d))

    def build(depth):
        return _arc_resample(np.array([s[0], x_d, e[0]]), np.array([s[1], p_d - depth, e[1]]), samples)

    _, xs, zs = _match(build, area, profile, 0.0, _upper(build, area, profile, hi=max(p_d - s[1], 1e-3)), "linear")
    return np.linspace(0.0, t_f, samples), xs, zs


def _reaches(profile: Profile, x_from: float, z: float, depth: float) -> float:
    """The first x ≥ ``x_from`` (m) where a horizontal drive at height ``z`` is ``depth`` (m) below the surface
    (exact on the piecewise-linear profile); ValueError if it never is on the grid."""
    xs = np.concatenate([[x_from], GRID[GRID > x_from]])
    gap = profile.height(xs) - z - depth
    above = np.flatnonzero(gap >= 0)
    if above.size == 0:
        raise ValueError(f"stepwise: the surface never lies {depth:.3g} m above z = {z:.3g} m beyond x = {x_from:.3g} m")
    k = int(above[0])
    return float(xs[0] if k == 0 else xs[k - 1] + gap[k - 1] / (gap[k - 1] - gap[k]) * (xs[k] - xs[k - 1]))


def stepwise_vertices(start, exit_, trigger_depth, profile: Profile, steps: int = STEPS):
    """Corners (x, z) of the staircase with ``steps`` drives that lift at ``trigger_depth`` (module docstring)."""
    s, e = np.asarray(start, dtype=float), np.asarray(exit_, dtype=float)
    first = _reaches(profile, s[0], s[1], trigger_depth) - s[0]
    other = (e[0] - s[0] - first) / (steps - 1)
    ends = s[0] + first + other * np.arange(steps)  # x at the end of each drive
    ends[-1] = e[0]
    xs, zs = [s[0]], [s[1]]
    z = s[1]
    for i, x_end in enumerate(ends):
        xs.append(x_end)
        zs.append(z)
        z = e[1] if i == steps - 1 else float(profile.height(ends[i + 1])) - trigger_depth
        xs.append(x_end)
        zs.append(z)
    return np.array(xs), np.array(zs)


def stepwise_path(start, exit_, area, profile: Profile, t_f, samples: int = SAMPLES, steps: int = STEPS,
                  max_steps: int = MAX_STEPS):
    """(t, x_b, z_b) of the operator staircase (horizontal drive, vertical lift, ``steps`` times) matched to ``area``;
    an area below the ``steps`` family's range is matched with more, shorter drives (up to ``max_steps``)."""
    s, e = _check_ends(start, exit_, t_f, samples)
    if not profile.height(e[0]) > profile.height(s[0]):
        raise ValueError("stepwise: needs a surface that rises from the start to the exit")
    if not 2 <= steps <= max_steps:
        raise ValueError("stepwise: needs 2 <= steps <= max_steps")
    full = float(profile.height(e[0])) - s[1]  # one drive to x_E, then one lift

    def build(depth, n):
        return _arc_resample(*stepwise_vertices(s, e, depth, profile, n), samples)

    n = steps
    while n < max_steps and enclosed_area(*build(full / n, n), profile) > area:
        n += 1
    _, xs, zs = _match(lambda depth: build(depth, n), area, profile, full / n, full, "stepwise")
    return np.linspace(0.0, t_f, samples), xs, zs


# ---------------------------------------------------------------------------------------------
# the comparison


def plan_path(t, states, settings: PlannerSettings, per_interval: int = 10):
    """(t, x_b, z_b) of the plan densified to ``per_interval`` samples per interval.

    Cubic Hermite interpolation of the plan's tip positions with its exact tip velocities
    (dynamics.tip_velocity of the states): the plan's area and plotted path.
    """
    t, x = np.asarray(t, dtype=float), np.asarray(states, dtype=float)
    vx, vz = (np.asarray(v, dtype=float) for v in dynamics.tip_velocity(list(x.T), settings.bucket))
    fine = np.linspace(t[0], t[-1], (len(t) - 1) * per_interval + 1)
    k = np.clip(np.searchsorted(t, fine, side="right") - 1, 0, len(t) - 2)
    h = t[k + 1] - t[k]
    s = (fine - t[k]) / h
    h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, 3 * s**2 - 2 * s**3, s**3 - s**2

    def interp(p, v):
        out = h00 * p[k] + h10 * h * v[k] + h01 * p[k + 1] + h11 * h * v[k + 1]
        out[0], out[-1] = p[0], p[-1]
        return out

    return fine, interp(x[:, PlanState.X_B], vx), interp(x[:, PlanState.Z_B], vz)


def _check_plan(t, states, settings):
    t, x = np.asarray(t, dtype=float), np.asarray(states, dtype=float)
    if not (t.ndim == 1 and len(t) >= 3 and x.shape == (len(t), NX)):
        raise ValueError(f"plan: need t [K] and states [K, {NX}] with K >= 3, got {t.shape} and {x.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x)) and np.all(np.diff(t) > 0)):
        raise ValueError("plan: t and states must be finite and t strictly increasing")
    if np.max(np.abs(x[0] - np.asarray(settings.x0, dtype=float))) > settings.check.bound:
        raise ValueError(f"plan: x(0) = {x[0].tolist()} differs from settings.x0 = {list(settings.x0)}")
    return t, x


def comparison_paths(t, states, scenario: Scenario, settings: PlannerSettings, samples: int = SAMPLES,
                     steps: int = STEPS, skipped: list | None = None) -> list[dict]:
    """The matched comparison paths of the plan (t, states): [{"name", "kind", "shape_parameter", "t", "x_b", "z_b"}].

    A family that cannot be matched raises ``ValueError``, or, if a list ``skipped`` is given,
    is left out and {"name", "reason"} appended to ``skipped``.
    """
    t, x = _check_plan(t, states, settings)
    profile, t_f = scenario.profile, float(t[-1] - t[0])
    _, px, pz = plan_path(t, x, settings)
    area = enclosed_area(px, pz, profile)
    position = [PlanState.X_B, PlanState.Z_B]
    start, exit_ = x[0, position], x[-1, position]
    x_deep = float(px[np.argmax(profile.height(px) - pz)])
    families = [(name, "bezier", lambda name=name: bezier_paths(start, exit_, area, profile, t_f, samples,
                                                                 {name: BEZIER_VARIANTS[name]})[name])
                for name in BEZIER_VARIANTS]
    families += [("linear", "linear", lambda: linear_path(start, exit_, area, profile, t_f, samples, x_deep)),
                 ("stepwise", "stepwise", lambda: stepwise_path(start, exit_, area, profile, t_f, samples, steps))]
    out = []
    for name, kind, make in families:
        try:
            pt, xs, zs = make()
            if np.min(zs) < 0.0:
                raise ValueError(f"{name}: the matched path goes below the ground (z_min = {np.min(zs):.3g} m)")
        except ValueError as exc:
            if skipped is None:
                raise
            skipped.append({"name": name, "reason": str(exc)})
            continue
        out.append({"name": name, "kind": kind, "t": pt, "x_b": xs, "z_b": zs})
    return out


def planner_constraints_broken(t, states, settings: PlannerSettings) -> list[str]:
    """The planner's constraints the path (t [K] in s, states [K, NX]) breaks, beyond ``settings.check.bound``: each
    ``[bounds]`` limit of a state or of an input u = (v̇_b, ω̇_b) (eq. 14; ``np.gradient``, as :func:`path_states`
    takes the tip velocity) as ``"tilt >= 0 rad (min -0.116)"``, and each state that differs from x0 at t = 0 as
    ``"v_b(0) = 0.1 m/s (0.117)"``.  Empty if it breaks none."""
    t, x = np.asarray(t, dtype=float), np.asarray(states, dtype=float)
    u = np.column_stack([np.gradient(x[:, PlanState.V_B], t, edge_order=2),
                         np.gradient(x[:, PlanState.OMEGA_B], t, edge_order=2)])
    tol, found = settings.check.bound, []
    for names, units, values, lower, upper in ((STATE_NAMES, STATE_UNITS, x, settings.x_lower, settings.x_upper),
                                               (INPUT_NAMES, INPUT_UNITS, u, settings.u_lower, settings.u_upper)):
        for i, (name, unit) in enumerate(zip(names, units)):
            low, high = float(np.min(values[:, i])), float(np.max(values[:, i]))
            if low < lower[i] - tol:
                found.append(f"{name} >= {lower[i]:g} {unit} (min {low:.3g})")
            if high > upper[i] + tol:
                found.append(f"{name} <= {upper[i]:g} {unit} (max {high:.3g})")
    for i in np.flatnonzero(np.abs(x[0] - np.asarray(settings.x0, dtype=float)) > tol):
        found.append(f"{STATE_NAMES[i]}(0) = {settings.x0[i]:g} {STATE_UNITS[i]} ({x[0, i]:.3g})")
    return found


def _row(name, kind, t, states, path, scenario, settings, breaks):
    report = energy(t, states, scenario, settings.bucket)
    return {"name": name, "kind": kind, "energy_J": report.energy_J, "payload_kg": report.payload_kg,
            "energy_per_kg": report.energy_per_kg, "area_m2": enclosed_area(path["x_b"], path["z_b"], scenario.profile),
            "max_depth_m": float(np.max(np.maximum(scenario.profile.height(path["x_b"]) - path["z_b"], 0.0))),
            "breaks": breaks,
            "path": path}


def compare(t, states, scenario: Scenario, settings: PlannerSettings, samples: int = SAMPLES, steps: int = STEPS,
            skipped: list | None = None) -> list[dict]:
    """Rows {"name", "kind", "energy_J", "payload_kg", "energy_per_kg", "area_m2", "max_depth_m", "breaks", "path"}.

    First the plan itself ("optimal", energy on its own states, path densified by
    :func:`plan_path`), then every matched comparison path (energy on :func:`path_states`; ``breaks``:
    :func:`planner_constraints_broken`, None for the plan).
    ``path`` is {"t", "x_b", "z_b"} (numpy arrays).  ``skipped``: as in :func:`comparison_paths`,
    also for paths along which the planner's force model does not apply (:func:`_check_force_model`).
    """
    t, x = _check_plan(t, states, settings)
    pt, px, pz = plan_path(t, x, settings)
    rows = [_row("optimal", "plan", t, x, {"t": pt, "x_b": px, "z_b": pz}, scenario, settings, None)]
    for c in comparison_paths(t, x, scenario, settings, samples, steps, skipped):
        path = {"t": c["t"], "x_b": c["x_b"], "z_b": c["z_b"]}
        path_x = path_states(c["t"], c["x_b"], c["z_b"], scenario, settings)
        try:
            _check_force_model(c["name"], path_x, scenario, settings)
        except ValueError as exc:
            if skipped is None:
                raise
            skipped.append({"name": c["name"], "reason": str(exc)})
            continue
        rows.append(_row(c["name"], c["kind"], c["t"], path_x, path, scenario, settings,
                         planner_constraints_broken(c["t"], path_x, settings)))
    return rows


def verdict(rows: list[dict], rtol: float = EQUAL_RTOL) -> dict:
    """Whether the plan (``rows[0]``, :func:`compare`) beats or equals every comparison path (the other rows): its
    J/kg at most (1 + ``rtol``) times each one's (module docstring, "The verdict").

    {"beats_or_equals_all": bool, "rtol": rtol, "compared": [names], "beaten_by": [{"name", "energy_per_kg",
    "lower_by" (relative to the plan's J/kg), "breaks"}]}, the paths that beat the plan by more than ``rtol``.
    """
    plan = rows[0]["energy_per_kg"]
    beaten_by = [{"name": r["name"], "energy_per_kg": r["energy_per_kg"], "lower_by": 1.0 - r["energy_per_kg"] / plan,
                  "breaks": r["breaks"]} for r in rows[1:] if plan > (1.0 + rtol) * r["energy_per_kg"]]
    return {"beats_or_equals_all": not beaten_by, "rtol": rtol, "compared": [r["name"] for r in rows[1:]],
            "beaten_by": beaten_by}


def _check_force_model(name, states, scenario, settings):
    """The planner's force model must hold along the path where it cuts (d > 0): an admissible
    rake ρ = ρ₀ − Φ and an inactive S-margin, so that β = π/2 − α is the min_n_gamma angle."""
    x = np.asarray(states, dtype=float)
    cutting = scenario.profile.height(x[:, PlanState.X_B]) > x[:, PlanState.Z_B]
    tilt = x[cutting, PlanState.TILT]
    rho = geometry.rake_angle(tilt, settings.bucket.rho0)
    if np.any((rho < RHO_MIN) | (rho > np.pi - RHO_MIN)):
        raise ValueError(f"{name}: the bucket tilt leaves the admissible rake while cutting "
                         f"(tilt in [{tilt.min():.3g}, {tilt.max():.3g}] rad)")
    slope = scenario.profile.slope(x[cutting, PlanState.X_B])
    if not np.all(beta_mod.s_margin_inactive(slope, rho, scenario.theta.delta, scenario.theta.phi)):
        raise ValueError(f"{name}: the tilt {tilt.min():.3g} rad makes the rake so large that the "
                         "S-margin binds and beta = pi/2 - alpha is not the min_n_gamma angle")


def compare_json(plan_doc: dict, scenario: Scenario, settings: PlannerSettings) -> dict:
    """Comparison of a plan document {"t": [N+1], "x": [[NX] × (N+1)], ...} as a JSON-ready dict.

    {"paths": rows (paths as lists), "skipped": [{"name", "reason"}], "plan_area_m2": A, "cost": the cost the plan
    was made with (its ``settings.cost``: :data:`~wlctl.planning.settings.COSTS`; None if not recorded),
    "verdict": :func:`verdict` (None if the plan's J/kg is not finite), "soil": θ, "alpha": α of a linear
    pile (None for a profile of the map), "profile": :meth:`~wlctl.planning.profile.Profile.as_json`}.
    """
    try:
        t, x = np.asarray(plan_doc["t"], dtype=float), np.asarray(plan_doc["x"], dtype=float)
    except KeyError as exc:
        raise ValueError(f"plan document has no {exc} key") from None
    cost = (plan_doc.get("settings") or {}).get("cost")
    skipped: list = []
    rows = compare(t, x, scenario, settings, skipped=skipped)
    judged = verdict(rows) if np.isfinite(rows[0]["energy_per_kg"]) else None
    for row in rows:
        row["path"] = {k: np.asarray(v, dtype=float).tolist() for k, v in row["path"].items()}
        if not np.isfinite(row["energy_per_kg"]):
            row["energy_per_kg"] = None
    return {"paths": rows, "skipped": skipped, "plan_area_m2": rows[0]["area_m2"], "cost": cost, "verdict": judged,
            "soil": scenario.theta.as_dict(), "alpha": scenario.profile.alpha, "profile": scenario.profile.as_json()}


def plot_comparison(rows_and_paths, path: str | Path, profile: Profile | None = None) -> None:
    """Two-panel PNG like the paper's validation figure: (a) tip paths with the pile, (b) J/kg bars.

    ``rows_and_paths``: the :func:`compare_json` document (the profile taken from it), or the row list of
    :func:`compare` together with the scenario's ``profile``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if isinstance(rows_and_paths, dict):
        rows = rows_and_paths["paths"]
        doc = rows_and_paths["profile"]
        profile = Profile(doc["heights_m"], doc["alpha"]) if profile is None else profile
    else:
        rows = list(rows_and_paths)
    if profile is None:
        raise ValueError("plot_comparison needs the pile profile")
    fig, (ax, bar) = plt.subplots(1, 2, figsize=(12, 5), dpi=120, gridspec_kw={"width_ratios": [1.3, 1]})
    xs_all = np.concatenate([np.asarray(r["path"]["x_b"], dtype=float) for r in rows])
    zs_all = np.concatenate([np.asarray(r["path"]["z_b"], dtype=float) for r in rows])
    xs = np.linspace(min(0.0, xs_all.min()) - 0.05, xs_all.max() + 0.15, 200)
    bottom = min(0.0, zs_all.min()) - 0.05
    ax.fill_between(xs, profile.height(xs), bottom, color="#e8d9b5", label="pile")
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, r in enumerate(rows):
        style = {"color": "k", "lw": 2.2} if r["kind"] == "plan" else {"color": colors[i % len(colors)], "lw": 1.4}
        ax.plot(r["path"]["x_b"], r["path"]["z_b"], label=r["name"], **style)
    ax.set(xlabel="x_b [m]", ylabel="z_b [m]", title="(a) tip paths (equal start, exit and enclosed area)",
           aspect="equal", ylim=(bottom, None))
    ax.legend(loc="upper left", fontsize=8)
    values = [r["energy_per_kg"] if r["energy_per_kg"] is not None else np.nan for r in rows]
    bar_colors = ["k" if r["kind"] == "plan" else colors[i % len(colors)] for i, r in enumerate(rows)]
    bars = bar.bar(range(len(rows)), values, color=bar_colors)
    bar.bar_label(bars, fmt="%.2f", fontsize=8)
    bar.set_xticks(range(len(rows)), [r["name"] for r in rows], rotation=30, ha="right", fontsize=8)
    bar.set(ylabel="energy per kg [J/kg]", title="(b) energy per kilogram of payload")
    bar.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
