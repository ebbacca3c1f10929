"""How far the controller's FEE is from the simulator's truth soil model: best-fit and next-dig RMSE.

For each soil (gravel, sand, dirt): a noise-free truth dig along ``synthetic.REFERENCE_PATH`` in the
default pile (configs/soils/truth/<soil>.toml, wlctl/sim/truth_soil.py; tip speed from the path,
W_load from the truth payload γ·w·ẋ_b·d), then the controller's FEE fitted to it with
``wlctl.soil.identify.identify`` (stages 1–3 and the stage-4 refinement, full model, nominal =
the controller-side configs/soils/<soil>.toml, ``--starts`` multistart), and the fitted FEE used to
predict a truth dig along ``NEXT_PATH``.  RMSE in N and relative to the channel's peak |F|.

Rows: ``fee_frame`` is the truth model as the simulator uses it (the wedge force resolved in the
bucket T–N frame, the project's convention); ``chord`` resolves the same wedge force on the
effective-blade chord, to show what that convention costs.

    python tools/fee_fit_to_truth.py [--starts K] [--rule min_n_gamma|min_total_force] [--n 500]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from wlctl.config import load_soil  # noqa: E402
from wlctl.machine.model import load_loader  # noqa: E402
from wlctl.sim.truth_soil import load_truth_soil  # noqa: E402
from wlctl.soil import geometry, synthetic  # noqa: E402
from wlctl.soil.identify import IdentifyOptions, identify, predict  # noqa: E402
from wlctl.soil.record import DigRecord  # noqa: E402

SOILS = ("gravel", "sand", "dirt")
#: The machine: its bucket's effective blade (ρ₀, blade length) is the synthetic digs'.
MACHINE = load_loader()


def truth_dig(path: synthetic.DigPath, truth, n: int = 500, resolve: str = "fee_frame") -> DigRecord:
    """The noise-free record of a dig along ``path`` with the truth soil (same geometry as synthetic.dig_record)."""
    env = truth.env
    t, x, z, tilt = path.pose(n, env.alpha)
    d = geometry.depth(x, z, env.alpha)
    rho = geometry.rake_angle(tilt, MACHINE.rho0)
    l_t = geometry.contact_length(x, z, rho, env.alpha, MACHINE.blade_length)
    x_dot, z_dot = np.gradient(x, t), np.gradient(z, t)
    speed = np.hypot(x_dot, z_dot)
    rate = geometry.payload_rate(x_dot, x, z, env.alpha, truth.params.gamma, env.w)
    mass = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))])
    sample = {"d": d, "L_t": l_t, "rho": rho, "alpha": np.full(n, env.alpha), "W_load": geometry.surcharge(mass)}
    out = truth.forces(sample, speed, MACHINE.rho0, resolve=resolve)
    return DigRecord(t=t, **sample, F_T=out.F_T, F_N=out.F_N)


def rmse(a, b) -> float:
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=8, help="multistart initial guesses per stage (default 8)")
    parser.add_argument("--rule", default="min_n_gamma", choices=("min_n_gamma", "min_total_force"))
    parser.add_argument("--n", type=int, default=500, help="samples per dig (default 500)")
    args = parser.parse_args(argv)
    options = IdentifyOptions(rule=args.rule, starts=args.starts, seed=0, refine=True)
    print(f"FEE ({args.rule}, full model, stages 1-4, {args.starts} starts) fitted to noise-free truth digs; "
          f"fit on REFERENCE_PATH, predict NEXT_PATH; {args.n} samples per dig")
    head = (f"{'soil':7s} {'truth':9s} | {'peak F_T':>9s} {'peak F_N':>9s} | {'fit RMSE F_T':>12s} {'F_N':>8s} "
            f"{'rel F_T':>7s} {'rel F_N':>7s} | {'next RMSE F_T':>13s} {'F_N':>8s} {'rel F_T':>7s} {'rel F_N':>7s} "
            f"| {'wall':>5s}")
    print(head)
    print("-" * len(head))
    for name in SOILS:
        truth = load_truth_soil(name)
        nominal, env = load_soil(name)
        for resolve in ("chord", "fee_frame"):
            t0 = time.perf_counter()
            ref = truth_dig(synthetic.REFERENCE_PATH, truth, args.n, resolve)
            nxt = truth_dig(synthetic.NEXT_PATH, truth, args.n, resolve)
            result = identify(ref, env.w, env.b, nominal, options)
            f_t, f_n = predict(nxt, result.theta, env.w, env.b, args.rule)
            pt, pn = np.max(np.abs(ref.F_T)), np.max(np.abs(ref.F_N))
            qt, qn = np.max(np.abs(nxt.F_T)), np.max(np.abs(nxt.F_N))
            nt, nn = rmse(f_t, nxt.F_T), rmse(f_n, nxt.F_N)
            print(f"{name:7s} {resolve:9s} | {pt:9.0f} {pn:9.0f} | {result.rmse['F_T']:12.0f} {result.rmse['F_N']:8.0f} "
                  f"{result.nrmse['F_T']:7.1%} {result.nrmse['F_N']:7.1%} | {nt:13.0f} {nn:8.0f} {nt / qt:7.1%} "
                  f"{nn / qn:7.1%} | {time.perf_counter() - t0:4.1f}s")
            if resolve == "fee_frame":
                theta = ", ".join(f"{k}={v:.4g}" for k, v in result.theta.as_dict().items())
                print(f"{'':17s}  best-fit FEE theta: {theta}")
    print("RMSE in N; rel = RMSE / peak |F| of the truth channel on that dig.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
