"""The pile surface as a height map z = h(x) that recedes where the bucket passed (the simulator's truth
surface and the controller's map of it: one implementation).

Pile frame of docs/model.md (x horizontal into the pile, z up, origin at the toe).  The surface is
stored at the nodes of a fixed grid (default x ∈ [−1, 4] m every 5 mm) and interpolated linearly
between them; beyond the grid ends it is continued flat at the end heights.  The default pile is
the paper's linear pile z = x·tanα for x ≥ 0 and the ground z = 0 below (``geometry.pile_height``).

Cutting.  The bucket tip path is a polyline through its samples (x_k, z_k).  At every grid node x_i
the path's lowest height ẑ_i is taken over all path segments whose x-range contains x_i (linear
interpolation along the segment; a vertical segment contributes its lower end).  After the cut the
node height is min(h_i, ẑ_i): the surface drops to the lowest point the tip passed at that x where
the tip went below it, and is unchanged elsewhere (nodes the path did not reach, or passed above).
The removed cross-section area is the integral of the height drop of the piecewise-linear surface,
i.e. the trapezoid sum over the grid (m²; times the width w it is the volume removed).  The soil
ahead of the tip that fails with the wedge and falls back is not modelled: only the swept region
is removed.

Queries against the map: depth, local slope, and the contact length L_t of the effective blade
(the height-map forms of :mod:`wlctl.soil.geometry`, which assumes the linear pile).
"""

from __future__ import annotations

import math

import numpy as np

from . import geometry
from .forces import RHO_MIN

#: Default grid: x from −1 m to 4 m every 5 mm.
X_MIN, X_MAX, DX = -1.0, 4.0, 0.005
#: Points along the effective-blade chord at which :meth:`Pile.contact_length` tests the surface.
CHORD_SAMPLES = 101


def _finite_array(name: str, value) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf")
    return arr


