"""Planning worker: IDENTIFY + PLAN in a spawned process, non-blocking hand-back, every fault reaction and counter.

No assertions on speed (shared, noisy machine): results are awaited by polling every 10 ms for up to 60 s.
"""

import dataclasses
import os
import shutil
import signal
import time
from types import SimpleNamespace

import numpy as np
import pytest

from conftest import MACHINE
from worker_jobs import MISBEHAVING

from wlctl import config
from wlctl.control.worker import COUNTERS, PlanningWorker, Result, WorkerConfig
from wlctl.control.worker.job import JobContext, run
from wlctl.control.worker.protocol import frame, job_message, split_frames
from wlctl.planning.variables import PlanState
from wlctl.planning import settings as planner_settings
from wlctl.soil import derivatives, synthetic
from wlctl.soil.identify import identify
from wlctl.soil.params import SoilParams

SOIL, ENV = config.load_soil("paper")
SETTINGS = planner_settings.load()
WAIT_S = 60.0
RECORD = synthetic.add_noise(synthetic.dig_record(synthetic.REFERENCE_PATH, SOIL, ENV, MACHINE), 0.03, seed=7)
K_EQ_TRUE = SOIL.k_c / ENV.b + SOIL.k_phi


def config_for(**kwargs) -> WorkerConfig:
    return WorkerConfig.for_environment(ENV, **kwargs)


def wait_result(worker: PlanningWorker, timeout: float = WAIT_S) -> Result:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        result = worker.poll()
        if result is not None:
            return result
        time.sleep(0.01)
    raise AssertionError(f"no result within {timeout} s; counters {worker.counters}, last error {worker.last_error}")


def wait_until(worker: PlanningWorker, condition, timeout: float = WAIT_S) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert worker.poll() is None, "unexpected result while waiting"
        if condition():
            return
        time.sleep(0.01)
    raise AssertionError(f"condition not reached within {timeout} s; counters {worker.counters}")


def assert_good(result: Result, job_id) -> None:
    assert result.job_id == job_id
    assert result.error is None, result.traceback
    assert result.ok and result.plan_success and result.plan_status == "optimal"
    assert isinstance(result.theta, SoilParams)
    assert result.t.shape == (SETTINGS.N + 1,) and result.x.shape == (SETTINGS.N + 1, 6) and result.u.shape == (SETTINGS.N, 2)
    assert result.plan["payload_kg"] >= SETTINGS.m_min - SETTINGS.check.payload
    np.testing.assert_array_equal(result.x, np.asarray(result.plan["x"]))


@pytest.fixture(scope="module")
def worker():
    w = PlanningWorker(config_for(timeout_s=30.0, stop_timeout_s=WAIT_S, job=MISBEHAVING))
    w.start()
    assert w.wait_ready(WAIT_S), w.last_error
    yield w
    assert w.stop() == 0


def test_noisy_dig_is_identified_and_planned(worker):
    before = worker.counters
    assert worker.submit(1, RECORD, SOIL)
    result = wait_result(worker)
    assert_good(result, 1)
    ident = result.identification
    k_eq = result.theta.k_c / ENV.b + result.theta.k_phi
    assert ident["k_eq"] == pytest.approx(k_eq, rel=1e-12)
    # 3 % noise: k_eq (correlated with n) has a standard error of about 10 %; the error must lie within 3 of them
    assert abs(k_eq - K_EQ_TRUE) <= 3 * ident["k_eq_stderr"] and abs(k_eq - K_EQ_TRUE) / K_EQ_TRUE < 0.15
    assert abs(result.theta.n - SOIL.n) < 0.1
    assert 0.02 < ident["nrmse"]["F_T"] < 0.04 and 0.02 < ident["nrmse"]["F_N"] < 0.04  # fits down to the noise
    # the worker computes exactly what identify() computes in this process (same options, same seed)
    local = identify(RECORD, ENV.w, ENV.b, SOIL, config_for().identify_options())
    np.testing.assert_array_equal(result.theta.as_array(), local.theta.as_array())
    assert result.identification["success"] and result.identification["n_samples"] == len(RECORD)
    assert result.identify_s > 0 and result.plan_s > 0 and result.total_s >= result.identify_s + result.plan_s
    assert worker.info["identify_evaluation"] == derivatives.evaluation()  # this process's library, or its reason
    if shutil.which(os.environ.get("CC") or "cc"):
        assert worker.info["identify_evaluation"].startswith("compiled ")
    after = worker.counters
    assert after["submitted"] == before["submitted"] + 1 and after["completed"] == before["completed"] + 1
    assert after["job_failed"] == before["job_failed"] and after["plan_failed"] == before["plan_failed"]


