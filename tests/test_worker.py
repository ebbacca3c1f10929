"""Planning worker: IDENTIFY + PLAN in a spawned process, non-blocking hand-back, every fault reaction and counter.

No assertions on speed (shared, noisy machine): results are awaited by polling every 10 ms for up to 60 s.
"""

import os
import signal
import time

import numpy as np
import pytest

from wlctl import config
from wlctl.control.worker import COUNTERS, PlanningWorker, Result, WorkerConfig, _frame, _split_frames
from wlctl.planning import settings as planner_settings
from wlctl.soil import synthetic
from wlctl.soil.identify import identify
from wlctl.soil.params import SoilParams

SOIL, ENV = config.load_soil("paper")
SETTINGS = planner_settings.load()
WAIT_S = 60.0
RECORD = synthetic.add_noise(synthetic.dig_record(synthetic.REFERENCE_PATH, SOIL, ENV), 0.03, seed=7)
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
    w = PlanningWorker(config_for(timeout_s=30.0))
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
    after = worker.counters
    assert after["submitted"] == before["submitted"] + 1 and after["completed"] == before["completed"] + 1
    assert after["job_failed"] == before["job_failed"] and after["plan_failed"] == before["plan_failed"]


def test_submit_while_busy_is_refused_and_counted(worker):
    before = worker.counters["busy_refused"]
    assert worker.submit("slow", RECORD, SOIL, inject="sleep:0.5")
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
    assert worker.submit(11, RECORD, SOIL, inject="raise_plan")  # the test hook, in the plan stage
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
    assert worker.submit(30, RECORD, SOIL, timeout_s=0.2, inject="sleep:1.0")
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


def test_a_held_job_is_failed_by_stop():
    w = PlanningWorker(config_for()).start()
    assert w.submit(1, RECORD, SOIL)
    w.stop()
    result = w.poll()
    assert result is not None and result.job_id == 1 and not result.ok and "stopped" in result.error


def test_killed_worker_is_detected_restarted_with_backoff_and_the_next_job_succeeds():
    with PlanningWorker(config_for(backoff_s=0.2)) as w:
        assert w.wait_ready(WAIT_S), w.last_error
        first_pid = w.pid
        assert w.submit(1, RECORD, SOIL, inject="sleep:30")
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
    with PlanningWorker(config_for(timeout_s=0.5, kill_after_s=6.0, backoff_s=0.1)) as w:
        assert w.wait_ready(WAIT_S), w.last_error
        assert w.submit("crash", RECORD, SOIL, inject="exit:3")
        result = wait_result(w)
        assert result.job_id == "crash" and "died" in result.error  # EOF may come before the exit status
        assert w.counters["worker_died"] == 1
        assert w.wait_ready(WAIT_S)
        assert w.last_exit is not None and w.last_exit.endswith("exit code 3"), w.last_exit  # reaped
        assert w.submit("hang", RECORD, SOIL, inject="sleep:60")
        result = wait_result(w)
        assert result.job_id == "hang" and "hung" in result.error and result.late
        c = w.counters
        assert c["hung_killed"] == 1 and c["late"] >= 1 and c["worker_died"] == 1  # a slow crash may be late too
        assert w.wait_ready(WAIT_S) and w.counters["restarts"] == 2
        assert w.submit("after", RECORD, SOIL)
        assert_good(wait_result(w), "after")
    assert w.exitcode == 0


def test_stop_is_clean_idempotent_and_delivers_a_finishing_job():
    w = PlanningWorker(config_for())
    w.start()
    assert w.wait_ready(WAIT_S), w.last_error
    pid = w.pid
    assert w.submit(1, RECORD, SOIL, inject="sleep:0.2")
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
    data = b"".join(_frame(m) for m in messages)
    buffer, got = bytearray(), []
    for i in range(0, len(data), 7):  # arrives in arbitrary pieces
        buffer += data[i:i + 7]
        got += _split_frames(buffer)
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
