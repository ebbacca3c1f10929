"""The energy study (paper Results, Fig. 6): the optimal path against the Bézier, two-segment linear and
stepwise comparison paths, each dug in closed loop on the simulated loader.

Work: one closed-loop run (:func:`wlctl.demo.run_once`: simulated loader, control loop, the real
planning worker, virtual time) per (soil, path, seed) with ``digs`` digs.  The optimal run digs each
energy-optimal plan; a baseline run digs, instead, the comparison path ``wlctl compare`` makes from it
(same start, exit and enclosed area, so the same designed payload; bezier = ``bezier_drive_curl``).  Runs
of one soil and seed share the truth soil, seed and starting estimate.  Dig 1 of every run is the loop's
start template, identical for all paths, and is left out; a dig that did not run on its run's path (a kept
plan) is left out too.

Per (soil, path): mean payload (kg) and excavation energy (J) the simulator metered, and J/kg = Σ energy
/ Σ payload, over all kept digs and over dig 2 alone.  Dig 2 is the paired comparison: in every run it
starts from the same pile (cut by the same template dig 1) with the same soil estimate (identified from
dig 1), so only the path differs; from dig 3 on, the piles the runs left differ too.  Per soil and
baseline: the baseline's *excess* over the optimal path, J/kg_base / J/kg_opt − 1 (the paper's
"+15–40 %"), and the *saving* of the optimal path, 1 − J/kg_opt / J/kg_base, both in percent.  The savings
compare equal fills only as far as the paths' payloads are equal: every path gets the same payload target
(``payload_target_kg``) and the same feedback (each plan, optimal or comparison, is placed on the pile map to sweep
m_target/κ̂ of its own run's fill factors: wlctl.control.filling), and the summary gives each path's payload error
|m/m_target − 1| (median, %) and how many of its digs are within ±7.5 % of the target (issue 14's band).
"""

from __future__ import annotations

import logging
import math
import multiprocessing
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..demo import BASELINES
from . import paper
from .cluster import Item
from .dig_cases import SOILS
from .tables import fmt, markdown_table, median, write_csv

#: Short name (the report's, ``wlctl demo --path``'s) → run_once's ``worker_path``.
PATHS = {"optimal": "optimal", **BASELINES}


@dataclass(frozen=True)
class EnergyGrid:
    digs: int
    seeds: tuple[int, ...]
    runs: tuple[tuple[str, str], ...]  # (soil, short path name)
    plant: str = "analytic"  # wlctl.sim.PLANTS: the truth soil, or the DEM plant (soil = its material)


QUICK = EnergyGrid(digs=2, seeds=(1,), runs=(*((s, "optimal") for s in SOILS), ("gravel", "bezier"),
                                              ("sand", "linear"), ("dirt", "stepwise")))
FULL = EnergyGrid(digs=10, seeds=(1, 2, 3, 4), runs=tuple((s, p) for s in SOILS for p in PATHS))
#: The DEM plant's materials (configs/soils/dem/) and its grids: a pile per seed (docs/dem.md).
DEM_SOILS = ("sand", "gravel")
DEM_QUICK = EnergyGrid(digs=2, seeds=(1,), runs=(("sand", "optimal"), ("gravel", "bezier")), plant="dem")
DEM_FULL = EnergyGrid(digs=5, seeds=tuple(range(1, 9)), runs=tuple((s, p) for s in DEM_SOILS for p in PATHS), plant="dem")
GRIDS = {"analytic": (QUICK, FULL), "dem": (DEM_QUICK, DEM_FULL)}


def grid_of(quick: bool, plant: str = "analytic") -> EnergyGrid:
    return GRIDS[plant][0 if quick else 1]


def closed_loop_run(soil: str, path: str, seed: int, digs: int, plant: str = "analytic") -> dict:
    """Work item: one closed-loop run on ``path`` (short name) on ``plant``; its per-dig rows and loop counters."""
    from ..demo import run_once
    from ..rig import soil_setup

    if multiprocessing.current_process().daemon:
        raise RuntimeError("the closed loop starts the planning worker process, which a daemonic process cannot: "
                           "run the dask workers with distributed.worker.daemon = False "
                           "(DASK_DISTRIBUTED__WORKER__DAEMON=False)")
    quiet = logging.getLogger("wlctl")  # plan failures are in the rows ("error"); no log lines on the worker
    level = quiet.level
    quiet.setLevel(logging.ERROR)
    try:
        out = run_once(digs, soil_setup(soil, plant), seed, worker_path=PATHS[path])
    finally:
        quiet.setLevel(level)
    return {"soil": soil, "path": path, "seed": seed, "plant": plant, "digs": out["digs"],
            "loop": {k: v for k, v in out["loop"].items() if k != "counters"}}


