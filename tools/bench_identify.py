#!/usr/bin/env python3
"""Benchmark: median wall time of soil identification on a 500-sample dig, beside the paper's figures.

Cases: full model and ROM φ*+γ*; single start and 12 starts; three stages (the paper's method)
and with stage 4.  The dig is the synthetic reference dig in the paper's soil with 3 % noise;
the first guess is a deliberately wrong soil.  Paper (14th-gen i9): 39 s full, 29 s ROM φ*+γ*.

    python tools/bench_identify.py [--repeats 7] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

from wlctl.machine.model import load_loader
from wlctl.soil import synthetic
from wlctl.soil.identify import IdentifyOptions, identify
from wlctl.soil.params import Environment, SoilParams

PAPER_SECONDS = {"full": 39.0, "phi,gamma": 29.0}
TRUTH = SoilParams(gamma=1850.0, C=518.0, C_a=53.8, phi=0.075, delta=0.609, k_c=1930.0, k_phi=190.0, n=0.94)
GUESS = SoilParams(gamma=1800.0, C=1000.0, C_a=500.0, phi=0.3, delta=0.3, k_c=5000.0, k_phi=1000.0, n=1.0)
ENV = Environment(w=1.69, b=0.03, alpha=0.785)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--json")
    args = parser.parse_args()
    record = synthetic.add_noise(synthetic.dig_record(synthetic.REFERENCE_PATH, TRUTH, ENV, load_loader(), n=500), 0.03, seed=1)
    identify(record, ENV.w, ENV.b, GUESS)  # warm-up: builds the CasADi functions once per process
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}")
    print(f"dig: {len(record)} samples, 3 % noise; median of {args.repeats} runs")
    print(f"{'model':<10} {'starts':>6} {'stages 1-3 [s]':>15} {'+ stage 4 [s]':>14} {'paper [s]':>10} {'speed-up':>9}")
    rows = []
    for rom, fixed in (("full", ()), ("phi,gamma", ("phi", "gamma"))):
        for starts in (1, 12):
            times = {}
            for refine in (False, True):
                options = IdentifyOptions(fixed=fixed, starts=starts, refine=refine)
                samples = []
                for _ in range(args.repeats):
                    t0 = time.perf_counter()
                    identify(record, ENV.w, ENV.b, GUESS, options)
                    samples.append(time.perf_counter() - t0)
                times[refine] = statistics.median(samples)
            paper = PAPER_SECONDS[rom]
            rows.append({"model": rom, "starts": starts, "staged_s": times[False], "refined_s": times[True], "paper_s": paper})
            print(f"{rom:<10} {starts:>6} {times[False]:15.3f} {times[True]:14.3f} {paper:10.0f} {paper / times[False]:8.0f}x")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=2)


if __name__ == "__main__":
    main()
