"""Soil identification: the three stages of the paper (eqs. 10–13), ROMs, and a stage-4 refinement.

Stages (bounded least squares, scipy ``least_squares`` / trust-region reflective, parameters
scaled to [0, 1] over their bounds, CasADi-generated Jacobians from the shared model):

1. θ₁ = [C_a, δ, k_c, k_φ, n] on F^T, with F·sinδ replaced by F^N_obs·tanδ   (eqs. 10–11)
2. θ₂ = [C, γ, φ] on F_obs = F^N_obs / cosδ*, with C_a*, δ* fixed            (eq. 12)
3. θ₃ = [k_c, k_φ, n] on F^T with all others fixed                            (eq. 13)
4. (wlctl, default on) all free parameters on both channels at once, each residual divided by
   the peak |measured force| of its channel, started from stage 3.
5. (wlctl, with a :class:`Prior` and ``memory`` λ > 0) the MAP fit: stage 4's residual plus the
   prior's, minimising  ½‖r(θ)‖²/σ² + ½ λ (θ − θ_p)ᵀ I_p (θ − θ_p),  where θ_p and I_p are the
   previous estimate and its information matrix (inverse covariance) and σ² the residual variance of
   this dig's stage 4 (m − rank degrees of freedom, times the correlation inflation κ, below).  Started from stage 4's θ and from θ_p; the lower
   cost wins.  The posterior information is I = JᵀJ/σ² + λ I_p, so each dig's information is
   discounted by λ per later dig: λ = 0 forgets (the paper's per-dig fit), λ → 1 remembers every dig
   (the memory holds about 1/(1 − λ) digs).  It is a Gaussian (Laplace) approximation of a
   recursive Bayesian estimate: with λ = 1 and equal noise, two digs fitted one after the other
   agree with the joint fit of both (tested).

A reduced-order model (ROM) fixes any subset of {φ, δ, γ, C, C_a} at nominal values (a soil
config or the previous dig's estimate); fixed parameters drop out of every stage, and a stage
with nothing left to fit is skipped.  Each stage runs from ``starts`` initial guesses: the
first is the current estimate (the nominal soil for stage 1), the others are drawn uniformly
within the bounds from ``numpy.random.default_rng(seed)``; the lowest cost wins, so repeated
runs with the same seed are bit-identical.

A fit that explains (almost) nothing of the measured forces (:func:`fit_problems`: a channel zero throughout, or
an RMSE of at least :data:`MEANINGLESS_FIT` of the measured RMS) is reported with ``success`` False and says why.

Uncertainty: the covariance I⁺, the pseudo-inverse of the information I = JᵀJ/σ² (+ λ I_p with a
prior) of stage 4's data residual at the solution (σ² from that residual, degrees of freedom
m − rank, times the correlation inflation κ of :func:`correlation_inflation`), taken over the
numerically non-zero singular values.  κ matters: on a real dig most of the residual is model
error, smooth in time, and 100 Hz samples of it are not independent; without κ the σ assumed they
were and came out several times too small.  The result keeps I
(:attr:`IdentificationResult.information`, SI) for the next dig's prior (:meth:`~IdentificationResult.as_prior`).
Each free parameter is flagged (:attr:`IdentificationResult.flags`) when it sits on a bound, is not
identifiable, or its σ spans its bounds.  A parameter with weight in the null space is reported as not
identifiable (standard error ``None``); k_c and k_φ always are, from one blade thickness b,
since they enter only as k_eq = k_c/b + k_φ, whose standard error is reported instead.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from .beta import DEFAULT_RULE, check_rule
from .beta import solve as solve_beta
from .derivatives import MappedModel, Output
from .forces import soil_forces
from .params import BOUNDS, FIXABLE, PARAM_NAMES, SoilParams
from .record import DigRecord

STAGE_PARAMS: dict[int, tuple[str, ...]] = {
    1: ("C_a", "delta", "k_c", "k_phi", "n"),
    2: ("C", "gamma", "phi"),
    3: ("k_c", "k_phi", "n"),
}
#: Singular values below this fraction of the largest mark non-identifiable directions.
RANK_TOL = 1e-9
#: Eigenvalues of a scaled information matrix below this fraction of the largest are round-off (a null direction such
#: as k_c/k_φ's, once squared into an information matrix, comes back at about 1e-16 of the largest).
EIGEN_TOL = 1e-12
_NULL_WEIGHT = 1e-3
#: A fit with an RMSE of at least this fraction of the measured force's RMS on a channel explains less than
#: 1 − 0.9² = 19 % of its mean square: no better than predicting zero force, so not a soil estimate.
MEANINGLESS_FIT = 0.9
_LSQ = dict(method="trf", ftol=1e-12, xtol=1e-12, gtol=1e-12, max_nfev=100)


@dataclass(frozen=True)
class IdentifyOptions:
    """Identification settings: β rule, ROM fixed set, multistart, stage-4 switch, bounds (SI)."""

    rule: str = DEFAULT_RULE
    fixed: tuple[str, ...] = ()
    starts: int = 1
    seed: int = 0
    refine: bool = True
    memory: float = 0.0  # λ of stage 5 (module docstring), in [0, 1]; 0 = no prior is used
    bounds: dict[str, tuple[float, float]] = field(default_factory=lambda: dict(BOUNDS))
    compiled: bool = True  # Jacobians from the compiled library when this process has it (derivatives.evaluation)

    def __post_init__(self) -> None:
        check_rule(self.rule)
        unknown = [name for name in self.fixed if name not in FIXABLE]
        if unknown:
            raise ValueError(f"cannot fix {', '.join(unknown)}: a ROM fixes a subset of {', '.join(FIXABLE)}")
        if len(set(self.fixed)) != len(self.fixed):
            raise ValueError(f"fixed parameters repeated: {self.fixed}")
        if self.starts < 1:
            raise ValueError(f"starts must be >= 1, got {self.starts}")
        if not 0.0 <= self.memory <= 1.0:
            raise ValueError(f"memory must be in [0, 1], got {self.memory}")
        if self.memory > 0 and not self.refine:
            raise ValueError("memory > 0 needs refine: the MAP fit (stage 5) extends stage 4")
        for name in PARAM_NAMES:
            lo, hi = self.bounds[name]
            if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
                raise ValueError(f"bounds of {name} must be finite with lo < hi, got {(lo, hi)}")


@dataclass(frozen=True, eq=False)
class Prior:
    """A previous estimate as the Gaussian prior of stage 5: θ_p and its information matrix I_p (the inverse
    covariance; SI units, rows and columns in :data:`PARAM_NAMES` order, zero where the data said nothing)."""

    theta: SoilParams
    information: np.ndarray  # [8, 8]

    def __post_init__(self) -> None:
        info = np.array(self.information, dtype=float)
        k = len(PARAM_NAMES)
        if info.shape != (k, k) or not np.all(np.isfinite(info)):
            raise ValueError(f"a prior's information must be a finite {k}x{k} matrix, got shape {info.shape}")
        scale = float(np.max(np.abs(info), initial=0.0))
        if not np.allclose(info, info.T, rtol=0, atol=1e-9 * scale):
            raise ValueError("a prior's information must be symmetric")
        if scale > 0 and float(np.min(np.linalg.eigvalsh(info))) < -1e-9 * scale:
            raise ValueError("a prior's information must be positive semi-definite")
        object.__setattr__(self, "information", 0.5 * (info + info.T))


@dataclass(frozen=True)
class StageResult:
    stage: int
    params: tuple[str, ...]
    wall_s: float
    cost: float  # ½‖r‖² of the stage's residual, each channel divided by its peak |F_obs|
    rmse_F_T: float  # N, of the full model after this stage
    rmse_F_N: float
    success: bool
    status: str
    nfev: int

    def as_json(self) -> dict:
        return {"stage": self.stage, "params": list(self.params), "wall_s": self.wall_s, "cost": self.cost,
                "rmse_F_T": self.rmse_F_T, "rmse_F_N": self.rmse_F_N, "success": self.success,
                "status": self.status, "nfev": self.nfev}


@dataclass(frozen=True)
class IdentificationResult:
    theta: SoilParams
    fixed: tuple[str, ...]
    rule: str
    w: float
    b: float
    stages: tuple[StageResult, ...]
    rmse: dict[str, float]  # N
    nrmse: dict[str, float]  # rmse / peak |F_obs|
    stderr: dict[str, float | None]  # SI; None = not identifiable from this dig
    k_eq: float  # k_c/b + k_phi, N/m^(n+2)
    k_eq_stderr: float | None
    notes: tuple[str, ...]
    n_samples: int
    wall_s: float
    fit_problems: tuple[str, ...] = ()  # why the fit is meaningless (:func:`fit_problems`); empty: it is not
    information: np.ndarray | None = None  # [8, 8] SI, the posterior I (module docstring); zero for fixed ones
    memory: float = 0.0  # λ of the prior used (0: none was)
    flags: dict[str, tuple[str, ...]] = field(default_factory=dict)  # free name → "at_lower_bound",
    #   "at_upper_bound", "not_identifiable", "sigma_spans_bounds" (absent: none; :func:`_flags`)

    @property
    def success(self) -> bool:
        """Every stage converged and the fit means something (no :attr:`fit_problems`)."""
        return all(stage.success for stage in self.stages) and not self.fit_problems

    def as_prior(self) -> Prior:
        """This estimate as the next dig's prior."""
        return Prior(self.theta, self.information)

    def as_json(self) -> dict:
        return {
            "theta": self.theta.as_dict(), "fixed": list(self.fixed), "rule": self.rule,
            "information": None if self.information is None else self.information.tolist(), "memory": self.memory,
            "flags": {name: list(flags) for name, flags in self.flags.items()},
            "environment": {"w": self.w, "b": self.b},
            "stages": [s.as_json() for s in self.stages], "rmse": self.rmse, "nrmse": self.nrmse,
            "stderr": self.stderr, "k_eq": self.k_eq, "k_eq_stderr": self.k_eq_stderr,
            "notes": list(self.notes), "fit_problems": list(self.fit_problems), "success": self.success, "n_samples": self.n_samples, "wall_s": self.wall_s,
        }