def items(quick: bool, plant: str = "analytic") -> list[Item]:
    grid = grid_of(quick, plant)
    where = "" if plant == "analytic" else f" ({plant})"
    return [Item("energy", f"energy{where} {soil} {path} seed {seed}", closed_loop_run,
                 (soil, path, seed, grid.digs, plant), priority=3) for seed in grid.seeds for soil, path in grid.runs]


def dig_rows(runs: list[dict]) -> list[dict]:
    """One row per dig of every run, with ``kept``: counted in the comparison (module docstring)."""
    rows = []
    for run in runs:
        for d in run["digs"]:
            dug = d.get("path")
            kept = (d["index"] > 1 and d.get("error") is None and dug == PATHS[run["path"]]
                    and d.get("payload_kg") and d.get("energy_J") is not None)
            rows.append({"soil": run["soil"], "path": run["path"], "seed": run["seed"], "dig": d["index"],
                         "dug": dug, "kept": bool(kept), "payload_kg": d.get("payload_kg"),
                         "payload_target_kg": d.get("payload_target_kg"),
                         "energy_J": d.get("energy_J"), "energy_per_kg": d.get("energy_per_kg"),
                         "contact_spikes": d.get("contact_spikes"),
                         "identify_s": d.get("identify_s"), "plan_s": d.get("plan_s"),
                         "plan_status": d.get("plan_status"), "error": d.get("error")})
    return rows


def _per_kg(sel: list[dict]) -> dict:
    """Digs, mean payload (kg), mean energy (J) and Σ energy / Σ payload (J/kg) of the dig rows ``sel``."""
    payload, energy = sum(r["payload_kg"] for r in sel), sum(r["energy_J"] for r in sel)
    return {"digs": len(sel), "payload_mean_kg": payload / len(sel) if sel else None,
            "energy_mean_J": energy / len(sel) if sel else None,
            "energy_per_kg": energy / payload if payload > 0 else None}


#: Issue 14's payload band: a dig is on target within ±7.5 % of m_target.
PAYLOAD_BAND = 0.075


def _payload_error(sel: list[dict]) -> dict:
    """The payload errors e = m/m_target − 1 of the dig rows ``sel`` that have a target: median |e| and mean e (%),
    and how many are within ±PAYLOAD_BAND."""
    errors = [r["payload_kg"] / r["payload_target_kg"] - 1.0 for r in sel if r.get("payload_target_kg")]
    return {"payload_error_median_pct": 100.0 * median(abs(e) for e in errors) if errors else None,
            "payload_error_mean_pct": 100.0 * sum(errors) / len(errors) if errors else None,
            "digs_on_target": sum(abs(e) <= PAYLOAD_BAND for e in errors)}


def _against(value, optimal) -> tuple[float | None, float | None]:
    """(excess %, saving %) of a comparison path's J/kg ``value`` against the optimal path's."""
    if not value or not optimal:
        return None, None
    return 100.0 * (value / optimal - 1.0), 100.0 * (1.0 - optimal / value)


def _why_left_out(row: dict, path: str) -> str:
    """The first line of the worker's error, else what kept the dig out: another path dug, no payload or no energy
    metered (the dig missed the pile), else the plan's status."""
    if row["error"]:
        why = row["error"]
    elif row["dug"] != PATHS[path]:
        why = f"dug {row['dug']}"
    elif not row["payload_kg"] or row["energy_J"] is None:
        why = "no payload (the dig missed the pile)"
    else:
        why = row["plan_status"] or "?"
    return why.splitlines()[0][:160]


