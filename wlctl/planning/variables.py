"""The planner's state and input vectors by name (docs/model.md, paper eqs. 14–17).

State x = [m_p, v_b, ω_b, Φ, x_b, z_b]: payload (kg), tip speed along the bucket (m/s), bucket angular
rate (rad/s), tilt (rad), tip position in the pile frame (m, m).  Input u = [u_l, u_r]: the rates of
v_b (m/s²) and of ω_b (rad/s²).  Index a state array with these: ``x[:, PlanState.X_B]``; build one from
named parts with :func:`vector`.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from typing import TypeVar


class PlanState(enum.IntEnum):
    M_P = 0  # kg
    V_B = 1  # m/s
    OMEGA_B = 2  # rad/s
    TILT = 3  # rad
    X_B = 4  # m
    Z_B = 5  # m


class PlanInput(enum.IntEnum):
    U_L = 0  # m/s²
    U_R = 1  # rad/s²


NX, NU = len(PlanState), len(PlanInput)

K = TypeVar("K", PlanState, PlanInput)
T = TypeVar("T")


def vector(parts: Mapping[K, T]) -> list[T]:
    """The state (or input) vector of ``parts``, one value, array or symbol per member of :class:`PlanState` (or of
    :class:`PlanInput`), in index order."""
    kind = type(next(iter(parts)))
    return [parts[member] for member in kind]
