#!/usr/bin/env python3
"""Staged (stages 1–3) against refined (with stage 4) identification: next-dig prediction error.

For each shipped soil and noise seed: identify from the noisy reference dig (3 % of channel peak,
Gaussian, both channels), predict the noise-free next dig (a different path), and score
RMSE / peak per channel.  Prints medians and maxima over the seeds.

    python tools/compare_refinement.py [--seeds 10] [--noise 0.03]
"""

from __future__ import annotations

import argparse

import numpy as np

from wlctl import config
from wlctl.machine.model import load_loader
from wlctl.soil import synthetic
from wlctl.soil.identify import IdentifyOptions, identify, predict


def next_dig_error(theta, record, env):
    f_t, f_n = predict(record, theta, env.w, env.b)
    return [np.sqrt(np.mean((f - ref) ** 2)) / np.max(np.abs(ref)) for f, ref in ((f_t, record.F_T), (f_n, record.F_N))]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--noise", type=float, default=0.03)
    args = parser.parse_args()
    guess, _ = config.load_soil("paper")
    machine = load_loader()
    print(f"next-dig nRMSE over {args.seeds} noise seeds ({args.noise:.0%} noise): median / max")
    print(f"{'soil':<8} {'staged F_T':>16} {'staged F_N':>16} {'refined F_T':>16} {'refined F_N':>16}")
    for name in ("paper", "sand", "gravel", "dirt"):
        truth, env = config.load_soil(name)
        reference = synthetic.dig_record(synthetic.REFERENCE_PATH, truth, env, machine)
        following = synthetic.dig_record(synthetic.NEXT_PATH, truth, env, machine)
        errors = {False: [], True: []}
        for seed in range(args.seeds):
            noisy = synthetic.add_noise(reference, args.noise, seed)
            for refine in (False, True):
                result = identify(noisy, env.w, env.b, guess, IdentifyOptions(refine=refine))
                errors[refine].append(next_dig_error(result.theta, following, env))
        cells = []
        for refine in (False, True):
            e = np.array(errors[refine])
            cells += [f"{100 * np.median(e[:, k]):6.2f} / {100 * e[:, k].max():5.2f} %" for k in (0, 1)]
        print(f"{name:<8} " + " ".join(f"{c:>16}" for c in cells))


if __name__ == "__main__":
    main()
