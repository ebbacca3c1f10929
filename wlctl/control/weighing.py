"""Weighing the bucket after a dig, and the bulk density of the soil in it (docs/control.md, "Weighing").

The payload m_w (kg) is the median, over the last ``weigh_cycles`` cycles of CARRY (the bucket out of the soil,
slowing to the carry pose), of the estimator's ``payload_hanging``: the quasi-static balance of the cylinder
forces with no soil force acting (:func:`wlctl.machine.statics.estimate_payload`).  The pile map meters the area
A (m²) the tip swept below it in DIG and EXIT (:mod:`wlctl.control.pilemap`), so the bulk density of the soil in
the bucket is

    ρ = m_w / (w·A)                                                              (1)

(w the blade width, m; the removed-area form of the paper's ṁ_p = γ·w·ẋ_b·d, eq. 17, solved for γ).  Both are
measurements of the dig, recorded beside the simulator's truth; the soil estimate's γ is not taken from ρ
(docs/control.md says why).  A dig that swept less than :data:`MIN_AREA` gives no ρ.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

#: m², the least swept area a density is taken from (about 10 kg of soil on a 1.7 m blade).
MIN_AREA = 0.004


class Weighing:
    """The CARRY samples of the dig being weighed (module docstring)."""

    def __init__(self, cycles: int):
        if cycles < 1:
            raise ValueError(f"weigh cycles must be >= 1, got {cycles}")
        self.samples: deque[float] = deque(maxlen=int(cycles))  # payload_hanging, kg

    def start(self) -> None:
        """CARRY begins: forget the samples of the previous dig."""
        self.samples.clear()

    def add(self, payload_hanging: float) -> None:
        """One CARRY cycle's hanging payload (kg)."""
        self.samples.append(float(payload_hanging))

    def finish(self, area: float, w: float) -> tuple[float | None, float | None]:
        """CARRY is over: (m_w kg, ρ kg/m³ by eq. 1), each None if it cannot be had (no samples; area below
        MIN_AREA m², or a weight that is not finite and > 0)."""
        if not self.samples:
            return None, None
        weight = float(np.median(self.samples))
        if not (math.isfinite(weight) and weight > 0 and math.isfinite(area) and area >= MIN_AREA):
            return weight, None
        return weight, weight / (w * area)
