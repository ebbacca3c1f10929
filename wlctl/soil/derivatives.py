"""CasADi-generated per-sample values and Jacobians of the shared force model, mapped over a dig.

The model of :mod:`wlctl.soil.forces` is evaluated once on CasADi symbols (for one sample,
with β an input) and differentiated symbolically; the resulting function is mapped over the
samples of a dig.  β itself is solved numerically (:mod:`wlctl.soil.beta`); its dependence on
θ enters the total Jacobian through the implicit-function theorem (:meth:`MappedModel.jacobian`).
"""

from __future__ import annotations

import enum
import functools

import casadi as ca
import numpy as np

from .. import compiled
from . import beta as beta_mod
from .backend import ops
from .fee import blade_forces
from .forces import SAMPLE_FIELDS, forces_at
from .params import PARAM_NAMES, SoilParams

#: Per-sample inputs of the mapped function: the model sample plus the observed normal force.
INPUT_FIELDS: tuple[str, ...] = (*SAMPLE_FIELDS, "F_N_obs")


class Output(enum.IntEnum):
    """The rows of :meth:`MappedModel.values` (and ``row`` of :meth:`MappedModel.jacobian`), all in N."""

    F_T_STAGE1 = 0  # F^T with F·sinδ replaced by F^N_obs·tanδ: stage 1 (eqs. 1, 10)
    F_T = 1  # tangential tip force F^T (eq. 1)
    F_N = 2  # normal tip force F^N (eq. 2)
    F_WEDGE = 3  # net blade force on the failure wedge F (eq. 4)


def _values(data, theta, w, b, beta):
    """The :class:`Output` rows of every sample, in that order (numpy or CasADi, like the model)."""
    f_t, f_n, f_wedge = forces_at(data, theta, w, b, beta)
    # Stage 1 (eq. 10): F reconstructed from the measured normal force, F·sinδ = F^N_obs·tanδ.
    f_t1, _ = blade_forces(data["d"], data["L_t"], w, b, theta, data["F_N_obs"] / ops(f_t).cos(theta.delta))
    return f_t1, f_t, f_n, f_wedge


def _symbols():
    theta_sym = ca.SX.sym("theta", len(PARAM_NAMES))
    beta = ca.SX.sym("beta")
    data = ca.SX.sym("data", len(INPUT_FIELDS))
    consts = ca.SX.sym("consts", 2)  # w, b
    theta = SoilParams.unchecked(ca.vertsplit(theta_sym))
    sample = dict(zip(INPUT_FIELDS, ca.vertsplit(data)))
    return [theta_sym, beta, data, consts], theta, sample, consts[0], consts[1]


_INPUT_NAMES = ["theta", "beta", "data", "consts"]


@functools.lru_cache(maxsize=None)
def _output_jacobian(row: Output) -> ca.Function:
    """Per-sample (dy/dθ, dy/dβ) of output ``row``."""
    inputs, theta, sample, w, b = _symbols()
    y = _values(sample, theta, w, b, inputs[1])[row]
    return ca.Function(f"d_{row.name}", inputs, [ca.densify(ca.jacobian(y, inputs[0])), ca.densify(ca.jacobian(y, inputs[1]))],
                       _INPUT_NAMES, ["dy_dtheta", "dy_dbeta"])


@functools.lru_cache(maxsize=None)
def _rule_curvature(rule: str) -> ca.Function:
    """Per-sample (g_ββ, g_βθ) of the rule objective g, for the implicit derivative of an interior β*."""
    inputs, theta, sample, w, _ = _symbols()
    g_beta = ca.jacobian(beta_mod.rule_objective(rule, inputs[1], sample, theta, w), inputs[1])
    return ca.Function(f"curvature_{rule}", inputs,
                       [ca.densify(ca.jacobian(g_beta, inputs[1])), ca.densify(ca.jacobian(g_beta, inputs[0]))],
                       _INPUT_NAMES, ["g_bb", "g_btheta"])


def library() -> compiled.Library:
    """Every per-sample function of the identification (each :class:`Output`'s Jacobian, each rule's curvature) as
    one compiled library (:mod:`wlctl.compiled`)."""
    return compiled.Library("identification", [*(_output_jacobian(row) for row in Output),
                                                *(_rule_curvature(rule) for rule in beta_mod.RULES)])


@functools.lru_cache(maxsize=1)
def _loaded() -> tuple[dict[str, ca.Function] | None, compiled.Library]:
    lib = library()
    return lib.load(), lib


def evaluation() -> str:
    """How this process evaluates the per-sample functions: "compiled <library path>", or "casadi (<why not
    compiled>)".  The first call loads the compiled library, building it if the cache has none (:mod:`wlctl.compiled`);
    the planning worker calls it during its set-up."""
    functions, lib = _loaded()
    return f"compiled {lib.path}" if functions is not None else f"casadi ({lib.error})"


def _per_sample(f: ca.Function, use_library: bool) -> ca.Function:
    functions = _loaded()[0] if use_library else None
    return f if functions is None else functions[f.name()]