class _Problem:
    """One dig's data, the mapped model and the residuals of every stage."""

    def __init__(self, record: DigRecord, w: float, b: float, options: IdentifyOptions):
        self.record = record
        self.options = options
        self.model = MappedModel({**record.sample, "F_N_obs": record.F_N}, w, b, options.rule, options.compiled)
        self.peak_t = max(float(np.max(np.abs(record.F_T))), 1e-9)
        self.peak_n = max(float(np.max(np.abs(record.F_N))), 1e-9)
        self.lo = np.array([options.bounds[n][0] for n in PARAM_NAMES])
        self.hi = np.array([options.bounds[n][1] for n in PARAM_NAMES])
        self.prior_rows: tuple[np.ndarray, np.ndarray] | None = None  # stage 5: (P, θ_p), residual P·(θ − θ_p)

    def _channels(self, stage: int, delta_star: float):
        """[(model output, observed force, scale)] whose scaled differences make up the residual of ``stage``:
        stage 1 F^T with F^N_obs·tanδ (eq. 10), stage 2 F against F_obs = F^N_obs / cosδ* (eq. 12), stage 3 F^T
        (eq. 13), stage 4 F^T and F^N."""
        rec = self.record
        if stage == 1:
            return [(Output.F_T_STAGE1, rec.F_T, self.peak_t)]
        if stage == 2:
            return [(Output.F_WEDGE, rec.F_N / np.cos(delta_star), self.peak_n)]
        if stage == 3:
            return [(Output.F_T, rec.F_T, self.peak_t)]
        return [(Output.F_T, rec.F_T, self.peak_t), (Output.F_N, rec.F_N, self.peak_n)]  # stages 4 and 5

    def residual(self, stage: int, theta: np.ndarray, delta_star: float) -> np.ndarray:
        """Residual of ``stage``, dimensionless (forces over the channel peak); stage 5's ends with the prior's rows."""
        values = self.model.values(theta)
        parts = [(values[row] - obs) / scale for row, obs, scale in self._channels(stage, delta_star)]
        if stage == 5:
            rows, theta_p = self.prior_rows
            parts.append(rows @ (theta - theta_p))
        return np.concatenate(parts)

    def residual_jacobian(self, stage: int, theta: np.ndarray, delta_star: float) -> np.ndarray:
        parts = [self.model.jacobian(theta, row) / scale for row, _, scale in self._channels(stage, delta_star)]
        if stage == 5:
            parts.append(self.prior_rows[0])
        return np.concatenate(parts)

    def rmse(self, theta: np.ndarray) -> tuple[float, float]:
        values = self.model.values(theta)
        return (float(np.sqrt(np.mean((values[Output.F_T] - self.record.F_T) ** 2))),
                float(np.sqrt(np.mean((values[Output.F_N] - self.record.F_N) ** 2))))

    def fit(self, stage: int, theta: np.ndarray, free: list[int], starts: int, rng: np.random.Generator,
            also: Sequence[np.ndarray] = ()):
        """The best of least-squares fits of ``stage`` over the ``free`` indices from ``theta``, from ``starts`` − 1
        random guesses and from the free entries of each full vector in ``also``."""
        lo, span = self.lo[free], self.hi[free] - self.lo[free]
        delta_star = float(theta[PARAM_NAMES.index("delta")])

        def unpack(u):
            full = theta.copy()
            full[free] = lo + u * span
            return full

        def fun(u):
            return self.residual(stage, unpack(u), delta_star)

        def jac(u):
            return self.residual_jacobian(stage, unpack(u), delta_star)[:, free] * span

        guesses = [np.clip((theta[free] - lo) / span, 0.0, 1.0)]
        guesses += [rng.uniform(0.0, 1.0, len(free)) for _ in range(starts - 1)]
        guesses += [np.clip((start[free] - lo) / span, 0.0, 1.0) for start in also]
        best = None
        for u0 in guesses:
            sol = least_squares(fun, u0, jac=jac, bounds=(0.0, 1.0), **_LSQ)
            if best is None or sol.cost < best.cost:
                best = sol
        return unpack(best.x), best


