"""wlctl study (wlctl.studies): the quick studies end to end on a local dask cluster, the --scheduler path on
an explicit LocalCluster, and the pieces (ROM sets, recommendation rule, piles, progress, failed items)."""

import io
import math

import numpy as np
import pytest

from wlctl import cli
from wlctl.studies import cluster, dig_cases, energy_study, rom_study, runner
from wlctl.studies.progress import StageProgress
from wlctl.studies.tables import MAX_FIGURE_BYTES, PNG_SIGNATURE, read_csv

FIGURES = ("sobol.png", "rom.png", "rom_paths.png", "planner.png", "energy.png")


@pytest.fixture(scope="module")
def quick_all(tmp_path_factory):
    out = tmp_path_factory.mktemp("study-all-quick")
    result = runner.run("all", out, quick=True, workers=2, progress=None)
    return out, result


def _finite(rows, columns):
    return all(math.isfinite(float(row[c])) for row in rows for c in columns)


# --------------------------------------------------------------------------- the quick studies


def test_quick_all_runs_every_item(quick_all):
    out, result = quick_all
    assert result["failures"] == []
    assert set(result["summaries"]) == {"sobol", "rom", "planner", "energy"}
    for name in ("report.md", "sobol.csv", "rom_runs.csv", "rom_summary.csv", "rom_ranking.csv", "planner.csv",
                 "energy_digs.csv", "energy_summary.csv", *FIGURES):
        assert (out / name).is_file(), name


def test_figures_are_small_pngs(quick_all):
    out, result = quick_all
    assert set(result["figures"]) == set(FIGURES)
    for name in FIGURES:
        data = (out / name).read_bytes()
        assert data.startswith(PNG_SIGNATURE), name
        assert 1000 < len(data) < MAX_FIGURE_BYTES, name


def test_rom_outputs_are_sane(quick_all):
    out, _ = quick_all
    runs = read_csv(out / "rom_runs.csv")
    rmse = ["rmse_F_T", "rmse_F_N", "rmse_F_T_s3", "rmse_F_N_s3", "nrmse_F_T", "nrmse_F_N"]
    assert _finite(runs, rmse + ["t_total", "t_s1_3"])
    assert all(float(r["nrmse_F_T"]) < 1.0 and float(r["t_total"]) > 0 for r in runs)
    assert {r["rom"] for r in runs} == {rom_study.rom_name(f) for f in rom_study.roms()}
    assert {r["regime"] for r in runs} == {"repeated", "random"}
    ranking = [r for r in read_csv(out / "rom_ranking.csv") if r["pipeline"] == "s4"]
    assert sorted(int(r["rank"]) for r in ranking) == list(range(1, 33))
    first = min(ranking, key=lambda r: int(r["rank"]))
    assert first["within_tolerance"] == "true"  # the full model always qualifies, so the winner does too
    summary = read_csv(out / "rom_summary.csv")
    assert _finite(summary, ["median_t_total", "median_nrmse_F_T", "median_nrmse_F_N"])
    assert all(r["repeats_identical"] == "true" for r in summary if r["regime"] == "repeated")


def test_energy_reports_the_optimal_path_for_every_soil(quick_all):
    out, _ = quick_all
    rows = read_csv(out / "energy_summary.csv")
    optimal = {r["soil"]: r for r in rows if r["path"] == "optimal"}
    assert set(optimal) == set(dig_cases.SOILS)
    for row in optimal.values():
        assert 0 < float(row["energy_per_kg"]) < 1e4 and float(row["payload_mean_kg"]) > 10
        assert 0 <= float(row["payload_error_median_pct"]) < 100  # every dig row has its payload target
    baselines = [r for r in rows if r["path"] != "optimal"]
    assert {r["path"] for r in baselines} == {"bezier", "linear", "stepwise"}
    compared = [r for r in baselines if int(r["digs"]) > 0]  # a baseline the worker could not make has none
    assert compared and all(math.isfinite(float(r["saving_pct"])) for r in compared)
    assert all(math.isfinite(float(r["dig2_saving_pct"])) for r in compared)


def test_sobol_and_planner_outputs(quick_all):
    out, _ = quick_all
    sobol = read_csv(out / "sobol.csv")
    assert len(sobol) == 8 and _finite(sobol, ["S_T", "S_T_conf", "S_1"])
    assert {r["param"] for r in sobol if int(r["rank"]) <= 3} == {"n", "k_c", "k_phi"}
    planner = read_csv(out / "planner.csv")
    assert {r["solver"] for r in planner} == {"fatrop", "ipopt"}
    for r in planner:
        assert r["success"] == "true" and float(r["cold_solve_median_s"]) > 0
        assert float(r["payload_kg"]) >= 150.0 - 1e-3


