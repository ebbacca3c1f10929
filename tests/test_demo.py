"""``wlctl demo --path``: the baseline run on a comparison path, the worker's conversion to it, its faults.

Each closed-loop dig takes a few seconds of wall time, so the runs are kept to one or two digs.  No
assertions on speed: worker results are awaited for up to 60 s.
"""

import dataclasses
import io
import json
import math

import numpy as np
import pytest
from conftest import MACHINE
from worker_jobs import MISBEHAVING

from wlctl.planning.profile import Profile
from wlctl import cli, config
from wlctl import demo
from wlctl.rig import VirtualRig, soil_setup
from wlctl.control.worker import PlanningWorker, WorkerConfig, baseline_paths
from wlctl.planning import comparison
from wlctl.planning.trajectory import Scenario
from wlctl.planning.variables import PlanState
from wlctl.soil import synthetic

SOIL, ENV = config.load_soil("paper")
RECORD = synthetic.dig_record(synthetic.REFERENCE_PATH, SOIL, ENV, MACHINE)
DIG_KEYS = {"index", "theta", "nrmse_F_T", "nrmse_F_N", "payload_kg", "energy_J", "energy_per_kg", "identify_s", "plan_s"}


@pytest.fixture(scope="module")
def worker():
    w = PlanningWorker(WorkerConfig.for_environment(ENV, timeout_s=30.0, path="linear", job=MISBEHAVING)).start()
    assert w.wait_ready(60.0), w.last_error
    yield w
    assert w.stop() == 0


def test_a_linear_job_returns_the_matched_linear_path_of_the_optimal_plan(worker):
    assert worker.submit(1, RECORD, SOIL, path="optimal") and (optimal := worker.wait_result(60.0)) is not None
    assert worker.submit(2, RECORD, SOIL) and (linear := worker.wait_result(60.0)) is not None  # the config's path
    assert optimal.ok and optimal.path == "optimal" and optimal.x.shape == (51, 6)
    assert linear.ok and linear.error is None and linear.path == "linear" and linear.u is None
    np.testing.assert_array_equal(linear.theta.as_array(), optimal.theta.as_array())  # same record, same estimate
    plan_x = np.asarray(linear.plan["x"])  # the optimal plan it was made from
    assert linear.x.shape == (comparison.SAMPLES, 6) and linear.t[-1] == pytest.approx(optimal.t[-1])
    position = [PlanState.X_B, PlanState.Z_B]
    pose = [PlanState.M_P, PlanState.TILT, *position]  # the path's speed is its own constant speed, not x0's v_b
    np.testing.assert_allclose(linear.x[0, pose], plan_x[0, pose], atol=1e-12)  # same start
    np.testing.assert_allclose(linear.x[-1, position], plan_x[-1, position], atol=1e-12)  # same exit point
    _, px, pz = comparison.plan_path(optimal.t, plan_x, worker.settings)
    area = comparison.enclosed_area(px, pz, Profile.linear(ENV.alpha))
    x_b, z_b = linear.x[:, PlanState.X_B], linear.x[:, PlanState.Z_B]
    assert comparison.enclosed_area(x_b, z_b, Profile.linear(ENV.alpha)) == pytest.approx(area, rel=1e-6)
    scenario = Scenario(optimal.theta, ENV.w, ENV.b, Profile.linear(ENV.alpha))
    made = next(c for c in comparison.comparison_paths(optimal.t, plan_x, scenario, worker.settings)
                if c["name"] == "linear")
    np.testing.assert_allclose(linear.x[:, position], np.column_stack([made["x_b"], made["z_b"]]), atol=1e-12)
    assert np.max(np.abs(np.interp(linear.t, optimal.t, plan_x[:, PlanState.Z_B]) - z_b)) > 0.01  # not the plan


def test_a_failed_baseline_conversion_is_an_error_without_a_plan_and_a_fallback_is_not_converted(worker):
    failed_before = worker.counters["job_failed"]
    assert worker.submit(3, RECORD, SOIL, options={"raise_in": "baseline"}) and (bad := worker.wait_result(60.0)) is not None
    assert bad.error.startswith("baseline linear: RuntimeError") and not bad.ok and bad.t is None and bad.path is None
    assert bad.theta is not None  # the soil estimate is kept
    assert worker.counters["job_failed"] == failed_before + 1 and worker.alive()
    assert worker.submit(4, RECORD, SOIL, m_min=5000.0) and (fallback := worker.wait_result(60.0)) is not None
    assert fallback.error is None and not fallback.ok and fallback.path == "optimal" and fallback.x.shape == (51, 6)