def test_submit_while_busy_is_refused_and_counted(worker):
    before = worker.counters["busy_refused"]
    assert worker.submit("slow", RECORD, SOIL, options={"sleep_s": 0.5})
    assert worker.busy
    assert not worker.submit("second", RECORD, SOIL)
    assert not worker.submit("third", RECORD, SOIL)
    assert worker.counters["busy_refused"] == before + 2
    assert_good(wait_result(worker), "slow")
    assert not worker.busy
    assert worker.poll() is None  # the refused jobs never ran


def test_exceptions_come_back_as_errors_and_the_worker_stays_alive(worker):
    pid, before = worker.pid, worker.counters["job_failed"]
    f_t = RECORD.F_T.copy()
    f_t[17] = np.nan  # the identifier rejects it: residuals not finite
    assert worker.submit(10, RECORD.with_forces(f_t, RECORD.F_N), SOIL)
    result = wait_result(worker)
    assert result.job_id == 10 and not result.ok and result.theta is None and result.plan is None
    assert result.error.startswith("identify: ValueError") and "not finite" in result.error
    assert "Traceback" in result.traceback
    assert worker.submit(11, RECORD, SOIL, options={"raise_in": "plan"})  # the test job raises in the plan stage
    result = wait_result(worker)
    assert result.error.startswith("plan: RuntimeError") and result.plan is None
    assert isinstance(result.theta, SoilParams) and result.identification is not None  # the estimate is kept
    assert worker.counters["job_failed"] == before + 2
    assert worker.alive() and worker.pid == pid
    assert worker.submit(12, RECORD, SOIL)
    assert_good(wait_result(worker), 12)
    assert worker.pid == pid and worker.counters["worker_died"] == 0


def test_failed_plan_is_returned_with_its_status(worker):
    before = worker.counters
    assert worker.submit(20, RECORD, SOIL, m_min=5000.0)  # no path fills 5 t
    result = wait_result(worker)
    assert result.error is None and not result.plan_success and not result.ok
    assert "fallback" in result.plan_status and result.plan["fallback"]
    assert result.x.shape == (SETTINGS.N + 1, 6) and isinstance(result.theta, SoilParams)
    after = worker.counters
    assert after["plan_failed"] == before["plan_failed"] + 1 and after["job_failed"] == before["job_failed"]


def test_late_result_is_counted_flagged_and_accepted(worker):
    before = worker.counters["late"]
    assert worker.submit(30, RECORD, SOIL, timeout_s=0.2, options={"sleep_s": 1.0})
    wait_until(worker, lambda: worker.counters["late"] == before + 1)
    assert worker.busy  # late, not given up on
    result = wait_result(worker)
    assert_good(result, 30)
    assert result.late and worker.counters["late"] == before + 1  # counted once


