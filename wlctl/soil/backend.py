"""Array-backend shim so that one model source evaluates on numpy arrays and CasADi symbols.

Every function of the soil model takes its elementwise maths from :func:`ops`, which returns
the numpy namespace for numbers/arrays and a CasADi namespace for ``SX``/``MX``/``DM`` values.
Only the handful of operations the model needs are mapped; anything else is a bug.
"""

from __future__ import annotations

import types

import numpy as np


def _is_casadi(value) -> bool:
    return type(value).__module__.startswith("casadi")


def _numpy_ops() -> types.SimpleNamespace:
    return types.SimpleNamespace(
        symbolic=False,
        sin=np.sin,
        cos=np.cos,
        tan=np.tan,
        atan=np.arctan,
        sqrt=np.sqrt,
        power=np.power,
        fmax=np.maximum,
        fmin=np.minimum,
        where=np.where,
        pi=np.pi,
        vertcat=np.concatenate,
    )


def _casadi_ops() -> types.SimpleNamespace:
    import casadi as ca

    return types.SimpleNamespace(
        symbolic=True,
        sin=ca.sin,
        cos=ca.cos,
        tan=ca.tan,
        atan=ca.atan,
        sqrt=ca.sqrt,
        power=lambda x, y: x**y,
        fmax=ca.fmax,
        fmin=ca.fmin,
        where=ca.if_else,
        pi=np.pi,
        vertcat=lambda parts: ca.vertcat(*parts),
    )


_NUMPY = _numpy_ops()
_CASADI = None


def ops(*values) -> types.SimpleNamespace:
    """Return the maths namespace for ``values``: CasADi if any of them is a CasADi object."""
    global _CASADI
    if any(_is_casadi(v) for v in values):
        if _CASADI is None:
            _CASADI = _casadi_ops()
        return _CASADI
    return _NUMPY