def test_bad_worker_paths_are_refused():
    with pytest.raises(ValueError, match="path must be"):
        WorkerConfig.for_environment(ENV, path="spline")
    assert "bezier_drive_curl" in baseline_paths() and set(demo.BASELINES.values()) <= set(baseline_paths())


def test_demo_linear_runs_a_baseline_on_the_linear_path_and_writes_both_sections(tmp_path, capsys):
    out = tmp_path / "demo.json"
    assert cli.main(["demo", "--digs", "2", "--path", "linear", "--json", str(out)]) == 0
    captured = capsys.readouterr()
    assert "base J/kg" in captured.out and "ratio" in captured.out and "dig 1/2" not in captured.out
    assert "dig 2/2 ... done" in captured.err and "baseline linear: dig 2/2 ... done" in captured.err
    assert captured.err.count("dig 1/2 ... done") == 2 and "\r" not in captured.err  # not a TTY: a line per dig
    doc = json.loads(out.read_text())
    assert {"digs", "loop", "baseline"} <= set(doc) and set(doc["baseline"]) == {"path", "digs", "loop"}
    assert doc["path"] == "linear" and doc["baseline"]["path"] == "linear"
    for section in (doc, doc["baseline"]):
        assert [d["index"] for d in section["digs"]] == [1, 2]
        assert {"period_p99_s", "overruns"} <= set(section["loop"])
        for dig in section["digs"]:
            assert DIG_KEYS <= set(dig) and dig["error"] is None, dig
            assert math.isfinite(dig["energy_J"]) and dig["energy_J"] > 0 and math.isfinite(dig["energy_per_kg"])
    main, base = doc["digs"], doc["baseline"]["digs"]
    assert [d["path"] for d in main] == ["template", "optimal"]
    assert [d["path"] for d in base] == ["template", "linear"] and base[1]["plan"] == "worker:1"
    assert doc["baseline"]["loop"]["plans_used"] == 1 and doc["baseline"]["loop"]["plans_kept"] == 0
    # same seed, truth soil and start template: dig 1 is the same dig in both runs
    assert base[0]["payload_kg"] == pytest.approx(main[0]["payload_kg"], rel=1e-9)
    assert base[0]["energy_J"] == pytest.approx(main[0]["energy_J"], rel=1e-9)


def test_demo_optimal_has_no_baseline(tmp_path, capsys):
    out = tmp_path / "demo.json"
    assert cli.main(["demo", "--digs", "1", "--json", str(out)]) == 0
    assert "base J/kg" not in capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert "baseline" not in doc and doc["path"] == "optimal"
    assert DIG_KEYS <= set(doc["digs"][0]) and doc["digs"][0]["path"] == "template"
    assert doc["cost"] == "power2" and doc["digs"][0]["plan_cost"] == "power2"  # configs/planner.toml's
    # The fill's parts (tools/fill_budget.py): the simulator's payload is its drawn density times the bucket's width
    # times the area it cut (dig 1 is one plant dig and spills nothing: the plant's Δm = γ·w·ΔA); that density is a
    # draw about the truth's 1550 kg/m³ (3 % std, configs/soils/truth/sand.toml); the controller's map swept what the
    # plant cut, to 2 %.
    dig = doc["digs"][0]
    w = config.load_soil("sand")[1].w
    assert dig["spilled_kg"] == 0.0
    assert dig["payload_kg"] == pytest.approx(dig["density_kg_per_m3"] * w * dig["removed_area_m2"], rel=1e-9)
    assert abs(dig["density_kg_per_m3"] / 1550.0 - 1.0) < 5 * 0.03
    assert dig["swept_area_m2"] == pytest.approx(dig["removed_area_m2"], rel=0.02)


def test_demo_cost_reaches_the_planning_worker(tmp_path, capsys):
    """``--cost energy``: the worker process plans with the energy cost (the cost its plan from dig 1 records)."""
    out = tmp_path / "demo.json"
    assert cli.main(["demo", "--digs", "1", "--cost", "energy", "--json", str(out)]) == 0
    assert "plans with the energy cost" in capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert doc["cost"] == "energy" and doc["digs"][0]["plan_cost"] == "energy" and doc["digs"][0]["error"] is None