def identify(record: DigRecord, w: float, b: float, nominal: SoilParams,
             options: IdentifyOptions = IdentifyOptions(), prior: Prior | None = None) -> IdentificationResult:
    """Identify θ from one dig's measured forces; ``nominal`` supplies fixed values and the first guess.  With a
    ``prior`` and ``options.memory`` > 0, stage 5 (the MAP fit, module docstring) follows stage 4."""
    t_start = time.perf_counter()
    problem = _Problem(record, w, b, options)
    rng = np.random.default_rng(options.seed)
    fixed = set(options.fixed)
    theta = np.clip(nominal.as_array(), problem.lo, problem.hi)
    for name in fixed:  # fixed values stay exactly nominal, even outside the bounds
        theta[PARAM_NAMES.index(name)] = getattr(nominal, name)
    plan = [(k, [n for n in STAGE_PARAMS[k] if n not in fixed]) for k in (1, 2, 3)]
    if options.refine:
        plan.append((4, [n for n in PARAM_NAMES if n not in fixed]))
    free_names = [n for n in PARAM_NAMES if n not in fixed]
    memory = options.memory if prior is not None and free_names else 0.0
    if memory > 0:
        plan.append((5, free_names))
    stages = []
    for stage, names in plan:
        if not names:
            continue
        t0 = time.perf_counter()
        free = [PARAM_NAMES.index(n) for n in names]
        also = ()
        if stage == 5:
            sigma = _residual_sigma(*_stage4_residual(problem, theta, free))
            problem.prior_rows = (sigma * np.sqrt(memory) * information_root(prior.information, problem.hi - problem.lo),
                                  prior.theta.as_array())
            also = (np.clip(prior.theta.as_array(), problem.lo, problem.hi),)
        theta, sol = problem.fit(stage, theta, free, options.starts if stage < 4 else 1, rng, also)
        rmse_t, rmse_n = problem.rmse(theta)
        stages.append(StageResult(stage, tuple(names), time.perf_counter() - t0, float(sol.cost), rmse_t, rmse_n,
                                  bool(sol.success), str(sol.message), int(sol.nfev)))
    stderr, k_eq_stderr, information = _uncertainty(
        problem, theta, free_names, b, *((memory * prior.information, sigma) if memory > 0 else ()))
    soil = SoilParams.from_array(theta)
    rmse_t, rmse_n = problem.rmse(theta)
    return IdentificationResult(
        theta=soil, fixed=tuple(n for n in PARAM_NAMES if n in fixed), rule=options.rule, w=w, b=b,
        stages=tuple(stages), rmse={"F_T": rmse_t, "F_N": rmse_n},
        nrmse={"F_T": rmse_t / problem.peak_t, "F_N": rmse_n / problem.peak_n},
        stderr=stderr, k_eq=soil.k_c / b + soil.k_phi, k_eq_stderr=k_eq_stderr,
        notes=tuple(_notes(problem, soil, free_names, stderr, k_eq_stderr, b, options)),
        n_samples=len(record), wall_s=time.perf_counter() - t_start,
        fit_problems=tuple(fit_problems(record, {"F_T": rmse_t, "F_N": rmse_n})),
        information=information, memory=memory, flags=_flags(soil, free_names, stderr, options),
    )


