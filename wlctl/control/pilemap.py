"""The controller's world model: its own height map of the pile, cut by every dig (docs/control.md, "The pile map").

The map is a :class:`wlctl.soil.surface.Pile` (the same implementation as the simulator's truth surface). It
starts as the linear pile of the soil config (slope α, toe at x = 0), or as a restarted controller's
rebuilt map (:mod:`wlctl.control.rundir`), and is cut along the *estimated* tip path at the end of every
dig, so it holds the floor and the face each dig leaves.

A dig record row (t, d, L_t, ρ, α, W_load, F_T, F_N) is measured against the map the dig started on:
d = (h(x_b) − z_b)⁺ and L_t marched on the map (the planner's bucket constants ρ₀ and blade length),
ρ = ρ₀ − Φ clipped to the FEE's [RHO_MIN, π − RHO_MIN], α the map's local slope at x_b (a secant over
``slope_span``, clipped to [0, ``slope_max``]: the FEE needs 0 ≤ α < π/2, and a cut wall is steep).
The soil the dig has swept so far (m² below the map, times γ·w the payload: the removed-area form of
eq. 17) is what :meth:`PileMap.track` returns as the new area of each cycle.  The tip is tracked in every
cycle of DIG and EXIT (the record has rows only where the tip is in the soil), until :meth:`PileMap.cut`
as CARRY begins.

Placing a plan.  The planner plans on the linear pile with its toe at 0.  :meth:`PileMap.place` gives the
shift (x0, z0) (m) at which a plan's tip path sweeps the area asked of it on the map, its start and the final,
horizontal leg of the approach clear of the map's soil, and its end on the map's surface where the machine can reach
it: the entry rule and the exit of its docstring (docs/control.md, "The pile map").
"""

from __future__ import annotations

import numpy as np

from ..soil import geometry
from ..soil.surface import Pile
from .plans import TipPlan


class Sweep:
    """The area a tip path sweeps below a pile, point by point: a copy of the pile cut along the path as it goes."""

    def __init__(self, pile: Pile, x_b: float, z_b: float):
        self._pile = pile.copy()
        self._x, self._z = x_b, z_b

    def add(self, x_b: float, z_b: float) -> float:
        """The tip at (x_b, z_b) (m) now: m² swept below the pile since the previous point."""
        area = self._pile.cut([self._x, x_b], [self._z, z_b])
        self._x, self._z = x_b, z_b
        return area


