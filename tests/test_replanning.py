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
    """The PlanningWorker's interface as the loop uses it, always up.  A re-plan comes back as
    ``answer(job_id, request_fields)`` after ``after`` polls (a number, or a function of the fields); a dig job is
    refused, or with ``take_digs`` taken and
    answered at the next poll with an error.  ``events`` lists what was sent and answered, in order."""

    def __init__(self, answer, after: int = 1, take_digs: bool = False):
        self.config = SimpleNamespace(path="optimal")
        self.answer, self.after, self.take_digs = answer, after, take_digs
        self.replans: list[dict] = []
        self.events: list[tuple[str, object]] = []
        self.ready = True
        self._job = None  # (job_id, fields, polls left)

    @property
    def busy(self) -> bool:
        return self._job is not None

    def submit(self, job_id, record, prior, **fields) -> bool:
        if self._job is not None or (record is not None and not self.take_digs):
            return False
        if record is None:
            self.replans.append({"job_id": job_id, **fields})
        self.events.append(("sent", job_id))
        after = 0 if record is not None else self.after(fields) if callable(self.after) else self.after
        self._job = (job_id, fields, after)
        return True

    def poll(self):
        if self._job is None:
            return None
        job_id, fields, left = self._job
        if left > 0:
            self._job = (job_id, fields, left - 1)
            return None
        self._job = None
        self.events.append(("answered", job_id))
        if isinstance(job_id, int):
            return Result(job_id=job_id, theta=None, identification=None, t=None, x=None, u=None, plan=None,
                          plan_status=None, plan_success=False, identify_s=None, plan_s=None, total_s=0.0, late=False,
                          error="identify: not in this test")
        return self.answer(job_id, fields)

    def stop(self):
        pass


def failed(job_id, fields):
    return Result(job_id=job_id, theta=None, identification=None, t=None, x=None, u=None, plan=None,
                  plan_status="no optimal plan (cold fatrop: Maximum_Iterations_Exceeded); fallback template returned",
                  plan_success=False, identify_s=None, plan_s=0.1, total_s=0.1, late=False, error=None)


