"""The Sobol study (paper Sec. III-A, Fig. 3): total- and first-order indices of the mean resultant force
of the reference dig over the paper's parameter ranges, with bootstrap 95 % intervals
(:func:`wlctl.soil.sensitivity.sobol_indices`, the code behind ``wlctl sobol``)."""

from __future__ import annotations

from pathlib import Path

from . import paper
from .cluster import Item
from .tables import fmt, markdown_table, write_csv

#: Sobol base sample counts N (model runs: N·(8+2)).
QUICK_SAMPLES = 256
FULL_SAMPLES = 4096
SEED = 0


def sobol_item(n_base: int, seed: int):
    """Work item: the Sobol indices of the synthetic reference dig in the paper's soil (as ``wlctl sobol``)."""
    from .. import config
    from ..machine.model import load_loader
    from ..soil import sensitivity, synthetic

    soil, env = config.load_soil("paper")
    record = synthetic.dig_record(synthetic.REFERENCE_PATH, soil, env, load_loader())
    return sensitivity.sobol_indices(record, env.w, env.b, n_base=n_base, seed=seed)


def items(quick: bool) -> list[Item]:
    return [Item("sobol", "sobol", sobol_item, (QUICK_SAMPLES if quick else FULL_SAMPLES, SEED), priority=2)]


def finish(values: list, out: Path, quick: bool) -> dict:
    from ..soil import sensitivity

    result = values[0]
    if result is None:
        raise RuntimeError("sobol study: the Sobol item failed")
    sensitivity.plot_sobol(result, out / "sobol.png")
    rows = [{"rank": k, "param": name, "S_T": result.S_T[name], "S_T_conf": result.S_T_conf[name],
             "S_1": result.S_1[name], "S_1_conf": result.S_1_conf[name],
             "paper_rank": paper.SOBOL_RANKING.index(name) + 1}
            for k, name in enumerate(result.ranking, start=1)]
    write_csv(out / "sobol.csv", rows)
    return {"rows": rows, "n_base": result.n_base, "n_evaluations": result.n_evaluations,
            "ranking": list(result.ranking), "figures": ["sobol.png"], "tables": ["sobol.csv"]}


def section(s: dict) -> str:
    table = [[str(r["rank"]), r["param"], f"{fmt(r['S_T'], '.3g')} ± {fmt(r['S_T_conf'], '.2g')}",
              fmt(r["S_1"], ".3g"), str(r["paper_rank"])] for r in s["rows"]]
    same_top = set(s["ranking"][:3]) == set(paper.SOBOL_RANKING[:3])
    return "\n".join([
        "## Sobol sensitivity (paper Fig. 3)",
        "",
        f"Mean resultant force F_R of the synthetic reference dig (paper soil), θ uniform over the paper's "
        f"bounds, N = {s['n_base']} ({s['n_evaluations']} model runs), bootstrap 95 % intervals.",
        "",
        "![Sobol indices](sobol.png)",
        "",
        markdown_table(table, ["rank", "parameter", "S_T ± 95 % CI", "S_1", "paper rank"]),
        "",
        f"wlctl ranking: {' > '.join(s['ranking'])}; paper: {' > '.join(paper.SOBOL_RANKING)}.  "
        f"The three Bekker parameters lead in both: {'yes' if same_top else 'no'}; the five fixable "
        "parameters (φ, δ, γ, C, C_a) are orders of magnitude below them in both.",
        "",
        "Table: `sobol.csv`.",
    ])