def test_a_job_submitted_while_the_worker_starts_is_held_and_delivered():
    with PlanningWorker(config_for()) as w:
        assert not w.ready  # launched, not yet polled: its "ready" cannot have been read
        assert w.submit(1, RECORD, SOIL)
        assert w.busy and w.counters["held"] == 1 and w.counters["not_ready_refused"] == 0
        assert not w.submit(2, RECORD, SOIL) and w.counters["busy_refused"] == 1  # one job at a time, held or not
        assert_good(wait_result(w), 1)
        assert not w.busy and w.counters["completed"] == 1


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler on this machine")
def test_a_worker_that_builds_its_compiled_library_holds_the_job_and_the_caller_never_waits(tmp_path, monkeypatch):
    """A fresh cache: the worker builds the identification's library in its set-up.  The compiler is held at a gate
    the test opens: while it builds, every call of the caller's side returns at once (poll gives nothing, the job is
    held, not refused), and once the gate opens the job is identified with the library the worker built."""
    gate, building = tmp_path / "open", tmp_path / "building"
    compiler = tmp_path / "gated-cc"
    compiler.write_text(f"#!/bin/sh\ntouch {building}\nwhile [ ! -e {gate} ]; do sleep 0.02; done\nexec cc \"$@\"\n")
    compiler.chmod(0o755)
    monkeypatch.setenv("WLCTL_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("CC", str(compiler))
    with PlanningWorker(config_for()) as w:
        wait_until(w, building.exists)  # the worker's compiler runs, held at the gate
        assert not w.ready and w.poll() is None
        assert w.submit(1, RECORD, SOIL) and w.counters["held"] == 1 and w.counters["not_ready_refused"] == 0
        assert w.poll() is None and not w.ready  # still building: the job waits in the supervisor, the caller does not
        gate.touch()
        result = wait_result(w)
        assert_good(result, 1)
        assert w.info["identify_evaluation"].startswith(f"compiled {tmp_path / 'cache'}")
    assert [p.suffix for p in (tmp_path / "cache").iterdir()] == [".so"]


def test_a_held_job_is_failed_by_stop():
    w = PlanningWorker(config_for()).start()
    assert w.submit(1, RECORD, SOIL)
    w.stop()
    result = w.poll()
    assert result is not None and result.job_id == 1 and not result.ok and "stopped" in result.error


def test_killed_worker_is_detected_restarted_with_backoff_and_the_next_job_succeeds():
    with PlanningWorker(config_for(backoff_s=0.2, job=MISBEHAVING)) as w:
        assert w.wait_ready(WAIT_S), w.last_error
        first_pid = w.pid
        assert w.submit(1, RECORD, SOIL, options={"sleep_s": 30})
        wait_until(w, lambda: w.job_started)
        os.kill(first_pid, signal.SIGKILL)
        result = wait_result(w)
        assert result.job_id == 1 and not result.ok and "died" in result.error and "job 1" in result.error
        assert w.counters["worker_died"] == 1 and w.counters["job_failed"] == 0
        assert not w.busy and w.restart_delay_s == pytest.approx(0.2)
        assert w.wait_ready(WAIT_S) and w.pid != first_pid and w.counters["restarts"] == 1
        assert w.last_exit == f"worker process {first_pid}: killed by SIGKILL"  # reaped, even if EOF came first
        os.kill(w.pid, signal.SIGKILL)  # a second failure before any completed job: twice the delay
        wait_until(w, lambda: w.counters["worker_died"] == 2)
        assert w.restart_delay_s == pytest.approx(0.4) and not w.ready
        assert w.submit(2, RECORD, SOIL)  # no worker yet: held, sent to the restarted worker when it is ready
        assert w.busy and not w.job_started and w.counters["held"] == 1 and w.counters["not_ready_refused"] == 0
        assert_good(wait_result(w), 2)
        assert w.counters["restarts"] == 2
    assert w.exitcode == 0


def test_crashing_and_hung_jobs_restart_the_worker():
    # kill_after_s well above a normal job on a loaded machine (a cold job after a restart took 1.9 s once)
    with PlanningWorker(config_for(timeout_s=0.5, kill_after_s=6.0, backoff_s=0.1, job=MISBEHAVING)) as w:
        assert w.wait_ready(WAIT_S), w.last_error
        assert w.submit("crash", RECORD, SOIL, options={"exit_code": 3})
        result = wait_result(w)
        assert result.job_id == "crash" and "died" in result.error  # EOF may come before the exit status
        assert w.counters["worker_died"] == 1
        assert w.wait_ready(WAIT_S)
        assert w.last_exit is not None and w.last_exit.endswith("exit code 3"), w.last_exit  # reaped
        assert w.submit("hang", RECORD, SOIL, options={"sleep_s": 60})
        result = wait_result(w)
        assert result.job_id == "hang" and "hung" in result.error and result.late
        c = w.counters
        assert c["hung_killed"] == 1 and c["late"] >= 1 and c["worker_died"] == 1  # a slow crash may be late too
        assert w.wait_ready(WAIT_S) and w.counters["restarts"] == 2
        assert w.submit("after", RECORD, SOIL)
        assert_good(wait_result(w), "after")
    assert w.exitcode == 0


def test_stop_is_clean_idempotent_and_delivers_a_finishing_job():
    """stop() lets the running job finish: its wait is WAIT_S here, not the config's 5 s, which a job (identify +
    plan) on a loaded machine outlasted: the worker was terminated (exit -15) and the test depended on load."""
    w = PlanningWorker(config_for(job=MISBEHAVING, stop_timeout_s=WAIT_S))
    w.start()
    assert w.wait_ready(WAIT_S), w.last_error
    pid = w.pid
    assert w.submit(1, RECORD, SOIL, options={"sleep_s": 0.2})
    assert w.stop() == 0  # the worker finishes the job, reads stop, exits 0
    assert w.exitcode == 0 and not w.alive() and w.pid is None
    assert_good(w.poll(), 1)
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # reaped
    assert w.stop() == 0 and w.stop() == 0
    assert not w.submit(2, RECORD, SOIL) and w.counters["not_ready_refused"] == 1
    assert w.poll() is None and w.counters["restarts"] == 0  # a stopped worker is not restarted
    assert set(w.counters) == set(COUNTERS)


def test_frames_are_handed_over_whole():
    messages = [{"type": "result", "job_id": 1, "x": np.arange(12.0).reshape(4, 3)}, {"type": "ready", "pid": 5}]
    data = b"".join(frame(m) for m in messages)
    buffer, got = bytearray(), []
    for i in range(0, len(data), 7):  # arrives in arbitrary pieces
        buffer += data[i:i + 7]
        got += split_frames(buffer)
        assert len(got) <= 2
    assert not buffer and [m["type"] for m in got] == ["result", "ready"]
    np.testing.assert_array_equal(got[0]["x"], messages[0]["x"])


def test_config_is_validated():
    with pytest.raises(ValueError, match="fork"):
        config_for(start_method="fork")
    with pytest.raises(ValueError, match="kill_after_s"):
        config_for(timeout_s=10.0, kill_after_s=5.0)
    with pytest.raises(ValueError):
        config_for(fixed=("k_c",))  # k_c cannot be fixed by a ROM
    with pytest.raises(ValueError):
        config_for(rule="nonsense")
    with pytest.raises(config.ConfigError):
        PlanningWorker(config_for(planner="/nonexistent/planner.toml"))
    assert config_for(fixed=["phi"]).fixed == ("phi",)


def test_a_worker_started_under_sched_fifo_runs_under_the_normal_policy():
    """drivers/wlctl.service runs the control process under SCHED_FIFO; the worker must not inherit it
    (a FIFO worker computing for a second would starve a loop of the same priority on its core)."""
    import threading

    outcome = {}

    def start_under_fifo():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))  # this thread only
        except PermissionError:
            outcome["skip"] = True
            return
        w = PlanningWorker(config_for())
        w.start()
        outcome["worker"] = w

    t = threading.Thread(target=start_under_fifo)
    t.start()
    t.join()
    if outcome.get("skip"):
        pytest.skip("SCHED_FIFO needs root or CAP_SYS_NICE")
    w = outcome["worker"]
    try:
        assert w.wait_ready(WAIT_S), w.last_error
        assert os.sched_getscheduler(w.pid) == os.SCHED_OTHER
    finally:
        w.stop()