def summarise(rows: list[dict]) -> list[dict]:
    """Per (soil, path): all kept digs, and dig 2 alone (the paired comparison: every run's dig 2 starts from
    the same pile, cut by the same template dig 1, and the same soil estimate, identified from it)."""
    out = []
    for soil in SOILS:
        for path in PATHS:
            mine = [r for r in rows if r["soil"] == soil and r["path"] == path]
            if not mine:
                continue
            kept = [r for r in mine if r["kept"]]
            entry = {"soil": soil, "path": path, **_per_kg(kept), **_payload_error(kept),
                     "median_dig_energy_per_kg": median(r["energy_per_kg"] for r in kept)}
            entry.update({f"dig2_{k}": v for k, v in _per_kg([r for r in kept if r["dig"] == 2]).items()})
            left_out = [r for r in mine if r["dig"] > 1 and not r["kept"]]
            reasons = sorted({_why_left_out(r, path) for r in mine if r["error"] or (r["dig"] > 1 and not r["kept"])})
            entry.update({"left_out": len(left_out), "why": "; ".join(reasons) if left_out else ""})
            out.append(entry)
    for row in out:
        opt = next((r for r in out if r["soil"] == row["soil"] and r["path"] == "optimal"), None)
        if row["path"] == "optimal" or opt is None:
            row.update(excess_pct=None, saving_pct=None, dig2_excess_pct=None, dig2_saving_pct=None)
            continue
        row["excess_pct"], row["saving_pct"] = _against(row["energy_per_kg"], opt["energy_per_kg"])
        row["dig2_excess_pct"], row["dig2_saving_pct"] = _against(row["dig2_energy_per_kg"], opt["dig2_energy_per_kg"])
    return out


PANELS = (("energy_per_kg", "J/kg, digs 2 on", "(a) energy per kilogram, all digs"),
          ("dig2_energy_per_kg", "J/kg, dig 2", "(b) energy per kilogram, dig 2 (paired start)"),
          ("payload_mean_kg", "payload [kg]", "(c) payload per dig"))