def test_demo_rejects_an_unknown_path_with_exit_2(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["demo", "--path", "spline"])
    assert exc.value.code == 2 and "invalid choice: 'spline'" in capsys.readouterr().err
    parser = cli.build_parser()
    assert [parser.parse_args(["demo", "--path", path]).path for path in demo.PATHS] == list(demo.PATHS)
    with pytest.raises(ValueError, match="choose from"):
        demo.run(digs=1, path="spline")


def test_a_failing_baseline_conversion_keeps_the_previous_plan_and_counts_it(monkeypatch):
    """Job 1's conversion raises in the worker (the demo's worker runs the misbehaving test job): dig 2 is dug on the
    loop's previous plan, no crash."""
    real_init, real_submit = PlanningWorker.__init__, PlanningWorker.submit

    def init(self, worker_config):
        real_init(self, dataclasses.replace(worker_config, job=MISBEHAVING))

    def submit(self, job_id, *args, **kwargs):
        return real_submit(self, job_id, *args, **kwargs, options={"raise_in": "baseline"} if job_id == 1 else None)

    monkeypatch.setattr(PlanningWorker, "__init__", init)
    monkeypatch.setattr(PlanningWorker, "submit", submit)
    run = demo.run_once(2, worker_path="linear")
    first, second = run["digs"]
    assert first["error"].startswith("baseline linear: RuntimeError") and first["theta"] is not None
    assert second["plan"] == "template" and second["path"] == "template"  # the previous plan, kept
    assert second["payload_kg"] > 0 and math.isfinite(second["energy_J"])
    assert run["loop"]["plans_kept"] == 1 and run["loop"]["plans_used"] == 0
    assert run["loop"]["counters"]["worker_failed"] == 1


TRUTH_SAND = (config.config_dir() / "soils" / "truth" / "sand.toml").read_text()


def test_a_soil_file_is_a_truth_soil_and_a_copy_of_a_shipped_one_runs_as_its_name(tmp_path):
    """``demo --soil FILE``: FILE is the simulator's truth soil; its ``name = "sand"`` starts the controller from
    configs/soils/sand.toml, in the file's environment: the same digs as ``--soil sand``."""
    copy = tmp_path / "my-sand.toml"
    copy.write_text(TRUTH_SAND)
    by_file, by_name = (demo.run(digs=1, soil=soil) for soil in (str(copy), "sand"))
    assert (by_file["soil"], by_file["nominal"]) == (str(copy), "sand") and by_name["nominal"] == "sand"
    assert by_file["digs"][0]["theta"] is not None
    for key in ("theta", "payload_kg", "energy_J", "nrmse_F_T", "nrmse_F_N"):
        assert by_file["digs"][0][key] == by_name["digs"][0][key], key


def test_a_truth_soil_file_of_no_shipped_name_starts_from_the_papers_soil_on_its_own_pile(tmp_path):
    path = tmp_path / "quarry.toml"
    path.write_text(TRUTH_SAND.replace('name = "sand"', 'name = "quarry"').replace("alpha_rad = 0.785", "alpha_rad = 0.6"))
    rig = VirtualRig(str(path), seed=1)
    try:
        assert rig.loop.dig.soil == SOIL  # configs/soils/paper.toml
        assert rig.loop.env.alpha == 0.6 and rig.plant.soil.env.alpha == 0.6 and rig.plant.soil.name == "quarry"
    finally:
        rig.close()
    assert soil_setup(str(path)).nominal_from == "paper"