def one_dig(worker, settings, digs: int = 1):
    """Digs 1… of the sand rig, seed 1, to the last one's end (IDLE again): (the rig, the setpoint of every cycle in
    DIG, and of each dig's DIG cycles, with the plan's placement on the map then)."""
    rig = VirtualRig("sand", 1, estimate=SOIL, model=MODEL, sim=SIM, planner_settings=PLANNER, settings=settings,
                     plan=PLAN, digs=digs, worker=worker)
    setpoints, per_dig = [], {}
    for _ in range(4000 * digs):
        rig.step()
        dig = rig.loop.dig
        if rig.loop.state == State.DIG:
            setpoints.append(dig._sp)
            per_dig.setdefault(dig.dig_count + 1, ((dig.pile_x0, dig.pile_z0), []))[1].append(dig._sp)
        if rig.loop.dig_count >= digs and rig.loop.state == State.IDLE:
            break
    assert rig.loop.dig_count == digs and rig.loop.counters["faults"] == 0, rig.loop.status()
    rig.per_dig = per_dig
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
    gradually by up to 1 cm at its end.  Over two digs (the second placed on the map the first cut, away from the
    toe): every re-plan is joined at its due time, the setpoints stay within the motion limits across each join,
    dig 1 ends on the lifted path, and each request starts at the setpoint of a cycle of its dig, in the plan frame
    (the pose less the dig's placement), with the time left."""
    rig0, setpoints0 = without
    plan = rig0.loop.dig.plan
    x_plan = plan.x

    def lifted_rest(job_id, fields):
        left = fields["horizon_s"]
        start = plan.t[-1] - left
        t = np.linspace(0.0, left, len(plan.t))
        x = np.column_stack([np.interp(start + t, plan.t, x_plan[:, i]) for i in range(x_plan.shape[1])])
        x[:, PlanState.Z_B] += 0.01 * (start + t) / plan.t[-1]
        x[0] = fields["x0"]  # it starts where it was asked to
        return Result(job_id=job_id, theta=None, identification=None, t=t, x=x, u=None, plan=None,
                      plan_status="optimal", plan_success=True, identify_s=None, plan_s=0.1, total_s=0.1, late=False,
                      error=None)

    worker = StandInWorker(lifted_rest, after=2)
    rig, setpoints = one_dig(worker, REPLANNING, digs=2)
    rig.close()
    counters = rig.loop.counters
    assert counters["replans_used"] == len(worker.replans) >= 20 and counters["replans_failed"] == 0
    assert [e["replans"] for e in rig.loop.dig.dig_log] == [sum(r["job_id"].startswith(f"replan-{k}-")
                                                                for r in worker.replans) for k in (1, 2)]
    p = np.array([sp.position for sp in setpoints])
    v = np.array([sp.velocity for sp in setpoints])
    step = np.abs(np.diff(p, axis=0)) <= np.array(LIMITS.max_velocity) * LOOP.period + 1e-9
    accel = np.abs(np.diff(v, axis=0)) <= np.array(LIMITS.max_acceleration) * LOOP.period + 1e-9
    n1 = len(rig.per_dig[1][1])  # between the digs' last and first DIG cycles the tip moved out and back
    assert step[: n1 - 1].all() and step[n1:].all() and accel[: n1 - 1].all() and accel[n1:].all()
    end0, end = setpoints0[-1].position, rig.per_dig[1][1][-1].position
    assert end[1] - end0[1] == pytest.approx(0.01, abs=2e-3)
    (x0_2, z0_2), _ = rig.per_dig[2]
    assert abs(x0_2) > 0.01 or abs(z0_2) > 0.01  # dig 2 is placed off the toe: the plan frame is not the pile frame
    for k in (1, 2):
        (shift_x, shift_z), dug = rig.per_dig[k]
        streamed = {tuple(sp.position) for sp in dug}
        for r in (r for r in worker.replans if r["job_id"].startswith(f"replan-{k}-")):
            x0 = r["x0"]
            assert (x0[PlanState.X_B] + shift_x, x0[PlanState.Z_B] + shift_z, x0[PlanState.TILT]) in streamed
    firsts = [r for r in worker.replans if r["warm_from"] == "dig"]
    assert [r["job_id"].split("-")[1] for r in firsts] == ["1", "2"]  # each dig's first re-plan starts from its plan
    assert all(r["m_min"] == pytest.approx(float(plan.x[-1, PlanState.M_P])) for r in worker.replans)
    assert all(r["alpha"] == ENV.alpha and r["path"] == "optimal" for r in worker.replans)
    for k in (1, 2):
        horizons = [r["horizon_s"] for r in worker.replans if r["job_id"].startswith(f"replan-{k}-")]
        assert all(a > b for a, b in zip(horizons, horizons[1:])) and horizons[-1] >= REPLANNING.replan_min_horizon


def test_a_replan_that_starts_elsewhere_than_asked_is_not_joined(without):
    """The worker clips a start outside the planner's bounds: a plan from another state than the request's is
    counted failed and the dig is the dig without re-planning."""
    rig0, _ = without
    plan = rig0.loop.dig.plan

    def elsewhere(job_id, fields):
        x = plan.x.copy()
        x[0, PlanState.TILT] = fields["x0"][PlanState.TILT] + 0.01
        return Result(job_id=job_id, theta=None, identification=None, t=plan.t, x=x, u=None, plan=None,
                      plan_status="optimal", plan_success=True, identify_s=None, plan_s=0.1, total_s=0.1, late=False,
                      error=None)

    worker = StandInWorker(elsewhere)
    rig, _ = one_dig(worker, REPLANNING)
    rig.close()
    assert rig.loop.counters["replans_failed"] == len(worker.replans) >= 10
    assert rig.commands == rig0.commands


def test_a_dig_that_ends_with_a_replan_in_the_worker_is_handed_off_when_it_is_back(without):
    """The dig's last re-plan (asked with less than 1.2 s left) takes 4 s, so it is still in the worker when the dig
    ends: the finished dig's job goes to the worker right after that re-plan comes back, not before (it would be
    refused), and the re-plan is counted late."""
    worker = StandInWorker(failed, after=lambda fields: 400 if fields["horizon_s"] < 1.2 else 1, take_digs=True)
    rig, _ = one_dig(worker, REPLANNING)
    rig.close()
    sent_dig = worker.events.index(("sent", 1))
    last_replan = max(i for i, (what, job) in enumerate(worker.events) if what == "answered" and job != 1)
    assert sent_dig == last_replan + 1
    assert rig.loop.counters["worker_refused"] == 0 and rig.loop.counters["replans_late"] >= 1