def plot_energy(summary: list[dict], path: Path) -> None:
    """Paper Fig. 6b: J/kg per path and soil, all digs and dig 2 (paper's 17 J/kg optimal and 20–25 J/kg band
    drawn), and the payload."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(PATHS)
    soils = [s for s in SOILS if any(r["soil"] == s for r in summary)]
    fig, axes = plt.subplots(1, len(PANELS), figsize=(15, 4.2), dpi=100)
    try:
        width = 0.8 / len(names)
        for ax, (key, ylabel, title) in zip(axes, PANELS):
            for k, name in enumerate(names):
                vals = [next((r[key] for r in summary if r["soil"] == s and r["path"] == name), None) for s in soils]
                ax.bar(np.arange(len(soils)) + (k - (len(names) - 1) / 2) * width,
                       [np.nan if v is None else v for v in vals], width, label=name)
            if key != "payload_mean_kg":
                ax.axhline(paper.ENERGY_OPTIMAL_J_PER_KG, color="k", ls="--", lw=1, label="paper optimal 17 J/kg")
                ax.axhspan(20.0, 25.0, color="gray", alpha=0.2, label="paper baselines 20–25 J/kg")
            ax.set(ylabel=ylabel, title=title)
            ax.set_xticks(np.arange(len(soils)), soils)
            ax.grid(axis="y", alpha=0.3)
            ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(path)
    finally:
        plt.close(fig)


def seed_savings(rows: list[dict]) -> list[dict]:
    """Per soil, comparison path and seed (one pile each on the DEM plant): J/kg of the optimal path's and the
    comparison path's kept digs of that seed, the saving 1 − J/kg_opt / J/kg_path (%), and its running mean over
    the seeds so far: how many piles it takes for the mean to settle."""
    out = []
    for soil in SOILS:
        for path in PATHS:
            if path == "optimal":
                continue
            savings = []
            for seed in sorted({r["seed"] for r in rows if r["soil"] == soil and r["path"] == path}):
                def jkg(name):
                    return _per_kg([r for r in rows if r["soil"] == soil and r["path"] == name and r["seed"] == seed
                                    and r["kept"]])["energy_per_kg"]
                opt, base = jkg("optimal"), jkg(path)
                saving = _against(base, opt)[1]
                savings.append(saving)
                known = [v for v in savings if v is not None]
                out.append({"soil": soil, "path": path, "seed": seed, "optimal_energy_per_kg": opt,
                            "energy_per_kg": base, "saving_pct": saving,
                            "running_mean_saving_pct": sum(known) / len(known) if known else None})
    return out


#: The settling criterion: the piles it takes for the mean saving's 95 % confidence half-width to be this (points).
SETTLED_PCT = 5.0


def settling(seeds: list[dict]) -> list[dict]:
    """Per soil and comparison path, from :func:`seed_savings`: the piles with a saving, the mean and standard
    deviation s of the per-pile saving (%), the 95 % confidence half-width of the mean, t₀.₉₇₅(n−1)·s/√n
    (Student's t), and the piles it would take for that half-width to be SETTLED_PCT points at the spread s seen:
    the least n ≥ 2 with t₀.₉₇₅(n−1)·s/√n ≤ SETTLED_PCT."""
    from scipy import stats

    def half_width(sd: float, n: int) -> float:
        return float(stats.t.ppf(0.975, n - 1)) * sd / math.sqrt(n)

    out = []
    for soil, path in dict.fromkeys((r["soil"], r["path"]) for r in seeds):
        values = [r["saving_pct"] for r in seeds if r["soil"] == soil and r["path"] == path
                  and r["saving_pct"] is not None]
        n = len(values)
        mean = sum(values) / n if n else None
        sd = float(np.std(values, ddof=1)) if n > 1 else None
        half = half_width(sd, n) if sd is not None else None
        needed = None
        if sd is not None:
            needed = 2
            while half_width(sd, needed) > SETTLED_PCT:
                needed += 1
        out.append({"soil": soil, "path": path, "piles": n, "mean_saving_pct": mean, "sd_saving_pct": sd,
                    "ci95_half_width_pct": half, "piles_for_settled": needed})
    return out


def finish(values: list, out: Path, quick: bool) -> dict:
    runs = [v for v in values if v is not None]
    if not runs:
        raise RuntimeError("energy study: no closed-loop run came back")
    plant = runs[0].get("plant", "analytic")
    rows = dig_rows(runs)
    summary = summarise(rows)
    seeds = seed_savings(rows)
    settled = settling(seeds)
    write_csv(out / "energy_digs.csv", rows)
    write_csv(out / "energy_summary.csv", summary)
    write_csv(out / "energy_seeds.csv", seeds)
    write_csv(out / "energy_settling.csv", settled)
    plot_energy(summary, out / "energy.png")
    return {"grid": grid_of(quick, plant), "summary": summary, "seeds": seeds, "settling": settled, "runs": len(runs),
            "figures": ["energy.png"],
            "tables": ["energy_digs.csv", "energy_summary.csv", "energy_seeds.csv", "energy_settling.csv"]}


def span(summary: list[dict], key: str) -> str:
    """"min % to max %" of ``key`` over the summary rows that have it."""
    values = [r[key] for r in summary if r[key] is not None]
    return f"{min(values):+.1f} % to {max(values):+.1f} %" if values else "–"


def section(s: dict) -> str:
    grid, summary = s["grid"], s["summary"]
    table = []
    for r in summary:
        ref = paper.ENERGY_BASELINE_J_PER_KG.get(r["path"])
        paper_jkg = f"{paper.ENERGY_OPTIMAL_J_PER_KG:g}" if r["path"] == "optimal" else f"{ref[0]:g}–{ref[1]:g}"
        excess = paper.ENERGY_EXCESS_PCT.get(r["path"])
        paper_excess = "–" if excess is None else (f"+{excess[0]:g}" if excess[0] == excess[1]
                                                   else f"+{excess[0]:g}–{excess[1]:g}")
        table.append([r["soil"], r["path"], str(r["digs"]), fmt(r["payload_mean_kg"], ".0f"),
                      fmt(r["payload_error_median_pct"], ".1f"), fmt(r["payload_error_mean_pct"], "+.1f"),
                      f"{r['digs_on_target']}/{r['digs']}",
                      fmt(r["energy_per_kg"], ".1f"), fmt(r["excess_pct"], "+.1f"), fmt(r["saving_pct"], "+.1f"),
                      str(r["dig2_digs"]), fmt(r["dig2_energy_per_kg"], ".1f"), fmt(r["dig2_excess_pct"], "+.1f"),
                      fmt(r["dig2_saving_pct"], "+.1f"), paper_jkg, paper_excess])
    why = [f"- {r['soil']} {r['path']}: {r['left_out']} dig(s) left out: {r['why']}" for r in summary if r["left_out"]]
    dem = grid.plant == "dem"
    seeds = [[r["soil"], r["path"], str(r["seed"]), fmt(r["optimal_energy_per_kg"], ".1f"), fmt(r["energy_per_kg"], ".1f"),
              fmt(r["saving_pct"], "+.1f"), fmt(r["running_mean_saving_pct"], "+.1f")] for r in s.get("seeds", [])]
    settled = [[r["soil"], r["path"], str(r["piles"]), fmt(r["mean_saving_pct"], "+.1f"), fmt(r["sd_saving_pct"], ".1f"),
                fmt(r["ci95_half_width_pct"], ".1f"), fmt(r["piles_for_settled"], "d")] for r in s.get("settling", [])]
    return "\n".join([
        "## Energy: optimal vs comparison paths in closed loop (paper Fig. 6)" + (", DEM plant" if dem else ""),
        "",
        f"{s['runs']} closed-loop runs (`wlctl.demo.run_once`: the simulated loader "
        f"{'digging a pile of grains in the pymunk engine, one pile per seed (docs/dem.md)' if dem else 'with its truth soil'}, "
        f"the controller and its planning worker, virtual time), {grid.digs} digs each, seeds "
        f"{', '.join(map(str, grid.seeds))}.  Dig 1 is the loop's start template in every run (the same for all "
        "paths) and is left out, and so is a dig not dug on the run's path (a kept plan).  J/kg = Σ excavation "
        "energy / Σ payload the simulator metered.  *All digs*: digs 2 on; the runs' piles recede differently "
        "from dig 2 on.  *Dig 2*: the paired comparison (every run's dig 2 starts from the same pile and the "
        "same soil estimate, like the paper's identical start conditions).  Excess = J/kg_path / J/kg_optimal "
        "− 1 (the paper's +15–40 %); saving = 1 − J/kg_optimal / J/kg_path; negative: the comparison path "
        "needed less per kg.  Every path digs for the same payload target with the same feedback (each plan placed "
        "to sweep m_target over its run's fill factor); the payload error columns say how equal the fills were.",
        "",
        "![Energy per kg](energy.png)",
        "",
        markdown_table(table, ["soil", "path", "digs", "payload [kg]", "median |payload error| [%]",
                               "mean payload error [%]", f"digs within ±{100 * PAYLOAD_BAND:g} %", "J/kg", "excess [%]", "saving [%]",
                               "dig-2 digs", "dig-2 J/kg", "dig-2 excess [%]", "dig-2 saving [%]", "paper J/kg",
                               "paper excess [%]"]),
        "",
        f"Savings of the optimal path over the comparison paths: dig 2 (paired) {span(summary, 'dig2_saving_pct')}, "
        f"all digs {span(summary, 'saving_pct')} (paper: {paper.ENERGY_SAVINGS_PCT[0]:g}–"
        f"{paper.ENERGY_SAVINGS_PCT[1]:g} %).",
        "",
        *(["Digs left out, and why:", "", *why, ""] if why else []),
        "Per seed (on the DEM plant: per pile), the saving of the optimal path and its running mean over the seeds:",
        "",
        markdown_table(seeds, ["soil", "path", "seed", "optimal J/kg", "path J/kg", "saving [%]",
                               "running mean saving [%]"]),
        "",
        f"How far the mean saving has settled: its 95 % confidence half-width over the {'piles' if dem else 'seeds'} "
        f"(Student's t), and how many it would take for ±{SETTLED_PCT:g} points at the spread seen:",
        "",
        markdown_table(settled, ["soil", "path", "piles" if dem else "seeds", "mean saving [%]", "sd [%]",
                                 "95 % half-width [points]", f"needed for ±{SETTLED_PCT:g}"]),
        "",
        "Tables: `energy_digs.csv` (every dig), `energy_summary.csv`, `energy_seeds.csv`, `energy_settling.csv`.",
    ])