def test_a_job_function_that_cannot_be_imported_is_a_start_up_failure():
    with pytest.raises(ValueError, match="module:function"):
        config_for(job="worker_jobs.misbehaving")
    with PlanningWorker(config_for(job="worker_jobs:no_such_job", backoff_s=30.0)) as w:
        wait_until(w, lambda: w.counters["start_failed"] == 1)
        assert not w.ready and "AttributeError" in w.last_error and "no_such_job" in w.last_error


# ---------------------------------------------------------------------- the job as a pure function, no process

T_PATH, X_PATH = np.linspace(0.0, 2.0, 5), np.arange(30.0).reshape(5, 6)  # a stand-in comparison path's t, x


class FakePlanner:
    """Planner.plan's interface: a fixed plan (optimal, or a fallback with ``success=False``); its calls kept."""

    def __init__(self, success: bool = True):
        self.success, self.calls = success, []

    def plan(self, theta, alpha, x0=None, m_min=None):
        self.calls.append((theta, alpha, x0, m_min))
        status = "optimal" if self.success else "fallback: no path"
        return SimpleNamespace(t=np.linspace(0.0, 1.0, 3), x=np.ones((3, 6)), u=np.zeros((2, 2)), success=self.success,
                               status=status, as_json=lambda: {"status": status})