def test_report_mentions_every_study(quick_all):
    out, _ = quick_all
    text = (out / "report.md").read_text()
    for heading in ("## Sobol", "## ROM study", "## Planner", "## Energy", "## Headline numbers"):
        assert heading in text
    for figure in FIGURES:
        assert f"({figure})" in text
    assert "39 s" in text and "1.2 s" in text and "15–40 %" in text


# --------------------------------------------------------------------------- the --scheduler path


def test_work_list_on_an_explicit_scheduler_address(tmp_path):
    from dask.distributed import LocalCluster

    case = dig_cases.cases(quick=True)[0]
    grid = rom_study.RomGrid(repeats=1, seeds=(), starts=1)
    items = [cluster.Item("rom", f"rom {f}", rom_study.identify_rom, (case, f, grid)) for f in ((), ("phi", "gamma"))]
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as local:
        with cluster.client(scheduler=local.scheduler_address) as c:
            results = cluster.execute(c, items)
    rows = [row for r in results["rom"] for row in r.value]
    assert all(r.ok for r in results["rom"]) and len(rows) == 2
    assert [r["rom"] for r in rows] == ["full", "phi*+gamma*"]
    assert all(np.isfinite(r["rmse_F_T"]) and np.isfinite(r["rmse_F_N"]) for r in rows)


# --------------------------------------------------------------------------- pieces


def test_roms_are_all_32_subsets_full_first():
    sets = rom_study.roms()
    assert len(sets) == 32 and len(set(sets)) == 32 and sets[0] == ()
    assert ("phi", "gamma") in sets and rom_study.rom_name(("phi", "gamma")) == "phi*+gamma*"


def test_recommendation_is_the_fastest_rom_within_tolerance():
    def entry(rom, t, ft, fn):
        return {"rom": rom, "n_fixed": 0, "regime": "repeated", "median_t_total": t, "median_t_s1_3": t,
                "median_nrmse_F_T": ft, "median_nrmse_F_N": fn, "median_nrmse_F_T_s3": ft, "median_nrmse_F_N_s3": fn}

    summary = [entry("full", 1.0, 0.10, 0.20), entry("a*", 0.5, 0.104, 0.209), entry("b*", 0.2, 0.2, 0.2),
               entry("c*", 0.8, 0.09, 0.19)]
    best, ranking = rom_study.recommend(summary)
    assert best["rom"] == "a*" and best["time_saving_vs_full"] == pytest.approx(0.5)
    assert [e["rom"] for e in ranking] == ["a*", "c*", "full", "b*"]
    assert [e["within_tolerance"] for e in ranking] == [True, True, True, False]


def test_piles_and_truth_records():
    smooth, piecewise = dig_cases.PileSpec(45, "smooth").build(), dig_cases.PileSpec(35, "piecewise").build()
    x = np.array([0.15, 0.5, 1.0])
    assert smooth.height(x) == pytest.approx(x * math.tan(math.radians(45)))
    slopes = piecewise.local_slope(x)
    assert slopes[0] > math.radians(35) > slopes[1] and slopes[2] == pytest.approx(math.radians(35), abs=1e-9)
    with pytest.raises(ValueError):
        dig_cases.PileSpec(45, "curved")
    record = dig_cases.truth_record(dig_cases.DigCase("sand", 4, dig_cases.PileSpec(45, "piecewise")))
    assert len(record) == dig_cases.SAMPLES
    for column in ("d", "L_t", "rho", "alpha", "W_load", "F_T", "F_N"):
        assert np.all(np.isfinite(getattr(record, column))), column
    assert record.d.max() > 0.25 and record.W_load[-1] > 0 and record.F_T.max() > 1000


def test_energy_rows_leave_out_the_template_and_kept_plans():
    """Kept: digs 2 on, dug on the run's path.  By hand: linear keeps dig 2 (100 kg, 6000 J: 60 J/kg, on its 100 kg
    target), optimal its dig 2 (120 kg, 6000 J: 50 J/kg, 20 % over a 100 kg target), so linear's excess is
    60/50 − 1 = 20 % and the saving 1 − 50/60 = 1/6."""
    target = {"payload_target_kg": 100.0}
    run = {"soil": "sand", "path": "linear", "seed": 1, "digs": [
        {"index": 1, "path": "template", "payload_kg": 100.0, "energy_J": 5000.0, "error": None, **target},
        {"index": 2, "path": "linear", "payload_kg": 100.0, "energy_J": 6000.0, "error": None, **target},
        {"index": 3, "path": "optimal", "payload_kg": 100.0, "energy_J": 1.0, "error": None, **target}]}
    opt = {"soil": "sand", "path": "optimal", "seed": 1, "digs": [
        {"index": 2, "path": "optimal", "payload_kg": 120.0, "energy_J": 6000.0, "error": None, **target}]}
    rows = energy_study.dig_rows([run, opt])
    assert [r["kept"] for r in rows] == [False, True, False, True]
    summary = {r["path"]: r for r in energy_study.summarise(rows)}
    assert summary["linear"]["energy_per_kg"] == pytest.approx(60.0)
    assert summary["linear"]["excess_pct"] == pytest.approx(20.0)
    assert summary["linear"]["saving_pct"] == pytest.approx(100 / 6)
    assert summary["linear"]["payload_error_median_pct"] == pytest.approx(0.0) and summary["linear"]["digs_on_target"] == 1
    assert summary["optimal"]["payload_error_median_pct"] == pytest.approx(20.0)
    assert summary["optimal"]["payload_error_mean_pct"] == pytest.approx(20.0)
    assert summary["optimal"]["digs_on_target"] == 0  # 20 % is outside the ±7.5 % band