class _MappedCall:
    """A per-sample function of :func:`_symbols`' inputs mapped over a dig's n samples and evaluated in place through a
    CasADi buffer (``Function.buffer``): θ and (w, b) are shared by every sample (the map's non-repeated inputs), the
    per-sample data (``samples``: :data:`INPUT_FIELDS` of each sample in turn, the column-major layout of a
    [fields, n] matrix; read only, so one array serves every function of a dig) are set once, and each output is
    written into a numpy array of its values, sample after sample.  The numbers are those of calling the map with
    numpy arguments; the buffer only saves the conversions, which cost more than the evaluation
    (tools/bench_identify.py)."""

    def __init__(self, per_sample: ca.Function, n: int, samples: np.ndarray, consts: tuple[float, float]):
        self._map = per_sample.map(f"{per_sample.name()}_map", "serial", n, [0, 3], [])
        self._theta = np.zeros(len(PARAM_NAMES))
        self._beta = np.zeros(n)
        self._data = samples
        self._consts = np.array(consts, dtype=float)
        self.out = tuple(np.zeros(self._map.nnz_out(i)) for i in range(self._map.n_out()))
        # CasADi keeps raw pointers to these arrays (written in place only, never rebound) and the evaluation holds a
        # raw pointer to the buffer: all of them live as long as this object
        self._buffer, self._evaluate = self._map.buffer()
        for i, array in enumerate((self._theta, self._beta, self._data, self._consts)):
            self._buffer.set_arg(i, memoryview(array))
        for i, array in enumerate(self.out):
            self._buffer.set_res(i, memoryview(array))

    def __call__(self, theta: np.ndarray, beta: np.ndarray) -> tuple[np.ndarray, ...]:
        """The outputs at θ [8] and β [n] (arrays owned by this object, overwritten by the next call)."""
        self._theta[:] = theta
        self._beta[:] = beta
        self._evaluate()
        if self._buffer.ret() != 0:
            raise RuntimeError(f"{self._map.name()}: the evaluation failed (return code {self._buffer.ret()})")
        return self.out


class MappedModel:
    """The model (numpy) and its CasADi Jacobians over one dig's samples (``data``: dict of arrays of length N); the
    Jacobians from the compiled library (:func:`evaluation`) unless ``use_library`` is False or it is not available."""

    def __init__(self, data: dict[str, np.ndarray], w: float, b: float, rule: str, use_library: bool = True):
        beta_mod.check_rule(rule)
        self.rule = rule
        self.w, self.b = float(w), float(b)
        self.data = {k: np.asarray(data[k], dtype=float) for k in INPUT_FIELDS}
        self.n = len(self.data["d"])
        samples = np.column_stack([self.data[k] for k in INPUT_FIELDS]).ravel()  # sample after sample (_MappedCall)
        consts = (self.w, self.b)
        self._row_jacobians = [_MappedCall(_per_sample(_output_jacobian(row), use_library), self.n, samples, consts)
                               for row in Output]
        self._curvature = _MappedCall(_per_sample(_rule_curvature(rule), use_library), self.n, samples, consts)
        self._key: bytes | None = None

    def _at(self, theta: np.ndarray) -> None:
        key = theta.tobytes()
        if key != self._key:
            self._key, self._theta, self._jac, self._dbeta = key, theta.copy(), {}, None
            soil = SoilParams.unchecked(theta)
            self._beta = beta_mod.solve(self.rule, self.data, soil, self.w)
            self._y = np.vstack(_values(self.data, soil, self.w, self.b, self._beta.beta))

    def values(self, theta: np.ndarray) -> np.ndarray:
        """values[4, N] (rows :class:`Output`) at θ (SI, :data:`PARAM_NAMES` order), numpy; memoised on θ."""
        self._at(np.asarray(theta, dtype=float))
        return self._y

    def jacobian(self, theta: np.ndarray, row: Output) -> np.ndarray:
        """Total Jacobian [N, 8] of output ``row`` in θ, β's dependence on θ included; memoised on θ."""
        self._at(np.asarray(theta, dtype=float))
        if row not in self._jac:
            dy_dth, dy_db = self._row_jacobians[row](self._theta, self._beta.beta)
            jac = dy_dth.reshape(self.n, len(PARAM_NAMES))
            if row != Output.F_T_STAGE1:  # that one does not depend on β
                jac = jac + dy_db.reshape(self.n, 1) * self._beta_gradient()
            else:
                jac = jac.copy()
            self._jac[row] = jac
        return self._jac[row]

    def _beta_gradient(self) -> np.ndarray:
        if self._dbeta is None:
            g_bb = g_bth = None
            if np.any((self._beta.upper == 0) & ~self._beta.lower):
                g_bb, g_bth = self._curvature(self._theta, self._beta.beta)
                g_bth = g_bth.reshape(self.n, len(PARAM_NAMES))
            self._dbeta = self.beta_gradient(self._beta, g_bb, g_bth, self.n)
        return self._dbeta

    @staticmethod
    def beta_gradient(solution: beta_mod.BetaSolution, g_bb, g_bth, n: int) -> np.ndarray:
        """dβ*/dθ per sample [N, 8].

        At β = π/2 − α or β = β_min: 0.  At the S-margin β = π − ε − (ρ+δ+φ): −1 in δ and φ.
        Interior minimum of the rule objective g: −g_βθ / g_ββ (implicit-function theorem).
        """
        grad = np.zeros((n, len(PARAM_NAMES)))
        interior = (solution.upper == 0) & ~solution.lower
        if np.any(interior):
            grad[interior] = -g_bth[interior] / g_bb[interior, None]
        margin = solution.upper == 2
        grad[margin, PARAM_NAMES.index("delta")] = -1.0
        grad[margin, PARAM_NAMES.index("phi")] = -1.0
        return grad