def job_request(path="optimal", record=RECORD):
    return job_message(7, record, SOIL, alpha=0.5, x0=None, m_min=1000.0, path=path, options=None)


def job_context(planner) -> JobContext:
    return JobContext(planner=planner, options=config_for().identify_options(), w=ENV.w, b=ENV.b)


def test_the_job_identifies_plans_and_converts_to_the_requested_path():
    planner, converted = FakePlanner(), []

    def to_baseline(plan, name):
        converted.append((plan.status, name))
        return T_PATH, X_PATH

    out = run(job_context(planner), job_request("linear"), to_baseline=to_baseline)
    assert out["error"] is None and out["traceback"] is None
    local = identify(RECORD, ENV.w, ENV.b, SOIL, config_for().identify_options())
    assert out["theta"] == local.theta.as_dict() and out["identification"]["nrmse"] == local.as_json()["nrmse"]
    assert out["theta"]["gamma"] == SOIL.gamma  # not fitted: the weighed density of the prior (WorkerConfig.fixed)
    assert planner.calls == [(local.theta, 0.5, None, 1000.0)]  # planned for the identified soil
    assert converted == [("optimal", "linear")]
    plan = out["plan"]
    assert plan["path"] == "linear" and plan["u"] is None and plan["success"] and plan["status"] == "optimal"
    np.testing.assert_array_equal(plan["t"], T_PATH)
    np.testing.assert_array_equal(plan["x"], X_PATH)
    assert plan["json"] == {"status": "optimal"}  # the optimal plan's, not the path's
    assert out["identify_s"] is not None and out["plan_s"] is not None