class PileMap:
    """The pile map (module docstring); ``bucket`` the planner's bucket constants (rho0, blade_length)."""

    def __init__(self, alpha: float, bucket, slope_span: float, slope_max: float, pile: Pile | None = None):
        self.alpha = float(alpha)
        self.bucket = bucket
        self.slope_span, self.slope_max = float(slope_span), float(slope_max)
        self.pile = pile if pile is not None else Pile(alpha=self.alpha)
        self._swept: Sweep | None = None  # the current dig's estimated tip path below the map (payload)
        self.path_x: list[float] = []  # the current dig's estimated tip path (m)
        self.path_z: list[float] = []

    @property
    def digging(self) -> bool:
        """A dig's path is being collected (between :meth:`start_dig` and :meth:`cut`)."""
        return self._swept is not None

    def in_soil(self, x_b: float, z_b: float) -> bool:
        return self.pile.depth(x_b, z_b) > 0.0

    def start_dig(self, x_b: float, z_b: float) -> None:
        """A dig starts with the tip at (x_b, z_b) (m)."""
        self._swept = self.sweep(x_b, z_b)
        self.path_x, self.path_z = [x_b], [z_b]

    def sweep(self, x_b: float, z_b: float) -> Sweep:
        """A path from (x_b, z_b) (m) below the map as it is now (:class:`Sweep`)."""
        return Sweep(self.pile, x_b, z_b)

    def geometry(self, x_b: float, z_b: float, tilt: float) -> tuple[float, float, float, float]:
        """One record row's geometry at the tip pose (m, m, rad), against the map the dig started on: (d m,
        L_t m, ρ rad, α rad clipped to [0, slope_max])."""
        b = self.bucket
        d, l_t, rho, slope = self.pile.record_geometry(x_b, z_b, tilt, b.rho0, b.blade_length, self.slope_span)
        return d, l_t, rho, min(max(slope, 0.0), self.slope_max)

    def track(self, x_b: float, z_b: float) -> float:
        """The tip at (x_b, z_b) (m) this cycle: m² swept below the map since the previous cycle."""
        self.path_x.append(x_b)
        self.path_z.append(z_b)
        return self._swept.add(x_b, z_b)

    def cut(self) -> tuple[list[float], list[float], float] | None:
        """End the dig: cut the map along its estimated tip path.  (path x m, path z m, area removed m²), or None
        if no dig was on."""
        if self._swept is None:
            return None
        self._swept = None
        return self.path_x, self.path_z, self.pile.cut(self.path_x, self.path_z)

    def swept_area(self, plan: TipPlan, x0: float, z0: float = 0.0) -> float:
        """m² that ``plan``'s tip path, shifted by (``x0``, ``z0``) m, sweeps below the map."""
        return self.pile.swept_area(plan.x_b + x0, plan.z_b + z0)

    def place(self, plan: TipPlan, area: float | None = None, lift_max: float = 0.0, tolerance: float = 1e-3,
              floor: float = 0.02, entry_step: float = 0.05, entry_max: float = 0.5,
              exit_tol: float = 0.02, approach: float = 0.3, spill_tilt: float = 0.3,
              raise_step: float = 0.01, lift_off_tries: int = 10) -> tuple[float, float]:
        """Where to put the toe of ``plan``'s linear pile (slope α, toe at 0) on the map: (x0, z0), m.

        The entry rule.  The plan's tip path shifted by (x0, z0) should sweep on the map ``area`` (m²; by default the
        area it sweeps on the linear pile, so that it collects the payload it was planned for), its start
        (x_s + x0, z_s + z0) no further in than the first x where the map rises above z_s + z0 + ``floor`` (m; the
        floor a previous dig left at the start's height, to within its tracking error, may be scraped), so that the
        approach's last, horizontal leg meets the face and not soil in front of it.  The entry height z0 is the lowest
        of 0, ``entry_step``, …, ``entry_max`` from which that is possible: on a bench a previous dig left, the plan
        starts on the bench instead of at its foot, where the approach's clearance would hold it back before the soil.
        x0 is then found by bisection to ``tolerance`` m (the swept area grows as the path moves into the pile).  If
        no entry height lets the plan sweep its area, the one that sweeps the most, as far in as its clearance allows
        (at most out to the map's left end).  (0, 0) on the untouched pile.

        The exit.  The planner's plan ends on its pile's surface (its exit constraint).  Placed as above on a map the
        previous digs cut, it ends inside the face (as far below the surface as it was moved in, on a 45° face), and
        the EXIT move then lifts the bucket through that soil, metering energy and payload no plan foresaw.  If it
        ends more than ``exit_tol`` m below the surface, the plan is moved up the face instead: along the curve of
        shifts x ≥ x0 at which its end lies on the surface, z0(x) = h(x_e + x) − z_e (at least the entry height
        found above, at most ``lift_max`` m: the machine's reach), stepping 0.1 m in x to the first shift that sweeps
        the area, then by bisection; on a face the plan met on the planner's pile (45°, nothing cut) that shift
        reproduces the plan's own geometry.  If no shift on the curve sweeps the area, or its start would not be
        clear of the map, the placement above stands.

        No lift-off before the curl.  A placement at which the approach's last leg (``approach`` m, horizontal) or the
        plan's path touches the map's soil and then leaves it again with the bucket below ``spill_tilt`` (rad) before
        the plan's end (:meth:`leaves_uncurled`: a floor at the start's height scraped, then the plan rising off it
        before it meets the face) is passed over: the exit's shift is taken if it does not lift off, else the first
        step's; if both do, the entry height is raised by ``raise_step`` m (to just clear the floor and meet the face,
        leaving no bench), up to the next entry height, and the search goes on, for at most ``lift_off_tries``
        placements that lift off (each costs about 0.5 ms of the loop's IDLE cycle).  If every one tried lifts off,
        the lowest stands.  The untouched pile's (0, 0) is the plan's own geometry and is not walked.
        """
        if not (0 < raise_step <= entry_step) or lift_off_tries < 1:
            raise ValueError(f"need 0 < raise_step <= entry_step and lift_off_tries >= 1, got {raise_step!r}, "
                             f"{entry_step!r}, {lift_off_tries!r}")
        pile = self.pile
        px, pz = plan.x_b, plan.z_b
        want = area if area is not None else (
            Pile.from_heights(pile.x, geometry.pile_height(pile.x, self.alpha)).swept_area(px, pz))
        x_s, z_s, _ = plan.start
        lo = pile.x[0] - px.min()
        if abs(pile.swept_area(px, pz) - want) <= 1e-9 * want and pile.first_above(z_s + floor) >= x_s:
            return 0.0, 0.0  # the map is the planner's pile where the plan digs
        best = None  # (area, z0, x0 at the clearance limit) of the entry height that sweeps the most
        lifting_off = None  # the lowest placement that sweeps the area but leaves the soil uncurled
        tries = 0
        for k in range(int(round(entry_max / entry_step)) + 1):
            for j in range(int(round(entry_step / raise_step))):  # raised while its placements lift off
                z0 = k * entry_step + j * raise_step
                if z0 > entry_max + 1e-12 or tries == lift_off_tries:
                    break
                left = lo
                hi = max(min(pile.x[-1] - px.max(), pile.first_above(z_s + z0 + floor) - x_s), left)
                area = pile.swept_area(px + hi, pz + z0)
                if area <= want:
                    if j == 0 and (best is None or area > best[0]):
                        best = (area, z0, float(hi))
                    break
                while hi - left > tolerance:
                    mid = 0.5 * (left + hi)
                    left, hi = (mid, hi) if pile.swept_area(px + mid, pz + z0) < want else (left, mid)
                placed = float(hi), z0
                exit_placed = self._exit_on_surface(plan, want, *placed, tolerance, floor, lift_max, exit_tol)
                for shift in dict.fromkeys((exit_placed, placed)):  # one check if the exit did not move it
                    if not self.leaves_uncurled(plan, *shift, approach, spill_tilt):
                        return shift
                lifting_off = lifting_off or exit_placed
                tries += 1
        return lifting_off if lifting_off is not None else (best[2], best[1])

    def leaves_uncurled(self, plan: TipPlan, x0: float, z0: float, approach: float, spill_tilt: float,
                        margin: float = 0.01) -> bool:
        """Whether, shifted by (x0, z0) m, the approach's last leg (``approach`` m horizontally into the start) and
        ``plan``'s tip path come within ``margin`` m of the map's soil (or into it) and then clear it by more than
        ``margin`` with the bucket's tilt below ``spill_tilt`` rad: a bucket lifted out of the soil flat loses what it
        scraped up.  Exact for the polyline of the waypoints (Φ linear between them): the gap to the map, linear
        between nodes, is evaluated at every waypoint and wherever the path crosses a node of the map's grid.
        ``margin`` is the tip's tracking error and the map's (scrapes 2–3 mm deep in the simulator)."""
        x_s, z_s, phi_s = plan.start
        x = np.concatenate(([x_s + x0 - approach], plan.x_b + x0))
        z = np.concatenate(([z_s + z0], plan.z_b + z0))
        phi = np.concatenate(([phi_s], plan.positions[:, 2]))
        s = np.concatenate(([0.0], np.cumsum(np.hypot(np.diff(x), np.diff(z)))))
        moved = np.concatenate(([True], np.diff(s) > 0))  # np.interp needs the path length increasing
        s, x, z, phi = s[moved], x[moved], z[moved], phi[moved]
        nodes = self.pile.x  # the grid nodes inside each segment's x span (none in a vertical one)
        k0 = np.searchsorted(nodes, np.minimum(x[:-1], x[1:]))
        count = np.searchsorted(nodes, np.maximum(x[:-1], x[1:])) - k0
        seg = np.repeat(np.arange(count.size), count)
        node = nodes[np.arange(count.sum()) - np.repeat(np.cumsum(count) - count - k0, count)]
        u = np.unique(np.concatenate((s, s[seg] + (node - x[seg]) / (x[seg + 1] - x[seg]) * (s[seg + 1] - s[seg]))))
        x, z, phi = (np.interp(u, s, v) for v in (x, z, phi))
        gap = z - self.pile.height(x)  # m above the surface
        touched = np.maximum.accumulate(gap < margin)
        return bool(np.any(touched & (gap > margin) & (phi < spill_tilt)))

    def _exit_on_surface(self, plan: TipPlan, want: float, x0: float, z0: float, tolerance: float, floor: float,
                         lift_max: float, exit_tol: float, step: float = 0.1) -> tuple[float, float]:
        """From the placement (x0, z0) of :meth:`place`'s first step, the one up the face at which the plan ends on
        the map's surface (its docstring, "The exit"); (x0, z0) itself if it ends there already or none is clear."""
        pile = self.pile
        px, pz = plan.x_b, plan.z_b
        x_e, z_e = float(px[-1]), float(pz[-1])
        x_s, z_s, _ = plan.start
        if float(pile.height(x_e + x0)) - (z_e + z0) <= exit_tol or lift_max <= z0:
            return x0, z0

        def lift(x: float) -> float:  # z0 that puts the plan's end on the surface at shift x
            return min(max(float(pile.height(x_e + x)) - z_e, z0), lift_max)

        def bisect(lo: float, hi: float, z_of) -> float:  # the shift in (lo, hi] at which the area reaches want
            while hi - lo > tolerance:
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if pile.swept_area(px + mid, pz + z_of(mid)) < want else (lo, mid)
            return hi

        end = min(pile.first_above(z_e + lift_max) - x_e, pile.x[-1] - px.max())
        best, x = (-1.0, x0), x0  # (area, shift) of the step along the curve that sweeps the most (the lowest such)
        while True:
            area = pile.swept_area(px + x, pz + lift(x))
            if area >= want:
                x = bisect(max(x - step, x0), x, lift) if x > x0 else x
                z = lift(x)
                break
            grew = area > best[0] + 1e-3 * want
            if grew:
                best = (area, x)
            if x >= end or not grew:  # no higher shift sweeps it (or more, 0.1 %): from the lowest that sweeps the most
                # so far, push in at its height
                z = lift(best[1])
                far = pile.x[-1] - px.max()
                if pile.swept_area(px + far, pz + z) < want:
                    return x0, z0
                x = bisect(best[1], far, lambda _: z)
                break
            x = min(x + step, end)
        if pile.first_above(z_s + z + floor) < x_s + x:  # the approach would cut the face below the start
            return x0, z0
        return float(x), z
