#!/usr/bin/env python3
"""Benchmark: planner build time, cold solve and warm re-solve, per solver and option set, beside the paper's 1.2 s.

The paper's problem (configs/planner.toml, soil configs/soils/paper.toml; ``--soil`` another) with the config's cost
or ``--cost`` (power2, energy: docs/planner.md, "The two costs").  Cold: from the
zero-input initial guess the planner uses.  Warm re-solve: the next dig's soil (k_c +10 %,
n +0.02, C +30 Pa), started from the previous optimum and its multipliers.  Medians over
``--repeats`` solves; the last column is the full ``Planner.plan`` call (solve + checks + energy).

    python tools/bench_planner.py [--repeats 15] [--cost power2|energy] [--soil paper]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np

from wlctl import config
from wlctl.planning import settings as planner_settings
from wlctl.planning.nlp import ShootingNLP
from wlctl.planning.planner import FATROP_WARM, IPOPT_WARM, Planner
from wlctl.planning.profile import Profile
from wlctl.planning.trajectory import Scenario, simulate
from wlctl.planning.variables import NU

PAPER_SECONDS = 1.2
CASES = (
    ("ipopt", "default (exact Hessian, MUMPS)", {}),
    ("ipopt", "limited-memory Hessian", {"ipopt": {"hessian_approximation": "limited-memory"}}),
    ("ipopt", "warm-start tuned", IPOPT_WARM),
    ("fatrop", "default (exact Hessian)", {}),
    ("fatrop", "warm-start tuned (mu_init 1e-4)", FATROP_WARM),
)


def median_time(fn, repeats):
    times, last = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        last = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), last


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--cost", choices=planner_settings.COSTS, help="the NLP's cost (default: configs/planner.toml)")
    parser.add_argument("--soil", default="paper", help="a shipped soil or a soil TOML (default paper)")
    args = parser.parse_args()
    settings = planner_settings.load(cost=args.cost)
    soil, env = config.load_soil(args.soil)
    scenario = Scenario(soil, env.w, env.b, Profile.linear(env.alpha))
    next_soil = soil.replace(k_c=1.1 * soil.k_c, n=soil.n + 0.02, C=soil.C + 30.0)
    u0 = np.zeros((settings.N, NU))
    x_guess = simulate(settings.x0, u0, scenario, settings)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}; "
          f"N = {settings.N}, {args.repeats} repeats, cost {settings.cost}, soil {args.soil}; "
          f"paper: {PAPER_SECONDS} s (IPOPT, 14th-gen i9)")
    print(f"{'solver':<7} {'options':<32} {'build [s]':>9} {'cold [ms]':>10} {'iter':>5} {'warm [ms]':>10} {'iter':>5} "
          f"{'ok':>3} {'paper/cold':>10}")
    for solver, label, options in CASES:
        t0 = time.perf_counter()
        nlp = ShootingNLP(settings, env.w, env.b, solver, options)
        build = time.perf_counter() - t0
        z0 = nlp.pack(x_guess, u0)
        p_cold = nlp.parameters(scenario.theta, settings.x0, scenario.profile, settings.m_min)
        p_warm = nlp.parameters(next_soil, settings.x0, scenario.profile, settings.m_min)
        cold_t, cold = median_time(lambda: nlp.solve(z0, p_cold), args.repeats)
        warm_t, warm = median_time(lambda: nlp.solve(cold["z"], p_warm, cold["lam_x"], cold["lam_g"]), args.repeats)
        ok = "yes" if cold["success"] and warm["success"] else "no"
        print(f"{solver:<7} {label:<32} {build:9.3f} {1e3 * cold_t:10.1f} {cold['iterations']:5d} {1e3 * warm_t:10.1f} "
              f"{warm['iterations']:5d} {ok:>3} {PAPER_SECONDS / cold_t:9.0f}x")
    for solver in ("fatrop", "ipopt"):
        planner = Planner(settings, env.w, env.b, solver)
        cold_t, plan = median_time(lambda: planner.plan(scenario.theta, env.alpha, warm_start=False), args.repeats)

        def replan():
            planner.plan(scenario.theta, env.alpha, warm_start=False)
            return planner.plan(next_soil, env.alpha)

        pair_t, plan2 = median_time(replan, args.repeats)
        print(f"Planner.plan ({solver}): cold {1e3 * cold_t:.1f} ms, cold+warm pair {1e3 * pair_t:.1f} ms "
              f"(warm ≈ {1e3 * (pair_t - cold_t):.1f} ms), success {plan.success and plan2.success}, "
              f"{plan.energy.energy_per_kg:.2f} J/kg")


if __name__ == "__main__":
    main()
