"""The planner study (paper Sec. IV, Fig. 5): the energy-optimal plan for the paper's settings and soil,
its four-panel figure (:func:`wlctl.planning.plot.plot_plan`) and its solve time per solver: cold solves
(the solver already built, no warm start) and warm re-solves, median of ``repeats``."""

from __future__ import annotations

from pathlib import Path

from . import paper
from .cluster import Item
from .tables import fmt, markdown_table, median, write_csv

SOLVERS = ("fatrop", "ipopt")
QUICK_REPEATS = 3
FULL_REPEATS = 9


def planner_item(solver: str, repeats: int) -> dict:
    """Work item: build the planner, plan the paper's dig ``repeats`` times cold and warm; the cold plan."""
    from .. import config
    from ..planning import settings as planner_settings
    from ..planning.planner import Planner

    soil, env = config.load_soil("paper")
    planner = Planner(planner_settings.load(), env.w, env.b, solver)
    cold = [planner.plan(soil, env.alpha, warm_start=False) for _ in range(repeats)]
    warm = [planner.plan(soil, env.alpha, warm_start=True) for _ in range(repeats)]
    return {"solver": solver, "build_time_s": planner.build_time_s, "plan": cold[0],
            "cold_s": [p.solve_time_s for p in cold], "warm_s": [p.solve_time_s for p in warm],
            "cold_iterations": cold[0].iterations, "warm_iterations": warm[-1].iterations,
            "success": all(p.success for p in cold + warm)}


def items(quick: bool) -> list[Item]:
    repeats = QUICK_REPEATS if quick else FULL_REPEATS
    return [Item("planner", f"planner {s}", planner_item, (s, repeats), priority=2) for s in SOLVERS]


def finish(values: list, out: Path, quick: bool) -> dict:
    from ..planning import settings as planner_settings
    from ..planning.plot import plot_plan
    from ..planning.variables import PlanState

    done = [v for v in values if v is not None]
    if not done:
        raise RuntimeError("planner study: no solver came back")
    default = planner_settings.load().solver
    shown = next((v for v in done if v["solver"] == default), done[0])
    plot_plan(shown["plan"], out / "planner.png")
    rows = []
    for v in done:
        e = v["plan"].energy
        rows.append({"solver": v["solver"], "default": v["solver"] == default, "success": v["success"],
                     "build_s": v["build_time_s"], "cold_solve_median_s": median(v["cold_s"]),
                     "warm_solve_median_s": median(v["warm_s"]), "cold_iterations": v["cold_iterations"],
                     "warm_iterations": v["warm_iterations"], "energy_J": e.energy_J, "payload_kg": e.payload_kg,
                     "energy_per_kg": e.energy_per_kg, "final_tilt_rad": float(v["plan"].x[-1, PlanState.TILT]),
                     "repeats": len(v["cold_s"])})
    write_csv(out / "planner.csv", rows)
    return {"rows": rows, "shown": shown["solver"], "figures": ["planner.png"], "tables": ["planner.csv"]}


def section(s: dict) -> str:
    table = [[r["solver"] + (" (default)" if r["default"] else ""), fmt(r["build_s"], ".2f"),
              f"{fmt(1e3 * r['cold_solve_median_s'], '.1f')} ms ({r['cold_iterations']} it)",
              f"{fmt(1e3 * r['warm_solve_median_s'], '.1f')} ms ({r['warm_iterations']} it)",
              f"{paper.PLANNER_SOLVE_S:g} s (IPOPT, i9)", fmt(r["energy_per_kg"], ".2f"), fmt(r["payload_kg"], ".1f"),
              f"{fmt(r['final_tilt_rad'], '.2f')} (paper ≈ {paper.PLANNER_FINAL_TILT:g})"] for r in s["rows"]]
    return "\n".join([
        "## Planner (paper Fig. 5)",
        "",
        f"The paper's problem (N = 50, ΔT = 0.1 s, m_min = 150 kg, paper soil; `configs/planner.toml`), "
        f"solved with each solver; medians of {s['rows'][0]['repeats']} solves.  The figure shows the "
        f"{s['shown']} plan.",
        "",
        "![Optimal plan](planner.png)",
        "",
        markdown_table(table, ["solver", "build [s]", "cold solve", "warm re-solve", "paper", "J/kg (FEE)",
                               "payload [kg]", "final tilt [rad]"]),
        "",
        "Table: `planner.csv`.",
    ])