def test_a_replan_inside_the_dig_plans_only_from_the_clipped_state_in_its_own_warm_slot():
    """A job without a record is a re-plan: no identification, the prior as the soil, x0 clipped into the planner's
    state bounds (a tilt estimated 0.2 rad beyond the upper one is planned from the bound), the horizon and the warm
    slots passed on."""
    settings = SETTINGS

    class Planner:
        calls = []

        def __init__(self):
            self.settings = settings

        def plan(self, theta, alpha, **kw):
            self.calls.append((theta, alpha, kw))
            return SimpleNamespace(t=np.linspace(0.0, 2.5, 3), x=np.ones((3, 6)), u=np.zeros((2, 2)), success=True,
                                   status="optimal", as_json=lambda: {"status": "optimal"})

    x0 = list(settings.x0)
    x0[PlanState.TILT] = settings.x_upper[PlanState.TILT] + 0.2
    request = job_message("replan-3-1", None, SOIL, alpha=0.5, x0=x0, m_min=150.0, horizon_s=2.5, warm_from="dig",
                          path="optimal", options=None)
    assert request["record"] is None
    planner = Planner()
    out = run(job_context(planner), request)
    assert out["error"] is None and out["theta"] is None and out["identification"] is None
    assert out["identify_s"] is None and out["plan_s"] is not None
    assert out["plan"]["success"] and out["plan"]["path"] == "optimal"
    (theta, alpha, kw), = planner.calls
    assert theta == SOIL and alpha == 0.5 and kw["m_min"] == 150.0 and kw["horizon_s"] == 2.5
    assert kw["warm_slot"] == "replan" and kw["start_slot"] == "dig"
    clipped = np.array(x0)
    clipped[PlanState.TILT] = settings.x_upper[PlanState.TILT]
    np.testing.assert_array_equal(kw["x0"], clipped)


def test_a_fallback_plan_is_not_converted():
    out = run(job_context(FakePlanner(success=False)), job_request("linear"),
              to_baseline=lambda plan, name: pytest.fail("a fallback was converted"))
    assert out["error"] is None and out["plan"]["path"] == "optimal" and not out["plan"]["success"]
    np.testing.assert_array_equal(out["plan"]["u"], np.zeros((2, 2)))


def test_the_job_names_the_stage_that_failed_and_keeps_what_came_before():
    f_t = RECORD.F_T.copy()
    f_t[3] = np.nan
    planner = FakePlanner()
    out = run(job_context(planner), job_request(record=RECORD.with_forces(f_t, RECORD.F_N)))
    assert out["error"].startswith("identify: ValueError") and out["theta"] is None and out["plan"] is None
    assert "Traceback" in out["traceback"] and planner.calls == []

    class Failing:
        def plan(self, *args, **kwargs):
            raise RuntimeError("no solver")

    out = run(job_context(Failing()), job_request())
    assert out["error"] == "plan: RuntimeError: no solver" and out["plan"] is None
    assert out["theta"] is not None and out["identification"] is not None and out["plan_s"] is not None

    def no_path(plan, name):
        raise ValueError("path does not fit")

    out = run(job_context(FakePlanner()), job_request("stepwise"), to_baseline=no_path)
    assert out["error"] == "baseline stepwise: ValueError: path does not fit" and out["plan"] is None
    assert out["theta"] is not None


def test_the_job_fits_with_the_prior_s_information_when_it_is_sent():
    """A job with the prior's information (and the config's memory λ > 0) is the MAP fit with that prior, as
    ``identify`` with the Prior gives it here; without one, the data-only fit (stages 1–4)."""
    from wlctl.soil.identify import Prior

    options = dataclasses.replace(config_for().identify_options(), memory=0.5)
    context = JobContext(planner=FakePlanner(), options=options, w=ENV.w, b=ENV.b)
    first = identify(RECORD, ENV.w, ENV.b, SOIL, options)
    request = job_message(8, RECORD, first.theta, first.information, alpha=0.5, x0=None, m_min=1000.0,
                          path="optimal", options=None)
    out = run(context, request)
    local = identify(RECORD, ENV.w, ENV.b, first.theta, options, prior=Prior(first.theta, first.information))
    assert out["error"] is None and out["theta"] == local.theta.as_dict()
    assert [s["stage"] for s in out["identification"]["stages"]] == [1, 2, 3, 4, 5]
    assert out["identification"]["memory"] == 0.5
    np.testing.assert_allclose(out["identification"]["information"], local.information, rtol=1e-12)
    alone = run(context, job_request())
    assert [s["stage"] for s in alone["identification"]["stages"]] == [1, 2, 3, 4]
    assert alone["identification"]["memory"] == 0.0