def unconverged(identification: dict) -> list[str]:
    """What of an identification (its :meth:`IdentificationResult.as_json`) did not converge: "stage K: <the
    solver's message> (<residual evaluations>)" per stage that stopped short, then each of its fit problems; [] when
    it converged.  For the reports of the worker's identification (digs.jsonl, the demo) across the process pipe."""
    stages = [f"stage {s['stage']}: {s['status']} ({s['nfev']} evaluations)" for s in identification.get("stages", ())
              if not s["success"]]
    return stages + list(identification.get("fit_problems", ()))


def fit_problems(record: DigRecord, rmse: dict[str, float]) -> list[str]:
    """Why a fit of ``record`` with RMSE ``rmse`` (N, per channel) is meaningless, or []: a channel whose measured
    force is zero throughout has nothing to fit; one whose RMSE is at least :data:`MEANINGLESS_FIT` of the
    measured RMS is fitted no better than by zero force."""
    problems = []
    for channel in ("F_T", "F_N"):
        rms = float(np.sqrt(np.mean(getattr(record, channel) ** 2)))
        if rms == 0.0:
            problems.append(f"the measured {channel} is zero in every sample: there is no force to fit")
        elif rmse[channel] >= MEANINGLESS_FIT * rms:
            problems.append(f"the fit explains almost nothing of {channel}: its RMSE {rmse[channel]:.4g} N is "
                            f"{100 * rmse[channel] / rms:.0f} % of the measured RMS {rms:.4g} N "
                            f"(>= {100 * MEANINGLESS_FIT:.0f} %: no better than zero force)")
    return problems


