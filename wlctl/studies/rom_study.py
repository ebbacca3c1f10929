"""The reduced-order-model study (paper Sec. III-C, Fig. 4b): every ROM on truth-soil digs.

Work: for each dig of :func:`wlctl.studies.dig_cases.cases` and each of the 32 ROMs (all subsets of
{φ, δ, γ, C, C_a} fixed at the nominal values of the controller's ``configs/soils/SOIL.toml``, the full
model included), :func:`wlctl.soil.identify.identify` runs under two regimes:

* ``repeated``: ``repeats`` runs from the same start (one initial guess, the nominal soil, seed 0);
* ``random``: one run per seed in ``seeds`` with ``starts`` initial guesses (12 in the full study: the
  nominal plus 11 drawn within the bounds), best cost per stage.

Each run is the product's identification: stages 1–3 of the paper and the stage-4 joint refinement
(``IdentifyOptions(refine=True)``, the default of ``wlctl identify`` and of the controller's worker).
Per run the study records each stage's wall time, the time of stages 1–3 (the paper's method) and of
1–4, and the RMSE of F^T and F^N against the dig's (noisy) record after stage 3 and after stage 4, in N
and over the channel's peak (nRMSE).

Recommendation rule (:func:`recommend`): among the ROMs whose median nRMSE of *both* F^T and F^N is
within ``RMSE_TOLERANCE`` (5 %, relative) of the full model's, the one with the smallest median time
(repeated regime); the rule is applied to the product pipeline (stages 1–4: time of 1–4, RMSE after 4)
and to the paper's (stages 1–3: time of 1–3, RMSE after 3).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..soil.params import BOUNDS, FIXABLE
from . import paper
from .cluster import Item
from .dig_cases import DigCase, cases
from .tables import fmt, markdown_table, median, write_csv

#: Relative RMSE tolerance of the recommendation rule (module docstring).
RMSE_TOLERANCE = 0.05
REGIMES = ("repeated", "random")
#: The identification's upper bound of the cohesion C, Pa (the section reports how often C ends on it).
C_HIGH = BOUNDS["C"][1]
SYMBOL = {"phi": "φ", "delta": "δ", "gamma": "γ", "C": "C", "C_a": "Ca"}


@dataclass(frozen=True)
class RomGrid:
    """Runs per (dig, ROM): ``repeats`` same-start runs; one run of ``starts`` initial guesses per seed."""

    repeats: int
    seeds: tuple[int, ...]
    starts: int


QUICK = RomGrid(repeats=2, seeds=(1,), starts=4)
FULL = RomGrid(repeats=3, seeds=(1,), starts=12)


def roms() -> list[tuple[str, ...]]:
    """All 32 fixed sets, the full model (nothing fixed) first, then by size in FIXABLE order."""
    return [combo for k in range(len(FIXABLE) + 1) for combo in itertools.combinations(FIXABLE, k)]


def rom_name(fixed: tuple[str, ...]) -> str:
    """"full" or e.g. "phi*+gamma*" (the paper's star notation, parameter names of wlctl)."""
    return "+".join(f"{name}*" for name in fixed) if fixed else "full"


def rom_symbol(fixed: tuple[str, ...]) -> str:
    return "+".join(f"{SYMBOL[name]}*" for name in fixed) if fixed else "full"


def _run_row(case: DigCase, fixed, regime: str, run: int, seed: int, starts: int, result, record) -> dict:
    stage_time = {s.stage: s.wall_s for s in result.stages}
    staged = [s for s in result.stages if s.stage <= 3][-1]
    peak_t, peak_n = float(np.max(np.abs(record.F_T))), float(np.max(np.abs(record.F_N)))
    row = {"dig": case.label, "soil": case.soil, "path": case.path, "pile": case.pile.label, "rom": rom_name(fixed),
           "n_fixed": len(fixed), "regime": regime, "run": run, "seed": seed, "starts": starts}
    row.update({f"t_s{k}": stage_time.get(k, 0.0) for k in (1, 2, 3, 4)})
    row["t_s1_3"] = sum(stage_time.get(k, 0.0) for k in (1, 2, 3))
    row["t_total"] = row["t_s1_3"] + stage_time.get(4, 0.0)
    row.update({"rmse_F_T_s3": staged.rmse_F_T, "rmse_F_N_s3": staged.rmse_F_N,
                "rmse_F_T": result.rmse["F_T"], "rmse_F_N": result.rmse["F_N"],
                "nrmse_F_T_s3": staged.rmse_F_T / peak_t, "nrmse_F_N_s3": staged.rmse_F_N / peak_n,
                "nrmse_F_T": result.nrmse["F_T"], "nrmse_F_N": result.nrmse["F_N"],
                "success": result.success, "theta": result.theta})
    return row


def identify_rom(case: DigCase, fixed: tuple[str, ...], grid: RomGrid) -> list[dict]:
    """Work item: every run of one ROM on one dig (module docstring); one row per run."""
    from .. import config
    from ..soil.identify import IdentifyOptions, identify
    from .dig_cases import truth_record

    record = truth_record(case)
    nominal, env = config.load_soil(case.soil)
    runs = [("repeated", k, 0, 1) for k in range(grid.repeats)]
    runs += [("random", k, seed, grid.starts) for k, seed in enumerate(grid.seeds)]
    rows = []
    for regime, run, seed, starts in runs:
        result = identify(record, env.w, env.b, nominal, IdentifyOptions(fixed=fixed, starts=starts, seed=seed))
        rows.append(_run_row(case, fixed, regime, run, seed, starts, result, record))
    return rows


def items(quick: bool) -> list[Item]:
    grid = QUICK if quick else FULL
    return [Item("rom", f"rom {case.label} {rom_name(fixed)}", identify_rom, (case, fixed, grid), priority=1)
            for case in cases(quick) for fixed in roms()]


# --------------------------------------------------------------------------- aggregation

SUMMARY_KEYS = ("t_s1", "t_s2", "t_s3", "t_s4", "t_s1_3", "t_total", "rmse_F_T_s3", "rmse_F_N_s3", "rmse_F_T",
                "rmse_F_N", "nrmse_F_T_s3", "nrmse_F_N_s3", "nrmse_F_T", "nrmse_F_N")


def summarise(rows: list[dict]) -> list[dict]:
    """Medians per (ROM, regime) over digs and runs, plus whether repeated runs gave identical estimates."""
    out = []
    for fixed in roms():
        name = rom_name(fixed)
        for regime in REGIMES:
            sel = [r for r in rows if r["rom"] == name and r["regime"] == regime]
            if not sel:
                continue
            entry = {"rom": name, "n_fixed": len(fixed), "regime": regime, "runs": len(sel),
                     "success_share": sum(bool(r["success"]) for r in sel) / len(sel)}
            entry.update({f"median_{k}": median(r[k] for r in sel) for k in SUMMARY_KEYS})
            entry.update({"p25_t_total": float(np.percentile([r["t_total"] for r in sel], 25)),
                          "p75_t_total": float(np.percentile([r["t_total"] for r in sel], 75))})
            if regime == "repeated":
                entry["repeats_identical"] = _repeats_identical(sel)
            out.append(entry)
    return out


def _repeats_identical(sel: list[dict]) -> bool:
    by_dig: dict[str, list[dict]] = {}
    for r in sel:
        by_dig.setdefault(r["dig"], []).append(r["theta"])
    return all(all(t == thetas[0] for t in thetas) for thetas in by_dig.values())


def recommend(summary: list[dict], pipeline: str = "s4", tolerance: float = RMSE_TOLERANCE) -> tuple[dict, list[dict]]:
    """(recommended ROM row, ranking rows) of the repeated regime for ``pipeline`` "s4" (stages 1–4) or "s3"
    (stages 1–3): rank by median time among ROMs within ``tolerance`` of the full model's median nRMSE on
    both channels, then the others by time."""
    time_key, suffix = ("median_t_total", "") if pipeline == "s4" else ("median_t_s1_3", "_s3")
    rows = [r for r in summary if r["regime"] == "repeated"]
    full = next(r for r in rows if r["rom"] == "full")
    limits = {ch: full[f"median_nrmse_{ch}{suffix}"] * (1.0 + tolerance) for ch in ("F_T", "F_N")}
    ranking = []
    for r in rows:
        within = all(r[f"median_nrmse_{ch}{suffix}"] <= limits[ch] for ch in limits)
        ranking.append({"rom": r["rom"], "n_fixed": r["n_fixed"], "pipeline": pipeline, "within_tolerance": within,
                        "median_time_s": r[time_key], "median_nrmse_F_T": r[f"median_nrmse_F_T{suffix}"],
                        "median_nrmse_F_N": r[f"median_nrmse_F_N{suffix}"],
                        "time_saving_vs_full": 1.0 - r[time_key] / full[time_key]})
    ranking.sort(key=lambda e: (not e["within_tolerance"], e["median_time_s"]))
    for k, entry in enumerate(ranking, start=1):
        entry["rank"] = k
    return ranking[0], ranking


def timing_spread(rows: list[dict]) -> float:
    """The timing noise: median over (dig, ROM) of (max − min) / median of the repeated runs' times (stages 1–4)."""
    runs: dict[tuple, list[float]] = {}
    for r in rows:
        if r["regime"] == "repeated":
            runs.setdefault((r["dig"], r["rom"]), []).append(r["t_total"])
    spreads = [(max(t) - min(t)) / float(np.median(t)) for t in runs.values() if len(t) > 1]
    return float(np.median(spreads)) if spreads else 0.0


def ties(ranking: list[dict], spread: float) -> list[str]:
    """The ROMs within the tolerance whose median time is within ``spread`` of the recommended one's."""
    best = ranking[0]["median_time_s"]
    return [e["rom"] for e in ranking if e["within_tolerance"] and e["median_time_s"] <= best * (1.0 + spread)]


# --------------------------------------------------------------------------- figures


def _label_axis(ax, names) -> None:
    ax.set_xticks(np.arange(len(names)), names, rotation=90, fontsize=7)
    ax.grid(axis="y", alpha=0.3)


def _paired_boxes(ax, x, groups) -> None:
    """Two boxplots per x position, side by side: ``groups`` = [(legend label, colour, data per x)] × 2."""
    for offset, (label, color, data) in zip((-0.2, 0.2), groups):
        box = ax.boxplot(data, positions=x + offset, widths=0.35, patch_artist=True, showfliers=False,
                         manage_ticks=False)
        for patch in box["boxes"]:
            patch.set(facecolor=color, alpha=0.6)
        ax.plot([], [], color=color, lw=6, alpha=0.6, label=label)
    ax.legend(fontsize=8)


def plot_rom(rows: list[dict], path: Path) -> None:
    """Paper Fig. 4b: per ROM, boxplots of the identification time (both regimes), the median per-stage
    times, and boxplots of F^T/F^N nRMSE after stage 3 and after stage 4 (repeated regime)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fixed_sets = roms()
    names = [rom_name(f) for f in fixed_sets]
    labels = [rom_symbol(f) for f in fixed_sets]
    x = np.arange(len(names))

    def values(name, regime, key):
        return [r[key] for r in rows if r["rom"] == name and r["regime"] == regime]

    fig, axes = plt.subplots(4, 1, figsize=(12, 13), dpi=90, sharex=True)
    try:
        ax = axes[0]
        _paired_boxes(ax, x, [(f"{regime} starts", color, [values(n, regime, "t_total") for n in names])
                              for regime, color in (("repeated", "tab:blue"), ("random", "tab:orange"))])
        ax.set(ylabel="time, stages 1–4 [s]", yscale="log", title="(a) identification time per ROM (* = fixed)")
        ax = axes[1]
        bottom = np.zeros(len(names))
        for k, color in zip((1, 2, 3, 4), ("tab:blue", "tab:green", "tab:red", "tab:gray")):
            med = np.array([median(values(n, "repeated", f"t_s{k}")) or 0.0 for n in names])
            ax.bar(x, med, bottom=bottom, color=color, label=f"S{k}")
            bottom += med
        ax.set(ylabel="median time [s]", title="(b) median time per stage (repeated starts)")
        ax.legend(fontsize=8, ncol=4)
        for ax, suffix, title in ((axes[2], "_s3", "(c) nRMSE after stage 3 (paper's method)"),
                                  (axes[3], "", "(d) nRMSE after stage 4 (wlctl's refinement)")):
            _paired_boxes(ax, x, [(f"${ch[0]}^{ch[-1]}$", color,
                                   [100 * np.array(values(n, "repeated", f"nrmse_{ch}{suffix}")) for n in names])
                                  for ch, color in (("F_T", "tab:purple"), ("F_N", "tab:olive"))])
            ax.set(ylabel="RMSE / peak [%]", title=title)
        for ax in axes:
            _label_axis(ax, labels)
        fig.tight_layout()
        fig.savefig(path)
    finally:
        plt.close(fig)


def plot_paths(path: Path) -> None:
    """Paper Fig. 4a: the nine bucket-tip paths on their piles (35° and 45°, smooth and piecewise)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .dig_cases import PATH_PILES, PATHS, PileSpec, tip_path

    specs = [PileSpec(s, shape) for s in (35, 45) for shape in ("smooth", "piecewise")]
    fig, axes = plt.subplots(1, 4, figsize=(14, 3.8), dpi=90, sharey=True)
    try:
        for ax, spec in zip(axes, specs):
            pile = spec.build()
            xs = np.linspace(-0.1, 1.3, 200)
            ax.fill_between(xs, pile.height(xs), 0.0, color="#e8d9b5")
            ax.axhline(0.0, color="k", lw=0.8)
            for k, (dig, where) in enumerate(zip(PATHS, PATH_PILES)):
                if where == spec:
                    t, x, z, _ = tip_path(dig, pile, spec.alpha)
                    ax.plot(x, z, lw=1.5, color="tab:red" if k == 0 else None, label=f"P{k}")
            ax.set(title=f"{spec.slope_deg:g}° {spec.shape}", xlabel="x_b [m]", aspect="equal", xlim=(-0.1, 1.3))
            ax.legend(fontsize=7)
        axes[0].set_ylabel("z_b [m]")
        fig.tight_layout()
        fig.savefig(path)
    finally:
        plt.close(fig)


# --------------------------------------------------------------------------- outputs

RUN_COLUMNS = ("dig", "soil", "path", "pile", "rom", "n_fixed", "regime", "run", "seed", "starts", "t_s1", "t_s2",
               "t_s3", "t_s4", "t_s1_3", "t_total", "rmse_F_T_s3", "rmse_F_N_s3", "rmse_F_T", "rmse_F_N",
               "nrmse_F_T_s3", "nrmse_F_N_s3", "nrmse_F_T", "nrmse_F_N", "success")


def finish(values: list, out: Path, quick: bool) -> dict:
    from ..sim.truth_soil import load_truth_soil

    rows = [row for item_rows in values if item_rows for row in item_rows]
    if not rows:
        raise RuntimeError("rom study: no identification came back")
    grid = QUICK if quick else FULL
    summary = summarise(rows)
    best, ranking = recommend(summary, "s4")
    best_s3, ranking_s3 = recommend(summary, "s3")
    write_csv(out / "rom_runs.csv", rows, RUN_COLUMNS)
    write_csv(out / "rom_summary.csv", summary)
    write_csv(out / "rom_ranking.csv", ranking + ranking_s3)
    plot_rom(rows, out / "rom.png")
    plot_paths(out / "rom_paths.png")
    by = {(r["rom"], r["regime"]): r for r in summary}
    spread = timing_spread(rows)
    at_bound = {name: float(np.mean([r["theta"].C >= C_HIGH * (1 - 1e-9) for r in rows
                                     if r["rom"] == name and r["regime"] == "repeated"]))
                for name in ("full", paper.IDENTIFY_ROM)}
    return {"rows": len(rows), "digs": sorted({r["dig"] for r in rows}), "grid": grid, "by": by,
            "timing_spread": spread, "ties": ties(ranking, spread), "C_at_bound": at_bound,
            "truth_C": {soil: load_truth_soil(soil).params.C for soil in sorted({r["soil"] for r in rows})},
            "recommended": best, "recommended_s3": best_s3, "ranking": ranking, "ranking_s3": ranking_s3,
            "figures": ["rom.png", "rom_paths.png"], "tables": ["rom_runs.csv", "rom_summary.csv", "rom_ranking.csv"]}


def section(s: dict) -> str:
    grid, by = s["grid"], s["by"]
    full, nominee = by[("full", "repeated")], by.get((paper.IDENTIFY_ROM, "repeated"))
    full_r, nominee_r = by[("full", "random")], by.get((paper.IDENTIFY_ROM, "random"))
    best, best3 = s["recommended"], s["recommended_s3"]

    def pct(v):
        return fmt(None if v is None else 100 * v, ".1f")

    rows = [
        ["full model, stages 1–3, one start", f"{fmt(full['median_t_s1_3'], '.3f')} s", f"{paper.IDENTIFY_FULL_S:g} s"],
        ["φ*+γ*, stages 1–3, one start", f"{fmt(nominee['median_t_s1_3'], '.3f')} s", f"{paper.IDENTIFY_ROM_S:g} s"],
        ["full model, stages 1–4, one start", f"{fmt(full['median_t_total'], '.3f')} s", "–"],
        ["φ*+γ*, stages 1–4, one start", f"{fmt(nominee['median_t_total'], '.3f')} s", "–"],
        [f"full model, stages 1–4, {grid.starts} starts", f"{fmt(full_r['median_t_total'], '.3f')} s", "–"],
        [f"φ*+γ*, stages 1–4, {grid.starts} starts", f"{fmt(nominee_r['median_t_total'], '.3f')} s", "–"],
        ["time saving φ*+γ* vs full (stages 1–3)",
         f"{pct(1 - nominee['median_t_s1_3'] / full['median_t_s1_3'])} %", "27 %"],
        ["recommended ROM (stages 1–4 pipeline)", f"{best['rom']} ({fmt(best['median_time_s'], '.3f')} s, "
         f"{pct(best['time_saving_vs_full'])} % faster)", paper.IDENTIFY_ROM],
        ["recommended ROM (stages 1–3 pipeline)", f"{best3['rom']} ({fmt(best3['median_time_s'], '.3f')} s, "
         f"{pct(best3['time_saving_vs_full'])} % faster)", paper.IDENTIFY_ROM],
        ["median nRMSE F^T / F^N, full, after stage 3",
         f"{pct(full['median_nrmse_F_T_s3'])} % / {pct(full['median_nrmse_F_N_s3'])} %", "–"],
        ["median nRMSE F^T / F^N, full, after stage 4",
         f"{pct(full['median_nrmse_F_T'])} % / {pct(full['median_nrmse_F_N'])} %", "–"],
        ["median RMSE F^T / F^N, full, after stage 4",
         f"{fmt(full['median_rmse_F_T'], '.0f')} N / {fmt(full['median_rmse_F_N'], '.0f')} N", "–"],
        ["repeated runs bit-identical (every ROM)",
         "yes" if all(r.get("repeats_identical", True) for r in by.values()) else "no", "yes (boxes collapse)"],
    ]
    top = [[str(e["rank"]), e["rom"], fmt(e["median_time_s"], ".3f"), pct(e["median_nrmse_F_T"]),
            pct(e["median_nrmse_F_N"]), "yes" if e["within_tolerance"] else "no"] for e in s["ranking"][:10]]
    return "\n".join([
        "## ROM study (paper Fig. 4)",
        "",
        f"{len(s['digs'])} digs ({', '.join(s['digs'])}) with the simulator's truth soil forces and 3 % noise; "
        f"32 ROMs; {grid.repeats} repeated runs (same start) and {len(grid.seeds)} run(s) of {grid.starts} random "
        f"starts per ROM and dig ({s['rows']} identifications).  Times are wall times of the identification's "
        "stages on this 2-core machine with both cores busy with study work.",
        "",
        "![ROM study](rom.png)",
        "",
        "![Bucket paths](rom_paths.png)",
        "",
        markdown_table(rows, ["quantity", "wlctl", "paper"]),
        "",
        f"Rule: among the ROMs whose median nRMSE of both F^T and F^N is within {100 * RMSE_TOLERANCE:g} % "
        "(relative) of the full model's, the fastest by median time (repeated starts).  Top of the ranking "
        "(stages 1–4; `rom_ranking.csv` has all, and the stages 1–3 ranking):",
        "",
        markdown_table(top, ["rank", "ROM", "median time [s]", "nRMSE F^T [%]", "nRMSE F^N [%]", "within 5 %"]),
        "",
        f"Why φ*+γ* is not faster here: cohesion C ends at its upper bound ({C_HIGH:g} Pa) in "
        f"{pct(s['C_at_bound']['full'])} % of the full model's runs and {pct(s['C_at_bound'][paper.IDENTIFY_ROM])} % "
        "of φ*+γ*'s, far above the truth soils' cohesion ("
        + ", ".join(f"{soil} {c:g} Pa" for soil, c in s["truth_C"].items())
        + "): the FEE absorbs its normal-force model error in C.  With γ and φ fixed, stage 2 fits C alone and runs into that bound slowly (median S2 "
        f"{fmt(nominee['median_t_s2'], '.3f')} s against {fmt(full['median_t_s2'], '.3f')} s for the full model).",
        "",
        f"Timing noise: repeated runs of one ROM on one dig differ by {pct(s['timing_spread'])} % (median of "
        "(max − min) / median), so the ROMs within that of the recommended one's time are not told apart by "
        f"this run: {', '.join(s['ties'])}.",
        "",
        "Tables: `rom_runs.csv` (every run), `rom_summary.csv` (medians per ROM and regime), `rom_ranking.csv`.",
    ])
