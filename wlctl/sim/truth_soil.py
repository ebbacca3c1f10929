"""The simulator's "truth" soil–tool force model: McKyes' wedge on an inclined surface, inertia, Bekker edge.

The controller identifies and plans with the paper's FEE (:mod:`wlctl.soil.fee`, eqs. 1–8).  The
simulated loader must not be that model in disguise, so its soil forces come from a different
model, written out here from the wedge equilibrium and sharing no N-factor code with the FEE.
Frames, signs and units are those of docs/model.md; only the per-sample inputs
(d, L_t, ρ, α, W_load) and the tip speed v are used.

Wedge (McKyes 1985, *Soil Cutting and Tillage*, ch. 3–4; Reece 1964)
---------------------------------------------------------------------
A flat blade (the bucket's effective blade, the chord tip → top of the back wall) rises backwards
from the tip B at the rake ρ above the horizontal.  The failure plane BC rises forwards at β.  The
soil surface in front of the tip is the straight line through D = (x_b, z_b + d) at the slope α
(positive rising into the pile, the pile frame of docs/model.md); d is the *vertical* depth of the
tip below it, as everywhere in wlctl.  With B at the origin the blade meets the surface at
|BA| = s_A = d·cosα / sin(ρ+α) and the failure plane at |BC| = t_C = d·cosα / sin(β−α), so the wedge
BAC (width w) has the area  ½·d²·cos²α·sin(ρ+β) / (sin(ρ+α)·sin(β−α)).

Forces on the wedge: its weight W; the vertical surcharge Q of a pressure q on its surface AC; the
blade force P at the soil–blade friction angle δ from the blade normal, (P·sin(ρ+δ), P·cos(ρ+δ)) in (x, z); the
adhesion A = C_a·w·L_t along the blade (L_t the contact length of the input); on BC the resultant
R at φ from its normal and the shear K along BC opposing the wedge's motion, made of the cohesion
C·w·t_C and the acceleration force I.  Eliminating R from the two force balances gives, with
S = sin(ρ+δ+β+φ),

    P(β) = [ (W + Q)·sin(β+φ) + K·cosφ − A·cos(ρ+β+φ) ] / S                              (T1)

    W = ½·γ·g·w·d²·cos²α·sin(ρ+β) / (sin(ρ+α)·sin(β−α))        wedge weight               (T2)
    K = C·w·d·cosα / sin(β−α)  +  I                            shear on the failure plane  (T3)
    I = κ_v·γ·v²·d·w·sinρ / sin(ρ+β)                           acceleration force          (T4)
    A = C_a·w·L_t,   Q = q·w·|AC|,   |AC| = d·cosα·sin(ρ+β) / (sin(ρ+α)·sin(β−α)),   q = λ·W_load / (w·ℓ_q)

Written as McKyes' factors, P = (γ·g·d²·N_γ + C·d·N_c + C_a·d·N_a + q·d·N_q + κ_v·γ·v²·d·N_i)·w with

    N_γ = cos²α·sin(ρ+β)·sin(β+φ) / (2·sin(ρ+α)·sin(β−α)·S)
    N_c = cosα·cosφ / (sin(β−α)·S)          N_a = −cos(ρ+β+φ)·(L_t/d) / S
    N_q = cosα·sin(ρ+β)·sin(β+φ) / (sin(ρ+α)·sin(β−α)·S)
    N_i = sinρ·cosφ / (sin(ρ+β)·S)

At α = 0 and L_t = d/sinρ these are *exactly* McKyes' horizontal-surface factors over
D = cos(ρ+δ) + sin(ρ+δ)·cot(β+φ) (= S/sin(β+φ)):
N_γ = (cot ρ + cot β)/(2D), N_c = (1 + cot β·cot(β+φ))/D, N_a = (1 − cot ρ·cot(β+φ))/D,
N_q = (cot ρ + cot β)/D, and
N_i = (tan β + cot(β+φ)) / (D·(1 + tan β·cot ρ)), McKyes' acceleration factor of the term
(γ_w·v²/g)·d·w·N_i (γ_w the unit weight, γ_w/g = γ here).  The tests check these limits.  The
inclined-surface factors are derived here (not taken from a table): they are the same wedge
with the surface rotated, and they need β > α (the failure plane steeper than the pile face).

The acceleration force (T4) is the momentum flux of the soil entering the wedge: mass at the rate
γ·v·d·w is accelerated from rest to the wedge's velocity along BC, v·sinρ/sin(ρ+β) (velocity
triangle of blade, wedge and soil sliding up the blade); McKyes (1985) ch. 4 and the "inertial force
on the shear plane" of Miedema's Delft cutting model (S. A. Miedema, *The Delft Sand, Clay and Rock
Cutting Model*, IOS Press 2014: I = ρ_s·v_c²·h_i·w·sin α_b/sin(α_b+β), α_b its blade angle) have
the same form.  κ_v (truth parameter ``inertia_coefficient``, 1 = the textbook term) scales it.

β is the passive failure plane: β* = argmin P(β) (McKyes' minimum-force rule) on
β ∈ [max(α, 0) + BETA_MARGIN, π − SIN_MARGIN − (ρ+δ+φ)], by a vectorised coarse grid followed by
golden-section refinement in the bracket around the best grid point.  P → +∞ at the upper end
(S → sin ε); towards the lower end the weight, cohesion and surcharge terms grow like 1/sin(β−α),
so the minimum is interior in practice; only in a very shallow, fast cut, where the acceleration
term (finite at β = α) dominates, can it sit on the lower end, which the search includes.  P* is
floored at 0 (a large adhesion could otherwise make the blade "pull").

Edge (Bekker), along T:  E = w·b·(k_c/b + k_φ)·dⁿ                                         (T5)

Resolution in the T–N frame.  The blade is the chord, fixed in the bucket at ρ₀ = ρ + Φ from the
floor; the soil's force on it is F_soil = −P·(sin(ρ+δ), cos(ρ+δ)) − A·(cosρ, −sinρ) in (x, z), plus
the edge resistance −E·T; projected on T and N (docs/model.md: F^T = −F_soil·T, F^N = −F_soil·N)
this is, independent of Φ,

    F^T = P*·sin(ρ₀+δ) + A·cosρ₀ + E          F^N = P*·cos(ρ₀+δ) − A·sinρ₀              (T6)

(``resolve="chord"``).  ``resolve="fee_frame"`` (the default, the simulator's setting) resolves the
wedge force in the bucket T–N frame as the controller's FEE does (F^T = P*·sinδ + A + E,
F^N = P*·cosδ): the project's one force convention (docs/model.md, "Modelling decision"), so that
the truth differs from the controller's FEE in the wedge mechanics (textbook factors, passive β,
inertia, surcharge) and not in a choice of frame.  The chord resolution is kept to measure what
that convention costs (tools/fee_fit_to_truth.py: best-fit F^N error 58–73 % of peak against
17–24 % with fee_frame) — an open modelling question, docs/simulator.md.

Payload.  F^T, F^N are the soil–tool (cutting) forces at the tip only: the payload's dead weight
is *not* included (the machine statics carry it at the payload's centre of mass,
:mod:`wlctl.machine.statics`).  The payload acts on the cut only as McKyes' surcharge pressure q:
the fraction λ (truth parameter ``surcharge_fraction``, chosen) of its weight, spread over the
bucket width and the length ℓ_q (``surcharge_length_m``, default the generic bucket's 1 m chord),
loads the failing soil surface.

Admissible geometry (samples in contact, d > 0): ρ + α ≥ RAKE_SLOPE_MIN (the blade leaves the
surface behind the tip) and a β interval at least WIDTH_MIN wide.  Elsewhere ``on_inadmissible="raise"``
(default) raises :class:`wlctl.soil.beta.InadmissibleGeometry`; ``"clamp"`` (for the plant, whose
cut pile can present any local slope) evaluates the wedge at the nearest admissible (ρ, α):
ρ_w = min(ρ, ρ_cap), α_w = clip(α, RAKE_SLOPE_MIN + CLAMP_EXTRA − ρ_w, ρ_cap − ρ_w),
ρ_cap = π − SIN_MARGIN − BETA_MARGIN − WIDTH_MIN − CLAMP_EXTRA − δ − φ (strictly inside the
admissible set).  Every factor is then bounded, so no NaN/inf comes out for any finite input;
zero depth gives zero force exactly.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from ..config import (ENVIRONMENT_KEYS, SOIL_KEYS, ConfigError, Key, checked, config_dir, default_environment, load_toml,
                      read_quantities, read_table)
from ..soil.beta import InadmissibleGeometry
from ..soil.forces import RHO_MIN, SAMPLE_FIELDS
from ..soil.params import G, PARAM_NAMES, Environment, SoilParams
from ..soil.ranges import RANGES

#: β ≥ max(α, 0) + BETA_MARGIN: the failure plane must be steeper than the surface (rad).
BETA_MARGIN = 0.05
#: S = sin(ρ+δ+β+φ) ≥ sin(SIN_MARGIN) (rad).
SIN_MARGIN = 0.05
#: ρ + α ≥ RAKE_SLOPE_MIN: the blade must rise out of the surface behind the tip (rad).
RAKE_SLOPE_MIN = 0.05
#: Smallest admissible β-interval width (rad).
WIDTH_MIN = 0.02
#: ``on_inadmissible="clamp"`` moves (ρ, α) this far (rad) inside the admissible set.
CLAMP_EXTRA = 0.01
#: Coarse grid points and golden-section iterations of the β search (bracket 2/32·1.5·0.618^40 ≈ 4e-10 rad).
GRID_POINTS = 33
GOLDEN_ITERATIONS = 40
RESOLUTIONS = ("chord", "fee_frame")
_INV_PHI = (math.sqrt(5.0) - 1.0) / 2.0

#: Truth parameters: the eight of θ (same names and units as :mod:`wlctl.soil.params`) plus
#: ``inertia`` κ_v (–, multiplier of the textbook acceleration force), ``surcharge`` λ (–, fraction
#: of the payload weight loading the wedge surface) and ``surcharge_length`` ℓ_q (m, length over
#: which it is spread, with the width w).
TRUTH_NAMES: tuple[str, ...] = (*PARAM_NAMES, "inertia", "surcharge", "surcharge_length")
#: Config key of each truth parameter (``[soil]`` table of configs/soils/truth/*.toml).
TRUTH_KEYS: dict[str, str] = {**SOIL_KEYS, "inertia": "inertia_coefficient", "surcharge": "surcharge_fraction",
                              "surcharge_length": "surcharge_length_m"}
#: Keys of the optional ``[variability]`` table: ``<parameter>_rel_std``, each optional (dimensionless).
VARIABILITY_KEYS: dict[str, Key] = {f"{name}_rel_std": Key(range=RANGES["rel_std"], required=False)
                                    for name in TRUTH_NAMES}
#: Per-dig relative standard deviation used where a truth file's ``[variability]`` has no entry.
DEFAULT_REL_STD: dict[str, float] = {
    "gamma": 0.03, "C": 0.15, "C_a": 0.15, "phi": 0.05, "delta": 0.05,
    "k_c": 0.20, "k_phi": 0.20, "n": 0.05, "inertia": 0.20, "surcharge": 0.15, "surcharge_length": 0.0,
}
#: Limits a perturbed truth parameter is clipped to (units of :class:`TruthParams`), the truth soil's own.  θ's are
#: the values the controller's identification bounds (:data:`wlctl.soil.params.BOUNDS`) had when the truth took
#: them over (issue 13), written out so that changing the identifier's bounds does not change the simulated truth;
#: κ_v, λ and ℓ_q are their physical ranges (:data:`wlctl.soil.ranges.RANGES` inertia, surcharge, surcharge_length).
LIMITS: dict[str, tuple[float, float]] = {
    "gamma": (1200.0, 2500.0), "C": (0.0, 2500.0), "C_a": (0.0, 2500.0), "phi": (0.0, 0.785), "delta": (0.0, 0.785),
    "k_c": (0.0, 100e3), "k_phi": (0.0, 5000e3), "n": (0.1, 1.5),
    "inertia": (0.0, 10.0), "surcharge": (0.0, 1.0), "surcharge_length": (0.1, 10.0),
}


@dataclass(frozen=True)
class TruthParams:
    """Truth soil parameters, SI.

    γ kg/m³, C and C_a Pa, φ and δ rad, k_c N/m^(n+1), k_φ N/m^(n+2), n –, κ_v –, λ –, ℓ_q m.
    """

    gamma: float
    C: float
    C_a: float
    phi: float
    delta: float
    k_c: float
    k_phi: float
    n: float
    inertia: float = 1.0
    surcharge: float = 0.5
    surcharge_length: float = 1.0

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"TruthParams.{name} must be finite and >= 0, got {value!r}")
        if self.gamma == 0 or self.n == 0 or self.surcharge_length == 0:
            raise ValueError("TruthParams.gamma, .n and .surcharge_length must be > 0")
        if self.surcharge > 1:
            raise ValueError(f"TruthParams.surcharge must lie in [0, 1], got {self.surcharge}")
        if self.phi + self.delta >= math.pi - SIN_MARGIN - BETA_MARGIN - WIDTH_MIN - CLAMP_EXTRA - RAKE_SLOPE_MIN - 0.01:
            raise ValueError("TruthParams.phi + delta leaves no admissible failure angle")

    def as_dict(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}

    def fee_part(self) -> SoilParams:
        """The eight parameters the FEE also has (same meaning), as :class:`~wlctl.soil.params.SoilParams`."""
        return SoilParams(**{name: getattr(self, name) for name in PARAM_NAMES})


@dataclass(frozen=True)
class TruthForces:
    """Truth forces per sample, N (β in rad; 0 and all parts 0 out of contact).

    ``P`` is the blade force on the wedge at β* (floored at 0), ``inertia`` its share due to the
    acceleration force at β*, ``adhesion`` = A, ``edge`` = E (T5).
    """

    F_T: np.ndarray
    F_N: np.ndarray
    beta: np.ndarray
    P: np.ndarray
    inertia: np.ndarray
    adhesion: np.ndarray
    edge: np.ndarray


def _validate(sample: Mapping, speed, params: TruthParams, w: float, b: float, rho0: float | None,
              resolve: str) -> None:
    for name in SAMPLE_FIELDS:
        if not np.all(np.isfinite(np.asarray(sample[name], dtype=float))):
            raise ValueError(f"sample field {name!r} contains NaN or inf")
    for name in ("d", "L_t", "W_load"):
        if np.any(np.asarray(sample[name], dtype=float) < 0):
            raise ValueError(f"sample field {name!r} must be >= 0")
    rho, alpha = np.asarray(sample["rho"], dtype=float), np.asarray(sample["alpha"], dtype=float)
    if np.any((rho < RHO_MIN) | (rho > np.pi - RHO_MIN)):
        raise ValueError(f"rake angle rho must lie in [{RHO_MIN}, pi - {RHO_MIN}] rad")
    if np.any(np.abs(alpha) >= np.pi / 2):
        raise ValueError("surface slope alpha must lie in (-pi/2, pi/2) rad")
    v = np.asarray(speed, dtype=float)
    if not np.all(np.isfinite(v)) or np.any(v < 0):
        raise ValueError("tip speed must be finite and >= 0 m/s")
    for name, value in (("w", w), ("b", b)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be finite and > 0 m, got {value!r}")
    if rho0 is None and resolve == "chord":
        raise ValueError('resolve="chord" needs rho0, the chord angle at zero tilt (rad)')
    if rho0 is not None and not (math.isfinite(rho0) and 0 < rho0 < np.pi):
        raise ValueError(f"rho0 must lie in (0, pi) rad, got {rho0!r}")
    if not isinstance(params, TruthParams):
        raise TypeError("params must be a TruthParams")


def beta_interval(rho, alpha, delta, phi):
    """(β_lo, β_hi) in rad: [max(α, 0) + BETA_MARGIN, π − SIN_MARGIN − (ρ+δ+φ)]."""
    return np.maximum(alpha, 0.0) + BETA_MARGIN, np.pi - SIN_MARGIN - (rho + delta + phi)


def clamp_geometry(rho, alpha, delta, phi):
    """(ρ_w, α_w): the nearest admissible rake and slope used by ``on_inadmissible="clamp"`` (rad)."""
    rho_cap = np.pi - SIN_MARGIN - BETA_MARGIN - WIDTH_MIN - CLAMP_EXTRA - (delta + phi)
    rho_w = np.minimum(rho, rho_cap)
    alpha_w = np.clip(alpha, RAKE_SLOPE_MIN + CLAMP_EXTRA - rho_w, rho_cap - rho_w)
    return rho_w, alpha_w


def wedge_terms(beta, d, l_t, rho, alpha, w_load, speed, p: Mapping, w: float):
    """(P, I-share) of (T1)–(T4) at the failure angle β, N; elementwise, no validation (d > 0, admissible β)."""
    s = np.sin(rho + p["delta"] + beta + p["phi"])
    sin_ba = np.sin(beta - alpha)
    sin_rb = np.sin(rho + beta)
    cos_a = np.cos(alpha)
    weight = 0.5 * p["gamma"] * G * w * d * d * cos_a**2 * sin_rb / (np.sin(rho + alpha) * sin_ba)
    inertia = p["inertia"] * p["gamma"] * speed**2 * d * w * np.sin(rho) / sin_rb
    shear = p["C"] * w * d * cos_a / sin_ba + inertia
    adhesion = p["C_a"] * w * l_t
    ac = d * cos_a * sin_rb / (np.sin(rho + alpha) * sin_ba)  # |AC|, m
    surcharge = p["surcharge"] * w_load * ac / p["surcharge_length"]  # Q = q·w·|AC|
    total = ((weight + surcharge) * np.sin(beta + p["phi"]) + shear * np.cos(p["phi"])
             - adhesion * np.cos(rho + beta + p["phi"])) / s
    return total, inertia * np.cos(p["phi"]) / s


def _minimise(f, lo, hi, points=GRID_POINTS, iterations=GOLDEN_ITERATIONS):
    """Elementwise argmin of ``f`` on [lo, hi]: coarse grid, then golden section around the best node."""
    frac = np.linspace(0.0, 1.0, points)
    grid = lo[:, None] + (hi - lo)[:, None] * frac[None, :]
    k = np.argmin(f(grid, None), axis=1)
    rows = np.arange(lo.size)
    a = grid[rows, np.maximum(k - 1, 0)]
    b = grid[rows, np.minimum(k + 1, points - 1)]
    c = b - _INV_PHI * (b - a)
    e = a + _INV_PHI * (b - a)
    fc, fe = f(c, rows), f(e, rows)
    for _ in range(iterations):
        left = fc < fe
        a, b = np.where(left, a, c), np.where(left, e, b)
        x_new = np.where(left, b - _INV_PHI * (b - a), a + _INV_PHI * (b - a))
        f_new = f(x_new, rows)
        c, e, fc, fe = (np.where(left, x_new, e), np.where(left, c, x_new),
                        np.where(left, f_new, fe), np.where(left, fc, f_new))
    x = 0.5 * (a + b)
    # the grid node itself may be better than the refined point (flat or kinked objective)
    best_node = grid[rows, k]
    return np.where(f(best_node, rows) < f(x, rows), best_node, x)


def _minimise_one(f, lo: float, hi: float, points=GRID_POINTS, iterations=GOLDEN_ITERATIONS) -> float:
    """:func:`_minimise` for one sample, the golden section on Python floats: the simulator's case (one sample per
    step), about ten times faster than on 1-element arrays.  ``f`` takes a float or an array of β."""
    grid = lo + (hi - lo) * np.linspace(0.0, 1.0, points)
    k = int(np.argmin(f(grid)))
    a, b = float(grid[max(k - 1, 0)]), float(grid[min(k + 1, points - 1)])
    c, e = b - _INV_PHI * (b - a), a + _INV_PHI * (b - a)
    fc, fe = f(c), f(e)
    for _ in range(iterations):
        if fc < fe:
            b, e, fe = e, c, fc
            c = b - _INV_PHI * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, e, fe
            e = a + _INV_PHI * (b - a)
            fe = f(e)
    x = 0.5 * (a + b)
    node = float(grid[k])
    return node if f(node) < f(x) else x


def truth_forces(sample: Mapping, speed, params: TruthParams, w: float, b: float, rho0: float | None = None,
                 resolve: str = "fee_frame", on_inadmissible: str = "raise", beta=None) -> TruthForces:
    """Truth tip forces (F^T, F^N) in N per sample (module docstring, T1–T6).

    ``sample`` maps :data:`wlctl.soil.forces.SAMPLE_FIELDS` (d m, L_t m, ρ rad, α rad, W_load N) to
    arrays or floats; ``speed`` is the tip speed |v| in m/s; w, b in m; ``rho0`` the chord angle at
    zero tilt (rad, the bucket's: :class:`~wlctl.machine.model.LoaderModel`), used by ``resolve="chord"`` only
    (it needs it).  ``beta`` (rad) fixes the
    failure angle instead of minimising (tests).  Raises ``ValueError`` on NaN/inf/negative inputs
    and :class:`~wlctl.soil.beta.InadmissibleGeometry` for inadmissible samples in contact unless
    ``on_inadmissible="clamp"``.
    """
    if resolve not in RESOLUTIONS:
        raise ValueError(f"unknown resolve {resolve!r}; choose one of {', '.join(RESOLUTIONS)}")
    if on_inadmissible not in ("raise", "clamp"):
        raise ValueError(f"unknown on_inadmissible {on_inadmissible!r}; choose raise or clamp")
    _validate(sample, speed, params, w, b, rho0, resolve)
    arrays = [np.asarray(sample[k], dtype=float) for k in SAMPLE_FIELDS] + [np.asarray(speed, dtype=float)]
    if beta is not None:
        arrays.append(np.asarray(beta, dtype=float))
    shape = np.broadcast_shapes(*(a.shape for a in arrays))
    d, l_t, rho, alpha, w_load, v = (np.broadcast_to(a, shape).ravel() for a in arrays[:6])
    p = params.as_dict()
    contact = d > 0
    lo, hi = beta_interval(rho, alpha, p["delta"], p["phi"])
    bad = contact & ((rho + alpha < RAKE_SLOPE_MIN) | (hi - lo < WIDTH_MIN))
    if np.any(bad):
        if on_inadmissible == "raise":
            first = int(np.flatnonzero(bad)[0])
            raise InadmissibleGeometry(
                f"no admissible truth wedge for {int(bad.sum())} sample(s) in contact (first index {first}): need "
                f"rho + alpha >= {RAKE_SLOPE_MIN} and max(alpha, 0) + rho + delta + phi <= "
                f"pi - {SIN_MARGIN + BETA_MARGIN + WIDTH_MIN:.2f} rad")
        rho_w, alpha_w = clamp_geometry(rho, alpha, p["delta"], p["phi"])
        rho, alpha = np.where(bad, rho_w, rho), np.where(bad, alpha_w, alpha)
        lo, hi = beta_interval(rho, alpha, p["delta"], p["phi"])

    n = d.size
    beta_out, force, inertia = np.zeros(n), np.zeros(n), np.zeros(n)
    idx = np.flatnonzero(contact)
    if idx.size:
        sub = (d[idx], l_t[idx], rho[idx], alpha[idx], w_load[idx], v[idx])

        def objective(x, rows):
            args = sub if rows is None else tuple(a[rows] for a in sub)
            if x.ndim == 2:
                args = tuple(a[:, None] for a in args)
            return wedge_terms(x, *args, p, w)[0]

        if beta is None and idx.size == 1:
            one = tuple(float(a[0]) for a in sub)
            beta_c = np.array([_minimise_one(lambda x: wedge_terms(x, *one, p, w)[0], float(lo[idx[0]]),
                                             float(hi[idx[0]]))])
        elif beta is None:
            beta_c = _minimise(objective, lo[idx], hi[idx])
        else:
            beta_c = np.broadcast_to(np.asarray(beta, dtype=float), shape).ravel()[idx]
        total, share = wedge_terms(beta_c, *sub, p, w)
        beta_out[idx], force[idx], inertia[idx] = beta_c, np.maximum(total, 0.0), share
    adhesion = np.where(contact, p["C_a"] * w * l_t, 0.0)
    d_safe = np.where(contact, d, 1.0)
    edge = np.where(contact, w * b * (p["k_c"] / b + p["k_phi"]) * np.power(d_safe, p["n"]), 0.0)
    if resolve == "chord":
        f_t = force * math.sin(rho0 + p["delta"]) + adhesion * math.cos(rho0) + edge
        f_n = force * math.cos(rho0 + p["delta"]) - adhesion * math.sin(rho0)
    else:
        f_t = force * math.sin(p["delta"]) + adhesion + edge
        f_n = force * math.cos(p["delta"])
    out = [np.where(contact, x, 0.0).reshape(shape) for x in (f_t, f_n, beta_out, force, inertia, adhesion, edge)]
    return TruthForces(*out)


# --------------------------------------------------------------------------- soils and per-dig variability


def truth_soil_path(name_or_path: str | Path) -> Path:
    """A path, or the stem of a file in the packaged ``configs/soils/truth`` (gravel, sand, dirt)."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        return path
    folder = config_dir() / "soils" / "truth"
    candidate = folder / f"{name_or_path}.toml"
    if not candidate.exists():
        known = sorted(p.stem for p in folder.glob("*.toml"))
        raise ConfigError(f"unknown truth soil {str(name_or_path)!r}; known: {', '.join(known)}")
    return candidate


@dataclass(frozen=True)
class TruthSoil:
    """One truth soil: parameters, environment (w, b, α), per-dig relative standard deviations."""

    name: str
    params: TruthParams
    env: Environment
    rel_std: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_REL_STD))
    source: str = ""

    def __post_init__(self) -> None:
        unknown = sorted(set(self.rel_std) - set(TRUTH_NAMES))
        if unknown:
            raise ValueError(f"rel_std has unknown parameter(s) {', '.join(unknown)}")
        for name, value in self.rel_std.items():
            if not (math.isfinite(value) and 0 <= value <= 1):
                raise ValueError(f"rel_std[{name!r}] must lie in [0, 1], got {value!r}")

    def forces(self, sample: Mapping, speed, rho0: float | None = None, **kwargs) -> TruthForces:
        """:func:`truth_forces` with this soil's parameters and environment (w, b)."""
        return truth_forces(sample, speed, self.params, self.env.w, self.env.b, rho0, **kwargs)

    def sample_dig(self, rng: np.random.Generator) -> "TruthSoil":
        """A perturbed copy for one dig: each parameter x → x·exp(σ·z), z ~ N(0, 1) from ``rng``.

        σ is the parameter's relative standard deviation (``rel_std``, log-normal: the median is
        the nominal value, zero stays zero).  Draws are taken in :data:`TRUTH_NAMES` order, one per
        parameter whatever σ, so equal seeds give identical soils.  The result is clipped to
        :data:`LIMITS`.  ``rel_std`` is kept, so the copy can be perturbed again.
        """
        if not isinstance(rng, np.random.Generator):
            raise TypeError("sample_dig needs a numpy.random.Generator (np.random.default_rng(seed))")
        z = rng.standard_normal(len(TRUTH_NAMES))
        values = {}
        for zi, name in zip(z, TRUTH_NAMES):
            lo, hi = LIMITS[name]
            value = getattr(self.params, name) * math.exp(self.rel_std.get(name, 0.0) * zi)
            values[name] = min(max(value, lo), hi)
        return replace(self, params=TruthParams(**values))