def _stage4_residual(problem: _Problem, theta: np.ndarray, free: list[int]):
    """Stage 4's residual at ``theta``, its Jacobian over the ``free`` parameters (SI) and their bound spans."""
    delta_star = float(theta[PARAM_NAMES.index("delta")])
    span = problem.hi[free] - problem.lo[free]
    return problem.residual(4, theta, delta_star), problem.residual_jacobian(4, theta, delta_star)[:, free], span


def _residual_sigma(r: np.ndarray, jac: np.ndarray, span: np.ndarray) -> float:
    """σ of a residual ``r`` with Jacobian ``jac`` (SI columns of bound ``span``): sqrt(κ ‖r‖² / (m − rank)), rank
    that of the scaled Jacobian (at least 1 dof), κ the correlation inflation (:func:`correlation_inflation`)."""
    s = np.linalg.svd(jac * span, compute_uv=False)
    rank = int(np.count_nonzero(s > RANK_TOL * s[0])) if s.size and s[0] > 0 else 0
    return float(np.sqrt(correlation_inflation(r, 2) * float(r @ r) / max(r.size - rank, 1)))


def correlation_inflation(r: np.ndarray, channels: int) -> float:
    """κ = (1 + ρ)/(1 − ρ): the factor by which serially correlated residuals inflate the variance of a least-squares
    estimate over white ones (AR(1) approximation; ρ the lag-1 autocorrelation of ``r``, the mean over its
    ``channels`` equal parts, clipped to [0, 0.999]: 1 for white noise, about 2/(1 − ρ) when model error makes
    neighbouring samples alike).  The effective number of independent samples is m/κ."""
    rho = []
    for part in np.split(np.asarray(r, dtype=float), channels):
        energy = float(part @ part)
        rho.append(float(part[1:] @ part[:-1]) / energy if energy > 0 else 0.0)
    mean = min(max(float(np.mean(rho)), 0.0), 0.999)
    return (1.0 + mean) / (1.0 - mean)


