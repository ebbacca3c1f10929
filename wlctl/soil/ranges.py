"""Physical ranges of every input quantity of the soil model, in one table (SI units).

Every soil file (``configs/soils/*.toml``, ``configs/soils/truth/*.toml``), identification result
(``wlctl identify --json``, read back by ``--prior``, ``--params``), plan document and dig-record
column is checked against :data:`RANGES` where it is read.  The ranges are *physical*, not the
identification bounds (:data:`wlctl.soil.params.BOUNDS`): generous enough that no real soil,
bulk material or loader is rejected, tight enough to catch a wrong unit (degrees in a ``_rad``
key, g/m³ for kg/m³, mm for m, kN for N at the big end) and numbers no machine can see.
docs/model.md, "Input ranges", lists them with their sources.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .forces import RHO_MIN


@dataclass(frozen=True)
class Range:
    """Accepted values ``[low, high]`` (``[low, high)`` if ``high_open``) of one quantity, in ``unit``."""

    low: float
    high: float
    unit: str
    source: str
    high_open: bool = False

    def text(self) -> str:
        """The range as written in messages and docs, e.g. ``[0, 1.571) rad``."""
        return f"[{self.low:g}, {self.high:g}{')' if self.high_open else ']'} {self.unit}".rstrip()

    def problem(self, value) -> str | None:
        """Why ``value`` is not accepted ("must lie in ..., got ..."), or None if it is a number in the range."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return f"must be a number, got {value!r}"
        if not math.isfinite(value):
            return f"must be finite, got {value!r}"
        above = value >= self.high if self.high_open else value > self.high
        if value < self.low or above:
            hint = " (an angle in degrees? the unit is rad)" if self.unit == "rad" and abs(value) > math.pi else ""
            return f"must lie in {self.text()}, got {value!r}{hint}"
        return None


#: Physical range of each quantity, by its name in the code (θ: :data:`~wlctl.soil.params.PARAM_NAMES`; environment
#: w, b, alpha; the simulator's truth-soil extras; ``rel_std`` for every per-dig relative standard deviation; the
#: dig-record columns :data:`~wlctl.soil.record.COLUMNS`; ``alpha`` is both the pile slope and the record column).
RANGES: dict[str, Range] = {
    "gamma": Range(50.0, 6000.0, "kg/m^3", "fresh snow about 100 kg/m^3 (loaders clear snow too); solid "
                                           "hematite 5300 kg/m^3, bulk ores far less"),
    "C": Range(0.0, 1e6, "Pa", "hard clays: c_u of a few hundred kPa (Look 2007); 1 MPa is weak rock"),
    "C_a": Range(0.0, 1e6, "Pa", "adhesion at most the cohesion (NAVFAC DM-7.02 Table 1)"),
    "phi": Range(0.0, 1.0, "rad", "57 deg: dense gravel 40-45 deg (Look 2007), rockfill up to about 55 deg (Leps 1970)"),
    "delta": Range(0.0, 1.0, "rad", "57 deg: soil-steel friction is below phi (NAVFAC DM-7.02 Table 1: up to 35 deg)"),
    "k_c": Range(0.0, 1e7, "N/m^(n+1)", "100 x the largest k_c of Wong (2008) Table 2.3 (LETE sand, 102 kN/m^(n+1))"),
    "k_phi": Range(0.0, 1e9, "N/m^(n+2)", "about 200 x the largest k_phi of Wong (2008) Table 2.3 "
                                          "(LETE sand, 5301 kN/m^(n+2))"),
    "n": Range(0.05, 3.0, "-", "Wong (2008) Table 2.3: sinkage exponents of about 0.2-1.6"),
    "w": Range(0.1, 10.0, "m", "bucket widths from compact tools (0.3 m) to the largest wheel loaders (about 7 m)"),
    "b": Range(0.001, 0.2, "m", "cutting edges are 10-100 mm thick"),
    "alpha": Range(0.0, math.pi / 2, "rad", "the model's domain: a face rising into the pile, not vertical",
                   high_open=True),
    "inertia": Range(0.0, 10.0, "-", "multiplier of the textbook acceleration force (1, McKyes 1985 ch. 4)"),
    "surcharge": Range(0.0, 1.0, "-", "a fraction of the payload weight"),
    "surcharge_length": Range(0.1, 10.0, "m", "the bucket's chord, 1 m for the generic loader"),
    "rel_std": Range(0.0, 1.0, "-", "per-dig coefficients of variation; Phoon & Kulhawy (1999): 0.03-0.4"),
    "t": Range(-1e10, 1e10, "s", "any clock: virtual time from 0, a monotonic clock, Unix time (1.7e9 s)"),
    "d": Range(0.0, 10.0, "m", "tip depth below the surface; a loader bucket is less than 2 m high"),
    "L_t": Range(0.0, 10.0, "m", "contact length, at most the blade's chord (1 m here, 3 m on the largest buckets)"),
    "rho": Range(RHO_MIN, math.pi - RHO_MIN, "rad", "the model's domain: N_a ~ 1/sin(rho)"),
    "W_load": Range(0.0, 1e7, "N", "soil in the bucket: the largest wheel loaders carry about 72 t (7e5 N)"),
    "F_T": Range(-1e7, 1e7, "N", "tip forces: the breakout force of the largest wheel loaders is of the order of 1 MN"),
    "F_N": Range(-1e7, 1e7, "N", "tip forces: the breakout force of the largest wheel loaders is of the order of 1 MN"),
}


#: Any finite number (a quantity without a physical range of its own).
FINITE = Range(-math.inf, math.inf, "", "")


def check(name: str, value, where: str) -> float:
    """``value`` as a float if it lies in ``RANGES[name]``; else ``ValueError("<where> must lie in ...")``."""
    problem = RANGES[name].problem(value)
    if problem is not None:
        raise ValueError(f"{where} {problem}")
    return float(value)