def load_truth_soil(name_or_path: str | Path) -> TruthSoil:
    """Read a truth soil file (``[soil]`` θ + truth keys, optional ``[variability]`` and ``[environment]``), every
    value within its physical range (:mod:`wlctl.soil.ranges`)."""
    path = truth_soil_path(name_or_path)
    doc = load_toml(path)
    section = doc.get("soil")
    if isinstance(section, dict) and section and set(section) <= set(SOIL_KEYS.values()):
        extra = sorted(set(TRUTH_KEYS.values()) - set(SOIL_KEYS.values()))
        raise ConfigError(f"{path}: a controller soil file (FEE parameters only), not a truth soil file: the simulator's "
                          f"(configs/soils/truth/*.toml) [soil] also has {', '.join(extra)}")
    with checked(path):
        params = TruthParams(**read_quantities(doc, path, "soil", TRUTH_KEYS))
        variability = read_table(doc, path, "variability", VARIABILITY_KEYS, required=False)
        rel_std = {**DEFAULT_REL_STD, **{key.removesuffix("_rel_std"): value for key, value in variability.items()}}
        env = (Environment(**read_quantities(doc, path, "environment", ENVIRONMENT_KEYS)) if "environment" in doc
               else default_environment())
        return TruthSoil(name=str(doc.get("name", path.stem)), params=params, env=env, rel_std=rel_std,
                         source=str(doc.get("source", "")))
