"""Payload feedback between digs: the fill model that sets the next plan's payload (docs/control.md, "Payload feedback").

The planner plans for a model payload m_min (kg, the NLP's lower bound at t_f), and the controller places the plan on
its pile map so that it sweeps that payload there (:meth:`wlctl.control.pilemap.PileMap.place`): the *placed* payload
m_placed = γ·w·A_map, γ the soil estimate's density, A_map the area the plan's tip path sweeps below the map at its
placement.  What the machine actually lifts differs: it follows the plan only to within its tracking (docs/control.md,
"Tracking the plan"), the map's surface is the estimated one, the soil's bulk density is not γ (the simulator draws
it anew for every dig).  After each dig the bucket is weighed (:mod:`wlctl.control.weighing`, m_w), and the fill factor of that dig is

    κ = m_w / m_placed                                                              (1)

The fill model's estimate κ̂ is the median of the last ``memory`` fill factors (a median: one dig whose placement was
cut short, or whose tip surged into a wall, does not move it), and the next plan is made for

    m_min = m_target / κ̂                                                           (2)

so that the dig it is placed for lifts m_target if it fills as the last ones did.  With no weighed dig yet κ̂ = 1.
The job of dig k is sent when dig k ends, before it is weighed, so eq. (2) knows the digs up to k − 1; the plan is
placed when dig k+1's approach begins, after dig k was weighed, and from the first weighed dig on it is placed to
sweep

    m_placed = γ·w·A_map = m_target / κ̂                                          (3)

with κ̂ of every dig weighed so far (not the plan's own area: the shift absorbs the last dig's factor).
The spread s = 1.4826·median(|ln κ − ln κ̂|) (the MAD of ln κ scaled to a standard deviation; None with fewer than two
digs) is the estimate's uncertainty as a relative error of one dig's fill.
"""

from __future__ import annotations

import math
import statistics
from collections import deque


class FillModel:
    """The fill factors of the last ``memory`` weighed digs (module docstring), starting from ``factors`` (a
    restarted process's, :func:`wlctl.control.rundir.fill_factors`); ``memory`` 0 turns the feedback off
    (:meth:`plan_payload` is then m_target itself)."""

    def __init__(self, memory: int, factors=()):
        if memory < 0:
            raise ValueError(f"fill memory must be >= 0 digs, got {memory}")
        self.memory = int(memory)
        self.factors: deque[float] = deque(factors, maxlen=self.memory)  # maxlen 0 keeps none; a restart's (rundir)

    def add(self, weighed_kg: float | None, placed_kg: float | None) -> float | None:
        """One weighed dig: its fill factor κ (eq. 1), kept if both masses are finite and > 0; None otherwise."""
        if weighed_kg is None or placed_kg is None:
            return None
        if not (math.isfinite(weighed_kg) and math.isfinite(placed_kg) and weighed_kg > 0 and placed_kg > 0):
            return None
        kappa = weighed_kg / placed_kg
        self.factors.append(kappa)
        return kappa

    @property
    def factor(self) -> float:
        """κ̂: the median of the kept fill factors, 1 with none."""
        return statistics.median(self.factors) if self.factors else 1.0

    @property
    def spread(self) -> float | None:
        """s, the relative spread of one dig's fill about κ̂ (module docstring), or None with fewer than two digs."""
        if len(self.factors) < 2:
            return None
        centre = math.log(self.factor)
        return 1.4826 * statistics.median(abs(math.log(k) - centre) for k in self.factors)

    def plan_payload(self, target_kg: float) -> float:
        """m_min (kg) for the next plan to lift ``target_kg`` (eq. 2)."""
        return float(target_kg) / self.factor
