"""Failure-wedge angle β: the admissible interval and the two selectable rules.

Admissible interval (docs/model.md, "Failure angle"):

    β_lo = β_min                                   (N_c, N_γ ∝ 1/sinβ blow up at β → 0)
    β_hi = min(π/2 − α,  π − ε − (ρ + δ + φ))      (N_γ ≥ 0;  S = sin(ρ+δ+β+φ) ≥ sin ε)

Rules:

``min_n_gamma`` (the paper's statement, default)
    β = argmin N_γ on [β_lo, β_hi].  N_γ ∝ cos(α+β) vanishes at β = π/2 − α and is positive
    below it, so whenever the S-margin does not bind, the minimiser is exactly the upper end
    β = π/2 − α and N_γ = 0: the self-weight term drops out and γ has no influence on the
    forces (it is then not identifiable).  Only when the S-margin binds is a search needed: on
    numpy and on CasADi symbols, a safeguarded Newton iteration on the root of d ln N_γ/dβ
    (:func:`min_n_gamma_search`: 5–15 iterations where golden section takes 48, and exact to round-off where golden
    section, comparing nearly equal values of a flat minimum, found β only to about 4e-8 rad).
``min_total_force`` (McKyes practice)
    β = argmin F(β) (eq. 4), the passive failure plane, by bracketed golden-section search (:func:`golden_section`).

Both evaluate on numpy arrays (vectorised over samples) and on CasADi symbols (the searches are
unrolled with ``if_else``; symbolic callers must keep the geometry admissible themselves).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .backend import ops
from .fee import n_factors, wedge_force
from .params import SoilParams

RULES: tuple[str, ...] = ("min_n_gamma", "min_total_force")
DEFAULT_RULE = "min_n_gamma"
#: Lower end of the admissible β interval, rad.
BETA_MIN = 0.05
#: Margin ε keeping S = sin(ρ+δ+β+φ) ≥ sin ε away from zero, rad.
SIN_MARGIN = 0.05
#: Golden-section iterations: 0.618^48 · 1.5 rad ≈ 1e-10 rad bracket.
GOLDEN_ITERATIONS = 48
#: A searched β within this of an end of its interval is put on that end, rad.
END_SNAP = 1e-9
#: The Newton search (min_n_gamma_search) stops once its step is below NEWTON_TOL (rad), after at most NEWTON_ITERATIONS
#: (bisection alone would need 45); on CasADi symbols it is unrolled NEWTON_UNROLLED times: on 200 000 random admissible
#: cases with the margin binding every element had converged within 15.
NEWTON_TOL, NEWTON_ITERATIONS, NEWTON_UNROLLED = 1e-13, 200, 30
_INV_PHI = (math.sqrt(5.0) - 1.0) / 2.0


class InadmissibleGeometry(ValueError):
    """No admissible failure angle exists for some samples (the interval [β_lo, β_hi] is empty)."""


def check_rule(rule: str) -> str:
    if rule not in RULES:
        raise ValueError(f"unknown beta rule {rule!r}; choose one of {', '.join(RULES)}")
    return rule


def upper_limits(alpha, rho, delta, phi, margin=SIN_MARGIN):
    """(π/2 − α, π − ε − (ρ+δ+φ)): the two candidates for β_hi, rad."""
    m = ops(alpha, rho, delta, phi)
    return m.pi / 2 - alpha, m.pi - margin - (rho + delta + phi)


def n_gamma_root(alpha):
    """β = π/2 − α, where N_γ = 0: the ``min_n_gamma`` answer wherever the S-margin is inactive."""
    return ops(alpha).pi / 2 - alpha


def s_margin_inactive(alpha, rho, delta, phi, margin=SIN_MARGIN):
    """True where π/2 − α ≤ π − ε − (ρ+δ+φ), i.e. ``min_n_gamma`` gives exactly :func:`n_gamma_root`."""
    hi_gamma, hi_sin = upper_limits(alpha, rho, delta, phi, margin)
    return hi_gamma <= hi_sin


def rule_objective(rule, beta, sample, theta, w):
    """The function of β the rule minimises: N_γ or F (eq. 4)."""
    factors = n_factors(sample["alpha"], beta, sample["rho"], theta.delta, theta.phi)
    if rule == "min_n_gamma":
        return factors[0]
    return wedge_force(sample["d"], w, theta.gamma, theta.C, theta.C_a, sample["W_load"], factors)


def golden_section(f, lo, hi, iterations=GOLDEN_ITERATIONS):
    """Elementwise bracketed golden-section minimisation of ``f`` on [lo, hi]; returns the final bracket."""
    m = ops(lo, hi)
    a, b = lo, hi
    c = b - _INV_PHI * (b - a)
    d = a + _INV_PHI * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(iterations):
        left = fc < fd  # minimum lies in [a, d]
        a = m.where(left, a, c)
        b = m.where(left, d, b)
        x_new = m.where(left, b - _INV_PHI * (b - a), a + _INV_PHI * (b - a))
        f_new = f(x_new)
        c, d, fc, fd = (
            m.where(left, x_new, d),
            m.where(left, c, x_new),
            m.where(left, f_new, fd),
            m.where(left, fc, f_new),
        )
    return a, b


def _log_n_gamma_slope(m, alpha, rho, delta, phi, beta):
    """(g, g') of ln N_γ in β (:func:`min_n_gamma_search`), with the maths namespace ``m``."""
    tan_u, cot_v = m.tan(alpha + beta), 1.0 / m.tan(alpha + beta + phi)
    cot_b, cot_s = 1.0 / m.tan(beta), 1.0 / m.tan(rho + delta + beta + phi)
    return -tan_u + cot_v - cot_b - cot_s, cot_b ** 2 + cot_s ** 2 - tan_u ** 2 - cot_v ** 2


def _newton_step(m, beta, g, dg, a, b):
    """One safeguarded step from ``beta`` (g, g' there; [a, b] the bracket already updated with it): (the next β,
    the Newton iterate, 1 where that iterate was taken, else 0 and bisected)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        newton = beta - g / dg
    inside = m.where(dg > 0.0, m.where(newton >= a, m.where(newton <= b, 1.0, 0.0), 0.0), 0.0)
    return m.where(g == 0.0, beta, m.where(inside == 1.0, newton, 0.5 * (a + b))), newton, inside


def min_n_gamma_search(alpha, rho, delta, phi, lo, hi):
    """argmin of N_γ (eq. 5) over β in [``lo``, ``hi``], elementwise, on numpy arrays or CasADi symbols (hi < π/2 − α,
    where the S-margin binds, so every factor of N_γ is positive and its logarithm is defined).

    The minimiser is the root of g = d ln N_γ/dβ = −tan(α+β) + cot(α+β+φ) − cot β − cot(ρ+δ+β+φ) (g → −∞ as
    β → 0), found by Newton's method on g with g' = −sec²(α+β) − csc²(α+β+φ) + csc²β + csc²(ρ+δ+β+φ), kept inside a
    bracket [a, b] with g(a) < 0 ≤ g(b): a step that leaves it, or goes uphill (g' ≤ 0), bisects instead (Numerical
    Recipes' rtsafe).  An end where g has the sign of a minimum (g(lo) ≥ 0, g(hi) ≤ 0) is the answer.  On numpy each
    element stops on its own once its Newton step is below :data:`NEWTON_TOL` (so a row's β does not depend on the
    rows beside it; the iteration goes on with the elements still moving only), after at most
    :data:`NEWTON_ITERATIONS`; on symbols the iteration is unrolled :data:`NEWTON_UNROLLED` times."""
    m = ops(alpha, rho, delta, phi, lo, hi)
    g_lo = _log_n_gamma_slope(m, alpha, rho, delta, phi, lo)[0]
    g_hi = _log_n_gamma_slope(m, alpha, rho, delta, phi, hi)[0]
    beta = m.where(g_hi <= 0.0, hi, m.where(g_lo >= 0.0, lo, 0.5 * (lo + hi)))
    if m.symbolic:
        ends = m.where(g_hi <= 0.0, 1.0, m.where(g_lo >= 0.0, 1.0, 0.0))  # 1: the answer is an end, no search
        a, b = lo, hi
        for _ in range(NEWTON_UNROLLED):
            g, dg = _log_n_gamma_slope(m, alpha, rho, delta, phi, beta)
            a, b = m.where(g < 0.0, beta, a), m.where(g < 0.0, b, beta)
            beta = m.where(ends == 1.0, beta, _newton_step(m, beta, g, dg, a, b)[0])
        return beta
    alpha, rho, delta, phi, lo, hi, beta = np.broadcast_arrays(alpha, rho, delta, phi, lo, hi, beta)
    beta = beta.astype(float)  # a writable copy
    idx = np.flatnonzero((g_hi > 0.0) & (g_lo < 0.0))
    angles = tuple(v[idx] for v in (alpha, rho, delta, phi))
    a, b, moving = lo[idx].astype(float), hi[idx].astype(float), beta[idx]
    for _ in range(NEWTON_ITERATIONS):
        if idx.size == 0:
            break
        g, dg = _log_n_gamma_slope(m, *angles, moving)
        a, b = np.where(g < 0.0, moving, a), np.where(g < 0.0, b, moving)
        step, newton, inside = _newton_step(m, moving, g, dg, a, b)
        beta[idx] = step
        going = ~((g == 0.0) | ((inside == 1.0) & (np.abs(newton - moving) <= NEWTON_TOL)))
        idx, angles, a, b, moving = idx[going], tuple(v[going] for v in angles), a[going], b[going], step[going]
    return beta


def _search(rule, sample, theta, w, lo, hi):
    """The bracket (a, b) of the minimiser of ``rule``'s objective on [lo, hi] (a = b for the Newton search)."""
    if rule == "min_n_gamma":
        beta = min_n_gamma_search(sample["alpha"], sample["rho"], theta.delta, theta.phi, lo, hi)
        return beta, beta
    return golden_section(lambda x: rule_objective(rule, x, sample, theta, w), lo, hi)


@dataclass(frozen=True)
class BetaSolution:
    """β per sample (rad) and where it sits: ``upper`` is 0 interior/lower, 1 at π/2−α, 2 at the S-margin."""

    beta: np.ndarray
    upper: np.ndarray
    lower: np.ndarray


def solve(rule, sample, theta, w, beta_min=BETA_MIN, margin=SIN_MARGIN):
    """β for every sample under ``rule``: an array (numpy inputs) or a symbol (CasADi inputs).

    ``sample`` maps ``d, rho, alpha, W_load`` to values; ``theta`` is a :class:`~wlctl.soil.params.SoilParams`
    (of floats, arrays or CasADi symbols).  numpy inputs return a :class:`BetaSolution` and raise
    :class:`InadmissibleGeometry` for samples in contact (d > 0) with an empty interval; CasADi inputs return
    the β expression, clamped to β_lo where the interval is empty.
    """
    check_rule(rule)
    hi_gamma, hi_sin = upper_limits(sample["alpha"], sample["rho"], theta.delta, theta.phi, margin)
    m = ops(hi_gamma, hi_sin)
    hi = m.fmin(hi_gamma, hi_sin)

    if m.symbolic:
        hi = m.fmax(hi, beta_min)
        a, b = _search(rule, sample, theta, w, beta_min + 0 * hi, hi)
        searched = m.where(b >= hi - END_SNAP, hi, m.where(a <= beta_min + END_SNAP, beta_min, (a + b) / 2))
        if rule == "min_n_gamma":
            return m.where(hi_gamma <= hi_sin, hi_gamma, searched)
        return searched

    shape = np.broadcast_shapes(np.shape(hi), *(np.shape(v) for v in (*sample.values(), *theta.as_tuple())))
    hi = np.broadcast_to(np.asarray(hi, dtype=float), shape)
    usable = hi > beta_min
    bad = ~usable & np.broadcast_to(np.asarray(sample["d"]) > 0, shape)  # out of contact, β is never used
    if np.any(bad):
        idx = np.flatnonzero(bad)
        first = int(idx[0])
        if np.broadcast_to(hi_gamma, shape).flat[first] <= beta_min:
            why = f"pile slope alpha too steep (need alpha < pi/2 - {beta_min} rad)"
        else:
            why = f"need rho + delta + phi < pi - {margin} - {beta_min} rad"
        raise InadmissibleGeometry(
            f"no admissible failure angle for {idx.size} sample(s) in contact (first index {first}): {why}")
    gamma_bound = np.broadcast_to(np.asarray(hi_gamma <= hi_sin), shape)
    beta = np.array(np.where(usable, hi, beta_min))
    upper = np.array(np.where(usable, np.where(gamma_bound, 1, 2), 0))
    lower = np.array(~usable)
    search = usable & (~gamma_bound if rule == "min_n_gamma" else True)
    if np.any(search):
        sub_sample = {k: np.broadcast_to(v, shape)[search] for k, v in sample.items()}
        sub_theta = SoilParams.unchecked([np.broadcast_to(v, shape)[search] for v in theta.as_tuple()])
        sub_hi = hi[search]
        a, b = _search(rule, sub_sample, sub_theta, w, np.full_like(sub_hi, beta_min), sub_hi)
        at_hi = b >= sub_hi - END_SNAP
        at_lo = (a <= beta_min + END_SNAP) & ~at_hi
        beta[search] = np.where(at_hi, sub_hi, np.where(at_lo, beta_min, 0.5 * (a + b)))
        upper[search] = np.where(at_hi, upper[search], 0)
        lower[search] = at_lo
    return BetaSolution(beta=beta, upper=upper, lower=lower)
