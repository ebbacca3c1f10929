"""The pile surface the planner plans on: heights on a fixed grid of the plan frame, a parameter of the NLP
(docs/planner.md, "The pile profile").

Plan frame: the pile frame of docs/model.md (x into the pile, z up) translated to the plan's origin
(x_o, z_o) on the controller's pile map, x = x_map − x_o, z = z_map − z_o (:meth:`Profile.from_pile`).  On the
uncut linear pile with the origin at its toe the two frames coincide and the profile is z = x·tanα for x ≥ 0
(:meth:`Profile.linear`).

Heights h_j (m) sit at the nodes of :data:`GRID` (x from −0.5 m to 2 m every 25 mm, a node at x = 0); h(x) is
linear between nodes and flat beyond the ends, as on the map (:class:`wlctl.soil.surface.Pile`), so the linear
pile (a kink at the toe node) is represented exactly.  The NLP takes the 101 heights as parameters: a new pile
needs no rebuild.

The surface slope at x is the secant over :data:`SLOPE_SPAN` = 2Δx, α(x) = atan((h(x + Δx) − h(x − Δx))/(2Δx)),
clipped to [0, :data:`SLOPE_MAX`]: the definition of the dig record's α (:mod:`wlctl.control.pilemap`; the FEE
needs 0 ≤ α < π/2, and a cut wall is steep).  With a span of two grid steps the secant is itself linear between
the nodes, with node values σ_j = (h_{j+1} − h_{j−1})/(2Δx) (h continued flat beyond the ends), so one table
lookup gives it.  Every function evaluates on numpy values and on CasADi symbols.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..soil import geometry
from ..soil.backend import ops

#: Profile nodes in the plan frame, m (every Δx = 25 mm).
GRID = np.linspace(-0.5, 2.0, 101)
#: Secant span of the surface slope α (m, two grid steps) and its upper clip (rad): the dig record's definition.
SLOPE_SPAN = 0.05  # = 2Δx
SLOPE_MAX = 1.2

_LOOKUP = None  # the CasADi linear interpolant over GRID, parametric in the heights (built on first use)


def _lookup():
    global _LOOKUP
    if _LOOKUP is None:
        import casadi as ca

        _LOOKUP = ca.interpolant("profile", "linear", [GRID.tolist()], 1)
    return _LOOKUP


@dataclass(frozen=True)
class Profile:
    """A pile profile: ``heights`` [len(GRID)] (m, plan frame; numbers or a CasADi vector) and ``alpha``, the slope
    (rad) of the linear pile it is, or None for a profile of the pile map."""

    heights: object
    alpha: float | None = None
    rise: object = field(init=False, repr=False, compare=False)  # σ_j·2Δx (m), the slope table (module docstring)

    def __post_init__(self) -> None:
        m = ops(self.heights)
        if not m.symbolic:
            heights = np.asarray(self.heights, dtype=float)
            if heights.shape != GRID.shape or not np.all(np.isfinite(heights)):
                raise ValueError(f"a pile profile needs {GRID.size} finite heights (m), got shape {heights.shape}")
            object.__setattr__(self, "heights", heights)
        h = self.heights  # built once: in the NLP every slope evaluation then shares these 101 differences
        object.__setattr__(self, "rise", m.vertcat([h[1:2] - h[0:1], h[2:] - h[:-2], h[-1:] - h[-2:-1]]))

    @classmethod
    def linear(cls, alpha: float) -> "Profile":
        """The linear pile of slope ``alpha`` (rad) with its toe at the origin: h = tanα·max(x, 0)."""
        if not (math.isfinite(alpha) and 0.0 <= alpha < math.pi / 2):
            raise ValueError(f"pile slope alpha must lie in [0, pi/2) rad, got {alpha!r}")
        return cls(geometry.pile_height(GRID, float(alpha)), float(alpha))

    @classmethod
    def from_pile(cls, pile, x_o: float, z_o: float) -> "Profile":
        """The profile of map ``pile`` (:class:`wlctl.soil.surface.Pile`) seen from the origin (x_o, z_o) (m, pile
        frame): h_j = h_map(x_o + x_j) − z_o."""
        return cls(pile.height(x_o + GRID) - z_o)

    def height(self, x):
        """Surface height h(x) in m (x in m, plan frame), linear between nodes, flat beyond the grid."""
        return _table(x, self.heights)

    def slope(self, x):
        """Surface slope α(x) in rad: the secant over SLOPE_SPAN, clipped to [0, SLOPE_MAX] (module docstring)."""
        m = ops(x, self.heights)
        return m.fmin(m.fmax(m.atan(_table(x, self.rise) / SLOPE_SPAN), 0.0), SLOPE_MAX)

    def as_json(self) -> dict:
        return {"alpha": self.alpha, "x_m": GRID.tolist(), "heights_m": np.asarray(self.heights, dtype=float).tolist()}



def _table(x, values):
    """The value at x of the table ``values`` over GRID: linear between nodes, flat beyond the ends."""
    m = ops(x, values)
    if not m.symbolic:
        return np.interp(x, GRID, values)
    return _lookup()(m.fmin(m.fmax(x, GRID[0]), GRID[-1]), values)