def test_the_table_says_what_it_shows_and_marks_values_on_their_identification_bound():
    """The marks are the identification's flags (wlctl.soil.identify): * on a bound, ? not identifiable."""
    from wlctl.soil.params import BOUNDS

    row = {"index": 1, "plan": "worker:1", "theta": {"k_phi": 2e5, "n": BOUNDS["n"][1], "delta": BOUNDS["delta"][0],
                                                    "C": 700.0},
           "flags": {"n": ["at_upper_bound"], "delta": ["at_lower_bound"], "k_phi": ["not_identifiable"]},
           "nrmse_F_T": 0.2, "nrmse_F_N": 0.3, "payload_kg": 190.0, "energy_per_kg": 36.0, "identify_s": 1.0,
           "plan_s": 0.1}
    lines = demo.format_table({"digs": [row], "loop": {}, "soil": "sand", "nominal": "sand",
                              "cost": "power2"}).splitlines()
    header, cells = lines[0].split(), lines[1].split()
    assert header[:6] == ["dig", "plan", "k_phi", "n", "delta", "C"]
    assert cells[2:6] == ["2e+05?", "1.500*", "0.000*", "700.0"]  # n and delta on a bound, k_phi not identifiable
    legend = lines[2]
    assert "k_phi [N/m^(n+2)], n [-], delta [rad], C [Pa]: the soil the worker identified from the dig" in legend
    assert "* = on its identification bound (k_phi [0, 5e+06], n [0.1, 1.5], delta [0, 0.785], C [0, 2500]); " \
           "? = not identifiable from the dig" in legend
    assert "plan: the plan the dig was dug on (template: the start template; worker:J: the plan made after dig J)" \
        in legend
    assert lines[3].startswith("truth soil sand, first estimate configs/soils/sand.toml; the worker plans with the power2 cost;")


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_progress_redraws_one_bar_on_a_tty_and_prints_lines_otherwise():
    tty, pipe = _Tty(), io.StringIO()
    for stream in (tty, pipe):
        bar = demo.Progress(stream, 2)
        for k in (1, 2):
            bar.begin(f"dig {k}/2 ...")
            bar.finish(f"dig {k}/2 ... done")
    assert tty.getvalue().count("\n") == 1  # one bar, ended when the last dig is done
    assert tty.getvalue().endswith("\r[####################] 2/2 dig 2/2 ... done\x1b[K\n")
    assert "[##########..........] 1/2 dig 1/2 ... done" in tty.getvalue()
    assert pipe.getvalue() == "dig 1/2 ... done\ndig 2/2 ... done\n"


TIMING_KEYS = {"identify_s", "plan_s"}


def _cpu_hogs(n: int):
    """``n`` CPU-bound processes (busy loops at nice 0, above the worker's nice 10): the worker takes far longer."""
    import subprocess
    import sys

    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def test_the_demo_is_the_same_for_a_seed_however_loaded_the_machine_is():
    """Three digs twice with the same seed: once as it comes, once with both cores kept busy by other processes, so
    the worker's results come back at other points of the run.  Every per-dig value but the worker's wall times
    must be identical (the run waits for the worker in virtual time: demo.run_once)."""
    quiet = demo.run(digs=3, soil="sand", seed=2)
    hogs = _cpu_hogs(2)
    try:
        loaded = demo.run(digs=3, soil="sand", seed=2)
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
    assert [r["error"] for r in quiet["digs"]] == [None] * 3, quiet["digs"]
    for a, b in zip(quiet["digs"], loaded["digs"], strict=True):
        assert {k: v for k, v in a.items() if k not in TIMING_KEYS} == {k: v for k, v in b.items() if k not in TIMING_KEYS}
    assert quiet["loop"]["counters"] == loaded["loop"]["counters"]


def test_a_run_identifies_with_the_memory_it_is_given():
    """run_once(memory=0.0) (tools/plot_estimates.py's per-dig method) uses no prior; by default (configs/
    controller.toml, λ = 0.5) dig 1 is identified without one (there is no earlier estimate: memory 0 used) and dig 2
    with dig 1's estimate as its prior at λ = 0.5."""
    given = demo.run_once(2, "sand", 1, memory=0.0)["digs"]
    default = demo.run_once(2, "sand", 1)["digs"]
    assert [r["memory"] for r in given] == [0.0, 0.0] and [r["memory"] for r in default] == [0.0, 0.5]
    assert given[0]["theta"] == default[0]["theta"] and given[1]["theta"] != default[1]["theta"]


def test_the_demo_replans_inside_the_dig_with_the_worker_and_joins_every_replan_on_time(monkeypatch):
    """With re-planning on (5 Hz), the real worker's re-plans of each dig are joined at their due time: the demo waits
    for each before its due cycle, so none is late; every one came back with an optimal plan or is counted failed; the
    dig lines say how many each dig joined."""
    settings = dataclasses.replace(demo.load_loop_settings(), replan_period=0.2, replan_delay=0.2)
    monkeypatch.setattr(demo, "load_loop_settings", lambda: settings)
    run = demo.run_once(2, "sand", 1)
    loop = run["loop"]
    assert loop["faults"] == 0 and loop["replans_late"] == 0 and loop["replans_refused"] == 0
    assert loop["replans_asked"] == loop["replans_used"] + loop["replans_failed"]
    assert [r["replans"] for r in run["digs"]] and all(r["replans"] >= 10 for r in run["digs"])
    assert sum(r["replans"] for r in run["digs"]) == loop["replans_used"]
