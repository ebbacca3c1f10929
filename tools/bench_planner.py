#!/usr/bin/env python3
"""Benchmark: planner build time, cold solve and warm re-solve, per solver and option set, beside the paper's 1.2 s.

The paper's problem (configs/planner.toml, soil configs/soils/paper.toml; ``--soil`` another) with the config's cost
or ``--cost`` (power2, energy: docs/planner.md, "The two costs").  Cold: from the
zero-input initial guess the planner uses.  Warm re-solve: the next dig's soil (k_c +10 %,
n +0.02, C +30 Pa), started from the previous optimum and its multipliers.  p50 and p99 over
``--repeats`` solves, and the ratio of IPOPT with default options (the paper's solver, the first row) to each
case's p50, cold and warm; then the full ``Planner.plan`` call (solve + checks + energy), cold and warm.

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


def timed(fn, repeats, before=None):
    """(p50, p99) of ``repeats`` calls of ``fn`` in s, each after an untimed call of ``before`` if given, and the
    last call's return value."""
    times, last = [], None
    for _ in range(repeats):
        if before is not None:
            before()
        t0 = time.perf_counter()
        last = fn()
        times.append(time.perf_counter() - t0)
    return (statistics.median(times), float(np.percentile(times, 99))), last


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
    print(f"{'solver':<7} {'options':<32} {'build [s]':>9} {'cold p50/p99 [ms]':>18} {'iter':>5} "
          f"{'warm p50/p99 [ms]':>18} {'iter':>5} {'ok':>3} {'IPOPT-default/this':>19} {'paper/cold':>10}")
    baseline = None  # IPOPT default's (cold, warm) p50, the first case
    for solver, label, options in CASES:
        t0 = time.perf_counter()
        nlp = ShootingNLP(settings, env.w, env.b, solver, options)
        build = time.perf_counter() - t0
        z0 = nlp.pack(x_guess, u0)
        p_cold = nlp.parameters(scenario.theta, settings.x0, scenario.profile, settings.m_min)
        p_warm = nlp.parameters(next_soil, settings.x0, scenario.profile, settings.m_min)
        cold_t, cold = timed(lambda: nlp.solve(z0, p_cold), args.repeats)
        warm_t, warm = timed(lambda: nlp.solve(cold["z"], p_warm, cold["lam_x"], cold["lam_g"]), args.repeats)
        baseline = baseline or (cold_t[0], warm_t[0])
        ok = "yes" if cold["success"] and warm["success"] else "no"
        ratio = f"{baseline[0] / cold_t[0]:.2f} / {baseline[1] / warm_t[0]:.2f}"
        print(f"{solver:<7} {label:<32} {build:9.3f} {1e3 * cold_t[0]:8.1f} / {1e3 * cold_t[1]:7.1f} "
              f"{cold['iterations']:5d} {1e3 * warm_t[0]:8.1f} / {1e3 * warm_t[1]:7.1f} {warm['iterations']:5d} {ok:>3} "
              f"{ratio:>19} {PAPER_SECONDS / cold_t[0]:9.0f}x")
    for solver in ("fatrop", "ipopt"):
        planner = Planner(settings, env.w, env.b, solver)
        cold_t, plan = timed(lambda: planner.plan(scenario.theta, env.alpha, warm_start=False), args.repeats)
        warm_t, plan2 = timed(lambda: planner.plan(next_soil, env.alpha), args.repeats,
                              before=lambda: planner.plan(scenario.theta, env.alpha, warm_start=False))
        print(f"Planner.plan ({solver}): cold p50 {1e3 * cold_t[0]:.1f} / p99 {1e3 * cold_t[1]:.1f} ms, warm p50 "
              f"{1e3 * warm_t[0]:.1f} / p99 {1e3 * warm_t[1]:.1f} ms (warm {plan2.warm}), "
              f"success {plan.success and plan2.success}, {plan.energy.energy_per_kg:.2f} J/kg")


if __name__ == "__main__":
    main()