def information_root(information: np.ndarray, span: np.ndarray) -> np.ndarray:
    """U with UᵀU = ``information`` (SI), from the eigen-decomposition of the scaled matrix diag(span)·I·diag(span),
    whose entries are alike (in SI they span 13 decades); eigenvalues below :data:`EIGEN_TOL` of the largest are
    taken as zero, so a null direction of the data stays one."""
    e, v = np.linalg.eigh(information * np.outer(span, span))
    top = float(np.max(e, initial=0.0))
    e = np.where(e > EIGEN_TOL * top, e, 0.0) if top > 0 else np.zeros_like(e)
    return (np.sqrt(e)[:, None] * v.T) / span


def _uncertainty(problem: _Problem, theta: np.ndarray, free_names: Sequence[str], b: float,
                 prior_information: np.ndarray | None = None, sigma: float | None = None):
    """Standard errors (SI) of the free parameters, None where not identifiable; that of k_eq; and the information
    I = JᵀJ/σ² (+ the prior's λ·I_p) as an [8, 8] SI matrix (zero rows and columns for fixed parameters).  σ is
    stage 5's weighting σ when given (the MAP cost's Hessian), else that of stage 4's data residual at ``theta``."""
    free = [PARAM_NAMES.index(n) for n in free_names]
    r, jac, span = _stage4_residual(problem, theta, free)
    sigma2 = (sigma if sigma is not None else _residual_sigma(r, jac, span)) ** 2
    whitened = jac / np.sqrt(sigma2) if sigma2 > 0 else jac
    if prior_information is not None:
        whitened = np.vstack([whitened, information_root(prior_information[np.ix_(free, free)], span)])
    information = np.zeros((len(PARAM_NAMES), len(PARAM_NAMES)))
    information[np.ix_(free, free)] = whitened.T @ whitened
    _, s, vt = np.linalg.svd(whitened * span, full_matrices=False)
    keep = s > RANK_TOL * s[0] if s.size and s[0] > 0 else np.zeros(s.shape, bool)
    v_keep, v_null = vt[keep].T, vt[~keep].T
    cov_u = (v_keep / s[keep] ** 2) @ v_keep.T
    cov = cov_u * np.outer(span, span)
    null_weight = np.linalg.norm(v_null, axis=1) if v_null.size else np.zeros(len(free))
    stderr = {name: (None if null_weight[i] > _NULL_WEIGHT else float(np.sqrt(max(cov[i, i], 0.0))))
              for i, name in enumerate(free_names)}
    grad = np.array([1.0 / b if n == "k_c" else 1.0 if n == "k_phi" else 0.0 for n in free_names])
    k_eq_stderr = None
    if grad.any():
        null_part = float(np.linalg.norm(v_null.T @ (grad * span))) if v_null.size else 0.0
        if null_part <= _NULL_WEIGHT * float(np.linalg.norm(grad * span)):
            k_eq_stderr = float(np.sqrt(max(grad @ cov @ grad, 0.0)))
    return stderr, k_eq_stderr, information


