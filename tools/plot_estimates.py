#!/usr/bin/env python3
"""Figure: the closed loop's soil estimates with their σ bands over ``--digs`` digs, per shipped soil, by both
identification methods (issue 15).

The methods are the paper's per-dig fit (memory λ = 0) and the MAP fit with the previous dig's estimate and
information as its prior (λ = 0.5, the default of configs/controller.toml; wlctl.soil.identify, stage 5).  Each run is
``wlctl demo``'s (:func:`wlctl.demo.run_once`: the simulated loader, the worker identifying and planning after every
dig, seed ``--seed``).

Each panel is one parameter of one soil. It shows:

- the estimate identified from each dig, with ±σ: the worker's standard error, with the residual's correlation
  inflation κ;
- a hollow marker where the estimate is flagged: on a bound, not identifiable, or its σ spanning the bounds;
- the identification bounds (grey);
- the truth soil's value of the same name (configs/soils/truth/NAME.toml), dashed. The truth is McKyes' wedge and not
  the FEE, so that line is a reference, not a target.

The CSV has one row per soil, method, dig and parameter: the estimate, σ and flags.

    python tools/plot_estimates.py [--digs 10] [--seed 1] [--out docs/results/estimates.png]
                                   [--csv docs/results/estimates.csv]
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from wlctl.demo import run_once  # noqa: E402
from wlctl.sim.truth_soil import load_truth_soil, truth_soil_path  # noqa: E402
from wlctl.soil.params import BOUNDS  # noqa: E402

SOILS = ("sand", "gravel", "dirt")
#: (label, memory λ) of the two methods.
METHODS = (("per dig (λ = 0)", 0.0), ("MAP, previous dig as prior (λ = 0.5)", 0.5))
#: The parameters shown: those the loop identifies with a standard error (γ is fixed; k_c, k_φ enter only as k_eq).
PARAMS = (("C", "C (Pa)"), ("C_a", "C_a (Pa)"), ("phi", "φ (rad)"), ("delta", "δ (rad)"), ("n", "n (–)"))


def _runs(digs: int, seed: int) -> dict:
    """{(soil, memory): [demo row per dig]}."""
    runs = {}
    for soil in SOILS:
        for label, memory in METHODS:
            print(f"{soil}, {label}: {digs} digs ...", file=sys.stderr, flush=True)
            runs[soil, memory] = run_once(digs, soil, seed, memory=memory)["digs"]
    return runs


def _write_csv(runs: dict, path: Path) -> None:
    with path.open("w", newline="") as f:
        out = csv.writer(f)
        out.writerow(["soil", "memory", "dig", "parameter", "estimate", "stderr", "flags"])
        for (soil, memory), rows in runs.items():
            for row in rows:
                theta = row.get("theta") or {}
                stderr = row.get("stderr") or {}
                flags = row.get("flags") or {}
                for name, _ in PARAMS:
                    out.writerow([soil, memory, row["index"], name, theta.get(name, ""),
                                  "" if stderr.get(name) is None else stderr[name], " ".join(flags.get(name, []))])


def _plot(runs: dict, digs: int, seed: int, path: Path) -> None:
    fig, axes = plt.subplots(len(PARAMS), len(SOILS), figsize=(4.2 * len(SOILS), 2.3 * len(PARAMS)), sharex=True)
    colours = ("tab:blue", "tab:orange")
    for j, soil in enumerate(SOILS):
        truth = load_truth_soil(truth_soil_path(soil)).params
        for i, (name, label) in enumerate(PARAMS):
            ax = axes[i][j]
            lo, hi = BOUNDS[name]
            ax.axhspan(lo, hi, color="0.93", zorder=0)
            ax.axhline(getattr(truth, name), color="k", ls="--", lw=0.8, label="truth soil" if i == j == 0 else None)
            for k, ((method, memory), colour) in enumerate(zip(METHODS, colours)):
                rows = [r for r in runs[soil, memory] if r.get("theta")]
                x = [r["index"] + (k - 0.5) * 0.2 for r in rows]
                y = [r["theta"][name] for r in rows]
                err = [(r.get("stderr") or {}).get(name) for r in rows]
                flagged = [bool((r.get("flags") or {}).get(name)) for r in rows]
                shown = [min(e, 2 * (hi - lo)) if e is not None and math.isfinite(e) else 0.0 for e in err]
                ax.errorbar(x, y, yerr=shown, fmt="none", ecolor=colour, elinewidth=0.8, capsize=2)
                ax.scatter([a for a, f in zip(x, flagged) if not f], [b for b, f in zip(y, flagged) if not f],
                           color=colour, s=14, zorder=3, label=method if i == j == 0 else None)
                ax.scatter([a for a, f in zip(x, flagged) if f], [b for b, f in zip(y, flagged) if f],
                           facecolors="none", edgecolors=colour, s=14, zorder=3)
            ax.set_ylim(lo - 0.15 * (hi - lo), hi + 0.15 * (hi - lo))
            if j == 0:
                ax.set_ylabel(label)
            if i == 0:
                ax.set_title(soil)
            if i == len(PARAMS) - 1:
                ax.set_xlabel("dig")
    fig.suptitle(f"Soil estimates ± σ, closed loop (wlctl demo, seed {seed}, {digs} digs); hollow: flagged "
                 "(on a bound, not identifiable, or σ spans the bounds); grey: bounds", y=0.995, fontsize=9)
    fig.legend(loc="upper center", bbox_to_anchor=(0.5, 0.975), ncol=3, frameon=False, fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--digs", type=int, default=10, help="digs per run, 2-100 (default 10)")
    parser.add_argument("--seed", type=int, default=1, help="the simulator's seed (default 1)")
    parser.add_argument("--out", type=Path, default=Path("docs/results/estimates.png"), help="the figure (PNG)")
    parser.add_argument("--csv", type=Path, default=Path("docs/results/estimates.csv"), help="the estimates (CSV)")
    args = parser.parse_args(argv)
    if not 2 <= args.digs <= 100:
        parser.error(f"--digs must lie in 2-100, got {args.digs}")
    for path in (args.out, args.csv):
        if not path.parent.is_dir():
            parser.error(f"no directory {path.parent} for {path}")
    runs = _runs(args.digs, args.seed)
    tmp_csv, tmp_png = args.csv.with_suffix(".csv.tmp"), args.out.with_suffix(".tmp.png")
    _write_csv(runs, tmp_csv)
    _plot(runs, args.digs, args.seed, tmp_png)
    tmp_csv.replace(args.csv)
    tmp_png.replace(args.out)
    print(f"wrote {args.out} and {args.csv}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
