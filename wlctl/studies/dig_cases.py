"""The ROM study's digs: nine bucket paths over 35° and 45° piles, smooth and piecewise-linear, and the
dig records the *simulator's truth* soil gives for them (paper Sec. III-C, Fig. 4a).

Piles (:class:`PileSpec`).  ``smooth`` is the linear pile z = x·tanα of docs/model.md; ``piecewise`` a
height map (:class:`wlctl.soil.surface.Pile`) through the toe with three straight faces: steeper than α
near the toe, flatter in the middle, α again above (:data:`PIECEWISE_FACES`).

Paths (:data:`PATHS`).  :class:`wlctl.soil.synthetic.DigPath` shapes: the reference and next-dig paths
of :mod:`wlctl.soil.synthetic` and seven variants (shallow-long, deep-short, early or late deepest point,
different curl).  A path's depth profile is measured below the pile it is dug in: the tip is at
h(x) − (p(x) − z_DigPath(x)), h the pile's height map, p the linear pile DigPath is written for, but never
below the floor z = 0 (the ground the pile stands on).

Records (:func:`truth_record`).  The geometry of a tip path on a height-map pile is evaluated with the
pile's own queries, the way the simulated loader (:mod:`wlctl.sim.plant`) and the controller's dig record
(:mod:`wlctl.control.loop`) do it: d = ``Pile.depth``, α = ``Pile.local_slope`` over the simulator's
secant span, L_t = ``Pile.contact_length`` along the effective-blade chord, ρ = ρ₀ − Φ clipped to the
FEE's range, W_load = g·m_p with m_p = γ·w·(area the path swept so far, a working copy of the pile cut
segment by segment).  The forces are the truth's (:func:`wlctl.sim.truth_soil.truth_forces`, nominal
truth parameters of ``configs/soils/truth/SOIL.toml``, tip speed |v|, inadmissible local geometry
clamped as the plant does), plus Gaussian noise of ``noise`` × channel peak
(:func:`wlctl.soil.synthetic.add_noise`).  The record's α is clipped to [0, slope_max] as the
controller's record is (the FEE needs 0 ≤ α < π/2); the truth sees the unclipped slope, as the plant does.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from ..control.states import LoopSettings
from ..soil import geometry, synthetic
from ..soil.record import DigRecord
from ..soil.surface import Pile
from ..soil.synthetic import DigPath

SOILS: tuple[str, ...] = ("gravel", "sand", "dirt")
PILE_SHAPES: tuple[str, ...] = ("smooth", "piecewise")
#: Piecewise-linear pile: (x where the face ends in m, slope relative to α in rad); above the last, α.
PIECEWISE_FACES: tuple[tuple[float, float], ...] = ((0.30, +0.15), (0.70, -0.20))
#: Samples per dig record (5 s at 100 Hz, as the benchmark's 500-sample dig).
SAMPLES = 500

#: The nine bucket paths (times s, lengths m, angles rad).
PATHS: tuple[DigPath, ...] = (
    synthetic.REFERENCE_PATH,
    synthetic.NEXT_PATH,
    DigPath(duration=6.0, x_start=0.05, length=1.0, depth_max=0.22, shape=1.0, tilt_end=0.55),  # shallow, long
    DigPath(duration=4.5, x_start=0.20, length=0.55, depth_max=0.42, shape=0.8, tilt_end=0.50),  # deep, short
    DigPath(duration=5.0, x_start=0.10, length=0.70, depth_max=0.32, shape=0.5, tilt_end=0.60),  # deep early
    DigPath(duration=5.0, x_start=0.10, length=0.90, depth_max=0.35, shape=1.6, tilt_end=0.65),  # deep late
    DigPath(duration=5.5, x_start=0.00, length=0.85, depth_max=0.28, shape=1.2, tilt_end=0.40),  # little curl
    DigPath(duration=4.0, x_start=0.25, length=0.50, depth_max=0.30, shape=1.0, tilt_end=0.50),  # high, short
    DigPath(duration=6.0, x_start=0.12, length=0.75, depth_max=0.45, shape=1.0, tilt_end=0.69),  # deepest, full curl
)


@dataclass(frozen=True)
class PileSpec:
    """A pile of nominal slope ``slope_deg`` (degrees, for labels; SI inside), smooth or piecewise-linear."""

    slope_deg: float
    shape: str = "smooth"

    def __post_init__(self) -> None:
        if self.shape not in PILE_SHAPES:
            raise ValueError(f"pile shape {self.shape!r}: choose from {', '.join(PILE_SHAPES)}")

    @property
    def alpha(self) -> float:
        return math.radians(self.slope_deg)

    @property
    def label(self) -> str:
        return f"{self.slope_deg:g}deg-{self.shape}"

    def build(self) -> Pile:
        pile = Pile(alpha=self.alpha)
        if self.shape == "smooth":
            return pile
        knots_x, knots_z = [0.0], [0.0]
        for x_end, extra in PIECEWISE_FACES:
            knots_z.append(knots_z[-1] + (x_end - knots_x[-1]) * math.tan(self.alpha + extra))
            knots_x.append(x_end)
        x_far = float(pile.x[-1])
        knots_x.append(x_far)
        knots_z.append(knots_z[-1] + (x_far - knots_x[-2]) * math.tan(self.alpha))
        return Pile.from_heights(pile.x, np.interp(pile.x, knots_x, knots_z, left=0.0))


#: Pile of each of the nine paths in the full study (each pile kind carries two or three paths).
PATH_PILES: tuple[PileSpec, ...] = (
    PileSpec(45, "smooth"), PileSpec(45, "smooth"), PileSpec(35, "smooth"), PileSpec(35, "smooth"),
    PileSpec(45, "piecewise"), PileSpec(35, "piecewise"), PileSpec(45, "smooth"), PileSpec(45, "piecewise"),
    PileSpec(35, "piecewise"),
)


@dataclass(frozen=True)
class DigCase:
    """One dig of the ROM study: truth soil, path (index into :data:`PATHS`), pile, noise level and seed."""

    soil: str
    path: int
    pile: PileSpec
    noise: float = 0.03
    seed: int = 0

    @property
    def label(self) -> str:
        return f"{self.soil}/P{self.path}/{self.pile.label}"


def tip_path(path: DigPath, pile: Pile, alpha: float, n: int = SAMPLES):
    """(t, x_b, z_b, Φ) of ``path`` dug into ``pile``: its depth profile below the pile's height map, the tip
    kept on or above the floor z = 0 (a deep path on the 35° pile scrapes along the floor instead)."""
    t, x, z_linear, tilt = path.pose(n, alpha)
    below = geometry.pile_height(x, alpha) - z_linear
    return t, x, np.maximum(pile.height(x) - below, 0.0), tilt


def path_geometry(t, x, z, tilt, pile: Pile, gamma: float, w: float, slope_span: float, bucket) -> dict:
    """Per-sample d, L_t, ρ, α (unclipped local slope), W_load and tip speed of a tip path on ``pile``, with the
    effective blade of ``bucket`` (its ``rho0`` in rad and ``blade_length`` in m: the machine's LoaderModel)."""
    d, l_t, rho, slope = pile.record_geometry(x, z, tilt, bucket.rho0, bucket.blade_length, slope_span)
    work, swept = pile.copy(), np.zeros(len(t))
    for k in range(1, len(t)):
        swept[k] = swept[k - 1] + work.cut(x[k - 1:k + 1], z[k - 1:k + 1])
    speed = np.hypot(np.gradient(x, t), np.gradient(z, t))
    return {"d": d, "L_t": l_t, "rho": rho, "alpha": slope,
            "W_load": geometry.surcharge(gamma * w * swept), "speed": speed}


@functools.lru_cache(maxsize=64)
def truth_record(case: DigCase) -> DigRecord:
    """The noisy dig record of ``case`` (module docstring); cached per process."""
    from ..machine.model import load_loader
    from ..sim.plant import load_settings
    from ..sim.truth_soil import load_truth_soil, truth_forces

    truth = load_truth_soil(case.soil)
    pile = case.pile.build()
    t, x, z, tilt = tip_path(PATHS[case.path], pile, case.pile.alpha)
    geo = path_geometry(t, x, z, tilt, pile, truth.params.gamma, truth.env.w, load_settings().slope_span,
                        load_loader())
    speed = geo.pop("speed")
    forces = truth_forces(geo, speed, truth.params, truth.env.w, truth.env.b, on_inadmissible="clamp")
    geo["alpha"] = np.clip(geo["alpha"], 0.0, LoopSettings().slope_max)
    clean = DigRecord(t=t, **geo, F_T=forces.F_T, F_N=forces.F_N)
    return synthetic.add_noise(clean, case.noise, case.seed)


def cases(quick: bool) -> list[DigCase]:
    """The ROM study's digs: quick, three (one per soil, three pile kinds); full, the nine paths on their
    piles (:data:`PATH_PILES`) in each of the three soils."""
    if quick:
        picks = ((0, "gravel"), (4, "sand"), (5, "dirt"))
        return [DigCase(soil, p, PATH_PILES[p], seed=k) for k, (p, soil) in enumerate(picks)]
    return [DigCase(soil, p, PATH_PILES[p], seed=len(PATHS) * s + p)
            for s, soil in enumerate(SOILS) for p in range(len(PATHS))]
