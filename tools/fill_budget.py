#!/usr/bin/env python3
"""Where the payload's error comes from: every dig's fill factor split into its parts (docs/control.md, "Payload
feedback", "Where the spread comes from").

    python tools/fill_budget.py DEMO.json [DEMO.json ...] [--from-dig 3] [--band 0.075]

Each file is a ``wlctl demo --json`` document on the analytic truth (the simulator's ``removed_area_m2`` and
``density_kg_per_m3`` beside the controller's figures).  A dig's fill factor κ = m / m_placed, the payload the
simulator metered over the payload the plan sweeps on the map where it was placed (m_placed = γ̂·w·A_placed, γ̂ the
controller's density, w the bucket's width), is the product

    κ = (A_map / A_placed) · (A_true / A_map) · (ρ / γ̂) · (m / (ρ·w·A_true))                       (1)

- *tracking* A_map / A_placed: the area the machine's estimated tip swept below the map (``swept_area_m2``) against
  the area the plan sweeps there;
- *map* A_true / A_map: the area the plant cut from its own pile (``removed_area_m2``) against the controller's
  estimate of it;
- *density* ρ / γ̂: the bulk density the plant drew for the dig against the controller's;
- *rest* m / (ρ·w·A_true): what the bucket lost (spill, capacity), 1 without either.

Beside them the weighing, m_w / m (the payload the controller weighed in CARRY over the metered one), which goes into
the next digs' κ̂.  Per soil the tool prints, over the digs from ``--from-dig`` on, the mean and the standard
deviation (n − 1) of the natural logarithm of each part (a relative spread: 0.03 is about 3 %), and of κ itself; then
the payload errors m/m_target − 1: their median |error| and how many lie within ±``--band``; and what the density's
spread alone allows: if every other part were exact and κ̂ knew the mean density, a dig would lie within the band with
probability p = P(|N(0, s_ρ)| ≤ ln(1 + band)) (symmetric in ln; s_ρ the density part's measured spread), all n of
them with pⁿ.  γ̂ is the density of each row's identified soil (γ is not identified: it stays the configured one),
else the nominal soil config's; w the loader's (configs/loader.toml).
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


def parts(row: dict, gamma_hat: float, w: float) -> dict[str, float] | None:
    """The factors of eq. (1) (and κ, the weighing) of one dig row, or None if the row lacks one of its figures."""
    need = ("payload_kg", "placed_payload_kg", "swept_area_m2", "removed_area_m2", "density_kg_per_m3",
            "payload_weighed_kg")
    if any(not isinstance(row.get(k), (int, float)) or not row[k] > 0 for k in need):
        return None
    placed_area = row["placed_payload_kg"] / (gamma_hat * w)
    rho, true, swept, m = row["density_kg_per_m3"], row["removed_area_m2"], row["swept_area_m2"], row["payload_kg"]
    return {"tracking": swept / placed_area, "map": true / swept, "density": rho / gamma_hat,
            "rest": m / (rho * w * true), "kappa": m / row["placed_payload_kg"], "weighing": row["payload_weighed_kg"] / m}


def budget(docs: list[dict], from_dig: int = 3, band: float = 0.075) -> dict[str, dict]:
    """Per soil (the documents' ``soil``): ``{"digs": n, "mean": {part: mean ln}, "sd": {part: sd ln},
    "median_abs_error": …, "in_band": count, "p_density_only": p, "p_all_density_only": pⁿ}``."""
    out: dict[str, dict] = {}
    for soil in dict.fromkeys(doc["soil"] for doc in docs):
        logs = {p: [] for p in PARTS}
        errors = []
        for doc in (d for d in docs if d["soil"] == soil):
            nominal, env = config.load_soil(doc["nominal"])
            for row in doc["digs"]:
                if row["index"] < from_dig:
                    continue
                gamma_hat = (row.get("theta") or {}).get("gamma", nominal.gamma)
                factors = parts(row, gamma_hat, env.w)
                if factors is None:
                    raise ValueError(f"{soil}, seed {doc.get('seed')}, dig {row['index']}: a figure of eq. (1) is "
                                     "missing or not > 0 (a demo JSON on the analytic truth has them all)")
                for name, value in factors.items():
                    logs[name].append(math.log(value))
                errors.append(row["payload_kg"] / row["payload_target_kg"] - 1.0)
        n = len(errors)
        if n < 2:
            raise ValueError(f"{soil}: {n} dig(s) from dig {from_dig} on; the spreads need at least 2")
        sd = {p: float(np.std(v, ddof=1)) for p, v in logs.items()}
        half = math.log(1.0 + band)
        p_one = math.erf(half / (sd["density"] * math.sqrt(2.0))) if sd["density"] > 0 else 1.0
        out[soil] = {"digs": n, "mean": {p: float(np.mean(v)) for p, v in logs.items()}, "sd": sd,
                     "median_abs_error": float(np.median(np.abs(errors))),
                     "in_band": int(np.sum(np.abs(errors) <= band)), "p_density_only": p_one,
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
    docs = []
    for path in args.files:
        try:
            docs.append(json.loads(path.read_text()))
        except (OSError, ValueError) as exc:
            print(f"fill_budget: {path}: {exc}", file=sys.stderr)
            return 2
    try:
        result = budget(docs, args.from_dig, args.band)
    except (KeyError, ValueError) as exc:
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
