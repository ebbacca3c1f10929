"""Re-planning inside the dig (wlctl.control.replanning, DigController.replan_request / join_replan), closed on the
simulated loader in virtual time with a stand-in worker: a re-plan that fails or comes back late leaves the dig
exactly as it was without re-planning, and one that is joined carries the stream over to its path without a jump."""

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from rigs import ENV, LOOP, MODEL, PLAN, PLANNER, SIM, SOIL

from wlctl.control.states import State
from wlctl.control.worker.result import Result
from wlctl.motion.streamer import load_limits
from wlctl.planning.variables import PlanState
from wlctl.rig import VirtualRig

REPLANNING = replace(LOOP, replan_period=0.2, replan_delay=0.2)
LIMITS = load_limits()


class StandInWorker:
    """The PlanningWorker's interface as the loop uses it.  Dig jobs are refused; a re-plan comes back as
    ``answer(request_fields)`` (a Result, or None: never) after ``after`` polls."""

    def __init__(self, answer, after: int = 1):
        self.config = SimpleNamespace(path="optimal")
        self.answer, self.after = answer, after
        self.replans: list[dict] = []
        self._job = None  # (job_id, fields, polls left)

    @property
    def busy(self) -> bool:
        return self._job is not None

    def submit(self, job_id, record, prior, **fields) -> bool:
        if record is not None or self._job is not None:
            return False
        self.replans.append({"job_id": job_id, **fields})
        self._job = (job_id, fields, self.after)
        return True

    def poll(self):
        if self._job is None:
            return None
        job_id, fields, left = self._job
        if left > 0:
            self._job = (job_id, fields, left - 1)
            return None
        self._job = None
        return self.answer(job_id, fields)

    def stop(self):
        pass


def failed(job_id, fields):
    return Result(job_id=job_id, theta=None, identification=None, t=None, x=None, u=None, plan=None,
                  plan_status="no optimal plan (cold fatrop: Maximum_Iterations_Exceeded); fallback template returned",
                  plan_success=False, identify_s=None, plan_s=0.1, total_s=0.1, late=False, error=None)


def one_dig(worker, settings):
    """Dig 1 of the sand rig, seed 1, to its end (IDLE again): (the rig, the setpoint of every cycle in DIG)."""
    rig = VirtualRig("sand", 1, estimate=SOIL, model=MODEL, sim=SIM, planner_settings=PLANNER, settings=settings,
                     plan=PLAN, digs=1, worker=worker)
    setpoints = []
    for _ in range(4000):
        rig.step()
        if rig.loop.state == State.DIG:
            setpoints.append(rig.loop.dig._sp)
        if rig.loop.dig_count >= 1 and rig.loop.state == State.IDLE:
            break
    assert rig.loop.dig_count == 1 and rig.loop.counters["faults"] == 0, rig.loop.status()
    return rig, setpoints


@pytest.fixture(scope="module")
def without():
    rig, setpoints = one_dig(None, REPLANNING)  # no worker: no re-planning
    rig.close()
    return rig, setpoints


@pytest.mark.parametrize("case", ["failed", "late"])
def test_a_failed_or_late_replan_leaves_the_running_plan_in_force(without, case):
    """Every re-plan failed (an optimal plan not found), or back only after its due time: the dig's commands are
    bit for bit those of the same dig without re-planning, and each re-plan is counted as what it was."""
    answer, after = (failed, 1) if case == "failed" else (failed, 30)  # 30 polls: 0.3 s > replan_delay
    worker = StandInWorker(answer, after)
    rig, _ = one_dig(worker, REPLANNING)
    rig.close()
    counters = rig.loop.counters
    assert len(worker.replans) >= 10 and counters["replans_used"] == 0
    if case == "failed":
        assert counters["replans_failed"] == len(worker.replans) and counters["replans_late"] == 0
    else:
        assert counters["replans_late"] == len(worker.replans) and counters["replans_failed"] == 0
        assert counters["replans_refused"] > 0  # asked while the worker still ran the late one
    assert counters["replans_asked"] == len(worker.replans) + counters["replans_refused"]
    assert rig.commands == without[0].commands


def test_a_replan_is_asked_for_from_the_setpoint_and_joined_without_a_jump(without):
    """A stand-in worker answers each re-plan with the rest of the running plan from the request's time, lifted
    gradually by up to 1 cm at its end: every one is joined at its due time, the setpoints stay within the motion
    limits across each join, the dig ends on the lifted path, and each request starts at the setpoint of the cycle it
    was asked in (plan frame) with the time left."""
    rig0, setpoints0 = without
    plan = rig0.loop.dig.plan
    x_plan = plan.x

    def lifted_rest(job_id, fields):
        left = fields["horizon_s"]
        start = plan.t[-1] - left
        t = np.linspace(0.0, left, len(plan.t))
        x = np.column_stack([np.interp(start + t, plan.t, x_plan[:, i]) for i in range(x_plan.shape[1])])
        x[:, PlanState.Z_B] += 0.01 * (start + t) / plan.t[-1]
        return Result(job_id=job_id, theta=None, identification=None, t=t, x=x, u=None, plan=None,
                      plan_status="optimal", plan_success=True, identify_s=None, plan_s=0.1, total_s=0.1, late=False,
                      error=None)

    worker = StandInWorker(lifted_rest, after=2)
    rig, setpoints = one_dig(worker, REPLANNING)
    rig.close()
    counters = rig.loop.counters
    assert counters["replans_used"] == len(worker.replans) >= 10 and counters["replans_failed"] == 0
    assert rig.loop.dig.dig_log[0]["replans"] == counters["replans_used"]
    p = np.array([sp.position for sp in setpoints])
    v = np.array([sp.velocity for sp in setpoints])
    assert np.all(np.abs(np.diff(p, axis=0)) <= np.array(LIMITS.max_velocity) * LOOP.period + 1e-9)
    assert np.all(np.abs(np.diff(v, axis=0)) <= np.array(LIMITS.max_acceleration) * LOOP.period + 1e-9)
    end0, end = setpoints0[-1].position, setpoints[-1].position
    assert end[1] - end0[1] == pytest.approx(0.01, abs=2e-3)
    dig = rig.loop.dig
    streamed = {tuple(sp.position) for sp in setpoints}
    for r in worker.replans:  # the setpoint of a cycle in DIG, in the plan frame
        x0 = r["x0"]
        assert (x0[PlanState.X_B] + dig.pile_x0, x0[PlanState.Z_B] + dig.pile_z0, x0[PlanState.TILT]) in streamed
    first = worker.replans[0]
    assert first["warm_from"] == "dig" and all(r["warm_from"] is None for r in worker.replans[1:])
    assert first["m_min"] == pytest.approx(float(plan.x[-1, PlanState.M_P]))
    assert all(r["alpha"] == ENV.alpha and r["path"] == "optimal" for r in worker.replans)
    horizons = [r["horizon_s"] for r in worker.replans]
    assert all(a > b for a, b in zip(horizons, horizons[1:])) and horizons[-1] >= REPLANNING.replan_min_horizon
