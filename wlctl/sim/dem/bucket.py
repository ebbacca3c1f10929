"""The machine's bucket in the DEM: a kinematic body in the pile's pymunk space, driven along the plant's tip path.

Its outline is the drawn bucket of ``configs/loader.toml`` (docs/machine.md): the floor from the cutting edge E
(``tip_m``) back to the heel (``heel_m``) and the back plate from the heel up to the wall top (``wall_top_m``), each
a segment as thick as the blade (``blade_thickness_m``).  The body's frame is the tip frame: origin at E, angle Φ
(the tilt of docs/model.md), so a point q of the outline is at tip + R(Φ)·q in the pile frame, with
q = R(−floor_angle)·(p − E) for p in the bucket frame of the loader model.

**In the bucket** is a grain whose centre lies in the quadrilateral E → heel → wall top → heap apex, the apex above
the middle of the chord E–wall top on its open side, as high as a heap with 30° flanks on the chord: the struck
volume and the heap above it (nothing ahead of the cutting edge).
"""

from __future__ import annotations

import math

import numpy as np
import pymunk

from ...machine.model import LoaderModel
from .pile import GRAIN, STEEL

#: How far the heap above the chord E–wall top counts as in the bucket: this fraction of the chord's length (a heap
#: with 30° flanks on the chord: ½·tan 30°), so the apex stays behind the cutting edge.
HEAP_FRACTION = 0.5 * math.tan(math.radians(30.0))


def _tip_frame(model: LoaderModel, p) -> tuple[float, float]:
    c, s = math.cos(-model.floor_angle), math.sin(-model.floor_angle)
    x, z = p[0] - model.tip[0], p[1] - model.tip[1]
    return c * x - s * z, s * x + c * z


def contact_impulse(body: pymunk.Body, about: tuple[float, float], among=None) -> np.ndarray:
    """The impulse of everything in contact with ``body`` in the last engine step (of the bodies in the set
    ``among`` only, if given): (x, z) N·s and its moment about the point ``about`` N·m·s, per metre of width.
    pymunk gives each contact's total impulse, not each point's: it is taken at the mean of the contact's points
    (exact for one point; a segment's contact with a grain has one or two)."""
    total = [0.0, 0.0, 0.0]

    def add(arbiter: pymunk.Arbiter) -> None:
        if among is not None and arbiter.shapes[1].body not in among:  # shapes[0] is body's (cpBodyEachArbiter)
            return
        j = arbiter.total_impulse
        points = arbiter.contact_point_set.points
        if not points:
            return
        px = sum(p.point_a.x for p in points) / len(points) - about[0]
        pz = sum(p.point_a.y for p in points) / len(points) - about[1]
        total[0] += j.x
        total[1] += j.y
        total[2] += px * j.y - pz * j.x

    body.each_arbiter(add)
    return np.array(total)


class DemBucket:
    """The bucket body (module docstring) in ``space``; :meth:`drive` moves it, :meth:`holds` says which grains are
    in it.  ``friction`` is the steel's Chipmunk coefficient."""

    def __init__(self, space: pymunk.Space, model: LoaderModel, friction: float, pose: tuple[float, float, float]):
        self.outline = [(0.0, 0.0), _tip_frame(model, model.heel), _tip_frame(model, model.wall_top)]
        edge, heel, top = (np.array(p) for p in self.outline)
        chord = top - edge
        opening = np.array([chord[1], -chord[0]]) / np.linalg.norm(chord)  # the chord's normal away from the heel
        if np.dot(opening, heel - edge) > 0:
            opening = -opening
        apex = edge + 0.5 * chord + HEAP_FRACTION * np.linalg.norm(chord) * opening
        self.region = _counter_clockwise(np.array([edge, heel, top, apex]))
        self.body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        self.body.position, self.body.angle = (pose[0], pose[1]), pose[2]
        radius = 0.5 * model.blade_thickness
        self.shapes = [pymunk.Segment(self.body, a, b, radius) for a, b in zip(self.outline[:-1], self.outline[1:])]
        for shape in self.shapes:
            shape.friction = friction
            shape.filter = pymunk.ShapeFilter(categories=STEEL)
        space.add(self.body, *self.shapes)
        self.space = space

    @property
    def pose(self) -> tuple[float, float, float]:
        return self.body.position.x, self.body.position.y, self.body.angle

    def drive(self, target: tuple[float, float, float], dt: float) -> None:
        """Set the velocities that bring the bucket to ``target`` (x_b, z_b m, Φ rad) in ``dt`` s, and wake the
        grains it will sweep (a sleeping grain is not woken by a kinematic body)."""
        x, z, phi = self.pose
        self.body.velocity = ((target[0] - x) / dt, (target[1] - z) / dt)
        self.body.angular_velocity = (target[2] - phi) / dt
        bb = self.shapes[0].bb.merge(self.shapes[1].bb)
        reach = math.hypot(target[0] - x, target[1] - z) + 0.1
        near = pymunk.BB(bb.left - reach, bb.bottom - reach, bb.right + reach, bb.top + reach)
        for hit in self.space.bb_query(near, pymunk.ShapeFilter(mask=GRAIN)):
            if hit.body.is_sleeping:
                hit.body.activate()

    def place(self, target: tuple[float, float, float]) -> None:
        """End a drive exactly at ``target`` (the integration's round-off removed)."""
        self.body.position, self.body.angle = (target[0], target[1]), target[2]

    def impulse(self) -> np.ndarray:
        """The grains' impulse on the bucket in the last engine step: (x, z) N·s and its moment about the tip N·m·s,
        per metre of width (:func:`contact_impulse`)."""
        return contact_impulse(self.body, tuple(self.body.position))

    def holds(self, positions: np.ndarray) -> np.ndarray:
        """(N,) bool: which of the grain centres ``positions`` (N, 2) m lie in the bucket (module docstring)."""
        x, z, phi = self.pose
        c, s = math.cos(phi), math.sin(phi)
        dx, dz = positions[:, 0] - x, positions[:, 1] - z
        q = np.column_stack([c * dx + s * dz, -s * dx + c * dz])
        inside = np.ones(len(q), dtype=bool)
        for a, b in zip(self.region, np.roll(self.region, -1, axis=0)):
            inside &= (b[0] - a[0]) * (q[:, 1] - a[1]) - (b[1] - a[1]) * (q[:, 0] - a[0]) >= 0
        return inside

    def touches_world(self) -> bool:
        """Whether the bucket overlaps the static world (the ground, the wall or the pile's frozen core), where the
        engine gives a kinematic body no contact force."""
        return any(hit.shape.body.body_type == pymunk.Body.STATIC
                   for shape in self.shapes for hit in self.space.shape_query(shape))


def _counter_clockwise(polygon: np.ndarray) -> np.ndarray:
    x, z = polygon[:, 0], polygon[:, 1]
    area = 0.5 * float(np.sum(x * np.roll(z, -1) - np.roll(x, -1) * z))
    return polygon if area > 0 else polygon[::-1].copy()
