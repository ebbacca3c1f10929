"""Global (Sobol') sensitivity of the dig force to the soil parameters θ (paper Sec. III-A, Fig. 3).

What is computed
    For one dig record (its samples d, L_t, ρ, α, W_load fixed) the scalar output is

        Y(θ) = (1/N_s) · Σ_k F_R,k(θ),    F_R,k = sqrt((F^T_k)² + (F^N_k)²)   [N],

    the mean over all N_s samples of the record (zero-depth samples included; they contribute
    0 N) of the resultant tip force, with (F^T, F^N) from the shared model
    :func:`wlctl.soil.forces.soil_forces` and the chosen β rule.  θ is taken as independent
    and uniformly distributed over ``bounds`` (default :data:`wlctl.soil.params.BOUNDS`, SI
    units: kg/m³, Pa, rad, N/m^(n+1), N/m^(n+2)).

    For each parameter θ_i the first-order index S_1,i = V[E(Y | θ_i)] / V[Y] (the variance
    share θ_i explains alone) and the total-order index S_T,i = E[V(Y | θ_~i)] / V[Y] (its
    share including all interactions) are estimated.  Both are dimensionless and invariant
    to the unit of Y.

How to read it
    S_T,i ≈ 0 means θ_i can be fixed anywhere in its range without changing Y: a candidate for
    a reduced-order model (paper Sec. III-A: fix φ, δ, γ, C, C_a).  S_T,i − S_1,i is the part
    of θ_i's influence that acts through interactions; Σ S_1 ≤ 1 with equality for an additive
    model.  The ``*_conf`` values are half-widths of bootstrap confidence intervals
    (``conf_level``, ``num_resamples`` resamples of the base rows).  The estimators are
    unbiased but noisy, so indices of non-influential parameters can come out slightly
    *negative* (first order) or scatter around zero: the raw estimates are kept as they are
    (no clipping) and the ranking uses them unchanged.  Indices are only as meaningful as the
    ranges: with the paper's wide ranges the Bekker terms (n, k_c, k_φ; the penetration
    pressure w·b·(k_c/b + k_φ)·dⁿ, which varies over orders of magnitude) dominate Y and
    γ, φ, δ, C, C_a get indices many orders smaller.  Under the ``min_n_gamma`` β rule N_γ = 0
    wherever the S-margin does not bind (see :mod:`wlctl.soil.beta`), so γ's index is then
    zero up to the few parameter corners (large ρ+δ+φ) where it does.

Estimator
    Saltelli's sampling scheme on a scrambled Sobol' sequence (``SALib.sample.sobol``, without
    second-order cross terms: n_base·(D+2) model runs for D free parameters) and the
    Saltelli et al. (2010) first- and total-order estimators (Jansen's form for S_T) as
    implemented in ``SALib.analyze.sobol`` (which standardises Y before estimating).
    A parameter whose bound interval is a single point (lo == hi) is held fixed: it is left
    out of the SALib problem and reported with all indices exactly 0.

    Same ``seed`` → bit-identical result (sampling and bootstrap both seeded; note that
    SALib treats ``seed=0`` as "unseeded" in ``analyze``, so a generator built from ``seed``
    is passed instead).

References
    I. M. Sobol' (2001), Global sensitivity indices for nonlinear mathematical models and their
    Monte Carlo estimates, Math. Comput. Simul. 55(1–3):271–280.
    A. Saltelli, P. Annoni, I. Azzini, F. Campolongo, M. Ratto, S. Tarantola (2010), Variance
    based sensitivity analysis of model output. Design and estimator for the total sensitivity
    index, Comput. Phys. Commun. 181(2):259–270.
    J. Herman, W. Usher (2017), SALib: an open-source Python library for sensitivity analysis,
    J. Open Source Softw. 2(9):97.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import beta as beta_mod
from .forces import soil_forces
from .params import BOUNDS, PARAM_NAMES, SoilParams

#: Parameter rows evaluated per vectorised soil_forces call (bounds memory to ~rows × samples).
CHUNK_ROWS = 256

#: Axis labels (matplotlib mathtext) of the parameters, as in the paper's Fig. 3.
SYMBOLS: dict[str, str] = {
    "gamma": r"$\gamma$",
    "C": r"$C$",
    "C_a": r"$C_a$",
    "phi": r"$\phi$",
    "delta": r"$\delta$",
    "k_c": r"$k_c$",
    "k_phi": r"$k_\phi$",
    "n": r"$n$",
}

#: Non-positive (or smaller) indices are drawn at this value on the log-scale plot.
PLOT_FLOOR = 1e-12


@dataclass(frozen=True)
class SobolResult:
    """Sobol' indices of the mean resultant force of one dig, per parameter (dimensionless).

    ``S_T``/``S_1`` are the raw total-/first-order estimates (may be slightly negative from
    estimator noise), ``*_conf`` the bootstrap confidence half-widths, ``ranking`` the
    parameter names by descending ``S_T`` (ties in :data:`PARAM_NAMES` order), ``n_base`` the
    base sample size and ``n_evaluations`` the number of model runs (rows of θ).
    """

    S_T: dict[str, float]
    S_T_conf: dict[str, float]
    S_1: dict[str, float]
    S_1_conf: dict[str, float]
    ranking: list[str]
    n_base: int
    n_evaluations: int

    def as_json(self) -> dict:
        """Plain-Python (JSON-serialisable) copy of the result."""
        return {
            "S_T": {k: float(v) for k, v in self.S_T.items()},
            "S_T_conf": {k: float(v) for k, v in self.S_T_conf.items()},
            "S_1": {k: float(v) for k, v in self.S_1.items()},
            "S_1_conf": {k: float(v) for k, v in self.S_1_conf.items()},
            "ranking": list(self.ranking),
            "n_base": int(self.n_base),
            "n_evaluations": int(self.n_evaluations),
        }


def _resolve_bounds(bounds: Mapping | None) -> dict[str, tuple[float, float]]:
    """Full SI bounds per parameter: ``bounds`` overrides :data:`BOUNDS` by name."""
    if bounds is None:
        bounds = {}
    unknown = sorted(set(bounds) - set(PARAM_NAMES))
    if unknown:
        raise ValueError(f"unknown parameter(s) in bounds: {', '.join(unknown)}; expected names from {', '.join(PARAM_NAMES)}")
    resolved: dict[str, tuple[float, float]] = {}
    for name in PARAM_NAMES:
        pair = bounds.get(name, BOUNDS[name])
        try:
            lo, hi = (float(v) for v in pair)
        except (TypeError, ValueError):
            raise ValueError(f"bounds[{name!r}] must be a (low, high) pair of numbers, got {pair!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"bounds[{name!r}] must be finite, got ({lo}, {hi})")
        if lo < 0:
            raise ValueError(f"bounds[{name!r}] must be >= 0 (soil parameters are non-negative), got ({lo}, {hi})")
        if hi < lo:
            raise ValueError(f"bounds[{name!r}] must satisfy low <= high, got ({lo}, {hi})")
        resolved[name] = (lo, hi)
    return resolved


def _check_n_base(n_base) -> int:
    if isinstance(n_base, bool) or not isinstance(n_base, (int, np.integer)):
        raise ValueError(f"n_base must be an integer, got {n_base!r}")
    n_base = int(n_base)
    if n_base < 2 or n_base & (n_base - 1):
        raise ValueError(f"n_base must be a power of two >= 2 (Sobol' sequence balance), got {n_base}")
    return n_base


def mean_resultant_force(record, thetas: SoilParams, w, b, rule: str = beta_mod.DEFAULT_RULE,
                         chunk_rows: int = CHUNK_ROWS) -> np.ndarray:
    """Y per parameter row: the record-mean of F_R = sqrt(F_T² + F_N²) in N.

    ``thetas`` holds M soils: every parameter a 1-D array of length M (one soil per row,
    :meth:`~wlctl.soil.params.SoilParams.unchecked`); returns shape (M,).  Evaluated by
    broadcasting θ as (rows, 1) against the samples as (1, N_s), ``chunk_rows`` rows at a time.
    """
    sample = {k: np.asarray(v, dtype=float)[np.newaxis, :] for k, v in record.sample.items()}
    columns = [np.asarray(v, dtype=float).ravel() for v in thetas.as_tuple()]
    m = len(columns[0])
    if any(len(c) != m for c in columns):
        raise ValueError("all parameter columns must have the same length")
    out = np.empty(m)
    for start in range(0, m, chunk_rows):
        stop = min(start + chunk_rows, m)
        theta = SoilParams.unchecked([c[start:stop, np.newaxis] for c in columns])
        f_t, f_n = soil_forces(sample, theta, w, b, rule)
        f_r = np.hypot(np.broadcast_to(f_t, (stop - start, sample["d"].shape[1])), f_n)
        out[start:stop] = f_r.mean(axis=1)
    return out


def sobol_indices(record, w, b, n_base=1024, seed=0, rule="min_n_gamma", bounds=None, conf_level=0.95,
                  num_resamples=200) -> SobolResult:
    """Total- and first-order Sobol' indices of the record-mean resultant force (module docstring).

    ``record`` is a :class:`~wlctl.soil.record.DigRecord` (only its model inputs are used;
    the measured forces are ignored), ``w``, ``b`` the bucket width and blade thickness in m,
    ``rule`` the β rule, ``bounds`` per-name (low, high) overrides of :data:`BOUNDS` in SI
    units (a point interval fixes that parameter).  ``n_base`` must be a power of two; the
    model is run ``n_base·(D+2)`` times for D free parameters.  Raises ``ValueError`` for bad
    arguments or when Y does not vary (e.g. no sample in contact) and
    :class:`~wlctl.soil.beta.InadmissibleGeometry` when the bounds admit θ with no failure angle.
    """
    from SALib.analyze import sobol as sobol_analyze
    from SALib.sample import sobol as sobol_sample

    n_base = _check_n_base(n_base)
    beta_mod.check_rule(rule)
    if not 0.0 < conf_level < 1.0:
        raise ValueError(f"conf_level must lie in (0, 1), got {conf_level}")
    if isinstance(num_resamples, bool) or not isinstance(num_resamples, (int, np.integer)) or num_resamples < 2:
        raise ValueError(f"num_resamples must be an integer >= 2, got {num_resamples!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    seed = int(seed)
    resolved = _resolve_bounds(bounds)
    if not np.any(np.asarray(record.d) > 0):
        raise ValueError("dig record has no sample in contact (all d <= 0): the force is identically zero")

    free = [name for name in PARAM_NAMES if resolved[name][1] > resolved[name][0]]
    fixed = {name: resolved[name][0] for name in PARAM_NAMES if name not in free}
    if not free:
        raise ValueError("all parameter bounds are single points: nothing to analyse")
    problem = {"num_vars": len(free), "names": list(free), "bounds": [list(resolved[n]) for n in free]}

    x = sobol_sample.sample(problem, n_base, calc_second_order=False, scramble=True, seed=seed)
    thetas = SoilParams.unchecked([x[:, free.index(name)] if name in free else np.full(len(x), fixed[name])
                                   for name in PARAM_NAMES])
    y = mean_resultant_force(record, thetas, w, b, rule)
    if not np.all(np.isfinite(y)):
        raise ValueError("model output is not finite for some parameter rows")
    if np.ptp(y) <= 0.0:
        raise ValueError("model output does not vary over the parameter ranges: indices are undefined")

    with warnings.catch_warnings():
        # SALib warns when a resample happens to be constant; the index is then reported as 0.
        warnings.simplefilter("ignore", UserWarning)
        si = sobol_analyze.analyze(problem, y, calc_second_order=False, conf_level=conf_level,
                                   num_resamples=int(num_resamples), seed=np.random.default_rng(seed))

    def per_name(key: str) -> dict[str, float]:
        values = dict.fromkeys(PARAM_NAMES, 0.0)
        for i, name in enumerate(free):
            values[name] = float(si[key][i])
        return values

    s_t = per_name("ST")
    ranking = sorted(PARAM_NAMES, key=lambda name: -s_t[name])
    return SobolResult(
        S_T=s_t,
        S_T_conf=per_name("ST_conf"),
        S_1=per_name("S1"),
        S_1_conf=per_name("S1_conf"),
        ranking=ranking,
        n_base=n_base,
        n_evaluations=int(len(y)),
    )


def plot_sobol(result: SobolResult, path) -> None:
    """Bar chart PNG of S_T (with S_T_conf error bars) and S_1 per parameter, in ranking order, log y.

    Values ≤ :data:`PLOT_FLOOR` (including negative estimates) are drawn at the floor, and
    error bars are cut at it; the title says so.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(result.ranking)
    s_t = np.array([result.S_T[n] for n in names])
    s_1 = np.array([result.S_1[n] for n in names])
    conf = np.array([max(result.S_T_conf[n], 0.0) for n in names])
    floor = PLOT_FLOOR
    bar_t = np.maximum(s_t, floor)
    bar_1 = np.maximum(s_1, floor)
    lower = np.clip(bar_t - np.maximum(s_t - conf, floor), 0.0, None)
    upper = np.maximum(s_t + conf, floor) - bar_t
    clipped = int(np.sum(s_t <= floor) + np.sum(s_1 <= floor))

    x = np.arange(len(names))
    width = 0.4
    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    try:
        ax.bar(x - width / 2, bar_t, width, yerr=np.vstack([lower, upper]), capsize=3, color="tab:blue",
               label=r"total order $S_T$ ($\pm$ conf.)", zorder=2)
        ax.bar(x + width / 2, bar_1, width, color="tab:orange", label=r"first order $S_1$", zorder=2)
        ax.set_yscale("log")
        ax.set_ylim(floor / 3.0, max(1.5, float(np.max(np.r_[bar_t + upper, bar_1])) * 2.0))
        ax.set_xticks(x, [SYMBOLS[n] for n in names])
        ax.set_xlabel(r"soil parameter $\theta_i$ (ranked by $S_T$)")
        ax.set_ylabel("Sobol' index (log scale)")
        title = rf"Sobol' indices of mean $F_R$ ($N$ = {result.n_base}, {result.n_evaluations} runs)"
        if clipped:
            title += f"\nvalues $\\leq$ {floor:.0e} (incl. negative estimates) drawn at {floor:.0e}"
        ax.set_title(title, fontsize=10)
        ax.grid(axis="y", which="major", alpha=0.3, zorder=0)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(Path(path), dpi=150)
    finally:
        plt.close(fig)


def format_ranking(result: SobolResult) -> str:
    """Aligned text table: rank, parameter, S_T ± conf, S_1 (ranking order)."""
    rows = [(str(i + 1), name, f"{result.S_T[name]:.3e}", f"{result.S_T_conf[name]:.1e}", f"{result.S_1[name]:.3e}")
            for i, name in enumerate(result.ranking)]
    header = ("rank", "param", "S_T", "conf", "S_1")
    widths = [max(len(header[j]), *(len(r[j]) for r in rows)) for j in range(len(header))]

    def line(cells):
        rank, name, s_t, conf, s_1 = cells
        return (f"{rank:>{widths[0]}}  {name:<{widths[1]}}  {s_t:>{widths[2]}} ± {conf:<{widths[3]}}"
                f"  {s_1:>{widths[4]}}").rstrip()

    text = [line(header).replace("±", " "), *(line(r) for r in rows)]
    text.append(f"(n_base = {result.n_base}, {result.n_evaluations} model runs)")
    return "\n".join(text)
