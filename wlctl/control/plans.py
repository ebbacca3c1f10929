"""A dig plan as the controller streams it: tip waypoints in the pile frame (:class:`TipPlan`), and the start template.

The planner's states x = [m_p, v_b, ω_b, Φ, x_b, z_b] (kg, m/s, rad/s, rad, m, m; docs/model.md) become
positions (x_b, z_b, Φ) and velocities (ẋ_b, ż_b, Φ̇) of the tip (eqs. 15–16: ``tip_velocity``), the
targets the Ruckig streamer follows.  Times start at 0; the plan lies on the planner's linear pile
(toe at 0) and is placed on the controller's pile map, shifted in x and z, by :meth:`wlctl.control.pilemap.PileMap.place`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..planning import settings as planner_settings_mod
from ..planning.dynamics import tip_velocity
from ..planning.variables import NX, PlanState


@dataclass(frozen=True)
class TipPlan:
    """A dig plan as tip waypoints in the pile frame: times t [K] (s, t[0] = 0), positions and velocities [K, 3]
    of (x_b m, z_b m, Φ rad); ``x`` the planner states [K, 6]; ``source`` where it came from ("template",
    "worker:J")."""

    t: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    x: np.ndarray
    source: str

    @property
    def start(self) -> tuple[float, float, float]:
        return tuple(float(v) for v in self.positions[0])

    @property
    def x_b(self) -> np.ndarray:
        """The tip path's x (m, pile frame)."""
        return self.positions[:, 0]

    @property
    def z_b(self) -> np.ndarray:
        """The tip path's z (m, pile frame)."""
        return self.positions[:, 1]

    def waypoints(self, shift_x: float, shift_z: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(times, positions, velocities) after the start, the path moved by ``shift_x`` m along x and ``shift_z`` m
        along z: what the streamer follows from the start."""
        positions = self.positions[1:].copy()
        positions[:, 0] += shift_x
        positions[:, 1] += shift_z
        return self.t[1:], positions, self.velocities[1:]

    @classmethod
    def from_states(cls, t, x, bucket, source: str) -> "TipPlan":
        t, x = np.asarray(t, dtype=float), np.asarray(x, dtype=float)
        if x.ndim != 2 or x.shape[1] != NX or len(t) != len(x) or len(t) < 2:
            raise ValueError(f"a plan needs t [K] and states [K, {NX}], got {t.shape} and {x.shape}")
        x_dot, z_dot = tip_velocity(list(x.T), bucket)
        positions = np.column_stack([x[:, PlanState.X_B], x[:, PlanState.Z_B], x[:, PlanState.TILT]])
        velocities = np.column_stack([x_dot, z_dot, x[:, PlanState.OMEGA_B]])
        if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(velocities))):
            raise ValueError("plan is not finite")
        return cls(t - t[0], positions, velocities, x, source)


def template_plan(soil, env, settings=None) -> TipPlan:
    """The planner's feasible fallback template for ``soil`` on the pile of ``env`` (no NLP; ~0.3 s, start-up only)."""
    from ..planning import template
    from ..planning.profile import Profile
    from ..planning.trajectory import Scenario

    settings = settings or planner_settings_mod.load()
    x, _, _ = template.fallback(Scenario(soil, env.w, env.b, Profile.linear(env.alpha)), settings)
    t = settings.dt * np.arange(len(x))
    return TipPlan.from_states(t, x, settings.bucket, "template")
