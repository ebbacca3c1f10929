"""A DEM material's physics measured in the engine the plant uses: its angle of repose, its passive earth force.

**Angle of repose** (the fixed-funnel method in 2-D).  :func:`pour_heap` drops ``count`` grains of the material, one
every ``interval_s``, from a point ``drop_height_m`` above the growing heap's apex (within half a grain of x = 0),
onto the level rigid ground (the material's bed is not built); lets the heap settle ``settle_s`` s; then fits a
straight line to each flank's surface between 20 % and 80 % of the heap's height (least squares on the surface
sampled every quarter grain).  The angle of repose is the mean of the two flanks' angles (rad).

**Passive earth force.**  :func:`push_blade` lays a level bed of the material ``bed_height_m`` deep (between a wall
at x = 0 and the pile's back wall, settled 2 s), inserts a vertical blade ``depth_m`` deep 0.5 m from the left wall
(the grains where it goes removed), lets it settle 0.5 s, and pushes it horizontally at ``speed_m_per_s``; it
returns the horizontal force on the blade (N per metre of width, resisting positive) over each engine step, with the
travel, and the bed's bulk density (its grains' mass over the area under its surface).  :func:`passive_bounds`:
Rankine's passive force on a smooth vertical wall, ½·γ·H²·tan²(45° + φ/2), a lower bound on a rough blade's; and
Coulomb's with the wall friction δ, ½·γ·H²·K_p, K_p = cos²φ / (cos δ·(1 − √(sin(φ+δ)·sin φ / cos δ))²), an upper
bound (it overestimates for δ > φ/3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymunk

from .bucket import contact_impulse
from .material import Material
from .pile import GrainPile, PileState, grain_corners, laid_grains, settle


@dataclass(frozen=True)
class Heap:
    """A poured heap: its flanks' angles (rad, left and right), its height (m) and surface ``x``, ``z`` (m)."""

    left: float
    right: float
    height: float
    x: np.ndarray
    z: np.ndarray

    @property
    def angle(self) -> float:
        """The angle of repose, rad: the mean of the flanks'."""
        return 0.5 * (self.left + self.right)


def _flank(x: np.ndarray, z: np.ndarray, height: float) -> float:
    band = (z >= 0.2 * height) & (z <= 0.8 * height)
    slope = np.polyfit(x[band], z[band], 1)[0]
    return math.atan(abs(slope))


def pour_heap(material: Material, seed: int = 1, count: int = 400, interval_s: float = 0.02,
              drop_height_m: float = 0.15, settle_s: float = 2.0) -> Heap:
    """Pour a heap and measure its flanks (module docstring)."""
    rng = np.random.default_rng(seed)
    empty = PileState([], np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, dtype=bool))
    heap = GrainPile(empty, material, wall=False)
    g, dt = material.grains, material.engine.time_step_s
    steps_per_grain = max(1, int(round(interval_s / dt)))
    pitch = g.diameter_m
    xs = np.arange(-3.0, 3.0, 0.25 * pitch)
    apex = heap.base
    for k in range(count):
        heap.add_grain(grain_corners(rng, material), (0.5 * pitch * rng.uniform(-1.0, 1.0), apex + drop_height_m))
        for _ in range(steps_per_grain):
            heap.step(dt)
        if k % 10 == 9:
            apex = float(heap.surface(np.array([0.0]))[0])  # the pile frame's height of the apex
    for _ in range(int(round(settle_s / dt))):
        heap.step(dt)
    z = heap.surface(xs) - heap.base  # heights above the rigid ground the heap was poured on
    height = float(z.max())
    peak = int(np.argmax(z))
    return Heap(_flank(xs[:peak + 1], z[:peak + 1], height), _flank(xs[peak:], z[peak:], height), height, xs, z)



@dataclass(frozen=True)
class BladePush:
    """:func:`push_blade`'s result: ``travel`` (m) and ``force`` (N/m, resisting positive) per engine step, the bed's
    ``bulk_density`` (kg/m³) and the blade's ``depth`` (m)."""

    travel: np.ndarray
    force: np.ndarray
    bulk_density: float
    depth: float

    def mean_force(self, start_m: float, end_m: float) -> float:
        """The mean force over the travel from ``start_m`` to ``end_m``, N/m."""
        band = (self.travel >= start_m) & (self.travel < end_m)
        return float(np.mean(self.force[band]))


def passive_bounds(bulk_density: float, depth: float, phi: float, delta: float) -> tuple[float, float]:
    """(Rankine, Coulomb) passive force on a vertical wall ``depth`` m deep in a level bed, N/m (module docstring)."""
    gamma = bulk_density * 9.81
    rankine = math.tan(math.pi / 4 + phi / 2) ** 2
    root = math.sqrt(math.sin(phi + delta) * math.sin(phi) / math.cos(delta))
    coulomb = math.cos(phi) ** 2 / (math.cos(delta) * (1.0 - root) ** 2)
    return 0.5 * gamma * depth ** 2 * rankine, 0.5 * gamma * depth ** 2 * coulomb


def push_blade(material: Material, seed: int = 1, bed_height_m: float = 0.5, depth_m: float = 0.3,
               speed_m_per_s: float = 0.1, travel_m: float = 0.4, length_m: float = 3.0) -> BladePush:
    """Push a vertical blade through a level bed (module docstring)."""
    rng = np.random.default_rng(seed)
    top = bed_height_m - material.pile.bed_m
    bed = GrainPile(laid_grains(rng, material, 0.0, length_m, lambda x: top), material)
    left = pymunk.Segment(bed.space.static_body, (0.0, bed.base), (0.0, 5.0), 0.01)
    left.friction = material.grains.friction
    bed.space.add(left)
    dt = material.engine.time_step_s
    settle(bed.space, 2.0, dt)
    xs = np.arange(0.2, length_m - 0.2, 0.05)
    pos = bed.positions()
    surface = bed.surface(xs, pos)
    inside = (pos[:, 0] > xs[0]) & (pos[:, 0] < xs[-1])
    bulk = float(np.sum(bed.mass[inside]) / np.trapezoid(surface - bed.base, xs))
    level = float(np.mean(surface))
    x0 = 0.5
    bed.remove(np.flatnonzero((np.abs(pos[:, 0] - x0) < 0.04) & (pos[:, 1] > level - depth_m - 0.03)))
    blade = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
    blade.position = (x0, level - depth_m)
    shape = pymunk.Segment(blade, (0.0, 0.0), (0.0, depth_m + 0.5), 0.5 * 0.03)
    shape.friction = material.grains.bucket_friction
    bed.space.add(blade, shape)
    settle(bed.space, 0.5, dt)
    for body in bed.grains:
        body.activate()
    blade.velocity = (speed_m_per_s, 0.0)
    travel, force = [], []
    for _ in range(int(round(travel_m / speed_m_per_s / dt))):
        bed.step(dt)
        travel.append(blade.position.x - x0)
        force.append(-float(contact_impulse(blade, tuple(blade.position))[0]) / dt)
    return BladePush(np.array(travel), np.array(force), bulk, depth_m)
