"""Soil parameter vector θ, its bounds, and the dig environment (SI units throughout).

θ = [γ, C, C_a, φ, δ, k_c, k_φ, n] (paper Sec. III):

======  ==================================  =================  ====================
name    meaning                             unit               identification bound
======  ==================================  =================  ====================
gamma   soil density γ                      kg/m³              [1200, 2500]
C       cohesion                            Pa                 [0, 2500]
C_a     soil–blade adhesion                 Pa                 [0, 2500]
phi     internal friction angle φ           rad                [0, 0.785]
delta   soil–blade (external) friction δ    rad                [0, 0.785]
k_c     Bekker cohesive modulus             N/m^(n+1)          [0, 1e5]   (100 kN)
k_phi   Bekker frictional modulus           N/m^(n+2)          [0, 5e6]   (5000 kN)
n       Bekker sinkage exponent             –                  [0.1, 1.5]
======  ==================================  =================  ====================

The paper prints the k_c bound in N/m^(n+1) but its calibrated k_c = 1.93 kN/m^(n+1) lies outside
[0, 100] N; Bekker's tables (dry sand k_c ≈ 0.99 kN, k_φ ≈ 1.5e3 kN) confirm both bounds are in kN.
wlctl uses kN for both, i.e. the SI bounds above (docs/model.md, "Rough edges").

One type and its two forms.  :class:`SoilParams` is the soil of every public API (identification, the force
model, the planner and its scenario, the worker's job, the recorder, the studies).  Its *vector form*
is θ in :data:`PARAM_NAMES` order (:meth:`SoilParams.as_array` / :meth:`SoilParams.from_array`, and
the CasADi parameter vectors of the planner and of the identification Jacobians); its *dict form*
``{name: value}`` (:meth:`SoilParams.as_dict` / :meth:`SoilParams.from_dict`) is only for the process
boundary: JSON files and the worker's messages.

The model code reads θ by attribute (``theta.delta``) and evaluates on floats, numpy arrays and CasADi
symbols alike.  An instance built by the constructor, ``from_array`` or ``from_dict`` holds one checked
soil (finite floats, all >= 0, γ and n > 0).  :meth:`SoilParams.unchecked` builds an instance from the
vector form *without* the checks, for values the checks cannot or must not judge: CasADi symbols (the
planner's NLP, the symbolic Jacobians), arrays of many soils (the Sobol study), the iterates of the
identification, and bad values a test feeds to the model's own validation
(:func:`wlctl.soil.forces.soil_forces`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np

PARAM_NAMES: tuple[str, ...] = ("gamma", "C", "C_a", "phi", "delta", "k_c", "k_phi", "n")

#: Identification and Sobol bounds in SI units, keyed by parameter name.
BOUNDS: dict[str, tuple[float, float]] = {
    "gamma": (1200.0, 2500.0),
    "C": (0.0, 2500.0),
    "C_a": (0.0, 2500.0),
    "phi": (0.0, 0.785),
    "delta": (0.0, 0.785),
    "k_c": (0.0, 100e3),
    "k_phi": (0.0, 5000e3),
    "n": (0.1, 1.5),
}

#: Unit of each parameter (SI), for reports and config keys.
UNITS: dict[str, str] = {
    "gamma": "kg/m^3",
    "C": "Pa",
    "C_a": "Pa",
    "phi": "rad",
    "delta": "rad",
    "k_c": "N/m^(n+1)",
    "k_phi": "N/m^(n+2)",
    "n": "-",
}

#: Parameters a reduced-order model may fix (paper Sec. III-A).
FIXABLE: tuple[str, ...] = ("phi", "delta", "gamma", "C", "C_a")

#: Standard gravity, m/s².
G = 9.81


def _check_finite(owner: str, values: dict[str, float]) -> None:
    for name, value in values.items():
        if not np.isfinite(value):
            raise ValueError(f"{owner}.{name} must be finite, got {value!r}")


@dataclass(frozen=True)
class SoilParams:
    """One soil: θ in SI units (see module docstring for units, the vector and dict forms, and unchecked instances)."""

    gamma: float
    C: float
    C_a: float
    phi: float
    delta: float
    k_c: float
    k_phi: float
    n: float

    def __post_init__(self) -> None:
        values = asdict(self)
        _check_finite("SoilParams", values)
        for name in PARAM_NAMES:
            if values[name] < 0:
                raise ValueError(f"SoilParams.{name} must be >= 0, got {values[name]!r}")
        if self.gamma == 0 or self.n == 0:
            raise ValueError("SoilParams.gamma and SoilParams.n must be > 0")

    @classmethod
    def unchecked(cls, values: Sequence) -> "SoilParams":
        """θ from its vector form (8 values in :data:`PARAM_NAMES` order) as they are, not checked: floats, numpy
        arrays (one soil per element, broadcast like the samples) or CasADi symbols (module docstring)."""
        if len(values) != len(PARAM_NAMES):
            raise ValueError(f"expected {len(PARAM_NAMES)} soil parameters, got {len(values)}")
        soil = object.__new__(cls)
        for name, value in zip(PARAM_NAMES, values):
            object.__setattr__(soil, name, value)
        return soil

    def as_tuple(self) -> tuple:
        """The vector form as a tuple of the values as they are (floats, arrays or symbols), :data:`PARAM_NAMES` order."""
        return tuple(getattr(self, name) for name in PARAM_NAMES)

    def as_array(self) -> np.ndarray:
        """The vector form as a float array [8] (:data:`PARAM_NAMES` order, SI)."""
        return np.array(self.as_tuple(), dtype=float)

    @classmethod
    def from_array(cls, values) -> "SoilParams":
        """θ from its vector form (:data:`PARAM_NAMES` order, SI), checked."""
        values = np.asarray(values, dtype=float).ravel()
        if values.shape != (len(PARAM_NAMES),):
            raise ValueError(f"expected {len(PARAM_NAMES)} soil parameters, got {values.shape}")
        return cls(**dict(zip(PARAM_NAMES, values.tolist())))

    def as_dict(self) -> dict[str, float]:
        """The dict form ``{name: value}`` (floats, SI), for JSON files and the worker's messages."""
        return {name: float(getattr(self, name)) for name in PARAM_NAMES}

    @classmethod
    def from_dict(cls, values: Mapping[str, float]) -> "SoilParams":
        """θ from its dict form (the inverse of :meth:`as_dict`), checked; ``TypeError`` for a name missing or
        unknown, ``ValueError`` (or ``TypeError``, not a number) for a value the checks reject."""
        return cls(**values)

    def replace(self, **changes: float) -> "SoilParams":
        """A copy with the parameters ``changes`` (name = SI value) changed, checked."""
        return SoilParams(**{**self.as_dict(), **changes})


@dataclass(frozen=True)
class Environment:
    """Tool and pile constants of a dig: bucket width w (m), blade thickness b (m), pile slope α (rad)."""

    w: float
    b: float
    alpha: float

    def __post_init__(self) -> None:
        _check_finite("Environment", asdict(self))
        if self.w <= 0 or self.b <= 0:
            raise ValueError(f"Environment.w and .b must be > 0, got w={self.w}, b={self.b}")
        if not 0.0 <= self.alpha < np.pi / 2:
            raise ValueError(f"Environment.alpha must lie in [0, pi/2) rad, got {self.alpha}")
