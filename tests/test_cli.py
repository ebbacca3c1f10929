"""The command line: exact JSON forms, CSV round trips, bad input → exit 2 with row and column."""

import json

import numpy as np
import pytest

from conftest import MACHINE, PAPER_ENV, PAPER_SOIL
from wlctl import cli
from wlctl.soil import record as record_io
from wlctl.soil import synthetic
from wlctl.soil.params import PARAM_NAMES


@pytest.fixture()
def dig_csv(tmp_path, reference_dig):
    path = tmp_path / "dig.csv"
    record_io.write(synthetic.add_noise(reference_dig, 0.03, 3), path, comment="synthetic reference dig, 3 % noise")
    return path


def test_identify_writes_the_documented_json(tmp_path, dig_csv, capsys):
    out = tmp_path / "ident.json"
    assert cli.main(["identify", str(dig_csv), "--rom", "phi,gamma", "--starts", "2", "--seed", "4",
                     "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert set(doc["theta"]) == set(PARAM_NAMES)
    assert doc["fixed"] == ["gamma", "phi"]
    assert doc["theta"]["phi"] == PAPER_SOIL.phi and doc["theta"]["gamma"] == PAPER_SOIL.gamma
    assert [s["stage"] for s in doc["stages"]] == [1, 2, 3, 4]
    for stage in doc["stages"]:
        assert {"stage", "params", "wall_s", "rmse_F_T", "rmse_F_N", "success"} <= set(stage)
    assert set(doc["rmse"]) == set(doc["nrmse"]) == {"F_T", "F_N"}
    assert doc["nrmse"]["F_T"] < 0.05 and doc["nrmse"]["F_N"] < 0.05
    assert set(doc["stderr"]) == set(PARAM_NAMES) - {"phi", "gamma"}
    assert doc["stderr"]["k_c"] is None and doc["stderr"]["n"] > 0
    assert doc["wall_s"] > 0
    assert "k_eq" in capsys.readouterr().out


def test_no_refine_skips_stage_four(tmp_path, dig_csv):
    out = tmp_path / "ident.json"
    assert cli.main(["identify", str(dig_csv), "--no-refine", "--beta-rule", "min_total_force", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert [s["stage"] for s in doc["stages"]] == [1, 2, 3] and doc["rule"] == "min_total_force"


def test_predict_reproduces_the_model(tmp_path, next_dig):
    dig = tmp_path / "next.csv"
    record_io.write(next_dig, dig)
    params = tmp_path / "p.json"
    params.write_text(json.dumps({"theta": PAPER_SOIL.as_dict(), "rule": "min_n_gamma",
                                  "environment": {"w": PAPER_ENV.w, "b": PAPER_ENV.b}}))
    out = tmp_path / "pred.csv"
    assert cli.main(["predict", str(dig), "--params", str(params), "--out", str(out)]) == 0
    lines = out.read_text().splitlines()
    assert lines[0] == "t,F_T,F_N" and len(lines) == len(next_dig) + 1
    pred = np.loadtxt(out, delimiter=",", skiprows=1)
    np.testing.assert_allclose(pred[:, 0], next_dig.t)
    np.testing.assert_allclose(pred[:, 1], next_dig.F_T, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(pred[:, 2], next_dig.F_N, rtol=1e-12, atol=1e-9)


def test_identify_with_the_previous_result_as_its_prior(tmp_path, dig_csv, next_dig, capsys):
    """``--prior A.json --memory 1``: the second dig's fit is the MAP fit (stage 5) with A's estimate and
    information; its JSON records the memory and an information matrix that holds A's (every diagonal entry at
    least A's, as two digs know more than one), and flags in the JSON and the table."""
    first, second = tmp_path / "a.json", tmp_path / "b.json"
    assert cli.main(["identify", str(dig_csv), "--rom", "gamma", "--json", str(first)]) == 0
    b_csv = tmp_path / "b.csv"
    record_io.write(synthetic.add_noise(next_dig, 0.03, 4), b_csv)
    assert cli.main(["identify", str(b_csv), "--rom", "gamma", "--prior", str(first), "--memory", "1",
                     "--json", str(second)]) == 0
    a, b = json.loads(first.read_text()), json.loads(second.read_text())
    assert a["memory"] == 0.0 and b["memory"] == 1.0 and [s["stage"] for s in b["stages"]] == [1, 2, 3, 4, 5]
    info_a, info_b = np.array(a["information"]), np.array(b["information"])
    assert info_a.shape == info_b.shape == (8, 8) and np.all(np.diag(info_b) >= np.diag(info_a))
    assert b["flags"]["k_c"] == ["not_identifiable"] and "n" not in b["flags"]
    out = capsys.readouterr().out
    assert "MAP fit (stage 5)" in out and "not_identifiable" in out


def test_identify_then_predict_round_trip(tmp_path, dig_csv):
    ident = tmp_path / "ident.json"
    assert cli.main(["identify", str(dig_csv), "--json", str(ident)]) == 0
    out = tmp_path / "pred.csv"
    assert cli.main(["predict", str(dig_csv), "--params", str(ident), "--out", str(out)]) == 0
    pred = np.loadtxt(out, delimiter=",", skiprows=1)
    rec = record_io.read(dig_csv)
    rmse = np.sqrt(np.mean((pred[:, 1] - rec.F_T) ** 2))
    assert rmse == pytest.approx(json.loads(ident.read_text())["rmse"]["F_T"], rel=1e-9)


def _rewrite(path, row, column, value):
    lines = path.read_text().splitlines()
    header_index = next(i for i, line in enumerate(lines) if not line.startswith("#"))
    names = lines[header_index].split(",")
    cells = lines[header_index + row].split(",")
    cells[names.index(column)] = value
    lines[header_index + row] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    return header_index + row + 1  # 1-based line number


@pytest.mark.parametrize("column,value,why", [("F_N", "nan", "not finite"), ("d", "-0.1", "must lie in [0, 10] m"),
                                              ("rho", "abc", "not a number")])
def test_bad_rows_exit_2_naming_line_and_column(tmp_path, dig_csv, capsys, column, value, why):
    line = _rewrite(dig_csv, 5, column, value)
    assert cli.main(["identify", str(dig_csv), "--json", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err
    assert f"line {line}" in err and f"column '{column}'" in err and why in err
    assert not (tmp_path / "x.json").exists()


def test_missing_column_and_short_file_exit_2(tmp_path, capsys):
    short = tmp_path / "short.csv"
    short.write_text("t,d,L_t,rho,alpha,W_load,F_T,F_N\n" + "".join(f"{i},0.1,0.1,0.8,0.7,0,1,1\n" for i in range(5)))
    assert cli.main(["identify", str(short), "--json", str(tmp_path / "x.json")]) == 2
    assert "at least 10" in capsys.readouterr().err
    missing = tmp_path / "missing.csv"
    missing.write_text("t,d,L_t,rho,alpha,F_T,F_N\n" + "".join(f"{i},0.1,0.1,0.8,0.7,1,1\n" for i in range(20)))
    assert cli.main(["predict", str(missing), "--params", "configs/soils/paper.toml", "--out", str(tmp_path / "p.csv")]) == 2
    assert "W_load" in capsys.readouterr().err


def test_bad_rom_and_unknown_soil_exit_2(tmp_path, dig_csv, capsys):
    assert cli.main(["identify", str(dig_csv), "--rom", "phi,k_c", "--json", str(tmp_path / "x.json")]) == 2
    assert "k_c" in capsys.readouterr().err
    assert cli.main(["identify", str(dig_csv), "--soil", "moon", "--json", str(tmp_path / "x.json")]) == 2
    assert "unknown soil" in capsys.readouterr().err


def test_sobol_command(tmp_path, capsys):
    out, png = tmp_path / "s.json", tmp_path / "s.png"
    dig = tmp_path / "dig.csv"
    record_io.write(synthetic.dig_record(synthetic.REFERENCE_PATH, PAPER_SOIL, PAPER_ENV, MACHINE, n=60), dig)
    assert cli.main(["sobol", "--samples", "128", "--dig", str(dig), "--plot", str(png), "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert set(doc["S_T"]) == set(doc["S_T_conf"]) == set(doc["S_1"]) == set(PARAM_NAMES)
    assert sorted(doc["ranking"]) == sorted(PARAM_NAMES) and doc["ranking"][0] == "n"
    assert png.stat().st_size > 1000
    assert "k_phi" in capsys.readouterr().out


def test_demo_runs_the_closed_loop_and_writes_the_documented_json(tmp_path, capsys):
    import math

    out = tmp_path / "demo.json"
    assert cli.main(["demo", "--digs", "2", "--json", str(out)]) == 0
    printed = capsys.readouterr()
    assert "dig 1/2 ... done" in printed.err and "dig 2/2 ... done" in printed.err and "J/kg" in printed.out
    doc = json.loads(out.read_text())
    keys = {"index", "theta", "nrmse_F_T", "nrmse_F_N", "payload_kg", "energy_J", "energy_per_kg", "identify_s", "plan_s"}
    assert [d["index"] for d in doc["digs"]] == [1, 2]
    for dig in doc["digs"]:
        assert keys <= set(dig)
        assert set(dig["theta"]) == set(PARAM_NAMES) and all(math.isfinite(v) for v in dig["theta"].values())
        assert all(math.isfinite(dig[k]) for k in keys - {"index", "theta"}), dig
        assert dig["payload_kg"] > 0 and dig["energy_J"] > 0
    assert {"period_p99_s", "overruns"} <= set(doc["loop"])
    assert math.isfinite(doc["loop"]["period_p99_s"]) and doc["loop"]["overruns"] == 0


def test_sim_command_runs_the_simulated_loader_in_real_time(capsys):
    import uuid

    assert cli.main(["sim", "--interface", "virtual", "--channel", f"cli-{uuid.uuid4()}", "--duration", "0.2",
                     "--seed", "5"]) == 0
    status = json.loads(capsys.readouterr().out)
    assert status["counters"]["cycles"] >= 15 and status["counters"]["tx_frames"] == 3 * status["counters"]["cycles"]
    assert status["fault"] == "startup"  # no controller sent Rearm: the machine stays stopped


def test_a_reader_that_goes_away_ends_the_command_quietly():
    """``wlctl replay LOG | head -0``: the summary cannot be written; no traceback, the status of a tool killed by
    SIGPIPE (128 + 13)."""
    import subprocess
    import sys
    from pathlib import Path

    log = Path(__file__).parent / "data" / "sand-1dig.log"
    proc = subprocess.Popen([sys.executable, "-m", "wlctl.cli", "replay", str(log), "--no-worker"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # the reader is gone before anything was written
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=300) == 141 and "Traceback" not in err and "BrokenPipe" not in err, err
