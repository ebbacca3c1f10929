"""The benchmarks and the diagnosis tool (dem_fee_fit.py: one DEM dig, three fits) in tools/ run to the end at a
tiny size: a smoke test of each, so that a change of the code they drive (a new required CAN signal broke
bench_cycle.py and bench_codec.py for four stops) fails here.  Nothing is timed: the figures they print are not
looked at, only that each ran and printed its last section.  The fill budget (fill_budget.py) is checked on digs made
by hand."""

import importlib.util
import json
import math
import os
import statistics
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


def _budget_doc(tracking, density, weighing, rest=(1.0, 1.0, 1.0), mapping=(1.0, 1.0, 1.0)):
    """A demo document on the sand soil (γ̂ 1600 kg/m³, w 1.69 m: configs/soils/sand.toml, configs/loader.toml) whose
    digs 3–5 have these factors of eq. (1) of tools/fill_budget.py, each plan placed to sweep 0.05 m²; digs 1 and 2
    have no simulator figures (not counted)."""
    rows = [{"index": k, "payload_kg": 150.0, "payload_target_kg": 150.0} for k in (1, 2)]
    placed_area = 0.05
    for k, (t, d, wgh, r, a) in enumerate(zip(tracking, density, weighing, rest, mapping), 3):
        swept = placed_area * t
        removed = swept * a
        rho = 1600.0 * d
        m = rho * 1.69 * removed * r
        rows.append({"index": k, "payload_kg": m, "payload_target_kg": 150.0,
                     "placed_payload_kg": 1600.0 * 1.69 * placed_area, "swept_area_m2": swept,
                     "removed_area_m2": removed, "density_kg_per_m3": rho, "payload_weighed_kg": m * wgh})
    return {"soil": "sand", "nominal": "sand", "start_estimate": "nominal", "seed": 1, "digs": rows}


def test_the_fill_budget_splits_each_fill_factor_into_its_parts():
    """Digs 3–5 made by hand: tracking 1.02, 0.98, 1.00; the map 1 % over, exact, 1 % under; densities 3 % over, 3 %
    under and on γ̂; one dig losing 2 %; a 1 % weighing error.  Each part's mean and spread are those of its own
    factors (the means need the right γ̂ and w), κ's those of the product."""
    fb = _fill_budget()
    tracking, mapping, density, rest = (1.02, 0.98, 1.00), (1.01, 1.00, 0.99), (1.03, 0.97, 1.00), (1.0, 0.98, 1.0)
    r = fb.budget({"hand": _budget_doc(tracking, density, (1.01,) * 3, rest, mapping)})["sand"]
    assert r["digs"] == 3

    def logs(values):
        return [math.log(v) for v in values]
    for part, factors in (("tracking", tracking), ("map", mapping), ("density", density), ("rest", rest),
                          ("kappa", [t * a * d * x for t, a, d, x in zip(tracking, mapping, density, rest)])):
        assert r["mean"][part] == pytest.approx(statistics.mean(logs(factors)), abs=1e-12), part
        assert r["sd"][part] == pytest.approx(statistics.stdev(logs(factors)), rel=1e-9), part
    assert r["mean"]["weighing"] == pytest.approx(math.log(1.01), rel=1e-9)
    assert r["sd"]["weighing"] == pytest.approx(0.0, abs=1e-12)
    # payloads 135.2 kg × t·a·d·x: 143.5, 126.0, 133.8 kg for 150: errors −4.4, −16.0, −10.8 %, one within ±7.5 %
    assert r["in_band"] == 1 and r["median_abs_error"] == pytest.approx(0.1077, abs=5e-4)
    # the density's spread s = 0.0300 alone: ln 1.075 = 2.410 s, ln 0.925 = −2.598 s, Φ(2.410) − Φ(−2.598) =
    # 0.99202 − 0.00469 = 0.98733 (a normal table), all three 0.98733³ = 0.96247
    assert r["p_density_only"] == pytest.approx(0.98733, abs=2e-4)
    assert r["p_all_density_only"] == pytest.approx(0.96247, abs=6e-4)


def test_the_fill_budget_refuses_what_it_cannot_split(tmp_path, capsys):
    """A dig without the simulator's figures (the DEM plant's), a run from another starting estimate (γ̂ unknown),
    a document that is not one, and a file that is not JSON: each refused, named, exit 2, no table."""
    fb = _fill_budget()
    ones = (1.0, 1.0, 1.0)
    dem = _budget_doc(ones, ones, ones)
    dem["digs"][3]["removed_area_m2"] = None
    resumed = {**_budget_doc(ones, ones, ones), "start_estimate": "run-dir"}
    cases = {"dem": (dem, "dig 4"), "resumed": (resumed, "start_estimate"), "list": ([1, 2], "not a wlctl demo"),
             "rows": ({"digs": [3]}, "not a wlctl demo")}
    for name, (doc, said) in cases.items():
        with pytest.raises(ValueError, match=said):
            fb.budget({name: doc})
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps(doc))
        assert fb.main([str(path)]) == 2
        captured = capsys.readouterr()
        assert said in captured.err and str(path) in captured.err and captured.out == "", name
    path = tmp_path / "broken.json"
    path.write_text("{not json")
    assert fb.main([str(path)]) == 2 and str(path) in capsys.readouterr().err