def _flags(soil: SoilParams, free_names: Sequence[str], stderr: dict, options: IdentifyOptions) -> dict:
    """Free parameter → its flags: ``at_lower_bound``/``at_upper_bound`` (:func:`at_bound`), ``not_identifiable``
    (no standard error: no independent influence on the forces), ``sigma_spans_bounds`` (2σ at least the width of
    its bounds: the dig does not tell it within them); parameters without a flag are absent."""
    flags = {}
    for name in free_names:
        lo, hi = options.bounds[name]
        value = getattr(soil, name)
        found = []
        if at_bound(value, (lo, hi)):
            found.append("at_lower_bound" if abs(value - lo) <= abs(value - hi) else "at_upper_bound")
        if stderr[name] is None:
            found.append("not_identifiable")
        elif 2.0 * stderr[name] >= hi - lo:
            found.append("sigma_spans_bounds")
        if found:
            flags[name] = tuple(found)
    return flags


def _notes(problem, soil, free_names, stderr, k_eq_stderr, b, options) -> list[str]:
    notes = []
    if "k_c" in free_names and "k_phi" in free_names:
        se = "" if k_eq_stderr is None else f" ± {k_eq_stderr:.4g}"
        notes.append(f"k_c and k_phi enter F^T only through k_eq = k_c/b + k_phi (b = {b} m): they are not separately "
                     f"identifiable from one blade thickness; k_eq = {soil.k_c / b + soil.k_phi:.6g}{se} N/m^(n+2)")
    if "gamma" in free_names and stderr.get("gamma") is None:
        sample = problem.record.sample
        sol = solve_beta(options.rule, sample, soil, problem.model.w)
        contact = sample["d"] > 0
        share = float(np.mean(sol.upper[contact] == 1)) if contact.any() else 1.0
        notes.append(f"gamma is not identifiable from this dig: N_gamma = 0 (beta = pi/2 - alpha) on {100 * share:.0f} % "
                     f"of contact samples, so the self-weight term vanishes")
    for name in free_names:
        if stderr[name] is None and name not in ("k_c", "k_phi", "gamma"):
            notes.append(f"{name} is not identifiable from this dig (no independent influence on the forces)")
        lo, hi = options.bounds[name]
        value = getattr(soil, name)
        if at_bound(value, (lo, hi)):
            notes.append(f"{name} = {value:.6g} is at its bound [{lo:g}, {hi:g}]")
    return notes


def at_bound(value: float, bounds: tuple[float, float]) -> bool:
    """Whether an identified ``value`` sits on one of its ``bounds`` (lo, hi), to 1e-9 of their span."""
    lo, hi = bounds
    return bool(np.isclose(value, lo, rtol=0, atol=1e-9 * (hi - lo)) or np.isclose(value, hi, rtol=0, atol=1e-9 * (hi - lo)))


def predict(record: DigRecord, theta: SoilParams, w: float, b: float, rule: str = DEFAULT_RULE):
    """Predicted (F^T, F^N) in N for every sample of ``record`` (its measured forces are ignored)."""
    return soil_forces(record.sample, theta, w, b, rule)
