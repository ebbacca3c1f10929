#!/usr/bin/env python3
"""Draw the dig geometry figure of docs/model.md ("Geometry") to docs/figures/geometry.png.

Pile frame (x into the pile, z up, origin O at the toe), pile surface z = x·tanα, bucket tip B with
tilt Φ, the effective blade chord from B at ρ = ρ₀ − Φ up to the surface (A, contact length L_t),
the vertical depth d = BD, the failure plane BC at the angle β the default rule picks
(min_n_gamma: β = π/2 − α), the T–N bucket frame at the tip (T along the floor at Φ) and the tip forces F^T, F^N (drawn in
their positive, resisting sense).  Every point comes from wlctl.soil.geometry / wlctl.soil.beta.

The slope is drawn at α = 0.40 rad, not the paper's 0.785 rad: at α ≈ π/4 the plane β = π/2 − α is
parallel to the surface and C lies at infinity (docs/model.md, "Failure angle").

    python tools/plot_geometry.py [--out docs/figures/geometry.png] [--alpha 0.40] [--tilt 0.30] [--depth 0.45]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Arc, FancyArrowPatch, Polygon  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from wlctl.config import load_soil  # noqa: E402
from wlctl.machine.model import load_loader  # noqa: E402
from wlctl.soil import beta as beta_mod  # noqa: E402
from wlctl.soil import geometry  # noqa: E402

SOIL_COLOR = "#e9dcc0"
WEDGE_COLOR = "#d2b783"
BUCKET_COLOR = "#5b6770"
FORCE_COLOR = "#c0392b"
FRAME_COLOR = "#1f4e9c"


def dig_points(alpha: float, tilt: float, depth: float, x_b: float):
    """Points O, B, D, A, C, E (chord end), K (bucket floor corner) and the angles, from wlctl's functions."""
    soil, env = load_soil("paper")
    machine = load_loader()
    rho0, chord = machine.rho0, machine.blade_length
    z_b = float(geometry.pile_height(x_b, alpha)) - depth
    d = float(geometry.depth(x_b, z_b, alpha))
    rho = float(geometry.rake_angle(tilt, rho0))
    l_t = float(geometry.contact_length(x_b, z_b, rho, alpha, chord))
    sample = {"d": np.array(d), "L_t": np.array(l_t), "rho": np.array(rho), "alpha": np.array(alpha), "W_load": np.array(0.0)}
    beta = float(beta_mod.solve(beta_mod.DEFAULT_RULE, sample, soil, env.w).beta)
    # The failure plane rises forward from B at β: the same ray as a blade at rake π − β, so the
    # surface crossing C comes from contact_length (uncapped).
    l_f = float(geometry.contact_length(x_b, z_b, math.pi - beta, alpha, 1e3))

    b = np.array([x_b, z_b])
    back = np.array([-math.cos(rho), math.sin(rho)])  # along the chord, from B into the bucket
    pts = {
        "O": np.array([0.0, 0.0]),
        "B": b,
        "D": np.array([x_b, float(geometry.pile_height(x_b, alpha))]),
        "A": b + l_t * back,
        "C": b + l_f * np.array([math.cos(beta), math.sin(beta)]),
        "E": b + chord * back,
        "K": b + chord * math.cos(rho0) * np.array([-math.cos(tilt), -math.sin(tilt)]),
    }
    return pts, {"alpha": alpha, "beta": beta, "rho": rho, "rho0": rho0, "tilt": tilt, "d": d, "L_t": l_t, "L_f": l_f}


def arc(ax, center, radius, theta1, theta2, label, color="black", label_radius=None, fontsize=13):
    """Angle arc from theta1 to theta2 (rad, counter-clockwise) with a label at its middle."""
    lo, hi = sorted((theta1, theta2))
    ax.add_patch(Arc(center, 2 * radius, 2 * radius, theta1=math.degrees(lo), theta2=math.degrees(hi), color=color, lw=1.2))
    mid = 0.5 * (lo + hi)
    r = label_radius if label_radius is not None else radius + 0.06
    ax.text(center[0] + r * math.cos(mid), center[1] + r * math.sin(mid), label, color=color,
            ha="center", va="center", fontsize=fontsize)


def arrow(ax, tail, head, color, lw=2.0, style="-|>", mutation=16, zorder=6):
    ax.add_patch(FancyArrowPatch(tuple(tail), tuple(head), arrowstyle=style, mutation_scale=mutation,
                                 color=color, lw=lw, zorder=zorder, shrinkA=0, shrinkB=0))


