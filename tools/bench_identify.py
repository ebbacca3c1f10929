#!/usr/bin/env python3
"""Benchmark: median wall time of soil identification on a 500-sample dig, beside the paper's figures.

Cases: full model and ROM φ*+γ*; single start and 12 starts; three stages (the paper's method)
and with stage 4; each with the compiled per-sample Jacobians (:mod:`wlctl.compiled`) and with CasADi's own
evaluation of them, alternating in the same process.  The dig is the synthetic reference dig in the paper's soil
with 3 % noise; the first guess is a deliberately wrong soil.  Paper (14th-gen i9): 39 s full, 29 s ROM φ*+γ*.

With ``--run-dir DIR`` (a ``wlctl demo --run-dir`` or ``wlctl run --run-dir`` directory) it times instead the
worker's identification of each recorded dig as the controller runs it (γ fixed, one start, stage 4), each from
the estimate identified before it: data only (memory 0), and the MAP fit with the previous dig's estimate and
information as the prior (``--memory``, default 0.5; stage 5 on top).  Per dig: samples, the time of each stage
and its residual evaluations, where the time goes.

    python tools/bench_identify.py [--repeats 7] [--json out.json]
    python tools/bench_identify.py --run-dir DIR [--memory 0.5] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

from wlctl import config
from wlctl.control import rundir
from wlctl.machine.model import load_loader
from wlctl.soil import record as record_io
from wlctl.soil import derivatives, synthetic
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
    parser.add_argument("--run-dir", help="time the controller's identification of this run directory's digs instead")
    parser.add_argument("--memory", type=float, default=0.5, help="lambda of the MAP fit in --run-dir mode")
    args = parser.parse_args()
    if args.run_dir:
        rows = closed_loop(args.run_dir, args.memory)
        if args.json:
            with open(args.json, "w") as fh:
                json.dump(rows, fh, indent=2)
        return
    record = synthetic.add_noise(synthetic.dig_record(synthetic.REFERENCE_PATH, TRUTH, ENV, load_loader(), n=500), 0.03, seed=1)
    identify(record, ENV.w, ENV.b, GUESS)  # warm-up: builds the CasADi functions (and loads the library) once
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}")
    print(f"dig: {len(record)} samples, 3 % noise; median of {args.repeats} runs, the two evaluations alternating "
          f"(and which goes first); compiled: {derivatives.evaluation()}")
    print(f"{'model':<10} {'starts':>6} {'evaluation':<19} {'stages 1-3 [s]':>15} {'1-4 [s]':>8} {'paper [s]':>10} "
          f"{'speed-up':>9}")
    rows = []
    for rom, fixed in (("full", ()), ("phi,gamma", ("phi", "gamma"))):
        for starts in (1, 12):
            times = {}
            for refine in (False, True):
                samples = {True: [], False: []}
                for repeat in range(args.repeats):
                    for compiled in ((True, False) if repeat % 2 == 0 else (False, True)):
                        options = IdentifyOptions(fixed=fixed, starts=starts, refine=refine, compiled=compiled)
                        t0 = time.perf_counter()
                        identify(record, ENV.w, ENV.b, GUESS, options)
                        samples[compiled].append(time.perf_counter() - t0)
                for compiled, values in samples.items():
                    times[compiled, refine] = statistics.median(values)
            paper = PAPER_SECONDS[rom]
            library = "compiled" if derivatives.evaluation().startswith("compiled ") else "casadi (no library)"
            for compiled, label in ((True, library), (False, "casadi")):
                staged, refined = times[compiled, False], times[compiled, True]
                rows.append({"model": rom, "starts": starts, "evaluation": label, "staged_s": staged,
                             "refined_s": refined, "paper_s": paper})
                print(f"{rom:<10} {starts:>6} {label:<19} {staged:15.3f} {refined:8.3f} {paper:10.0f} "
                      f"{paper / staged:8.0f}x")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=2)


def closed_loop(directory: str, memory: float) -> list[dict]:
    """The ``--run-dir`` mode (module docstring): one row per dig and method."""
    env = config.default_environment()
    entries = [e for e in rundir.read_digs(directory).entries if e.get("csv")]
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; {len(entries)} digs of {directory}")
    print(f"{'dig':>3} {'samples':>7} {'memory':>6} {'total [s]':>9}  stages: wall s (residual evaluations)")
    rows, chains = [], {0.0: None, memory: None}
    nominal = SoilParams.from_dict(entries[0]["soil"])
    for lam in chains:
        estimate, prior = nominal, None
        for entry in entries:
            record = record_io.read(os.path.join(directory, entry["csv"]))
            options = IdentifyOptions(fixed=("gamma",), memory=lam)
            result = identify(record, env.w, env.b, estimate, options, prior if lam > 0 else None)
            stages = " ".join(f"{s.stage}: {s.wall_s:.3f} ({s.nfev})" for s in result.stages)
            print(f"{entry['index']:>3} {len(record):>7} {lam:>6g} {result.wall_s:9.3f}  {stages}")
            rows.append({"dig": entry["index"], "samples": len(record), "memory": lam, "wall_s": result.wall_s,
                         "stages": [s.as_json() for s in result.stages]})
            estimate, prior = result.theta, result.as_prior()
    return rows


if __name__ == "__main__":
    main()