def test_the_savings_per_seed_and_their_running_mean():
    """Two seeds (two piles on the DEM plant), kept digs only.  By hand: seed 1 optimal 50 J/kg, bezier 60 J/kg,
    saving 1 − 50/60 = 16.7 %; seed 2 optimal 40 J/kg, bezier 32 J/kg, saving 1 − 40/32 = −25 %; running mean
    16.7 %, then (16.7 − 25)/2 = −4.2 %."""
    def run(path, seed, jkg):
        return {"soil": "gravel", "path": path, "seed": seed, "digs": [
            {"index": 2, "path": energy_study.PATHS[path], "payload_kg": 100.0, "energy_J": 100.0 * jkg,
             "error": None, "payload_target_kg": 100.0}]}
    rows = energy_study.dig_rows([run("optimal", 1, 50.0), run("bezier", 1, 60.0), run("optimal", 2, 40.0),
                                  run("bezier", 2, 32.0)])
    seeds = energy_study.seed_savings(rows)
    assert [(r["seed"], r["path"]) for r in seeds] == [(1, "bezier"), (2, "bezier")]
    assert seeds[0]["saving_pct"] == pytest.approx(100 / 6) and seeds[1]["saving_pct"] == pytest.approx(-25.0)
    assert seeds[1]["running_mean_saving_pct"] == pytest.approx((100 / 6 - 25.0) / 2)


def test_settling_gives_the_confidence_half_width_and_the_piles_needed():
    # savings 10, 20, 30, 40 %: mean 25, s = sqrt(500/3) = 12.910; t(0.975, 3) = 3.1824 (a t table), so the
    # half-width is 3.1824 * 12.910 / 2 = 20.54 points.  For +-5 points: 28 piles give t(0.975, 27) = 2.0518,
    # 2.0518 * 12.910 / sqrt(28) = 5.006 > 5; 29 give t(0.975, 28) = 2.0484, 2.0484 * 12.910 / sqrt(29) = 4.911
    seeds = [{"soil": "sand", "path": "linear", "seed": k + 1, "saving_pct": v} for k, v in enumerate((10, 20, 30, 40))]
    seeds.append({"soil": "sand", "path": "linear", "seed": 5, "saving_pct": None})  # a pile without a saving
    seeds.append({"soil": "gravel", "path": "bezier", "seed": 1, "saving_pct": 7.0})
    sand, gravel = energy_study.settling(seeds)
    assert (sand["piles"], sand["mean_saving_pct"]) == (4, pytest.approx(25.0))
    assert sand["sd_saving_pct"] == pytest.approx(12.910, abs=1e-3)
    assert sand["ci95_half_width_pct"] == pytest.approx(20.54, abs=0.01)
    assert sand["piles_for_settled"] == 29
    assert gravel["piles"] == 1 and gravel["mean_saving_pct"] == pytest.approx(7.0)
    assert gravel["sd_saving_pct"] is None and gravel["ci95_half_width_pct"] is None
    assert gravel["piles_for_settled"] is None


def _boom():
    raise RuntimeError("boom")


def test_a_failed_item_is_reported_not_raised():
    result = cluster.run_item("x", _boom, ())
    assert not result.ok and result.error.startswith("RuntimeError: boom") and result.value is None


def test_progress_off_a_terminal_is_one_line_per_study():
    stream = io.StringIO()
    bar = StageProgress(stream, {"rom": 3, "sobol": 1})
    for study in ("rom", "sobol", "rom", "rom"):
        bar.item_done(study)
    lines = stream.getvalue().splitlines()
    assert len(lines) == 2 and lines[0].startswith("study sobol") and lines[1].startswith("study rom: 3")


@pytest.mark.parametrize("argv", [["study", "rom", "--workers", "0"], ["study", "nope"]])
def test_cli_rejects_bad_study_arguments(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 2


def test_only_the_energy_study_runs_on_the_dem_plant(tmp_path, capsys):
    assert cli.main(["study", "rom", "--plant", "dem", "--out", str(tmp_path)]) == 2
    assert "only the energy study" in capsys.readouterr().err and not any(tmp_path.iterdir())
