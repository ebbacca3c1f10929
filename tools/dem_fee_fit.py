#!/usr/bin/env python3
"""Diagnosis: why the FEE does not fit the DEM plant's forces (docs/results/dem/README.md).

One closed-loop run (``wlctl demo --plant dem``: the controller, its worker, the DEM plant) in which every dig-record
row the controller writes is paired with the plant's truth its frames encode: the node measures the plant before it
steps it (:meth:`wlctl.sim.node.LoaderNode.tick`), so a cycle's row goes with the truth at the end of the step
before.  Each dig is then identified (:func:`wlctl.soil.identify.identify`, all parameters free, ``--starts`` starts
from the nominal soil, as ``wlctl identify --starts 4``; the worker in closed loop starts once from its last
estimate) on three records with the same rows, which separate the causes:

* ``controller``: the record as the controller wrote it (its pile map's geometry, its estimated forces);
* ``true geometry``: the plant's depth, contact length, rake and slope (against the surface the dig started on) and
  its payload weight, with the controller's forces: the pile map's error removed;
* ``truth``: the plant's geometry and the plant's contact force at the tip (F_T, F_N without the held grains'
  weight, docs/dem.md): the estimation of the forces from the pressures removed as well.  What is left is the FEE
  against the grains.

Per record: nRMSE F_T, F_N (RMSE over the channel's peak |F|, as ``wlctl identify``), the RMSE as a share of the
measured RMS (at 90 % or more a fit is refused as no better than zero force: ``wlctl.soil.identify.MEANINGLESS_FIT``)
and whether the fit is refused.  Per dig, on the plant's side:

* ``smooth``: the RMSE of the truth forces about their own 0.2 s centred moving mean, over their peak |F|: the
  grain-scale chatter that no smooth model of the geometry can follow;
* the mean F_T, F_N and the share of rows where each is negative (the controller's estimate, the plant's truth), and
  the least F_N of the fitted FEE: its F_T and F_N are ≥ 0 but for its adhesion term (eqs. 1–2: the wedge presses
  the blade along −N), where a floor bearing on the grains under it pushes along +N (F_N < 0);
* ``floor_crossing_m``: where the contact force's line of action crosses the floor, s = M / F_N behind the cutting
  edge (M the moment about the tip: with the force at s on the floor, r = −s·T, M = r × F = s·F_N; the heel is at
  0.90 m), over the rows with |F_N| above 5 kN;
* ``F_N_split``: the RMS over those rows of the F_N of the grains outside the bucket (the pile: the digging force)
  and of what the grains in it leave once the payload's weight is taken out (their weight is added back whole; a
  load partly carried by the pile leaves a +N residue), sampled on each plant step's last engine step.

    python tools/dem_fee_fit.py [--material sand] [--seed 1] [--digs 5] [--starts 4] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from wlctl.demo import run_once
from wlctl.rig import soil_setup
from wlctl.sim.dem.bucket import contact_impulse
from wlctl.sim.dem.plant import IN_BUCKET
from wlctl.soil.identify import IdentifyOptions, identify, predict
from wlctl.soil.params import G
from wlctl.soil.record import COLUMNS, DigRecord

SMOOTH_S = 0.2  # s: the moving mean of ``smooth``
LEAST_F_N = 5e3  # N: the rows of ``floor_crossing_m`` and ``F_N_split``
PLANT_INPUTS = ("d", "L_t", "rho", "alpha", "W_load")  # the model inputs the plant knows (FEE, docs/model.md)


def normal_part(f: np.ndarray, phi: float) -> float:
    """F_N = −F·N (N), N = (−sin Φ, cos Φ) (docs/model.md), of the force ``f`` (x, z) on the bucket."""
    return float(f[0] * math.sin(phi) - f[1] * math.cos(phi))


def truth_of(plant) -> dict:
    """The plant's truth now (SI): the model inputs, the tip force and moment, and ``F_N_split``'s two parts."""
    tr = plant.truth
    width, step = plant.model.width, plant.material.engine.time_step_s
    held = {plant.grains.grains[i] for i in np.flatnonzero(plant.where == IN_BUCKET)}
    others = set(plant.grains.grains) - held
    pile = contact_impulse(plant.bucket.body, tr.pose[:2], others)[:2] * width / step
    load = contact_impulse(plant.bucket.body, tr.pose[:2], held)[:2] * width / step + (0.0, G * tr.payload)
    return {"t": tr.t, "d": tr.depth, "L_t": tr.contact_length, "rho": tr.rake, "alpha": tr.slope,
            "W_load": G * tr.payload, "F_T": tr.F_T, "F_N": tr.F_N, "moment": tr.moment,
            "F_N_pile": normal_part(pile, tr.pose[2]), "F_N_load": normal_part(load, tr.pose[2])}


class Pairing:
    """``observe`` for :func:`run_once`: each new row of the controller's dig sampler with the plant's truth its
    frames encode (module docstring), per dig number (a dig restarted after an abort starts over)."""

    def __init__(self):
        self.digs: dict[int, list[tuple[np.ndarray, dict]]] = {}
        self.offsets: set[float] = set()  # s: row time − truth time, one value if the pairing is consistent
        self.slope_max: float | None = None
        self._rows = 0
        self._dig = 0
        self._measured: dict | None = None

    def __call__(self, rig) -> None:
        sampler = rig.loop.dig.sampler
        if self.slope_max is None:
            self.slope_max = rig.loop.dig.map.slope_max
        if sampler.rows < self._rows:  # the sampler was reset: a dig started
            self._rows = 0
        if sampler.rows > 0 and self._rows == 0:
            self._dig = rig.loop.dig.dig_count + 1
            self.digs[self._dig] = []
        for row in sampler.buffer[self._rows:sampler.rows]:
            self.offsets.add(round(float(row[0]) - self._measured["t"], 9))
            self.digs[self._dig].append((row.copy(), self._measured))
        self._rows = sampler.rows
        self._measured = truth_of(rig.plant)


def records(pairs: list[tuple[np.ndarray, dict]], slope_max: float) -> dict[str, DigRecord]:
    """The three records of one dig's paired rows (module docstring); the plant's slope clipped to [0, slope_max] as
    the controller's map clips its own (the FEE's domain)."""
    rows = np.array([row for row, _ in pairs])
    rows[:, 0] -= rows[0, 0]
    truth = {k: np.array([t[k] for _, t in pairs]) for k in (*PLANT_INPUTS, "F_T", "F_N")}
    truth["alpha"] = np.clip(truth["alpha"], 0.0, slope_max)
    controller = {name: rows[:, i] for i, name in enumerate(COLUMNS)}
    plant_inputs = {**controller, **{k: truth[k] for k in PLANT_INPUTS}}
    return {"controller": DigRecord(**controller), "true geometry": DigRecord(**plant_inputs),
            "truth": DigRecord(**{**plant_inputs, "F_T": truth["F_T"], "F_N": truth["F_N"]})}


def smooth_floor(rec: DigRecord) -> dict[str, float]:
    """RMSE of each force channel about its centred moving mean over SMOOTH_S, over the channel's peak |F|."""
    dt = float(np.median(np.diff(rec.t)))
    k = max(1, int(round(SMOOTH_S / dt)) | 1)
    out = {}
    for ch in ("F_T", "F_N"):
        f = getattr(rec, ch)
        mean = np.convolve(np.pad(f, k // 2, mode="edge"), np.ones(k) / k, mode="valid")
        out[ch] = float(np.sqrt(np.mean((f - mean) ** 2)) / max(np.max(np.abs(f)), 1e-9))
    return out


def floor_side(pairs: list[tuple[np.ndarray, dict]]) -> dict | None:
    """``floor_crossing_m`` (median, 10–90 %) and ``F_N_split`` (RMS, N) over the rows with |F_N| > LEAST_F_N
    (module docstring); None if there are none."""
    t = [truth for _, truth in pairs if abs(truth["F_N"]) > LEAST_F_N]
    if not t:
        return None
    s = np.array([x["moment"] / x["F_N"] for x in t])

    def rms(key: str) -> float:
        return float(np.sqrt(np.mean([x[key] ** 2 for x in t])))

    return {"rows": len(t), "floor_crossing_m": {"median": float(np.median(s)), "p10": float(np.percentile(s, 10)),
                                                 "p90": float(np.percentile(s, 90))},
            "F_N_split_rms_N": {"F_N": rms("F_N"), "pile": rms("F_N_pile"), "load_residue": rms("F_N_load")}}


def fit(rec: DigRecord, setup, starts: int) -> dict:
    """The FEE identified on ``rec``: nRMSE, RMSE over the measured RMS (None for a channel zero throughout: nothing
    to fit), refused or not, θ, its flags, and the least F_N (N) the fitted FEE gives on the record."""
    res = identify(rec, setup.env.w, setup.env.b, setup.nominal, IdentifyOptions(starts=starts))
    share = {}
    for ch in ("F_T", "F_N"):
        rms = float(np.sqrt(np.mean(getattr(rec, ch) ** 2)))
        share[ch] = res.rmse[ch] / rms if rms > 0 else None
    _, f_n = predict(rec, res.theta, setup.env.w, setup.env.b)
    return {"nrmse": res.nrmse, "rmse_over_rms": share, "refused": bool(res.fit_problems), "F_N_min": float(f_n.min()),
            "theta": res.theta.as_dict(), "flags": {k: list(v) for k, v in res.flags.items()}}


def describe(dig: dict) -> str:
    """One line of the dig's figures (the JSON's, rounded)."""
    def pct(share):
        return "–" if share is None else f"{100 * share:.0f}"

    side = dig["floor_side"]
    where = "no |F_N| above 5 kN" if side is None else (
        f"|F_N| > 5 kN in {side['rows']} rows: crossing the floor {side['floor_crossing_m']['median']:.2f} m behind "
        f"the edge (10-90 % {side['floor_crossing_m']['p10']:.2f}..{side['floor_crossing_m']['p90']:.2f}), F_N RMS "
        f"{side['F_N_split_rms_N']['F_N'] / 1e3:.1f} kN: pile {side['F_N_split_rms_N']['pile'] / 1e3:.1f}, load residue "
        f"{side['F_N_split_rms_N']['load_residue'] / 1e3:.1f}")
    fits = "; ".join(f"{n}: {f['nrmse']['F_T']:.2f} / {f['nrmse']['F_N']:.2f} ({pct(f['rmse_over_rms']['F_T'])} / "
                     f"{pct(f['rmse_over_rms']['F_N'])} %){' R' if f['refused'] else ''}" for n, f in dig["fits"].items())
    return (f"dig {dig['index']} ({dig['samples']} rows, {dig['payload_kg'] or 0:.0f} kg; depth max controller "
            f"{dig['depth_max_m']['controller']:.2f} m, plant {dig['depth_max_m']['plant']:.2f} m, rms error "
            f"{dig['depth_error_rms_m']:.2f} m; smooth {dig['smooth']['F_T']:.2f} / {dig['smooth']['F_N']:.2f}; "
            + "; ".join(f"{ch} < 0 in {100 * dig[ch + '_negative_share']['controller']:.0f} % (controller), "
                        f"{100 * dig[ch + '_negative_share']['truth']:.0f} % (truth)" for ch in ("F_T", "F_N"))
            + "; FEE F_N min "
            f"{min(f['F_N_min'] for f in dig['fits'].values()) / 1e3:.1f} kN; {where}): {fits}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--material", default="sand")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--digs", type=int, default=5)
    p.add_argument("--starts", type=int, default=4)
    p.add_argument("--json")
    args = p.parse_args()
    setup = soil_setup(args.material, "dem")
    pairing = Pairing()
    run = run_once(args.digs, setup, args.seed, observe=pairing)
    if len(pairing.offsets) > 1:
        raise RuntimeError(f"rows and plant truth are not paired consistently: offsets {sorted(pairing.offsets)} s")
    rows = {row["index"]: row for row in run["digs"]}
    out = {"material": args.material, "seed": args.seed, "mobile_layer_m": setup.dem.pile.mobile_layer_m,
           "row_minus_truth_s": next(iter(pairing.offsets), None), "digs": []}
    print(f"{args.material}, pile seed {args.seed}: nRMSE F_T / F_N (RMSE/RMS %), refused = R")
    for k, pairs in sorted(pairing.digs.items()):
        recs = records(pairs, pairing.slope_max)
        d_ctl, d_true = recs["controller"].d, recs["truth"].d
        dig = {"index": k, "samples": len(pairs), "payload_kg": rows.get(k, {}).get("payload_kg"),
               "depth_max_m": {"controller": float(d_ctl.max()), "plant": float(d_true.max())},
               "depth_error_rms_m": float(np.sqrt(np.mean((d_ctl - d_true) ** 2))),
               "smooth": smooth_floor(recs["truth"]),
               **{f"{ch}_negative_share": {n: float(np.mean(getattr(recs[n], ch) < 0)) for n in ("controller", "truth")}
                  for ch in ("F_T", "F_N")},
               "force_mean_N": {n: {ch: float(np.mean(getattr(recs[n], ch))) for ch in ("F_T", "F_N")}
                                for n in ("controller", "truth")},
               "floor_side": floor_side(pairs), "fits": {n: fit(r, setup, args.starts) for n, r in recs.items()}}
        out["digs"].append(dig)
        print(describe(dig))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
