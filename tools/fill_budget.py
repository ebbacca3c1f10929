#!/usr/bin/env python3
"""Where the payload's error comes from: every dig's fill factor split into its parts (docs/control.md, "Payload
feedback", "Where the spread comes from").

    python tools/fill_budget.py DEMO.json [DEMO.json ...] [--from-dig 3] [--band 0.075]

Each file is a ``wlctl demo --json`` document on the analytic truth (the simulator's ``removed_area_m2`` and
``density_kg_per_m3`` beside the controller's figures).  A dig's fill factor κ = m / m_placed, the payload the
simulator metered over the payload the plan sweeps on the map where it was placed (m_placed = γ̂·w·A_placed, γ̂ the
controller's density, w the bucket's width), is the product

    κ = (A_map / A_placed) · (A_true / A_map) · (ρ / γ̂) · (m / (ρ·w·A_true))                       (1)

- *tracking* A_map / A_placed: the area the machine's estimated tip swept below the map in DIG and EXIT
  (``swept_area_m2``) against the area the plan itself sweeps there;
- *map* A_true / A_map: the area the plant cut from its own pile (``removed_area_m2``) against the controller's
  estimate of it (the estimated tip's error and the map's surface's, together);
- *density* ρ / γ̂: the bulk density the plant drew for the dig (for the last of its plant digs, if the approach
  scraped a floor the plant metered as a dig of its own) against the controller's;
- *rest* m / (ρ·w·A_true): what the others leave: the bucket's spill and capacity, soil lost between plant digs, and
  the density of a scraped floor's plant dig where it differs from the last one's; 1 without any of them.

The product is κ exactly, whatever γ̂ and w.  Beside them the weighing, m_w / m (the payload the controller weighed in
CARRY over the metered one; a spill in CARRY counts here), which goes into the next digs' κ̂.  Per soil the tool
prints, over the digs from ``--from-dig`` on, the mean and the standard deviation (n − 1) of the natural logarithm of
each part (a relative spread: 0.03 is about 3 %), and of κ itself; then the payload errors m/m_target − 1: their
median |error| and how many lie within ±``--band``; and what the density's spread alone allows: if every other part
were exact and κ̂ knew the mean density, a dig would lie within the band with probability
p = P(ln(1 − band) ≤ X ≤ ln(1 + band)), X ~ N(0, s_ρ) (s_ρ the density part's measured spread, itself an estimate),
all n of them with pⁿ (one draw per dig).  That bound is for a fill fixed before the dig: inside it the forces carry
the density too, through the wedge's weight and the payload's surcharge.  γ̂ is the starting estimate's density (γ is
not identified, ``WorkerConfig.fixed``): the nominal soil config's, so a document must have started from it
(``start_estimate`` "nominal"); w is the loader's (configs/loader.toml).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from wlctl import config  # noqa: E402

PARTS = ("tracking", "map", "density", "rest", "kappa", "weighing")


def _positive(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value > 0


def parts(row: dict, gamma_hat: float, w: float) -> dict[str, float] | None:
    """The factors of eq. (1) (and κ, the weighing) of one dig row, or None if the row lacks one of its figures."""
    need = ("payload_kg", "payload_target_kg", "placed_payload_kg", "swept_area_m2", "removed_area_m2",
            "density_kg_per_m3", "payload_weighed_kg")
    if not all(_positive(row.get(k)) for k in need):
        return None
    placed_area = row["placed_payload_kg"] / (gamma_hat * w)
    rho, true, swept, m = row["density_kg_per_m3"], row["removed_area_m2"], row["swept_area_m2"], row["payload_kg"]
    return {"tracking": swept / placed_area, "map": true / swept, "density": rho / gamma_hat,
            "rest": m / (rho * w * true), "kappa": m / row["placed_payload_kg"], "weighing": row["payload_weighed_kg"] / m}


def _document(doc, name: str) -> tuple[str, float, float]:
    """(soil, γ̂ kg/m³, w m) of one demo document, or ValueError naming what it lacks."""
    if not isinstance(doc, dict) or not isinstance(doc.get("digs"), list) or \
            not all(isinstance(row, dict) and isinstance(row.get("index"), int) for row in doc["digs"]):
        raise ValueError(f"{name}: not a wlctl demo --json document (an object with a list of digs, each with its index)")
    if doc.get("start_estimate") != "nominal" or not isinstance(doc.get("nominal"), str):
        raise ValueError(f"{name}: start_estimate {doc.get('start_estimate')!r}: γ̂ is known only for a run that "
                         "started from its nominal soil config")
    try:
        nominal, env = config.load_soil(doc["nominal"])
    except (OSError, ValueError) as exc:
        raise ValueError(f"{name}: nominal soil {doc['nominal']!r}: {exc}") from exc
    if env is None:
        raise ValueError(f"{name}: nominal soil {doc['nominal']!r} has no [environment] (the bucket's width)")
    return str(doc.get("soil")), float(nominal.gamma), float(env.w)


def budget(docs: dict[str, dict], from_dig: int = 3, band: float = 0.075) -> dict[str, dict]:
    """Per soil (the documents' ``soil``) of ``docs`` (name: document): ``{"digs": n, "mean": {part: mean ln},
    "sd": {part: sd ln}, "median_abs_error": …, "in_band": count, "p_density_only": p, "p_all_density_only": pⁿ}``."""
    logs: dict[str, dict[str, list[float]]] = {}  # soil: part: ln of its factor, dig by dig
    errors: dict[str, list[float]] = {}  # soil: m/m_target − 1, dig by dig
    for name, doc in docs.items():
        soil, gamma_hat, w = _document(doc, name)
        soil_logs = logs.setdefault(soil, {p: [] for p in PARTS})
        for row in (r for r in doc["digs"] if r["index"] >= from_dig):
            factors = parts(row, gamma_hat, w)
            if factors is None:
                raise ValueError(f"{name}: dig {row['index']}: a figure of eq. (1) is missing or not a number "
                                 "> 0 (a demo JSON on the analytic truth has them all)")
            for part, value in factors.items():
                soil_logs[part].append(math.log(value))
            errors.setdefault(soil, []).append(row["payload_kg"] / row["payload_target_kg"] - 1.0)
    out: dict[str, dict] = {}
    for soil, soil_logs in logs.items():
        n = len(errors.get(soil, []))
        if n < 2:
            raise ValueError(f"{soil}: {n} dig(s) from dig {from_dig} on; the spreads need at least 2")
        sd = {p: float(np.std(v, ddof=1)) for p, v in soil_logs.items()}
        s_rho = sd["density"] * math.sqrt(2.0)
        p_one = 0.5 * (math.erf(math.log(1.0 + band) / s_rho) - math.erf(math.log(1.0 - band) / s_rho)) \
            if s_rho > 0 else 1.0
        e = np.abs(errors[soil])
        out[soil] = {"digs": n, "mean": {p: float(np.mean(v)) for p, v in soil_logs.items()}, "sd": sd,
                     "median_abs_error": float(np.median(e)), "in_band": int(np.sum(e <= band)), "p_density_only": p_one,
                     "p_all_density_only": p_one ** n}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="+", type=Path, help="wlctl demo --json documents")
    ap.add_argument("--from-dig", type=int, default=3, help="first dig counted (default 3: issue 14's)")
    ap.add_argument("--band", type=float, default=0.075, help="payload band, relative (default 0.075)")
    args = ap.parse_args(argv)
    if args.from_dig < 1 or not 0 < args.band < 1:
        ap.error("--from-dig must be >= 1 and --band in (0, 1)")
    docs = {}
    for path in args.files:
        try:
            docs[str(path)] = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            print(f"fill_budget: {path}: {exc}", file=sys.stderr)
            return 2
    try:
        result = budget(docs, args.from_dig, args.band)
    except ValueError as exc:
        print(f"fill_budget: {exc}", file=sys.stderr)
        return 2
    print(f"ln of each factor of eq. (1), digs {args.from_dig}+: mean / sd (n - 1)")
    print(f"{'soil':8s} {'digs':>4s} " + " ".join(f"{p:>15s}" for p in PARTS))
    for soil, r in result.items():
        print(f"{soil:8s} {r['digs']:4d} " + " ".join(f"{r['mean'][p]:+7.3f}/{r['sd'][p]:.3f}" for p in PARTS))
    print(f"\npayload error m/m_target - 1 and the density-only bound (band ±{args.band:.1%})")
    print(f"{'soil':8s} {'median |e|':>10s} {'in band':>9s} {'p, density only':>16s} {'p^n':>8s}")
    for soil, r in result.items():
        print(f"{soil:8s} {r['median_abs_error']:10.1%} {r['in_band']:4d}/{r['digs']:<4d} {r['p_density_only']:16.3f} "
              f"{r['p_all_density_only']:8.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
