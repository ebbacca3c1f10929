"""The benchmarks and the diagnosis tool (dem_fee_fit.py: one DEM dig, three fits) in tools/ run to the end at a
tiny size: a smoke test of each, so that a change of the code they drive (a new required CAN signal broke
bench_cycle.py and bench_codec.py for four stops) fails here.  Nothing is timed: the figures they print are not
looked at, only that each ran and printed its last section.  The fill budget (fill_budget.py) is checked on digs made
by hand."""

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

CASES = {
    "bench_codec": (["--cycles", "50"], "verify command"),
    "bench_machine": (["--samples", "20", "--batch", "2"], "sum (one 10 ms cycle)"),
    "bench_cycle": (["--cycles", "50"], "whole input side"),
    "bench_identify": (["--repeats", "1"], "phi,gamma      12 casadi"),
    "bench_planner": (["--repeats", "1"], "Planner.plan (ipopt)"),
    "bench_loop": (["--seconds", "1", "--no-worker"], "digs 0"),
    "bench_dem": (["--repeats", "1"], "contact spikes"),
    "dem_fee_fit": (["--digs", "1", "--starts", "1"], "dig 1 ("),
}


@pytest.mark.parametrize("tool", CASES)
def test_the_tool_runs_to_its_last_section(tool):
    args, last = CASES[tool]
    done = subprocess.run([sys.executable, str(ROOT / "tools" / f"{tool}.py"), *args], cwd=ROOT, capture_output=True,
                          text=True, env=os.environ.copy())
    assert done.returncode == 0, done.stderr[-2000:]
    assert last in done.stdout, done.stdout[-2000:]


def _fill_budget():
    spec = importlib.util.spec_from_file_location("fill_budget", ROOT / "tools" / "fill_budget.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _budget_doc(tracking, density, weighing, rest=(1.0, 1.0, 1.0)):
    """A demo document on the sand soil (γ̂ 1600 kg/m³, w 1.69 m) whose digs 3–5 have these factors of eq. (1) of
    tools/fill_budget.py, each plan placed to sweep 0.05 m²; digs 1 and 2 have no simulator figures (not counted)."""
    rows = [{"index": k, "payload_kg": 150.0, "payload_target_kg": 150.0} for k in (1, 2)]
    placed_area = 0.05
    for k, (t, d, wgh, r) in enumerate(zip(tracking, density, weighing, rest), 3):
        swept = placed_area * t
        rho = 1600.0 * d
        m = rho * 1.69 * swept * r  # the map exact: the plant cut what the controller's map says
        rows.append({"index": k, "theta": {"gamma": 1600.0}, "payload_kg": m, "payload_target_kg": 150.0,
                     "placed_payload_kg": 1600.0 * 1.69 * placed_area, "swept_area_m2": swept,
                     "removed_area_m2": swept, "density_kg_per_m3": rho, "payload_weighed_kg": m * wgh})
    return {"soil": "sand", "nominal": "sand", "seed": 1, "digs": rows}


def test_the_fill_budget_splits_each_fill_factor_into_its_parts():
    """Digs 3–5 made by hand with tracking 1.02, 0.98, 1.00, densities 3 % over, 3 % under and on γ̂, the map exact,
    a 1 % weighing error and one dig losing 2 %: each part's spread is that of its own factors, κ's the product's."""
    import math
    import statistics

    fb = _fill_budget()
    tracking, density, weighing, rest = (1.02, 0.98, 1.00), (1.03, 0.97, 1.00), (1.01, 1.01, 1.01), (1.0, 0.98, 1.0)
    r = fb.budget([_budget_doc(tracking, density, weighing, rest)])["sand"]
    assert r["digs"] == 3

    def sd(values):
        return statistics.stdev(math.log(v) for v in values)
    assert r["sd"]["tracking"] == pytest.approx(sd(tracking), rel=1e-9)
    assert r["sd"]["density"] == pytest.approx(sd(density), rel=1e-9)
    assert r["sd"]["rest"] == pytest.approx(sd(rest), rel=1e-9)
    assert r["sd"]["map"] == pytest.approx(0.0, abs=1e-12) and r["sd"]["weighing"] == pytest.approx(0.0, abs=1e-12)
    assert r["mean"]["weighing"] == pytest.approx(math.log(1.01), rel=1e-9)
    assert r["sd"]["kappa"] == pytest.approx(sd([t * d * x for t, d, x in zip(tracking, density, rest)]), rel=1e-9)
    # payloads 135.2 kg × t·d·rest: 142.0, 126.0, 135.2 kg for 150: errors −5.3, −16.0, −9.9 %, one within ±7.5 %
    assert r["in_band"] == 1 and r["median_abs_error"] == pytest.approx(0.0987, abs=5e-4)
    # the density's spread s = 0.0300 alone: |ln(ρ/γ̂)| ≤ ln 1.075 = 0.0723 = 2.41 s, 2Φ(2.41) − 1 = 0.9840 (table)
    assert r["p_density_only"] == pytest.approx(0.9840, abs=5e-4)
    assert r["p_all_density_only"] == pytest.approx(r["p_density_only"] ** 3, rel=1e-12)


def test_the_fill_budget_refuses_a_dig_without_the_simulators_figures(tmp_path, capsys):
    fb = _fill_budget()
    doc = _budget_doc((1.0, 1.0, 1.0), (1.0, 1.0, 1.0), (1.0, 1.0, 1.0))
    doc["digs"][3]["removed_area_m2"] = None  # the DEM plant has no such figure
    with pytest.raises(ValueError, match="dig 4"):
        fb.budget([doc])
    path = tmp_path / "demo.json"
    path.write_text(json.dumps(doc))
    assert fb.main([str(path)]) == 2 and "dig 4" in capsys.readouterr().err
    path.write_text("{not json")
    assert fb.main([str(path)]) == 2 and str(path) in capsys.readouterr().err
