"""The benchmarks and the diagnosis tool (dem_fee_fit.py: one DEM dig, three fits) in tools/ run to the end at a
tiny size: a smoke test of each, so that a change of the code they drive (a new required CAN signal broke
bench_cycle.py and bench_codec.py for four stops) fails here.  Nothing is timed: the figures they print are not
looked at, only that each ran and printed its last section."""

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