class Pile:
    """A pile surface on a fixed grid: ``x`` (m, strictly increasing) and node heights ``z`` (m)."""

    def __init__(self, alpha: float = 0.785, x_min: float = X_MIN, x_max: float = X_MAX, dx: float = DX):
        if not (math.isfinite(alpha) and 0.0 <= alpha < math.pi / 2):
            raise ValueError(f"pile slope alpha must lie in [0, pi/2) rad, got {alpha!r}")
        if not (math.isfinite(x_min) and math.isfinite(x_max) and math.isfinite(dx) and dx > 0 and x_max > x_min):
            raise ValueError(f"need finite x_min < x_max and dx > 0, got {x_min}, {x_max}, {dx}")
        n = int(round((x_max - x_min) / dx)) + 1
        x = np.linspace(x_min, x_max, n)
        self._set(x, geometry.pile_height(x, alpha))

    @classmethod
    def from_heights(cls, x, z) -> "Pile":
        """A pile with the given node positions (m, strictly increasing, ≥ 2) and heights (m)."""
        pile = cls.__new__(cls)
        pile._set(_finite_array("x", x), _finite_array("z", z))
        return pile

    def _set(self, x: np.ndarray, z: np.ndarray) -> None:
        if x.ndim != 1 or x.shape != z.shape or x.size < 2:
            raise ValueError("pile grid x and heights z must be 1-D arrays of equal length >= 2")
        if np.any(np.diff(x) <= 0):
            raise ValueError("pile grid x must be strictly increasing")
        self.x = x.copy()
        self.z = z.copy()

    def copy(self) -> "Pile":
        return Pile.from_heights(self.x, self.z)

    def height(self, x):
        """Surface height h(x) in m, linear between nodes, flat beyond the grid; vectorised."""
        return np.interp(_finite_array("x", x), self.x, self.z)

    def depth(self, x_b, z_b):
        """Vertical depth (h(x_b) − z_b)⁺ of the tip below the surface, m (docs/model.md's d)."""
        return np.maximum(self.height(x_b) - _finite_array("z_b", z_b), 0.0)

    def local_slope(self, x, span: float = 0.05):
        """Surface slope angle at x (rad, in (−π/2, π/2)): atan of the secant over [x − span/2, x + span/2]."""
        if not (math.isfinite(span) and span > 0):
            raise ValueError(f"span must be finite and > 0 m, got {span!r}")
        x = _finite_array("x", x)
        return np.arctan((self.height(x + span / 2) - self.height(x - span / 2)) / span)

    def contact_length(self, x_b: float, z_b: float, rho: float, blade_length: float,
                       samples: int = CHORD_SAMPLES) -> float:
        """L_t (m): from the tip along the chord A(s) = (x_b − s·cosρ, z_b + s·sinρ) to where it leaves the surface.

        The height-map form of :func:`wlctl.soil.geometry.contact_length` (which assumes the linear pile):
        the chord is sampled at ``samples`` points on [0, blade_length] and the first crossing of
        h(x_A) − z_A through zero is interpolated linearly.  0 if the tip is not below the surface,
        ``blade_length`` if the whole chord is.
        """
        s = np.linspace(0.0, blade_length, samples)
        gap = self.height(x_b - s * math.cos(rho)) - (z_b + s * math.sin(rho))
        if not gap[0] > 0:
            return 0.0
        out = np.flatnonzero(gap <= 0)
        if out.size == 0:
            return float(blade_length)
        k = int(out[0])
        g0, g1 = gap[k - 1], gap[k]
        return float(s[k - 1] + g0 / (g0 - g1) * (s[k] - s[k - 1]))

    def record_geometry(self, x_b, z_b, tilt, rho0: float, blade_length: float, slope_span: float):
        """(d, L_t, ρ, α) of dig-record rows at tip poses (x_b, z_b, Φ) on this map (floats for one pose, arrays for
        several): the depth below the surface, the contact length, the rake ρ₀ − Φ clipped to the FEE's
        [RHO_MIN, π − RHO_MIN], and the local slope over ``slope_span`` (unclipped: the caller clips it to the range it
        models).  The controller's dig record and the studies' dig cases are built by this one function."""
        d = self.depth(x_b, z_b)
        rho = np.clip(geometry.rake_angle(np.asarray(tilt, dtype=float), rho0), RHO_MIN, math.pi - RHO_MIN)
        slope = self.local_slope(x_b, slope_span)
        if np.ndim(d) == 0:
            return float(d), self.contact_length(float(x_b), float(z_b), float(rho), blade_length), float(rho), float(slope)
        l_t = np.array([self.contact_length(xi, zi, ri, blade_length) if di > 0 else 0.0
                        for xi, zi, ri, di in zip(np.ravel(x_b), np.ravel(z_b), np.ravel(rho), np.ravel(d))])
        return d, l_t.reshape(np.shape(d)), rho, slope

    def first_above(self, z: float, x_from: float = -math.inf) -> float:
        """The first x ≥ ``x_from`` (m) where the surface rises above height ``z`` (m), linear between nodes; +inf if none."""
        if float(self.height(max(x_from, self.x[0]))) > z:
            return float(x_from)
        gap = self.z - z
        start = int(np.searchsorted(self.x, x_from))
        above = np.flatnonzero(gap[start:] > 0)
        if above.size == 0:
            return math.inf
        k = start + int(above[0])  # k ≥ 1: the node before it is at or below z
        frac = -gap[k - 1] / (gap[k] - gap[k - 1])
        return float(max(self.x[k - 1] + frac * (self.x[k] - self.x[k - 1]), x_from))

    def area_above(self, x_a: float, x_b: float, z: float = 0.0) -> float:
        """∫ (h(x) − z)⁺ dx over [x_a, x_b] (m²), trapezoid rule on the grid nodes inside and the two ends."""
        inside = (self.x > x_a) & (self.x < x_b)
        xs = np.concatenate([[x_a], self.x[inside], [x_b]])
        gap = np.maximum(self.height(xs) - z, 0.0)
        return float(np.sum(0.5 * (gap[1:] + gap[:-1]) * np.diff(xs)))

    def lowest_tip(self, path_x, path_z) -> np.ndarray:
        """ẑ_i per node: the lowest height of the polyline path at x_i (m; +inf where the path never is at x_i)."""
        px, pz = _finite_array("path_x", path_x).ravel(), _finite_array("path_z", path_z).ravel()
        if px.shape != pz.shape or px.size < 1:
            raise ValueError("path_x and path_z must have the same, non-zero length")
        if px.size == 1:
            px, pz = np.repeat(px, 2), np.repeat(pz, 2)
        x0, x1, z0, z1 = px[:-1], px[1:], pz[:-1], pz[1:]
        lo = np.searchsorted(self.x, np.minimum(x0, x1), side="left")
        hi = np.searchsorted(self.x, np.maximum(x0, x1), side="right")
        counts = np.maximum(hi - lo, 0)
        low = np.full(self.x.shape, np.inf)
        total = int(counts.sum())
        if total == 0:
            return low
        seg = np.repeat(np.arange(counts.size), counts)
        offsets = np.concatenate([[0], np.cumsum(counts)[:-1]])
        node = lo[seg] + (np.arange(total) - offsets[seg])
        span = x1[seg] - x0[seg]
        flat = span == 0
        frac = np.where(flat, 0.0, (self.x[node] - x0[seg]) / np.where(flat, 1.0, span))
        z_at = np.where(flat, np.minimum(z0[seg], z1[seg]), z0[seg] + frac * (z1[seg] - z0[seg]))
        np.minimum.at(low, node, z_at)
        return low

    def _cut_surface(self, path_x, path_z) -> tuple[np.ndarray, float]:
        new = np.minimum(self.z, self.lowest_tip(path_x, path_z))
        drop = self.z - new
        return new, float(np.sum(0.5 * (drop[1:] + drop[:-1]) * np.diff(self.x)))

    def swept_area(self, path_x, path_z) -> float:
        """The area (m²) :meth:`cut` would remove along the tip path, without cutting."""
        return self._cut_surface(path_x, path_z)[1]

    def cut(self, path_x, path_z) -> float:
        """Lower the surface to the tip path where the tip went below it; return the removed area, m²."""
        self.z, area = self._cut_surface(path_x, path_z)
        return area