def draw(out: Path, alpha: float, tilt: float, depth: float, x_b: float = 1.3) -> dict:
    p, a = dig_points(alpha, tilt, depth, x_b)
    rho, beta = a["rho"], a["beta"]
    t_hat = np.array([math.cos(tilt), math.sin(tilt)])  # T: along the bucket floor, into the pile
    n_hat = np.array([-math.sin(tilt), math.cos(tilt)])  # N: T rotated +90°
    B, A, C, D, E, K, O = (p[k] for k in "BACDEKO")

    plt.rcParams.update({"hatch.color": "#a88a55", "hatch.linewidth": 0.6, "mathtext.fontset": "dejavusans"})
    x_lo, x_hi, z_lo, z_hi = -0.15, 1.95, -0.3, 0.95
    fig, ax = plt.subplots(figsize=(11, 7.0), dpi=150)
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(z_lo, z_hi)
    ax.set_aspect("equal")

    # pile and ground
    surf_end = np.array([x_hi, float(geometry.pile_height(x_hi, alpha))])
    ax.add_patch(Polygon([[x_lo, 0], O, surf_end, [x_hi, z_lo], [x_lo, z_lo]], closed=True, fc=SOIL_COLOR, ec="none", zorder=0))
    ax.plot([x_lo, 0, surf_end[0]], [0, 0, surf_end[1]], color="#7a5c2e", lw=2, zorder=1)
    x_txt = 1.78
    ax.text(x_txt, float(geometry.pile_height(x_txt, alpha)) - 0.03, r"pile surface $z = x\,\tan\alpha$",
            rotation=math.degrees(alpha), rotation_mode="anchor", ha="center", va="top", fontsize=11, color="#5a4220")
    ax.text(-0.13, 0.02, "ground", fontsize=10, color="#5a4220", va="bottom")

    # failure wedge A-B-C and failure plane B-C
    ax.add_patch(Polygon([A, B, C], closed=True, fc=WEDGE_COLOR, ec="none", alpha=0.9, hatch="//", zorder=1))
    ax.plot([B[0], C[0]], [B[1], C[1]], color="#6b3d0f", lw=2.0, ls=(0, (6, 3)), zorder=3)
    side = np.array([math.sin(beta), -math.cos(beta)])  # right of B->C, outside the wedge
    q = 0.3 * B + 0.7 * C + 0.03 * side
    ax.text(*q, "failure plane", rotation=math.degrees(beta), rotation_mode="anchor", fontsize=10,
            color="#6b3d0f", ha="center", va="top")

    # bucket (schematic): floor B-K at tilt Φ, back wall K-E, effective blade chord B-E
    ax.add_patch(Polygon([B, K, E], closed=True, fc=BUCKET_COLOR, ec="none", alpha=0.10, zorder=2))
    ax.plot([B[0], K[0], E[0]], [B[1], K[1], E[1]], color=BUCKET_COLOR, lw=3, solid_capstyle="round", zorder=4)
    ax.plot([A[0], E[0]], [A[1], E[1]], color=BUCKET_COLOR, lw=1.3, ls=(0, (4, 3)), zorder=4)
    ax.plot([B[0], A[0]], [B[1], A[1]], color="black", lw=3.4, zorder=5)
    q = 0.3 * A + 0.7 * E + 0.035 * n_hat
    ax.text(*q, r"effective blade, $\rho = \rho_0 - \Phi$", rotation=-math.degrees(rho),
            rotation_mode="anchor", fontsize=10, color=BUCKET_COLOR, ha="center", va="bottom")
    q = 0.5 * (B + K) + 0.03 * np.array([math.sin(tilt), -math.cos(tilt)])
    ax.text(*q, "bucket floor", fontsize=10, color=BUCKET_COLOR, ha="center", va="top",
            rotation=math.degrees(tilt), rotation_mode="anchor")

    # horizontal references through B and A, and the vertical depth d = BD
    ax.plot([B[0] - 0.62, B[0] + 0.32], [B[1], B[1]], color="0.3", lw=0.8, ls=":", zorder=3)
    ax.plot([A[0] - 0.32, A[0]], [A[1], A[1]], color="0.3", lw=0.8, ls=":", zorder=3)
    arrow(ax, 0.5 * (B + D), D, "0.1", lw=1.1, mutation=10)
    arrow(ax, 0.5 * (B + D), B, "0.1", lw=1.1, mutation=10)
    ax.text(B[0] + 0.025, B[1] + 0.7 * (D[1] - B[1]), r"$d$", fontsize=15, va="center", ha="left")

    # contact length L_t: dimension line beside A-B on the wedge side
    off = 0.1 * n_hat
    arrow(ax, 0.5 * (A + B) + off, A + off, "0.1", lw=1.0, mutation=9)
    arrow(ax, 0.5 * (A + B) + off, B + off, "0.1", lw=1.0, mutation=9)
    for q in (A, B):
        ax.plot(*zip(q + 0.02 * n_hat, q + 0.13 * n_hat), color="0.3", lw=0.7)
    ax.text(*(0.5 * A + 0.5 * B + 0.16 * n_hat), r"$L_t$", fontsize=15, ha="center", va="center")

    # angles
    arc(ax, O, 0.32, 0.0, alpha, r"$\alpha$", label_radius=0.4, fontsize=15)
    arc(ax, B, 0.17, 0.0, beta, r"$\beta$", color="#6b3d0f", label_radius=0.23, fontsize=15)
    arc(ax, A, 0.14, math.pi - rho, math.pi, r"$\rho$", label_radius=0.2, fontsize=15)
    arc(ax, B, 0.36, math.pi, math.pi + tilt, r"$\Phi$", label_radius=0.43, fontsize=15)

    # T–N frame at the tip
    arrow(ax, B, B + 0.27 * t_hat, FRAME_COLOR, lw=1.8, mutation=13)
    arrow(ax, B, B + 0.27 * n_hat, FRAME_COLOR, lw=1.8, mutation=13)
    ax.text(*(B + 0.32 * t_hat), r"$T$", color=FRAME_COLOR, fontsize=15, ha="center", va="center")
    ax.text(*(B + 0.31 * n_hat + np.array([0.02, 0.0])), r"$N$", color=FRAME_COLOR, fontsize=15, ha="center", va="center")

    # tip forces on the bucket, drawn in their positive (resisting) sense: F^T along -T, F^N along -N
    ft_tail = B - 0.03 * t_hat + 0.05 * n_hat
    arrow(ax, ft_tail, ft_tail - 0.26 * t_hat, FORCE_COLOR, lw=2.6, mutation=18)
    ax.text(*(ft_tail - 0.15 * t_hat + 0.06 * n_hat), r"$F^T$", color=FORCE_COLOR, fontsize=15, ha="center", va="center")
    m = B - 0.30 * t_hat + 0.28 * n_hat
    arrow(ax, m, m - 0.22 * n_hat, FORCE_COLOR, lw=2.6, mutation=18)
    ax.text(*(m - 0.12 * n_hat - 0.06 * t_hat), r"$F^N$", color=FORCE_COLOR, fontsize=15, ha="center", va="center")

    # points
    labels = (("O", O, (-0.02, -0.06), "right"), ("B", B, (0.0, -0.07), "center"), ("A", A, (-0.02, 0.05), "right"),
              ("C", C, (-0.01, 0.06), "center"), ("D", D, (-0.01, 0.06), "center"))
    for name, q, dxy, ha in labels:
        ax.plot(*q, "o", color="black", ms=5, zorder=8)
        ax.text(q[0] + dxy[0], q[1] + dxy[1], name, fontsize=14, fontweight="bold", ha=ha, va="center", zorder=8)

    # pile-frame axes
    o = np.array([x_lo + 0.05, z_lo + 0.04])
    arrow(ax, o, o + [0.18, 0], "black", lw=1.2, mutation=10)
    arrow(ax, o, o + [0, 0.18], "black", lw=1.2, mutation=10)
    ax.text(o[0] + 0.21, o[1], r"$x$", fontsize=13, va="center")
    ax.text(o[0] + 0.03, o[1] + 0.17, r"$z$", fontsize=13, ha="left", va="center")

    caption = (f"drawn at $\\alpha$ = {alpha:.2f} rad (paper: 0.785),  $\\Phi$ = {tilt:.2f},  $\\rho_0$ = {a['rho0']:.2f},  "
               f"$\\rho$ = {rho:.2f},  $\\beta = \\pi/2-\\alpha$ = {beta:.2f} rad (min_n_gamma);  "
               f"$d$ = {a['d']:.2f} m,  $L_t$ = {a['L_t']:.2f} m.\n"
               "Hatched: failure wedge ABC.  Red: tip forces on the bucket, drawn in their positive (resisting) sense.")
    ax.set_title("Dig geometry in the pile frame (x into the pile, z up, origin O at the toe; lengths in m)", fontsize=12)
    ax.text(0.5, -0.06, caption, transform=ax.transAxes, ha="center", va="top", fontsize=10, linespacing=1.6)
    ax.tick_params(labelsize=9)
    ax.set_xticks(np.arange(0.0, 2.01, 0.5))
    ax.set_yticks(np.arange(0.0, 1.01, 0.5))
    for spine in ("top", "right"):
        ax.spines[spine].set_visible(False)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, bbox_inches="tight", pad_inches=0.15)
    plt.close(fig)
    return a


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "figures" / "geometry.png")
    parser.add_argument("--alpha", type=float, default=0.40, help="pile slope drawn, rad (< pi/4 so that C exists)")
    parser.add_argument("--tilt", type=float, default=0.30, help="bucket tilt Phi, rad")
    parser.add_argument("--depth", type=float, default=0.55, help="tip depth d below the surface, m")
    args = parser.parse_args(argv)
    if not 0.0 < args.alpha < math.pi / 4:
        parser.error("--alpha must lie in (0, pi/4): at alpha >= pi/4 the plane beta = pi/2 - alpha never meets the surface")
    a = draw(args.out, args.alpha, args.tilt, args.depth)
    print(f"wrote {args.out}: " + ", ".join(f"{k}={v:.3f}" for k, v in a.items()))


if __name__ == "__main__":
    main()
